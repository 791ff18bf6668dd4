"""Track pictures: ids' colours, the bird's-eye view with trails, the boxes read back from a tracks array,
and the demo's video of a replayed drive (rtm3d_ros.track_video)."""
from __future__ import annotations

import numpy as np
import pytest

from rtm3d_core.core.detection import Detection
from rtm3d_core.core.geometry import Boxes3D
from rtm3d_core.inference.visualize import birds_eye_view, draw_tracks_bev, track_color

X_RANGE, Z_RANGE, PPM = (-25.0, 25.0), (0.0, 70.0), 8.0


def _px(x: float, z: float):
    return int(round((x - X_RANGE[0]) * PPM)), int(round((Z_RANGE[1] - z) * PPM))


def test_track_colours_are_stable_and_differ_for_neighbouring_ids():
    assert track_color(7) == track_color(7)
    colours = [np.array(track_color(i), dtype=float) for i in range(12)]
    assert all(np.abs(a - b).max() > 60 for a, b in zip(colours, colours[1:]))


def test_bev_draws_the_track_in_its_colour_at_its_place_with_its_trail():
    boxes = Boxes3D(np.array([[-5.0, 1.6, 30.0]]), np.array([[1.5, 1.6, 4.0]]), np.array([0.0]))
    trail = np.array([[-5.0, 1.6, z] for z in np.linspace(20.0, 30.0, 11)])  # drove 10 m up the picture
    empty = birds_eye_view([])
    picture = draw_tracks_bev(boxes, [3], [trail])
    assert picture.shape == empty.shape
    colour = np.array(track_color(3))
    u, v = _px(-5.0 + 2.0, 30.0)  # the box's side (length along x at rotation_y 0)
    near = picture[v - 3:v + 4, u - 3:u + 4].reshape(-1, 3).astype(int)
    assert (np.abs(near - colour).max(axis=1) < 40).any(), "no box edge in the track's colour"
    u, v = _px(-5.0, 22.0)  # on the trail, behind the box: a darker shade of the same colour
    trail_px = picture[v - 2:v + 3, u - 2:u + 3].reshape(-1, 3).astype(int)
    assert (trail_px.sum(axis=1) > empty[v, u].astype(int).sum() + 60).any(), "no trail drawn"
    u, v = _px(15.0, 10.0)  # far from both: the empty view's background
    assert np.array_equal(picture[v, u], empty[v, u])
    assert np.array_equal(draw_tracks_bev(Boxes3D.empty(), [], []), empty)


def test_tracks_array_back_to_boxes_undoes_the_adapters():
    pytest.importorskip("rclpy")
    from std_msgs.msg import Header

    from msg_adapters import tracks_to_detection3d_array
    from rtm3d_ros.track_video import track_boxes

    class T:  # what the adapter reads of a Track
        def __init__(self, track_id, box):
            self.id, self.box = track_id, box

    box = Detection("Car", 0.8, np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 1.7, 20.0]),
                    np.array([1.5, 1.6, 4.2]), 0.7, 0.6)
    array = tracks_to_detection3d_array([T(12, box)], Header(frame_id="cam"))
    offset = np.array([0.06, 0.0, 0.0])
    boxes, ids, names = track_boxes(array, offset)
    assert ids == [12] and names == ["Car"]
    assert np.allclose(boxes.location[0], box.location - offset) and np.allclose(boxes.dimensions[0], box.dimensions)
    assert np.isclose(boxes.rotation_y[0], 0.7)


def test_trails_stay_on_the_ground_with_odometry_and_end_after_trail_s():
    pytest.importorskip("rclpy")
    from rtm3d_ros.track_video import _Trails

    trails, offset = _Trails(trail_s=0.25), np.zeros(3)
    for k in range(5):  # the ego drives 1 m per frame along z towards a parked car at z = 20 in the world
        pose = np.eye(4)
        pose[2, 3] = float(k)
        out = trails.update(0.1 * k, pose, [4], np.array([[0.0, 1.6, 20.0 - k]]), offset)
    assert len(out[0]) == 3  # 0.2, 0.3, 0.4 s: the last 0.25 s
    assert np.allclose(out[0], [[0.0, 1.6, 16.0]] * 3)  # one point over ground, where the car is now seen
    relative = _Trails(trail_s=1.0)  # without odometry: the camera positions of the past frames
    for k in range(3):
        out = relative.update(0.1 * k, None, [4], np.array([[0.0, 1.6, 20.0 - k]]), offset)
    assert np.allclose(out[0][:, 2], [20.0, 19.0, 18.0])
