"""FrameProcessor without DDS: real sensor_msgs/vision_msgs classes, a stub and a tiny real detector.
(The diagnostics and the input monitor: test_diagnostics.py; the package files: test_package_files.py.)"""
from __future__ import annotations

import array
import math
import threading
from pathlib import Path
from typing import List, Optional

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, RegionOfInterest
from std_msgs.msg import Header
from visualization_msgs.msg import Marker
from vision_msgs.msg import Detection3DArray

from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_core.core.detection import Detection
from rtm3d_core.inference.detector import Detector
from rtm3d_ros.frame_processor import (
    FrameProcessor,
    FrameResult,
    LogThrottle,
    Skip,
    SkipReason,
)
from rtm3d_ros.diagnostics import diagnostic_status
from rtm3d_ros.params import NodeSettings
from conftest import make_tiny_checkpoint
import doubles

REPO = Path(__file__).resolve().parents[1]
W, H = 320, 96


# ----------------------------------------------------------------------------- helpers
def header(sec: int = 12, nanosec: int = 345, frame: str = "camera_optical_frame") -> Header:
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame)


def image_msg(width: int = W, height: int = H, seed: int = 0, hdr: Optional[Header] = None) -> Image:
    img = np.random.default_rng(seed).integers(0, 255, (height, width, 3), dtype=np.uint8)
    return bgr_to_image_msg(img, hdr or header())


def camera_info(P2: np.ndarray, width: int = W, height: int = H) -> CameraInfo:
    return projection_to_camera_info(P2, width, height, header())


def det(name: str, score: float, x: float = 1.0) -> Detection:
    return Detection(class_name=name, score=score, box2d=np.array([10.0, 20.0, 60.0, 70.0]),
                     location=np.array([x, 1.6, 12.0]), dimensions=np.array([1.5, 1.6, 3.9]),
                     rotation_y=0.3, alpha=0.2)


def default_detections() -> List[Detection]:
    return [det("Car", 0.9), det("Pedestrian", 0.8, 2.0), det("Car", 0.7, 3.0), det("Cyclist", 0.6, 4.0),
            det("Car", 0.5, 5.0)]


class StubDetector(doubles.StubDetector):
    def __init__(self, detections: Optional[List[Detection]] = None, fail: bool = False) -> None:
        super().__init__(default_detections() if detections is None else detections, fail)


@pytest.fixture
def stub() -> StubDetector:
    return StubDetector()


@pytest.fixture
def proc(stub, P2) -> FrameProcessor:
    p = FrameProcessor(stub)
    assert p.on_camera_info(camera_info(P2)) is None
    return p


@pytest.fixture(scope="module")
def tiny_detector(tmp_path_factory) -> Detector:
    return Detector.from_checkpoint(make_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", (W, H)))


# ----------------------------------------------------------------------------- camera info
def test_images_before_camera_info_are_skipped_and_counted(stub, P2):
    p = FrameProcessor(stub)
    for _ in range(3):
        skip = p.process(image_msg())
        assert isinstance(skip, Skip) and skip.reason is SkipReason.NO_CAMERA_INFO
    assert p.stats.skipped_no_camera_info == 3 and not stub.calls
    assert p.stats.last_error == ""  # waiting is not an error
    p.on_camera_info(camera_info(P2))
    assert isinstance(p.process(image_msg()), FrameResult)
    assert p.stats.processed == 1
    assert np.allclose(stub.calls[0][1], P2)


def test_bad_camera_info_is_reported_and_the_last_good_one_kept(proc, P2):
    bad = camera_info(P2)
    bad.p = [0.0] * 12
    bad.k = [0.0] * 9
    reason = proc.on_camera_info(bad)
    assert reason and "uncalibrated" in reason
    assert proc.stats.camera_info_rejected == 1
    assert np.allclose(proc.projection, P2) and isinstance(proc.process(image_msg()), FrameResult)


def test_implausible_camera_info_is_used_warned_and_reported(stub, P2):
    p = FrameProcessor(stub)
    bad_P = P2.copy()
    bad_P[0, 2] = 5000.0  # the cx on a 1242-wide image
    check = p.check_camera_info(camera_info(bad_P, 1242, 375))
    assert check.accepted and [w.kind for w in check.warnings] == ["principal_point"]
    assert "using it anyway" in check.warnings[0].message and "5000" in check.warnings[0].message
    # still used: the detector gets exactly that P
    assert isinstance(p.process(image_msg(1242, 375)), FrameResult) and np.allclose(stub.calls[-1][1], bad_P)
    snap = p.stats.snapshot()
    assert snap.camera_info_implausible == 1 and "5000" in snap.camera_info_warning
    stats = p.stats
    stats.count("received")
    status = diagnostic_status(stats.snapshot(), snap, "n", "cpu")
    assert status.level == DiagnosticStatus.WARN and "principal point" in status.message
    assert "5000" in {kv.key: kv.value for kv in status.values}["CameraInfo warning"]
    # a plausible CameraInfo clears it: the report is about the CameraInfo in use
    assert not p.check_camera_info(camera_info(P2, 1242, 375)).warnings
    assert p.stats.snapshot().camera_info_warning == ""
    # a rejected one leaves the one in use (and its report) alone
    p.check_camera_info(camera_info(bad_P, 1242, 375))
    nan = camera_info(P2, 1242, 375)
    nan.p = [math.nan] * 12
    assert not p.check_camera_info(nan).accepted
    assert "5000" in p.stats.snapshot().camera_info_warning and np.allclose(p.projection, bad_P)


def test_camera_info_rejections_carry_a_kind_and_are_throttled_per_kind(proc, P2):
    nan = camera_info(P2)
    nan.p = [math.nan] * 12
    negative = camera_info(P2 * np.array([[-1], [1], [1]]))
    first, second = proc.check_camera_info(nan).rejected, proc.check_camera_info(negative).rejected
    assert first.kind == "non_finite" and "NaN" in first.message
    assert second.kind == "bad_focal" and "fx=-" in second.message
    assert proc.on_camera_info(nan) == first.message  # the old API: the reason, unchanged
    assert proc.stats.camera_info_rejected == 3
    # The node's throttle: one line per kind per period, so the second kind is not hidden by the first.
    throttle = LogThrottle(5.0)
    lines = [r.message for t, r in [(0.0, first), (0.1, second), (0.2, first), (1.0, second), (5.1, first)]
             if throttle.ready(r.kind, t)]
    assert lines == [first.message, second.message, first.message]


def test_camera_info_binning_and_roi_give_the_delivered_size_and_P(stub, P2):
    p = FrameProcessor(stub)
    info = camera_info(P2, 2 * W, 2 * H)
    info.binning_x = info.binning_y = 2
    p.on_camera_info(info)
    assert p.image_size == (W, H)
    assert isinstance(p.process(image_msg()), FrameResult)
    assert np.isclose(stub.calls[-1][1][0, 0], P2[0, 0] / 2)
    info = camera_info(P2, 1000, 400)
    info.roi = RegionOfInterest(x_offset=100, y_offset=50, width=W, height=H)
    p.on_camera_info(info)
    assert p.image_size == (W, H) and isinstance(p.process(image_msg()), FrameResult)
    assert np.isclose(stub.calls[-1][1][0, 2], P2[0, 2] - 100)


def test_size_mismatch_is_rejected_raw_and_compressed(proc, stub):
    skip = proc.process(image_msg(W + 2, H))
    assert isinstance(skip, Skip) and skip.reason is SkipReason.SIZE_MISMATCH and "322x96" in skip.detail
    ok, buf = cv2.imencode(".png", np.zeros((H + 4, W, 3), np.uint8))
    comp = CompressedImage(header=header(), format="png", data=array.array("B", buf.tobytes()))
    assert proc.process(comp).reason is SkipReason.SIZE_MISMATCH
    assert proc.stats.rejected == 2 and not stub.calls
    assert "CameraInfo describes 320x96" in proc.stats.last_error
    ok, buf = cv2.imencode(".jpg", np.zeros((H, W, 3), np.uint8))
    good = CompressedImage(header=header(), format="jpeg", data=array.array("B", buf.tobytes()))
    assert isinstance(proc.process(good), FrameResult)


# ----------------------------------------------------------------------------- bad images
def test_bad_images_are_counted_and_the_next_good_frame_works(proc, stub):
    unknown = image_msg()
    unknown.encoding = "32FC1"
    short = image_msg()
    short.data = array.array("B", bytes(100))
    zero_step = image_msg()
    zero_step.step = 5
    for bad in (unknown, short, zero_step):
        assert proc.process(bad).reason is SkipReason.BAD_IMAGE
    assert proc.stats.rejected == 3 and "32FC1" not in proc.stats.last_error  # last one wins
    assert not stub.calls
    result = proc.process(image_msg())
    assert isinstance(result, FrameResult) and len(result.detections_3d.detections) == 5


def test_detector_failure_is_counted_not_raised(P2):
    stub = StubDetector(fail=True)
    p = FrameProcessor(stub)
    p.on_camera_info(camera_info(P2))
    assert p.process(image_msg()).reason is SkipReason.DETECTOR_ERROR
    assert p.stats.detector_errors == 1 and "RuntimeError: CUDA out of memory (simulated)" == \
        p.stats.last_error.split("detector failed: ")[1]
    stub.fail = False
    assert isinstance(p.process(image_msg()), FrameResult)


# ----------------------------------------------------------------------------- outputs
def test_one_detection3d_array_per_frame_with_the_image_header(proc, stub):
    hdr = header(sec=1700000000, nanosec=123456789, frame="cam_front_optical")
    result = proc.process(image_msg(hdr=hdr))
    for msg in (result.detections_3d, result.detections_2d):
        assert msg.header.stamp.sec == 1700000000 and msg.header.stamp.nanosec == 123456789
        assert msg.header.frame_id == "cam_front_optical"
        assert msg.header is not hdr  # copied: a later edit of the image header changes nothing
    assert isinstance(result.detections_3d, Detection3DArray)
    assert [d.results[0].hypothesis.class_id for d in result.detections_3d.detections] == \
        ["Car", "Pedestrian", "Car", "Cyclist", "Car"]
    assert all(m.header.frame_id == "cam_front_optical" for m in result.markers.markers)
    assert result.markers.markers[0].action == Marker.DELETEALL
    assert result.debug_image is None
    assert {"conversion", "preprocess", "network", "decode", "messages", "debug", "total"} <= set(result.timings)
    # nothing found -> still exactly one (empty) array, and markers that clear the old boxes
    stub.detections = []
    empty = proc.process(image_msg(hdr=hdr))
    assert isinstance(empty, FrameResult)
    assert empty.detections_3d.detections == [] and empty.detections_2d.detections == []
    assert empty.detections_3d.header.frame_id == "cam_front_optical"
    assert [m.action for m in empty.markers.markers] == [Marker.DELETEALL]
    assert proc.stats.processed == 2


def test_debug_image_only_when_asked(proc):
    result = proc.process(image_msg(), debug_image=True)
    img = result.debug_image
    assert img is not None and (img.width, img.height, img.encoding) == (W, H, "bgr8")
    assert img.header.stamp.sec == 12 and img.header.frame_id == "camera_optical_frame"


def test_2d_array_and_markers_only_when_asked(proc):
    """The node asks for the 2D array and the markers only while they have subscribers."""
    full = proc.process(image_msg())
    assert full.detections_2d is not None and full.markers is not None
    lean = proc.process(image_msg(), detections_2d=False, markers=False)
    assert lean.detections_2d is None and lean.markers is None
    assert len(lean.detections_3d.detections) == len(full.detections_3d.detections) > 0
    for key in ("messages_3d", "messages_2d", "markers"):
        assert key in lean.timings and key in full.timings
    assert full.timings["messages"] >= full.timings["messages_3d"] + full.timings["markers"] - 1e-9


def test_classes_filter_and_max_detections(proc):
    proc.update_settings(classes=["Car"])
    result = proc.process(image_msg())
    assert [d.class_name for d in result.detections] == ["Car"] * 3
    proc.update_settings(max_detections=2)
    assert [d.score for d in proc.process(image_msg()).detections] == [0.9, 0.7]
    proc.update_settings(classes=[], max_detections=1)
    assert [d.class_name for d in proc.process(image_msg()).detections] == ["Car"]
    assert len(proc.process(image_msg()).markers.markers) == 1 + 2  # DELETEALL + box + label


def test_threshold_updates_reach_the_detector_per_call_and_bad_values_are_rejected(proc, stub):
    proc.update_settings(score_threshold=0.75, keypoint_threshold=0.3)
    assert [d.score for d in proc.process(image_msg()).detections] == [0.9, 0.8]
    d = stub.decodes[-1]  # passed as a value with the frame, not set on the detector
    assert (d.center_threshold, d.vertex_threshold, d.max_detections, d.classes) == (0.75, 0.3, 100, ())
    for bad in (dict(score_threshold=1.5), dict(keypoint_threshold=-0.1), dict(max_detections=0),
                dict(score_threshold=float("nan")), dict(classes=["Truck"]), dict(marker_lifetime=-1.0)):
        with pytest.raises(ValueError):
            proc.update_settings(**bad)
    assert proc.settings.score_threshold == 0.75 and proc.settings.classes == ()


def test_settings_changed_from_another_thread_apply_whole_to_each_frame(proc, stub):
    """The parameter callback runs in another thread than processing: every frame must obey one
    settings snapshot, never a mix of an old and a new value."""
    a = dict(score_threshold=0.85, classes=["Car"], max_detections=1)
    b = dict(score_threshold=0.0, classes=[], max_detections=4)
    expected = {("Car",), ("Car", "Pedestrian", "Car", "Cyclist")}
    stop = threading.Event()

    def flip():
        while not stop.is_set():
            proc.update_settings(**a)
            proc.update_settings(**b)

    worker = threading.Thread(target=flip)
    worker.start()
    try:
        seen = set()
        for _ in range(300):
            names = tuple(d.class_name for d in proc.process(image_msg()).detections)
            assert names in expected, names
            seen.add(names)
    finally:
        stop.set()
        worker.join()
    assert seen == expected  # both settings were really exercised
    for d in stub.decodes:
        assert (d.center_threshold, d.classes, d.max_detections) in {(0.85, ("Car",), 1), (0.0, (), 4), (0.4, (), 100)}


def test_marker_lifetime_setting(proc):
    proc.update_settings(marker_lifetime=1.5)
    m = proc.process(image_msg()).markers.markers[1]
    assert (m.lifetime.sec, m.lifetime.nanosec) == (1, 500_000_000)


def test_tiny_real_detector(tiny_detector, P2):
    p = FrameProcessor(tiny_detector, NodeSettings(score_threshold=0.0, keypoint_threshold=0.0, max_detections=7))
    assert p.decode_settings(p.settings).max_detections == 7  # the decoder's limit: fewer solves
    assert tiny_detector.config.decode.max_detections == 100  # the detector itself is left alone
    assert isinstance(p.process(image_msg()), Skip)  # no CameraInfo yet
    p.on_camera_info(camera_info(P2))
    result = p.process(image_msg(), debug_image=True)
    assert isinstance(result, FrameResult) and 0 < len(result.detections_3d.detections) <= 7
    assert all(math.isfinite(d.bbox.center.position.z) for d in result.detections_3d.detections)
    assert result.debug_image is not None
    assert result.timings["network"] > 0
    p.update_settings(classes=["Pedestrian"], max_detections=3)
    # the class filter acts on the decoder's peaks: the 3 best pedestrians, no other class solved
    r2 = p.process(image_msg())
    assert len(r2.detections) == 3 and all(d.class_name == "Pedestrian" for d in r2.detections)
    p.update_settings(score_threshold=0.4, classes=[])
    r3 = p.process(image_msg())
    assert isinstance(r3, FrameResult) and r3.detections_3d.detections == []  # untrained: nothing at 0.4


# ----------------------------------------------------------------------------- fuzzing
ENCODINGS = ["bgr8", "rgb8", "mono8", "mono16", "bgra8", "yuv422", "bayer_rggb8", "32FC1", "", "BGR8", "8UC3",
             "16UC3", "jpeg"]


@st.composite
def image_msgs(draw):
    msg = Image()
    msg.header = header()
    msg.width = draw(st.sampled_from([0, 1, 3, W, W + 1]) | st.integers(0, 2 ** 32 - 1))
    msg.height = draw(st.sampled_from([0, 1, H, H - 1]) | st.integers(0, 2 ** 32 - 1))
    msg.encoding = draw(st.sampled_from(ENCODINGS) | st.text(max_size=8))
    msg.step = draw(st.sampled_from([0, msg.width, 3 * msg.width % 2 ** 32, 2 * msg.width % 2 ** 32])
                    | st.integers(0, 2 ** 32 - 1))
    msg.is_bigendian = draw(st.integers(0, 255))
    n = draw(st.sampled_from([0, 1, msg.step * msg.height]) | st.integers(0, 4 * W * H))
    n = min(n, 4 * W * H)  # keep examples small; sizes above still claim huge images
    msg.data = array.array("B", bytes(n))
    return msg


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def camera_infos(draw, P2):
    msg = camera_info(P2)
    msg.width = draw(st.sampled_from([W, 0, 2 * W]) | st.integers(0, 2 ** 32 - 1))
    msg.height = draw(st.sampled_from([H, 0, 2 * H]) | st.integers(0, 2 ** 32 - 1))
    if draw(st.booleans()):
        msg.k = draw(st.lists(finite, min_size=9, max_size=9))
    if draw(st.booleans()):
        msg.p = draw(st.lists(finite | st.sampled_from([0.0, 1.0, 700.0]), min_size=12, max_size=12))
    msg.binning_x = draw(st.integers(0, 2 ** 32 - 1) | st.sampled_from([0, 1, 2]))
    msg.binning_y = draw(st.integers(0, 2 ** 32 - 1) | st.sampled_from([0, 1, 2]))
    msg.roi = RegionOfInterest(x_offset=draw(st.integers(0, 2 ** 32 - 1) | st.just(0)),
                               y_offset=draw(st.integers(0, 2 ** 32 - 1) | st.just(0)),
                               width=draw(st.integers(0, 2 ** 32 - 1) | st.just(0)),
                               height=draw(st.integers(0, 2 ** 32 - 1) | st.just(0)))
    return msg


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_messages_never_escape_and_the_next_good_frame_works(P2, data):
    stub = StubDetector()
    p = FrameProcessor(stub)
    good_info = camera_info(P2)
    p.on_camera_info(good_info)
    for _ in range(data.draw(st.integers(1, 3))):
        if data.draw(st.booleans()):
            p.on_camera_info(data.draw(camera_infos(P2)))
        else:
            p.process(data.draw(image_msgs()))
    # whatever happened, a good CameraInfo + good image gives a result again
    p.on_camera_info(good_info)
    result = p.process(image_msg())
    assert isinstance(result, FrameResult) and len(result.detections_3d.detections) == 5
    snap = p.stats.snapshot()
    assert snap.processed >= 1


def test_non_finite_network_outputs_are_a_failed_frame_not_an_empty_road(tmp_path, P2):
    """A model whose outputs are NaN (corrupt weights got past the load checks) finds nothing; that is
    a detector error, reported at ERROR in /diagnostics, never an empty Detection3DArray."""
    import torch

    detector = Detector.from_checkpoint(make_tiny_checkpoint(tmp_path / "t.pt", (W, H)))
    with torch.no_grad():
        detector.model.heads["dimensions"].out.bias.fill_(float("nan"))
    p = FrameProcessor(detector)
    p.on_camera_info(camera_info(P2))
    t0 = p.stats.snapshot()
    p.stats.count("received")  # the node's image callback counts arrivals
    skip = p.process(image_msg())
    assert isinstance(skip, Skip) and skip.reason is SkipReason.DETECTOR_ERROR
    assert "NonFiniteOutputError" in skip.detail and "dimensions" in skip.detail
    status = diagnostic_status(p.stats.snapshot(), t0, "n", "cpu")
    assert status.level == DiagnosticStatus.ERROR and "non-finite" in status.message


def test_right_camera_boxes_are_in_the_right_cameras_frame(tmp_path):
    """The synthetic stereo pair's right image (image_3) with its P3 (Tx = -fx * 0.54 m, ROS's and KITTI's
    convention: P projects the left camera's frame): the published boxes are in the right camera's own
    optical frame, the one the header names, i.e. the labels (KITTI's camera-0 frame) moved by K^-1 p4.
    Today's main published them 0.47 m off, in the left camera's frame."""
    from msg_adapters import optical_frame_offset
    from rtm3d_core.inference.far_field import FarFieldConfig
    from rtm3d_core.kitti import read_calib, read_label
    from rtm3d_core.synth.dataset import generate_dataset

    demo = Path(__file__).resolve().parents[1] / "models" / "rtm3d_demo.pt"
    if not demo.is_file():
        pytest.skip("demo model not found")
    generate_dataset(tmp_path, frames=6, seed=909, val_fraction=0.0, image_size=(1242, 375))
    detector = Detector.from_checkpoint(demo, precision="fp32", far_field=FarFieldConfig(zoom=0))
    p = FrameProcessor(detector)
    errors, naive = [], []
    for frame in sorted(f.stem for f in (tmp_path / "training" / "image_3").glob("*.png")):
        P3 = read_calib(tmp_path / "training" / "calib" / f"{frame}.txt").P3
        image = cv2.imread(str(tmp_path / "training" / "image_3" / f"{frame}.png"))
        header = Header(frame_id="right_camera_optical_frame")
        p.on_camera_info(projection_to_camera_info(P3, image.shape[1], image.shape[0], header))
        result = p.process(bgr_to_image_msg(image, header))
        assert isinstance(result, FrameResult)
        labels = read_label(tmp_path / "training" / "label_2" / f"{frame}.txt")
        keep = labels.type != "DontCare"
        truth = labels.location[keep] - np.stack([np.zeros(keep.sum()), labels.dimensions[keep, 0] / 2,
                                                  np.zeros(keep.sum())], 1)  # geometric centres, camera 0
        offset = optical_frame_offset(P3)
        assert offset[0] == pytest.approx(-0.47, abs=0.03)
        for det in result.detections_3d.detections:
            c = det.bbox.center.position
            centre = np.array([c.x, c.y, c.z])
            near = np.argmin(np.linalg.norm((truth + offset - centre)[:, [0, 2]], axis=1))
            if np.linalg.norm((truth[near] + offset - centre)[[0, 2]]) < 2.0:
                errors.append(centre[0] - truth[near, 0] - offset[0])
                naive.append(centre[0] - truth[near, 0])
    assert len(errors) >= 8
    assert abs(np.median(errors)) < 0.15 and abs(np.median(naive) - offset[0]) < 0.15


@pytest.mark.parametrize("name, image", [
    ("black", np.zeros((H, W, 3), np.uint8)),
    ("5 % brightness", (np.random.default_rng(1).integers(0, 255, (H, W, 3)) * 0.05).astype(np.uint8)),
    ("uniform grey", np.full((H, W, 3), 128, np.uint8)),
    ("lower half covered", np.concatenate([np.random.default_rng(2).integers(0, 255, (H // 2, W, 3), dtype=np.uint8),
                                           np.zeros((H - H // 2, W, 3), np.uint8)])),
])
def test_frames_with_nothing_to_see_get_an_empty_array_and_a_warning(stub, P2, name, image):
    """The network never sees them (black frames gave the demo model cars 3 m ahead); the array is empty
    with the image's header, /diagnostics says why at WARN; with suppress_bad_images false it detects."""
    p = FrameProcessor(stub)
    p.on_camera_info(camera_info(P2))
    t0 = p.stats.snapshot()
    p.stats.count("received")
    result = p.process(bgr_to_image_msg(image, header()))
    assert isinstance(result, FrameResult) and not result.quality.ok
    assert len(result.detections_3d.detections) == 0 and result.detections_3d.header.stamp == header().stamp
    assert stub.calls == []  # the network did not run
    status = diagnostic_status(p.stats.snapshot(), t0, "n", "cpu")
    assert status.level == DiagnosticStatus.WARN and "flagged" in status.message and "published empty" in status.message
    p.update_settings(suppress_bad_images=False)
    result = p.process(bgr_to_image_msg(image, header()))
    assert len(stub.calls) == 1 and len(result.detections_3d.detections) > 0
    assert p.stats.bad_images == 2 and p.stats.suppressed == 1


def test_a_normal_frame_is_not_flagged(proc):
    result = proc.process(image_msg())
    assert result.quality.ok and len(result.detections_3d.detections) > 0


def test_the_detector_and_every_double_implement_the_declared_interface(tiny_detector):
    """The node and FrameProcessor use only rtm3d_core.inference.pipeline.DetectorInterface: the real Detector and
    the test doubles all provide it (no attribute probing left to hide a missing member)."""
    from rtm3d_core.inference.pipeline import DetectorInterface

    for candidate in (tiny_detector, StubDetector(), doubles.WrappedDetector(tiny_detector)):
        assert isinstance(candidate, DetectorInterface), type(candidate).__name__
        assert isinstance(candidate.backend_description, str) and candidate.device_description
        assert candidate.configure(NodeSettings()) is not None
