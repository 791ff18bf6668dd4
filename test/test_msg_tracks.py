"""Tracks -> messages (msg_adapters.tracks, msg_adapters.track_markers) and Odometry -> pose
(msg_adapters.odometry): fields, frames, covariance layouts, marker namespaces and ids. No DDS."""
from __future__ import annotations

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from scipy.spatial.transform import Rotation
from std_msgs.msg import Header
from visualization_msgs.msg import Marker

from msg_adapters import (
    OdometryError,
    odometry_to_pose,
    quaternion_to_matrix,
    track_label,
    tracks_to_detection3d_array,
    tracks_to_marker_array,
    tracks_to_tracked_objects,
)
from msg_adapters.detections import UNESTIMATED_VARIANCE
from rtm3d_core.core.detection import Detection
from rtm3d_core.tracking import Track


def _header() -> Header:
    return Header(stamp=Time(sec=1700000000, nanosec=5), frame_id="cam_front_optical")


def _track(track_id=12, velocity=(3.0, 0.0, 4.0), trail_points=4, cls="Car") -> Track:
    cov = np.diag([0.04, 0.01, 0.25, 0.0025])
    box = Detection(class_name=cls, score=0.7, box2d=np.array([1.0, 2.0, 3.0, 4.0]),
                    location=np.array([2.0, 1.6, 20.0]), dimensions=np.array([1.5, 1.6, 3.9]), rotation_y=0.3,
                    alpha=0.0, covariance=cov)
    trail = None if trail_points is None else np.stack([[2.0, 1.6, 20.0 - 0.4 * (trail_points - 1 - i)]
                                                        for i in range(trail_points)])
    return Track(id=track_id, class_name=cls, box=box, velocity=np.array(velocity, dtype=float),
                 velocity_covariance=np.array([[0.09, 0.02], [0.02, 0.16]]), velocity_world=None, yaw_rate=0.05,
                 age=9, hits=8, misses=1, score=0.7, coasting=True, yaw_rate_variance=0.0004, trail=trail)


def test_tracked_objects_carry_the_tracks_boxes_velocities_and_bookkeeping():
    tracks = [_track(12), _track(3, velocity=(0.0, 0.0, -1.0), cls="Pedestrian")]
    header = _header()
    out = tracks_to_tracked_objects(tracks, header, velocity_over_ground=True)
    assert out.velocity_over_ground is True and out.header.frame_id == "cam_front_optical"
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (1700000000, 5)
    assert out.header is not header
    boxes = tracks_to_detection3d_array(tracks, header)
    assert [o.id for o in out.objects] == [d.id for d in boxes.detections] == ["12", "3"]
    first = out.objects[0]
    assert first.results[0].hypothesis.class_id == "Car" and first.results[0].hypothesis.score == pytest.approx(0.7)
    assert first.bbox == boxes.detections[0].bbox and first.results[0].pose == boxes.detections[0].results[0].pose
    c = first.bbox.center.position
    np.testing.assert_allclose([c.x, c.y, c.z], tracks[0].box.center)  # box centre, optical frame
    v = first.velocity.twist
    assert (v.linear.x, v.linear.y, v.linear.z) == (3.0, 0.0, 4.0) and v.angular.y == pytest.approx(0.05)
    assert v.angular.x == 0.0 and v.angular.z == 0.0
    assert (first.age, first.hits, first.misses, first.coasting) == (9, 8, 1, True)
    assert first.existence_score == pytest.approx(0.7)
    assert out.objects[1].results[0].hypothesis.class_id == "Pedestrian"
    assert tracks_to_tracked_objects([], header, False).objects == []
    assert tracks_to_tracked_objects([], header, False).velocity_over_ground is False


def test_twist_covariance_places_the_filters_blocks_and_marks_the_rest_unknown():
    cov = np.asarray(tracks_to_tracked_objects([_track()], _header(), True).objects[0].velocity.covariance)
    assert cov.shape == (36,)
    cov = cov.reshape(6, 6)
    np.testing.assert_allclose(cov[np.ix_([0, 2], [0, 2])], [[0.09, 0.02], [0.02, 0.16]])  # (vx, vz)
    assert cov[4, 4] == pytest.approx(0.0004)  # yaw rate, about the optical y axis
    for unknown in (1, 3, 5):  # vy, wx, wz: not estimated
        assert cov[unknown, unknown] == UNESTIMATED_VARIANCE and np.count_nonzero(cov[unknown]) == 1
    np.testing.assert_allclose(cov, cov.T)
    no_rate = _track()
    no_rate.yaw_rate_variance = float("nan")
    cov = np.asarray(tracks_to_tracked_objects([no_rate], _header(), True).objects[0].velocity.covariance)
    assert cov.reshape(6, 6)[4, 4] == UNESTIMATED_VARIANCE


def test_tracks_from_the_tracker_convert_without_a_hand_made_track():
    """The real Track objects (trail, yaw-rate variance) go through both adapters."""
    from rtm3d_core.tracking import Tracker, TrackerConfig

    tracker = Tracker(TrackerConfig(trail_length=5))
    for k in range(4):
        det = _track().box
        det.location = np.array([2.0, 1.6, 20.0 + 0.5 * k])
        tracks = tracker.update([det], 0.1 * k)
    out = tracks_to_tracked_objects(tracks, _header(), False)
    assert [o.id for o in out.objects] == [str(tracks[0].id)] and out.objects[0].hits == 4
    assert out.objects[0].velocity.twist.linear.z > 0.5  # receding at 5 m/s, filter still converging
    markers = tracks_to_marker_array(tracks, _header())
    namespaces = {m.ns for m in markers.markers[1:]}
    assert namespaces == {"rtm3d_tracks/labels", "rtm3d_tracks/velocity", "rtm3d_tracks/trails"}


def test_track_markers_label_arrow_and_trail():
    slow = _track(5, velocity=(0.01, 0.0, 0.0), trail_points=1)
    tracks = [_track(12), slow, _track(7, trail_points=None)]
    arr = tracks_to_marker_array(tracks, _header(), lifetime_s=0.5)
    assert arr.markers[0].action == Marker.DELETEALL and arr.markers[0].ns == ""
    by = {(m.ns, m.id): m for m in arr.markers[1:]}
    assert len(by) == len(arr.markers) - 1  # (namespace, id) unique
    assert set(by) == {("rtm3d_tracks/labels", 12), ("rtm3d_tracks/velocity", 12), ("rtm3d_tracks/trails", 12),
                       ("rtm3d_tracks/labels", 5), ("rtm3d_tracks/labels", 7), ("rtm3d_tracks/velocity", 7)}
    label = by["rtm3d_tracks/labels", 12]
    assert label.type == Marker.TEXT_VIEW_FACING and label.text == "Car 12 5.0 m/s" == track_label(tracks[0])
    assert label.pose.position.y < tracks[0].box.location[1] - tracks[0].box.dimensions[0]  # above the top
    arrow = by["rtm3d_tracks/velocity", 12]
    assert arrow.type == Marker.ARROW and len(arrow.points) == 2
    start, end = (np.array([p.x, p.y, p.z]) for p in arrow.points)
    np.testing.assert_allclose(start, tracks[0].box.center)
    np.testing.assert_allclose(end - start, tracks[0].velocity)  # where 1 s at this velocity takes it
    trail = by["rtm3d_tracks/trails", 12]
    assert trail.type == Marker.LINE_STRIP and len(trail.points) == 4
    np.testing.assert_allclose([trail.points[-1].x, trail.points[-1].y, trail.points[-1].z], tracks[0].box.center)
    for m in arr.markers[1:]:
        assert m.header.frame_id == "cam_front_optical" and m.action == Marker.ADD
        assert (m.lifetime.sec, m.lifetime.nanosec) == (0, 500_000_000) and m.color.a == 1.0
    assert len({id(m.color) for m in arr.markers[1:]}) == len(arr.markers) - 1  # no shared sub-messages
    assert [m.action for m in tracks_to_marker_array([], _header()).markers] == [Marker.DELETEALL]
    with pytest.raises(ValueError):
        tracks_to_marker_array(tracks, _header(), lifetime_s=-1.0)


def _odometry(position, quaternion, stamp=(10, 500_000_000)) -> Odometry:
    msg = Odometry()
    msg.header.stamp = Time(sec=stamp[0], nanosec=stamp[1])
    msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = position
    q.x, q.y, q.z, q.w = quaternion
    return msg


def test_odometry_to_pose_is_world_from_child():
    rotation = Rotation.from_euler("xyz", [0.1, -0.2, 0.7])
    pose = odometry_to_pose(_odometry((1.0, 2.0, 3.0), rotation.as_quat()))
    assert pose.stamp_s == pytest.approx(10.5) and (pose.frame_id, pose.child_frame_id) == ("odom", "base_link")
    np.testing.assert_allclose(pose.world_from_child[:3, :3], rotation.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(pose.world_from_child[:3, 3], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(pose.world_from_child[3], [0.0, 0.0, 0.0, 1.0])
    # A point 1 m ahead of the body (its x) is where the rotation takes x, from the body's position.
    ahead = pose.world_from_child @ [1.0, 0.0, 0.0, 1.0]
    np.testing.assert_allclose(ahead[:3], np.array([1.0, 2.0, 3.0]) + rotation.apply([1.0, 0.0, 0.0]))
    # An unnormalised quaternion is normalised; a zero one or a NaN position is refused.
    np.testing.assert_allclose(quaternion_to_matrix(0.0, 0.0, 0.0, 2.0), np.eye(3))
    with pytest.raises(OdometryError, match="quaternion"):
        odometry_to_pose(_odometry((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)))
    with pytest.raises(OdometryError, match="position"):
        odometry_to_pose(_odometry((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
