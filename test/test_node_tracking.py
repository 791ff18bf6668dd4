"""Tracking in the node's per-frame path (FrameProcessor, setting ``tracking``): the ``tracks`` array's ids
stay the same while the boxes move, the tracker resets on a stamp jump back and on a camera change, and
/diagnostics reports what the tracker does; with odometry (on_odometry) the velocities of
``tracked_objects`` are over ground. No DDS: the node only publishes FrameResult's messages."""
from __future__ import annotations

import math
from typing import List

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from scipy.spatial.transform import Rotation
from std_msgs.msg import Header

from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_core.core.detection import Detection
from rtm3d_ros.diagnostics import diagnostic_status
from rtm3d_ros.ego_motion import DEFAULT_CAMERA_MOUNT, mount_transform
from rtm3d_ros.frame_processor import FrameProcessor, FrameResult

import doubles

W, H = 320, 96


def _car(x: float, z: float, score: float = 0.9) -> Detection:
    return Detection(class_name="Car", score=score, box2d=np.array([10.0, 20.0, 60.0, 70.0]),
                     location=np.array([x, 1.65, z]), dimensions=np.array([1.5, 1.6, 3.9]), rotation_y=0.0,
                     alpha=0.0, covariance=np.diag([0.2, 0.05, 0.5, 0.05]) ** 2)


def _frame(proc: FrameProcessor, stub: doubles.StubDetector, k: float, cars: List[Detection]) -> FrameResult:
    stub.detections = cars
    sec, frac = divmod(k / 10.0, 1.0)  # 10 Hz
    hdr = Header(stamp=Time(sec=int(100 + sec), nanosec=int(round(frac * 1e9))), frame_id="camera_optical_frame")
    image = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    result = proc.process(bgr_to_image_msg(image, hdr))
    assert isinstance(result, FrameResult), result
    return result


def _ids(result: FrameResult) -> List[str]:
    return sorted(d.id for d in result.tracks.detections)


def _processor(P2) -> tuple:
    stub = doubles.StubDetector()
    proc = FrameProcessor(stub)
    assert proc.on_camera_info(projection_to_camera_info(P2, W, H, Header())) is None
    return proc, stub


def test_tracking_is_on_by_default_and_turned_off_publishes_nothing(P2):
    proc, stub = _processor(P2)
    assert proc.settings.tracking  # measured never to hurt on unseen drives (README, Figures: Tracking)
    proc.update_settings(tracking=False)
    result = _frame(proc, stub, 0, [_car(0.0, 20.0)])
    assert result.tracks is None
    values = dict((v.key, v.value) for v in diagnostic_status(proc.stats.snapshot(), None, "n", "cpu").values)
    assert "live tracks" not in values


def test_two_moving_cars_keep_their_ids_and_the_diagnostics_count_them(P2):
    proc, stub = _processor(P2)
    proc.update_settings(tracking=True)
    seen, rng = [], np.random.default_rng(3)
    for k in range(15):  # one car approaching at 5 m/s, one driving away at 8 m/s, 10 Hz; noise as declared
        (ax, az), (bx, bz) = rng.normal(0.0, [0.2, 0.5], (2, 2))
        result = _frame(proc, stub, k, [_car(-3.0 + ax, 30.0 - 0.5 * k + az), _car(3.0 + bx, 15.0 + 0.8 * k + bz)])
        seen.append(_ids(result))
    assert seen[0] == [] and seen[1] == []  # tentative until confirmed (3 hits)
    assert all(ids == seen[2] for ids in seen[2:]) and len(seen[2]) == 2  # the same two ids to the end
    last = {d.id: d for d in result.tracks.detections}
    zs = sorted(d.bbox.center.position.z for d in last.values())
    assert abs(zs[0] - 23.0) < 1.0 and abs(zs[1] - 26.2) < 1.0  # the filtered boxes follow the cars
    values = dict((v.key, v.value) for v in diagnostic_status(proc.stats.snapshot(), None, "n", "cpu").values)
    assert values["live tracks"] == "2" and values["tracks born"] == "2" and values["tracker resets"] == "0"
    assert 0.2 < float(values["association cost (mean squared Mahalanobis, median)"]) < 10.0


def test_a_stamp_jump_back_and_a_camera_change_reset_the_tracks(P2):
    proc, stub = _processor(P2)
    proc.update_settings(tracking=True)
    for k in range(5):
        first = _ids(_frame(proc, stub, k, [_car(0.0, 20.0 - 0.5 * k)]))
    assert len(first) == 1
    after_jump = [_ids(_frame(proc, stub, k, [_car(0.0, 20.0)])) for k in range(-20, -15)]  # a bag looped
    assert after_jump[0] == [] and after_jump[-1] and after_jump[-1] != first  # new ids, never reused
    values = dict((v.key, v.value) for v in diagnostic_status(proc.stats.snapshot(), None, "n", "cpu").values)
    assert values["tracker resets"] == "1"
    other = P2.copy()
    other[0, 0] *= 1.2  # another camera
    assert proc.on_camera_info(projection_to_camera_info(other, W, H, Header())) is None
    assert _ids(_frame(proc, stub, -15, [_car(0.0, 20.0)])) == []  # its tracks start afresh
    proc.update_settings(tracking=False)
    assert _frame(proc, stub, -14, [_car(0.0, 20.0)]).tracks is None


# ----------------------------------------------------------------------------- odometry
def _odometry(stamp_s: float, world_from_base: np.ndarray, child: str = "base_link") -> Odometry:
    msg = Odometry()
    sec, frac = divmod(stamp_s, 1.0)
    msg.header = Header(stamp=Time(sec=int(sec), nanosec=int(round(frac * 1e9))), frame_id="odom")
    msg.child_frame_id = child
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z = (float(v) for v in world_from_base[:3, 3])
    q.x, q.y, q.z, q.w = (float(v) for v in Rotation.from_matrix(world_from_base[:3, :3]).as_quat())
    return msg


def _start_from_camera(t: float, speed: float = 8.0, yaw_rate: float = 0.2) -> np.ndarray:
    """The camera (optical frame) at time ``t`` of a right-hand curve, in the optical frame at t = 0."""
    theta = yaw_rate * t
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("y", theta).as_matrix()  # rotation_y's sense: turning right
    r = speed / yaw_rate
    T[:3, 3] = (r * (1.0 - np.cos(theta)), 0.0, r * np.sin(theta))
    return T


def _turning_drive(proc: FrameProcessor, stub: doubles.StubDetector, frames: int, odometry: bool):
    """An ego turning at 8 m/s past a parked car (start optical frame (8, 1.65, 40)); 50 Hz base_link odometry
    in a z-up odom frame (camera_mount default: a forward camera at base_link), the images at 10 Hz between
    its stamps. Returns the last frame's result and the number of odometry messages."""
    base_from_camera = mount_transform(DEFAULT_CAMERA_MOUNT)
    odom_from_start = np.eye(4)
    odom_from_start[:3, 3] = (30.0, -4.0, 0.0)  # the drive starts somewhere in the odom frame
    odom_from_start = odom_from_start @ base_from_camera  # ... with the camera looking along odom's x
    parked = np.array([8.0, 1.65, 40.0, 1.0])
    sent = 0
    for k in range(frames):
        t = k / 10.0
        while odometry and sent * 0.02 + 0.007 <= t + 0.03:  # odometry runs a little ahead of the images
            ts = sent * 0.02 + 0.007
            world_from_base = odom_from_start @ _start_from_camera(ts) @ np.linalg.inv(base_from_camera)
            assert proc.on_odometry(_odometry(100.0 + ts, world_from_base)) is None
            sent += 1
        here = np.linalg.inv(_start_from_camera(t)) @ parked  # the parked car in this image's camera frame
        result = _frame(proc, stub, k, [_car(here[0], here[2])])
    return result, sent


def test_with_odometry_a_parked_car_seen_from_a_turning_ego_stands_still_over_ground(P2):
    P = P2.copy()
    P[:, 3] = 0.0  # the image's optical frame is P's: the odometry's camera is the boxes' camera
    with_odom, stub = _processor(P)
    with_odom.update_settings(tracking=True, odom_topic="/odom")
    last, sent = _turning_drive(with_odom, stub, 30, odometry=True)
    objects = last.tracked_objects
    assert objects.velocity_over_ground and len(objects.objects) == 1
    assert objects.header.frame_id == "camera_optical_frame" and objects.objects[0].id == last.tracks.detections[0].id
    v = objects.objects[0].velocity.twist.linear
    assert math.hypot(v.x, v.z) < 0.5, v  # over ground: parked
    cov = np.asarray(objects.objects[0].velocity.covariance).reshape(6, 6)
    assert 0.0 < cov[0, 0] < 1.0 and 0.0 < cov[2, 2] < 1.0
    values = dict((kv.key, kv.value) for kv in diagnostic_status(with_odom.stats.snapshot(), None, "n", "cpu").values)
    assert values["ego motion"].startswith("in use") and values["odometry messages received"] == str(sent)
    assert abs(float(values["odometry gap at the last image (s, image stamp - nearest odometry)"])) <= 0.01
    assert values["tracker resets"] == "0" and values["odometry rejected"] == "0"
    # Without odometry the same drive's parked car moves against the ego: relative velocities.
    relative, stub = _processor(P)
    relative.update_settings(tracking=True)
    objects = _turning_drive(relative, stub, 30, odometry=False)[0].tracked_objects
    assert not objects.velocity_over_ground
    v = objects.objects[0].velocity.twist.linear
    assert math.hypot(v.x, v.z) > 5.0, v


def test_odometry_that_stops_is_reported_and_a_bad_message_is_counted(P2):
    P = P2.copy()
    P[:2, 2] = (W / 2, H / 2)  # a CameraInfo without warnings: the odometry's is the status's message
    proc, stub = _processor(P)
    proc.update_settings(tracking=True, odom_topic="/odom")
    _frame(proc, stub, 0, [_car(0.0, 20.0)])
    status = diagnostic_status(proc.stats.snapshot(), None, "n", "cpu")
    assert status.level == DiagnosticStatus.WARN and "waiting for odometry on /odom" in status.message
    for k in range(3):
        assert proc.on_odometry(_odometry(100.0 + 0.1 * k, np.eye(4), child="camera_optical_frame")) is None
    assert _frame(proc, stub, 2, [_car(0.0, 20.0)]).tracked_objects.velocity_over_ground
    assert _frame(proc, stub, 7, [_car(0.0, 20.0)]).tracked_objects.velocity_over_ground  # 0.5 s on: stale
    status = diagnostic_status(proc.stats.snapshot(), None, "n", "cpu")
    assert status.level == DiagnosticStatus.WARN and "extrapolated" in status.message
    result = _frame(proc, stub, 15, [_car(0.0, 20.0)])  # 1.3 s after the last odometry: none
    assert not result.tracked_objects.velocity_over_ground
    assert "no odometry on /odom within 1 s" in proc.stats.snapshot().ego_problem
    bad = _odometry(101.6, np.eye(4))
    bad.pose.pose.orientation.w = 0.0
    assert "quaternion" in proc.on_odometry(bad)
    assert proc.stats.snapshot().odometry_rejected == 1


def test_the_reported_covariance_scales_reach_the_tracks(P2):
    """track_position_variance_scale / track_velocity_variance_scale widen the covariances the tracks
    publish (tracks' pose covariance, tracked_objects' twist covariance), not the boxes."""
    results = {}
    for name, scales in (("own", (1.0, 1.0)), ("scaled", (4.0, 9.0))):
        proc, stub = _processor(P2)
        proc.update_settings(track_position_variance_scale=scales[0], track_velocity_variance_scale=scales[1])
        for k in range(6):
            result = _frame(proc, stub, k, [_car(-2.0 + 0.1 * k, 20.0 - 0.2 * k)])
        results[name] = result
    own, scaled = results["own"], results["scaled"]
    (a,), (b,) = own.tracks.detections, scaled.tracks.detections
    assert a.results[0].pose.pose.position == b.results[0].pose.pose.position
    pose_a, pose_b = np.reshape(a.results[0].pose.covariance, (6, 6)), np.reshape(b.results[0].pose.covariance, (6, 6))
    np.testing.assert_allclose(pose_b[[0, 2], [0, 2]], 4.0 * pose_a[[0, 2], [0, 2]], rtol=1e-9)
    assert pose_b[1, 1] == pose_a[1, 1]  # the height is not widened
    (ta,), (tb,) = own.tracked_objects.objects, scaled.tracked_objects.objects
    twist_a, twist_b = np.reshape(ta.velocity.covariance, (6, 6)), np.reshape(tb.velocity.covariance, (6, 6))
    np.testing.assert_allclose(twist_b[np.ix_([0, 2], [0, 2])], 9.0 * twist_a[np.ix_([0, 2], [0, 2])], rtol=1e-9)


def test_track_flow_updates_cars_from_the_images_and_can_be_turned_off():
    """A car rendered closing at 12 m/s (rendered_car: its image is the truth; its textured face drawn
    0.5 m behind its box's face, where BoxFlowConfig.behind_face_m puts a car's corners), detected with a
    slowly drifting depth error: with track_flow the tracker takes its box flow (the diagnostics count
    the updates) and its relative velocity is nearer the truth than with the boxes alone (8 drives)."""
    from rendered_car import AWAY, CAR, H as RH, P as RP, W as RW, render

    errors, counts = {True: [], False: []}, {True: 0, False: 0}
    for seed in range(8):
        for flow in (True, False):
            stub = doubles.StubDetector()
            proc = FrameProcessor(stub)
            assert proc.on_camera_info(projection_to_camera_info(RP, RW, RH, Header())) is None
            # The rendered frame is a flat gray field but for the car: the image-quality monitor would blank it.
            proc.update_settings(track_flow=flow, suppress_bad_images=False)
            rng, bias = np.random.default_rng(seed), 0.0
            for k in range(20):
                z = 40.0 - 1.2 * k
                image, box2d = render(1.0, z + 0.5, rng)
                bias = 0.8 * bias + 0.6 * rng.normal(0.0, 0.04 * z)
                stub.detections = [Detection(class_name="Car", score=0.9, box2d=box2d,
                                             location=np.array([1.0, 1.6, z + bias]), dimensions=np.array(CAR),
                                             rotation_y=AWAY, alpha=0.0,
                                             covariance=np.diag([0.1, 0.05, 0.04 * z, 0.05]) ** 2)]
                sec, frac = divmod(k / 10.0, 1.0)
                hdr = Header(stamp=Time(sec=int(100 + sec), nanosec=int(round(frac * 1e9))), frame_id="cam")
                result = proc.process(bgr_to_image_msg(np.dstack([image] * 3), hdr))
                assert isinstance(result, FrameResult), result
                if k >= 10 and result.tracked_objects.objects:
                    (obj,) = result.tracked_objects.objects
                    errors[flow].append(abs(obj.velocity.twist.linear.z + 12.0))
            values = dict((v.key, v.value) for v in diagnostic_status(proc.stats.snapshot(), None, "n", "cpu").values)
            counts[flow] += int(values["box-flow updates / measurements tried"].split(" / ")[0])
    assert counts[True] >= 8 * 15 and counts[False] == 0, counts
    assert len(errors[True]) >= 70 and len(errors[False]) >= 70
    assert np.mean(errors[True]) < 0.7 * np.mean(errors[False]), (np.mean(errors[True]), np.mean(errors[False]))
