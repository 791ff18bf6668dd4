"""CameraInfo -> P, Detections -> vision_msgs / rviz markers, debug image (real message classes, no DDS).

The vision_msgs and marker contents are checked against geometry, not against the adapters' own
arithmetic: poses and sizes must rebuild the 8 corners of ``Detection.corners()``."""
from __future__ import annotations

import itertools
import math
import sys

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header
from visualization_msgs.msg import Marker

from msg_adapters import (
    CameraInfoError,
    camera_info_size,
    camera_info_to_projection,
    camera_info_warnings,
    detections_to_detection2d_array,
    detections_to_detection3d_array,
    detections_to_marker_array,
    make_debug_image,
    projection_to_camera_info,
    seconds_to_duration,
)
from rtm3d_core.core.detection import Detection
from rtm3d_core.core.geometry import BOX_EDGES, FRONT_FACE, KEYPOINT_UNIT, projected_box2d

from conftest import KITTI_P2

# ---------------------------------------------------------------------------------------------
# CameraInfo


def camera_info(p=None, k=None, width=1242, height=375, binning=(0, 0), roi=None) -> CameraInfo:
    msg = CameraInfo()
    msg.width, msg.height = width, height
    if p is not None:
        msg.p = np.asarray(p, dtype=np.float64).reshape(-1)
    if k is not None:
        msg.k = np.asarray(k, dtype=np.float64).reshape(-1)
    msg.binning_x, msg.binning_y = binning
    if roi is not None:
        msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height = roi
    return msg


def test_p_is_used():
    P = camera_info_to_projection(camera_info(p=KITTI_P2, k=np.eye(3)))
    assert P.shape == (3, 4) and P.dtype == np.float64
    np.testing.assert_array_equal(P, KITTI_P2)


def test_k_fallback_when_p_zero():
    K = np.array([[500.0, 0, 320], [0, 510, 240], [0, 0, 1]])
    P = camera_info_to_projection(camera_info(k=K))
    np.testing.assert_array_equal(P, np.concatenate([K, np.zeros((3, 1))], axis=1))


def test_binning_2_halves_focal_and_center():
    msg = camera_info(p=KITTI_P2, binning=(2, 2))
    P = camera_info_to_projection(msg)
    np.testing.assert_allclose(P[0, [0, 2, 3]], KITTI_P2[0, [0, 2, 3]] / 2)
    np.testing.assert_allclose(P[1, [1, 2, 3]], KITTI_P2[1, [1, 2, 3]] / 2)
    np.testing.assert_array_equal(P[2], KITTI_P2[2])
    assert camera_info_size(msg) == (621, 187)  # floored, as image_geometry does


def test_binning_0_and_1_mean_none():
    for b in (0, 1):
        P = camera_info_to_projection(camera_info(p=KITTI_P2, binning=(b, b)))
        np.testing.assert_array_equal(P, KITTI_P2)


def test_roi_offset_shifts_center():
    P0 = np.array([[500.0, 0, 320, 0], [0, 500, 240, 0], [0, 0, 1, 0]])
    msg = camera_info(p=P0, width=640, height=480, roi=(100, 50, 200, 150))
    P = camera_info_to_projection(msg)
    assert (P[0, 2], P[1, 2]) == (220.0, 190.0)
    assert (P[0, 0], P[1, 1]) == (500.0, 500.0)
    assert camera_info_size(msg) == (200, 150)


def test_roi_and_binning_map_points_into_the_delivered_image():
    # The defining property: a point's pixel in the delivered image is its full-resolution pixel,
    # minus the ROI offset, divided by the binning. Checked with KITTI's P2 (non-zero 4th column).
    msg = camera_info(p=KITTI_P2, roi=(100, 40, 800, 300), binning=(2, 4))
    P = camera_info_to_projection(msg)
    X = np.array([[1.0, 1.5, 10.0, 1.0], [-4.0, 0.5, 30.0, 1.0]])
    full = X @ KITTI_P2.T
    full = full[:, :2] / full[:, 2:]
    got = X @ P.T
    got = got[:, :2] / got[:, 2:]
    np.testing.assert_allclose(got, (full - [100, 40]) / [2, 4], atol=1e-9)
    assert camera_info_size(msg) == (400, 75)


def test_camera_info_size_plain_and_unset():
    assert camera_info_size(camera_info(p=KITTI_P2)) == (1242, 375)
    with pytest.raises(CameraInfoError):
        camera_info_size(camera_info(p=KITTI_P2, width=0, height=0))


@pytest.mark.parametrize(
    "p, k",
    [
        (None, None),  # all zero: uncalibrated
        (np.full(12, np.nan), None),
        (KITTI_P2 * [[1], [1], [1]] + np.array([[0, 0, 0, np.inf], [0] * 4, [0] * 4]), None),
        (KITTI_P2 * np.array([[-1], [1], [1]]), None),  # negative fx
        (KITTI_P2 * np.array([[1], [-1], [1]]), None),  # negative fy
        (None, [[-500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),  # negative focal in the K fallback
        (None, [[500.0, 0, 320], [0, 500, 240], [0, 0, np.nan]]),
        (np.array([[500.0, 0, 320, 0], [0, 500, 240, 0], [0, 0, 0, 0]]), None),  # singular
    ],
)
def test_bad_camera_info_raises(p, k):
    with pytest.raises(CameraInfoError):
        camera_info_to_projection(camera_info(p=p, k=k))


def test_camera_info_error_is_value_error():
    assert issubclass(CameraInfoError, ValueError)


def _p_with(**entries) -> np.ndarray:
    """KITTI's P2 with some entries replaced, by name: fx, fy, cx, cy or (row, col) tuples."""
    P = KITTI_P2.copy()
    where = {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}
    for name, value in entries.items():
        P[where[name]] = value
    return P


@pytest.mark.parametrize(
    "msg, kinds",
    [
        (camera_info(p=KITTI_P2), []),
        (camera_info(k=[[500.0, 0, 620], [0, 500, 190], [0, 0, 1]]), []),  # the K fallback, plausible
        # A ROI of the top-left corner moves cx outside the *delivered* image legitimately: no warning.
        (camera_info(p=KITTI_P2, roi=(0, 0, 300, 100)), []),
        (camera_info(p=_p_with(cx=5000.0)), ["principal_point"]),  # the case
        (camera_info(p=_p_with(cy=-400.0)), ["principal_point"]),
        (camera_info(p=_p_with(cx=2 * KITTI_P2[0, 2], cy=2 * KITTI_P2[1, 2]), width=621, height=187),
         ["principal_point"]),  # P of the full-size camera on a half-size image
        (camera_info(p=_p_with(fx=70704.93, fy=70704.93)), ["focal_length"]),  # a typo: 100x
        (camera_info(p=_p_with(fx=7.07, fy=7.07)), ["focal_length"]),  # metres for pixels
        (camera_info(p=_p_with(fy=3 * KITTI_P2[1, 1])), ["pixel_aspect"]),
        (camera_info(k=np.array([[500.0, 0, 620], [0, 500, 190], [0, 0, 1]]).T), ["third_row"]),  # transposed K
    ],
)
def test_camera_info_warnings_flag_implausible_but_usable_calibrations(msg, kinds):
    camera_info_to_projection(msg)  # usable: the detector can run with it
    found = camera_info_warnings(msg)
    assert [w.kind for w in found] == kinds, found
    for w in found:
        assert "\n" not in w.message and "CameraInfo" in w.message
    if "principal_point" in kinds and msg.width == 1242:
        assert "far outside its 1242x375 image" in found[0].message


def test_camera_info_warnings_silent_for_unusable_and_absurd_values():
    assert camera_info_warnings(camera_info(p=np.full(12, np.nan))) == []  # an error, not a warning
    with np.errstate(all="raise"):  # finite but huge values: a warning, never a numpy overflow
        assert camera_info_warnings(camera_info(p=_p_with(fx=1e300, fy=1e-300)))


def test_camera_info_errors_name_their_kind():
    cases = {
        "non_finite": camera_info(p=np.full(12, np.nan)),
        "bad_focal": camera_info(p=KITTI_P2 * np.array([[-1], [1], [1]])),
        "uncalibrated": camera_info(),
        "singular": camera_info(p=[[500.0, 0, 320, 0], [0, 500, 240, 0], [0, 0, 0, 0]]),
    }
    for kind, msg in cases.items():
        with pytest.raises(CameraInfoError) as err:
            camera_info_to_projection(msg)
        assert err.value.kind == kind
    with pytest.raises(CameraInfoError) as err:
        camera_info_size(camera_info(p=KITTI_P2, width=0, height=0))
    assert err.value.kind == "empty_image"
    assert CameraInfoError("x").kind == "invalid"


def test_projection_to_camera_info_round_trip():
    header = make_header()
    msg = projection_to_camera_info(KITTI_P2, 1242, 375, header, frame_id="kitti_cam2_optical")
    assert isinstance(msg, CameraInfo)
    assert (msg.width, msg.height, msg.distortion_model) == (1242, 375, "plumb_bob")
    assert list(msg.d) == [0.0] * 5
    np.testing.assert_array_equal(np.asarray(msg.r).reshape(3, 3), np.eye(3))
    np.testing.assert_array_equal(np.asarray(msg.k).reshape(3, 3), KITTI_P2[:, :3])
    assert msg.header.frame_id == "kitti_cam2_optical" and msg.header.stamp.sec == header.stamp.sec
    assert header.frame_id == "camera_optical"  # the caller's header is untouched
    np.testing.assert_array_equal(camera_info_to_projection(msg), KITTI_P2)
    assert camera_info_size(msg) == (1242, 375)


# ---------------------------------------------------------------------------------------------
# Detections


def make_header() -> Header:
    header = Header(frame_id="camera_optical")
    header.stamp.sec, header.stamp.nanosec = 1700000000, 123456789
    return header


def random_detections(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    classes = ["Car", "Pedestrian", "Cyclist", "Car", "Van"]
    dets = []
    for i in range(n):
        loc = np.array([rng.uniform(-10, 10), rng.uniform(1.0, 2.0), rng.uniform(6, 40)])
        dims = np.array([rng.uniform(1.2, 2.0), rng.uniform(0.5, 2.0), rng.uniform(0.6, 5.0)])
        ry = float(rng.uniform(-math.pi, math.pi))
        box2d = projected_box2d(KITTI_P2, loc, dims, ry, image_size=(1242, 375))[0]
        dets.append(Detection(classes[i % len(classes)], float(rng.uniform(0.3, 1.0)), box2d, loc, dims, ry,
                              alpha=0.0))
    return dets


def quaternion_matrix(q) -> np.ndarray:
    """Rotation matrix of a geometry_msgs Quaternion (general formula, not the y-axis shortcut)."""
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def corners_from_pose_and_size(pose, size) -> np.ndarray:
    """The 8 corners centre + R(q) @ (+-sx/2, +-sy/2, +-sz/2), in no particular order."""
    center = np.array([pose.position.x, pose.position.y, pose.position.z])
    R = quaternion_matrix(pose.orientation)
    half = np.array([size.x, size.y, size.z]) / 2
    signs = np.array(list(itertools.product((-1, 1), repeat=3)), dtype=float)
    return center + (signs * half) @ R.T


def assert_same_point_set(a: np.ndarray, b: np.ndarray, atol: float = 1e-9):
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)
    assert d.min(axis=1).max() < atol and d.min(axis=0).max() < atol


def test_detection3d_pose_and_size_rebuild_the_corners():
    header = make_header()
    dets = random_detections(8)
    arr = detections_to_detection3d_array(dets, header)
    assert arr.header.frame_id == "camera_optical"
    assert (arr.header.stamp.sec, arr.header.stamp.nanosec) == (1700000000, 123456789)
    assert arr.header is not header
    assert len(arr.detections) == len(dets)
    for i, (msg, det) in enumerate(zip(arr.detections, dets)):
        assert msg.id == str(i)
        assert msg.header.frame_id == "camera_optical" and msg.header.stamp.nanosec == 123456789
        assert len(msg.results) == 1
        assert msg.results[0].hypothesis.class_id == det.class_name
        assert msg.results[0].hypothesis.score == pytest.approx(det.score)
        pose = msg.results[0].pose.pose
        np.testing.assert_allclose([pose.position.x, pose.position.y, pose.position.z], det.center)
        assert pose == msg.bbox.center
        q = pose.orientation
        assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0)
        h, w, length = det.dimensions
        np.testing.assert_allclose([msg.bbox.size.x, msg.bbox.size.y, msg.bbox.size.z], [length, h, w])
        assert_same_point_set(corners_from_pose_and_size(pose, msg.bbox.size), det.corners()[:8])


def test_detection3d_axes_match_keypoint_order():
    # Stronger than the set check: with the box axes (x = length, y = height down, z = width),
    # keypoint k sits at centre + R @ ((KEYPOINT_UNIT[k] + [0, 1/2, 0]) * size); in particular the
    # front face (heading side) is the box's +x face.
    dets = random_detections(5, seed=3)
    for det, msg in zip(dets, detections_to_detection3d_array(dets, make_header()).detections):
        pose, size = msg.bbox.center, msg.bbox.size
        R = quaternion_matrix(pose.orientation)
        center = np.array([pose.position.x, pose.position.y, pose.position.z])
        local = (KEYPOINT_UNIT + [0.0, 0.5, 0.0]) * [size.x, size.y, size.z]
        np.testing.assert_allclose(center + local @ R.T, det.corners(), atol=1e-9)
        assert (local[list(FRONT_FACE), 0] > 0).all()


def test_rotation_y_zero_is_identity_quaternion():
    det = random_detections(1)[0]
    det.rotation_y = 0.0
    q = detections_to_detection3d_array([det], make_header()).detections[0].bbox.center.orientation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)


def test_empty_detections_give_empty_arrays_with_header():
    header = make_header()
    assert detections_to_detection3d_array([], header).detections == []
    assert detections_to_detection2d_array([], header).header.frame_id == "camera_optical"


def test_detection2d_matches_box2d():
    dets = random_detections(6, seed=1)
    arr = detections_to_detection2d_array(dets, make_header())
    assert arr.header.frame_id == "camera_optical" and arr.header.stamp.sec == 1700000000
    assert len(arr.detections) == len(dets)
    for i, (msg, det) in enumerate(zip(arr.detections, dets)):
        x1, y1, x2, y2 = det.box2d
        assert msg.id == str(i)
        assert msg.bbox.center.position.x == pytest.approx((x1 + x2) / 2)
        assert msg.bbox.center.position.y == pytest.approx((y1 + y2) / 2)
        assert msg.bbox.center.theta == 0.0
        assert msg.bbox.size_x == pytest.approx(x2 - x1)
        assert msg.bbox.size_y == pytest.approx(y2 - y1)
        assert msg.results[0].hypothesis.class_id == det.class_name
        assert msg.results[0].hypothesis.score == pytest.approx(det.score)
        p = msg.results[0].pose.pose.position
        np.testing.assert_allclose([p.x, p.y, p.z], det.center)  # the 3D pose rides along


def test_pose_covariance_puts_rotation_y_on_the_quaternions_axis():
    from msg_adapters.detections import UNESTIMATED_VARIANCE

    det = random_detections(1, seed=3)[0]
    a = np.arange(16, dtype=np.float64).reshape(4, 4) * 1e-3
    det.covariance = a @ a.T + np.diag([0.04, 0.01, 0.25, 0.0025])  # (x, y, z, rotation_y)
    header = make_header()
    for array in (detections_to_detection3d_array([det], header), detections_to_detection2d_array([det], header)):
        cov = np.asarray(array.detections[0].results[0].pose.covariance).reshape(6, 6)
        q = array.detections[0].results[0].pose.pose.orientation
        axis = np.array([q.x, q.y, q.z]) / math.sin(det.rotation_y / 2)  # the rotation's axis
        slot = 3 + int(np.argmax(np.abs(axis)))  # ROS order: x, y, z, rot X, rot Y, rot Z
        assert slot == 4
        assert cov[slot, slot] == pytest.approx(det.covariance[3, 3])
        np.testing.assert_allclose(cov[:3, :3], det.covariance[:3, :3])
        np.testing.assert_allclose(cov[:3, slot], det.covariance[:3, 3])
        np.testing.assert_allclose(cov, cov.T)
        for unestimated in (3, 5):
            assert cov[unestimated, unestimated] == UNESTIMATED_VARIANCE
            assert np.count_nonzero(cov[unestimated]) == 1
    det.covariance = None
    cov = detections_to_detection3d_array([det], header).detections[0].results[0].pose.covariance
    assert not np.any(np.asarray(cov))  # all zero: unknown


def test_detection2d_skips_non_finite_box_but_keeps_ids():
    dets = random_detections(3, seed=2)
    dets[1].box2d = np.full(4, np.nan)  # wholly behind the camera
    arr = detections_to_detection2d_array(dets, make_header())
    assert [d.id for d in arr.detections] == ["0", "2"]


# ---------------------------------------------------------------------------------------------
# Markers


def test_markers_contents():
    header = make_header()
    dets = random_detections(5, seed=4)
    dets[0].class_name, dets[0].score = "Car", 0.8712
    arr = detections_to_marker_array(dets, header, lifetime_s=0.25)
    markers = arr.markers
    assert markers[0].action == Marker.DELETEALL
    assert len(markers) == 1 + 2 * len(dets)
    for m in markers:
        assert m.header.frame_id == "camera_optical"
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1700000000, 123456789)
    ids_per_ns = {}
    for i, det in enumerate(dets):
        box, text = markers[1 + 2 * i], markers[2 + 2 * i]
        for m in (box, text):
            assert m.ns == f"rtm3d/{det.class_name}"
            assert m.action == Marker.ADD
            assert (m.lifetime.sec, m.lifetime.nanosec) == (0, 250_000_000)
            assert m.color.a == 1.0
            ids_per_ns.setdefault(m.ns, []).append(m.id)
        assert box.type == Marker.LINE_LIST
        pts = np.array([[p.x, p.y, p.z] for p in box.points])
        corners = det.corners()[:8]
        assert len(pts) == 24 + 4
        # The 12 edges, as consecutive point pairs.
        np.testing.assert_allclose(pts[:24].reshape(12, 2, 3), corners[BOX_EDGES], atol=1e-12)
        # Then the front face's two diagonals (the cross).
        f = FRONT_FACE
        np.testing.assert_allclose(pts[24:], corners[[f[0], f[2], f[1], f[3]]], atol=1e-12)
        assert box.scale.x > 0
        assert text.type == Marker.TEXT_VIEW_FACING
        assert text.text == f"{det.class_name} {det.score:.2f}"
        assert text.pose.position.y < corners[4:8, 1].min()  # above the top face (y is down)
        assert text.scale.z > 0
    assert markers[2].text == "Car 0.87"
    for ns, ids in ids_per_ns.items():
        assert len(ids) == len(set(ids)), ns


def test_marker_colours_follow_class_color():
    from rtm3d_core.inference.visualize import class_color

    det = random_detections(1)[0]
    det.class_name = "Pedestrian"
    box = detections_to_marker_array([det], make_header()).markers[1]
    b, g, r = class_color("Pedestrian")
    assert (box.color.r, box.color.g, box.color.b) == pytest.approx((r / 255, g / 255, b / 255))


def test_markers_ids_deterministic_and_empty_frame_clears():
    dets = random_detections(4)
    a = detections_to_marker_array(dets, make_header(), ns_prefix="det")
    b = detections_to_marker_array(dets, make_header(), ns_prefix="det")
    assert [(m.ns, m.id) for m in a.markers] == [(m.ns, m.id) for m in b.markers]
    assert a.markers[1].ns.startswith("det/")
    empty = detections_to_marker_array([], make_header())
    assert [m.action for m in empty.markers] == [Marker.DELETEALL]


def test_seconds_to_duration():
    assert seconds_to_duration(0.0) == Duration(sec=0, nanosec=0)
    assert seconds_to_duration(1.5) == Duration(sec=1, nanosec=500_000_000)
    assert seconds_to_duration(0.9999999999) == Duration(sec=1, nanosec=0)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            seconds_to_duration(bad)


# ---------------------------------------------------------------------------------------------
# Debug image


def test_debug_image_draws_boxes_and_leaves_input_alone():
    image = np.full((375, 1242, 3), 40, np.uint8)
    before = image.copy()
    dets = random_detections(3, seed=5)
    out = make_debug_image(image, KITTI_P2, dets)
    np.testing.assert_array_equal(image, before)
    assert out.shape == image.shape and out.dtype == np.uint8
    changed = np.any(out != image, axis=2)
    assert changed.sum() > 100
    # Some of the drawing lands inside the first box's projected 2D extent.
    x1, y1, x2, y2 = dets[0].box2d
    assert changed[int(y1):int(y2) + 1, int(x1):int(x2) + 1].any()


def test_debug_image_draws_keypoints_only_when_asked():
    image = np.full((375, 1242, 3), 40, np.uint8)
    det = random_detections(1, seed=2)[0]
    det.keypoints = np.array([[100.0 + 60 * j, 300.0] for j in range(9)])  # away from the box's lines
    det.keypoint_confidences = np.array([0.9] * 4 + [0.0] * 5)
    plain = make_debug_image(image, KITTI_P2, [det])
    with_kp = make_debug_image(image, KITTI_P2, [det], keypoints=True)
    for j, (u, v) in enumerate(det.keypoints.astype(int)):
        if j < 4:  # used: a filled dot, centre pixel drawn
            assert (with_kp[v, u] != plain[v, u]).any(), j
        else:  # unused: a hollow ring, centre left alone, ring drawn
            assert (with_kp[v, u] == plain[v, u]).all(), j
            assert (with_kp[v - 6:v + 7, u - 6:u + 7] != plain[v - 6:v + 7, u - 6:u + 7]).any(), j


def test_debug_image_without_detections_is_a_copy():
    image = np.random.default_rng(0).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    out = make_debug_image(image, KITTI_P2, [])
    np.testing.assert_array_equal(out, image)
    assert not np.shares_memory(out, image)
    with pytest.raises(ValueError):
        make_debug_image(image[..., 0], KITTI_P2, [])


def test_no_node_or_torch_imported():
    # In a fresh interpreter: this test process may have imported anything by now.
    import subprocess

    from conftest import REPO

    code = ("import sys, msg_adapters; bad = [m for m in sys.modules if m == 'rclpy.node' or "
            "m.split('.')[0] == 'torch']; print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=60, cwd=REPO)
    assert result.returncode == 0, result.stdout + result.stderr
