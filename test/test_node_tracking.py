"""Tracking in the node's per-frame path (FrameProcessor, setting ``tracking``): the ``tracks`` array's ids
stay the same while the boxes move, the tracker resets on a stamp jump back and on a camera change, and
/diagnostics reports what the tracker does. No DDS: the node only publishes FrameResult.tracks."""
from __future__ import annotations

from typing import List

import numpy as np
from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_core.core.detection import Detection
from rtm3d_ros.diagnostics import diagnostic_status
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


def test_tracking_is_off_by_default_and_publishes_nothing(P2):
    proc, stub = _processor(P2)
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
