import numpy as np
import pytest

from conftest import read_sample_frame
from rtm3d_core.core.geometry import (
    MIRROR_PERMUTATION,
    Boxes3D,
    alpha_to_rotation_y,
    backproject,
    box_keypoints,
    mirror_projection,
    project_points,
    projected_box2d,
    rotation_y_to_alpha,
    wrap_angle,
)

RIGID = {"Car", "Van", "Truck", "Tram", "Cyclist"}


def _iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


@pytest.mark.parametrize("frame", ["000000", "000001", "000002"])
def test_projection_reproduces_kitti_2d_boxes(kitti_sample, frame):
    P, size, objects = read_sample_frame(kitti_sample, frame)
    checked = 0
    for kind, v in objects:
        if kind == "DontCare":
            continue
        box = projected_box2d(P, v[10:13], v[7:10], v[13], image_size=size)[0]
        # KITTI's 2D boxes are annotated by hand: for rigid objects the projection of the 3D box
        # matches them to ~1 px; the pedestrian of frame 000000 (arms, stride) and the Misc object
        # of 000002 differ by up to ~10 px, so those are checked by overlap instead.
        if kind in RIGID:
            assert np.abs(box - v[3:7]).max() < 2.0, (frame, kind, box, v[3:7])
        assert _iou(box, v[3:7]) > 0.85, (frame, kind, box, v[3:7])
        checked += 1
    assert checked > 0


def test_alpha_rotation_round_trip(kitti_sample):
    rng = np.random.default_rng(1)
    loc = np.stack([rng.uniform(-20, 20, 200), rng.uniform(0, 3, 200), rng.uniform(2, 60, 200)], 1)
    ry = rng.uniform(-np.pi, np.pi, 200)
    back = alpha_to_rotation_y(rotation_y_to_alpha(ry, loc), loc)
    assert np.allclose(wrap_angle(back - ry), 0.0, atol=1e-12)
    # and against the labels' own alpha fields
    for frame in ["000001", "000002"]:
        _, _, objects = read_sample_frame(kitti_sample, frame)
        for kind, v in objects:
            if kind != "DontCare":
                assert abs(wrap_angle(rotation_y_to_alpha(v[13], v[10:13]) - v[2])) < 0.015


def test_keypoint_layout():
    kp = box_keypoints(np.zeros(3), np.array([2.0, 1.0, 4.0]), 0.0)[0]
    assert np.allclose(kp[0], [2.0, 0.0, 0.5]) and np.allclose(kp[2], [-2.0, 0.0, -0.5])
    assert np.allclose(kp[4], [2.0, -2.0, 0.5])
    assert np.allclose(kp[8], [0.0, -1.0, 0.0])
    # rotation by +90 deg about y turns the length axis (+x) into -z
    kp90 = box_keypoints(np.zeros(3), np.array([2.0, 1.0, 4.0]), np.pi / 2)[0]
    assert np.allclose(kp90[0], [0.5, 0.0, -2.0], atol=1e-12)


def test_projection_uses_fourth_column(P2):
    uv, depth = project_points(P2, np.array([[0.0, 0.0, 10.0]]))
    assert np.allclose(uv[0], [(604.0814 * 10 + 45.75831) / (10 + 0.004981016),
                               (180.5066 * 10 - 0.3454157) / (10 + 0.004981016)])
    assert np.allclose(backproject(P2, uv, [10.0]), [[0.0, 0.0, 10.0]], atol=1e-9)


def test_box2d_near_plane_clipping(P2):
    # A long truck whose back half is behind the camera still gets a finite, in-image box.
    box = projected_box2d(P2, np.array([[2.0, 1.5, 1.0]]), np.array([[3.0, 2.5, 10.0]]), np.pi / 2,
                          image_size=(1242, 375))[0]
    assert np.isfinite(box).all() and box[2] > box[0] and box[3] > box[1]
    behind = projected_box2d(P2, np.array([[0.0, 1.5, -10.0]]), np.array([[1.5, 1.6, 3.9]]), 0.0)
    assert np.isnan(behind).all()


def test_mirror_swaps_corners(P2):
    rng = np.random.default_rng(0)
    boxes = Boxes3D(np.stack([rng.uniform(-8, 8, 5), rng.uniform(1, 2, 5), rng.uniform(8, 40, 5)], 1),
                    np.tile([1.5, 1.6, 3.9], (5, 1)), rng.uniform(-np.pi, np.pi, 5))
    width = 1242
    kp = boxes.project(P2)
    flipped = boxes.mirrored().project(mirror_projection(P2, width))
    mirrored_pixels = kp.copy()
    mirrored_pixels[..., 0] = width - 1 - kp[..., 0]
    assert np.allclose(flipped[:, MIRROR_PERMUTATION], mirrored_pixels, atol=1e-9)


def test_boxes3d_fields():
    b = Boxes3D(np.zeros((2, 3)), np.ones((2, 3)), np.zeros(2))
    assert len(b) == 2 and len(b[1]) == 1 and len(Boxes3D.empty()) == 0
    assert np.allclose(b.center[:, 1], -0.5)
    with pytest.raises(ValueError):
        Boxes3D(np.zeros((2, 3)), np.ones((3, 3)), np.zeros(2))
