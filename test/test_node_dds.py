"""The rtm3d node over real rclpy + Fast DDS, in this process (and the console script as a process).

One private ROS context per module on a domain id derived from the pid, discovery limited to
localhost, so parallel runs by other people on this machine do not see each other's topics.
"""
from __future__ import annotations

import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray
from vision_msgs.msg import Detection3DArray

from msg_adapters import bgr_to_image_msg, projection_to_camera_info
from rtm3d_core.core.detection import Detection
from rtm3d_core.inference.detector import Detector
from rtm3d_core.inference.far_field import FarFieldConfig
from rtm3d_ros.node import Rtm3dNode
from conftest import dds_domain, ros_env
from doubles import StubDetector, WrappedDetector

pytestmark = pytest.mark.dds

W, H = 320, 96
DOMAIN_ID = dds_domain("node")
NODE_SCRIPT = Path(sys.executable).with_name("rtm3d_node")
RELIABLE = QoSProfile(depth=100)


def _ros_env() -> Dict[str, str]:
    return ros_env(DOMAIN_ID)


class SlowDetector(WrappedDetector):
    """A real detector that also sleeps: slower than a 30 Hz camera, like a big model on a CPU."""

    def __init__(self, inner: Detector, delay_s: float) -> None:
        super().__init__(inner)
        self.delay_s = delay_s
        self.durations: List[float] = []

    def detect(self, image, P, decode=None):
        t0 = time.perf_counter()
        time.sleep(self.delay_s)
        out = self.inner.detect(image, P, decode)
        self.durations.append(time.perf_counter() - t0)
        return out


class Harness:
    """The node under test plus a 'camera' node publishing images and a recorder of the outputs."""

    def __init__(self, ctx: Context, detector, namespace: str, remaps: List[str], overrides: List[Parameter]) -> None:
        self.node = Rtm3dNode(detector=detector, context=ctx, namespace=namespace,
                              cli_args=["--ros-args", *sum((["-r", r] for r in remaps), [])],
                              parameter_overrides=overrides)
        self.peer = Node("camera_and_recorder", context=ctx, namespace=namespace)
        self.lock = threading.Lock()
        self.detections: List[Tuple[float, Detection3DArray]] = []
        self.markers: List[MarkerArray] = []
        self.diagnostics: List[DiagnosticStatus] = []
        self.pub_image = self.peer.create_publisher(Image, "image_rect", qos_profile_sensor_data)
        self.pub_info = self.peer.create_publisher(CameraInfo, "camera_info", qos_profile_sensor_data)
        self.peer.create_subscription(Detection3DArray, "detections", self._on_detections, RELIABLE)
        self.peer.create_subscription(MarkerArray, "markers", self._on_markers, RELIABLE)
        self.peer.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, RELIABLE)
        # The node's own executor (rtm3d_ros.node.main); rclpy's MultiThreadedExecutor can starve its worker
        # on a 2-core machine (test_tracking_bag_dds.py).
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.peer)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.sent: Dict[int, float] = {}  # stamp nanosec -> monotonic send time
        rng = np.random.default_rng(0)
        self.pixels = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        self.peer.destroy_node()

    def _on_detections(self, msg: Detection3DArray) -> None:
        with self.lock:
            self.detections.append((time.monotonic(), msg))

    def _on_markers(self, msg: MarkerArray) -> None:
        with self.lock:
            self.markers.append(msg)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.diagnostics.extend(msg.status)

    def wait_for(self, predicate, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if predicate():
                    return True
            time.sleep(0.02)
        with self.lock:
            return predicate()

    def wait_connected(self) -> None:
        ok = self.wait_for(lambda: self.pub_image.get_subscription_count() > 0
                           and self.pub_info.get_subscription_count() > 0
                           and self.node.pub_detections.get_subscription_count() > 0
                           and self.node.pub_markers.get_subscription_count() > 0, 10.0)
        assert ok, "discovery did not connect the test nodes within 10 s"

    def send(self, i: int, P: np.ndarray, bad: bool = False) -> None:
        header = Header(stamp=Time(sec=1000, nanosec=i), frame_id="cam_front_optical")
        info = projection_to_camera_info(P, W, H, header)
        img = bgr_to_image_msg(self.pixels, header)
        if bad:
            img.encoding = "32FC1"  # unsupported: must be rejected, not crash the node
        self.pub_info.publish(info)
        self.sent[i] = time.monotonic()
        self.pub_image.publish(img)


@pytest.fixture
def make_harness(context):
    made: List[Harness] = []

    def make(detector, overrides=(), namespace="/cam_front", remaps=("image:=image_rect",)) -> Harness:
        h = Harness(context, detector, namespace, list(remaps), list(overrides))
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def test_namespace_remap_detections_markers_and_diagnostics(make_harness, tiny_checkpoint, P2):
    detector = Detector.from_checkpoint(tiny_checkpoint)
    detector.warm_up()  # as the node does with a detector it loads: the solver's compiled kernels are ready
    h = make_harness(detector, [Parameter("score_threshold", value=0.0), Parameter("max_detections", value=5)])
    assert h.node.sub_image.topic_name == "/cam_front/image_rect"
    assert h.node.pub_detections.topic_name == "/cam_front/detections"
    # QoS overrides are declared per topic, so users can switch e.g. reliability from YAML
    qos = h.node.get_parameter("qos_overrides./cam_front/image_rect.subscription.reliability").value
    assert qos == "best_effort"
    debug: List[Image] = []
    h.peer.create_subscription(Image, "debug_image", debug.append, RELIABLE)
    h.wait_connected()
    assert h.wait_for(lambda: h.node.pub_debug.get_subscription_count() > 0, 5.0)
    # images before any CameraInfo are skipped (nothing published) and counted
    h.pub_image.publish(bgr_to_image_msg(h.pixels, Header(stamp=Time(sec=5), frame_id="cam_front_optical")))
    assert h.wait_for(lambda: h.node.stats.skipped_no_camera_info >= 1, 5.0)
    for i in range(1, 6):
        h.send(i, P2)
        time.sleep(0.15)
    assert h.wait_for(lambda: len(h.detections) >= 3 and len(h.markers) >= 3, 10.0)
    with h.lock:
        dets = [m for _, m in h.detections]
        markers = list(h.markers)
    for msg in dets:
        assert msg.header.frame_id == "cam_front_optical" and msg.header.stamp.sec == 1000
        assert 1 <= msg.header.stamp.nanosec <= 5
        assert 0 < len(msg.detections) <= 5  # untrained model at threshold 0: the top peaks
    assert {m.header.stamp.nanosec for m in dets} <= set(range(1, 6))
    assert markers[0].markers[0].action == Marker.DELETEALL
    assert markers[0].markers[0].header.frame_id == "cam_front_optical"
    assert len(dets) == len({m.header.stamp.nanosec for m in dets})  # one array per processed frame
    assert h.wait_for(lambda: len(debug) >= 1, 5.0)  # drawn because someone subscribes
    assert (debug[0].width, debug[0].height, debug[0].header.frame_id) == (W, H, "cam_front_optical")

    # run-time parameters: a valid change reaches the frames' decoder settings, an out-of-range one is refused
    result = h.node.set_parameters([Parameter("score_threshold", value=0.25)])[0]
    assert result.successful and h.node.processor.decode_settings(h.node.processor.settings).center_threshold == 0.25
    refused = h.node.set_parameters([Parameter("score_threshold", value=1.5)])[0]
    assert not refused.successful and h.node.processor.settings.score_threshold == 0.25
    refused = h.node.set_parameters([Parameter("classes", value=["Truck"])])[0]
    assert not refused.successful and "Truck" in refused.reason
    assert not h.node.set_parameters([Parameter("device", value="cuda")])[0].successful  # read-only

    name = "/cam_front/rtm3d: detector"
    assert h.wait_for(lambda: any(s.name == name and any(kv.key == "frames processed" and int(kv.value) >= 3
                                                         for kv in s.values) for s in h.diagnostics), 5.0)
    with h.lock:
        status = [s for s in h.diagnostics if s.name == name][-1]
    keys = {kv.key for kv in status.values}
    assert {"processing rate (Hz)", "latency (ms, median)", "frames processed", "frames dropped",
            "frames skipped (no CameraInfo)", "frames rejected", "last error"} <= keys
    assert status.hardware_id == "cpu"
    values = {kv.key: kv.value for kv in status.values}
    assert values["network precision"].split()[0] in ("bf16", "fp32")  # auto: what this CPU supports
    assert values["network backend"] == detector.backend_description and values["network backend"].startswith("torch ")


def test_latest_frame_only_latency_bounded_drops_counted_bad_image_survived(make_harness, tiny_checkpoint, P2):
    # One network pass: the bound below is in processing times, and the untrained model at threshold 0
    # would take the far-field pass on some frames and not others (a latency outlier under CI load).
    slow = SlowDetector(Detector.from_checkpoint(tiny_checkpoint, far_field=FarFieldConfig(zoom=0)), delay_s=0.1)
    h = make_harness(slow, [Parameter("score_threshold", value=0.0), Parameter("max_detections", value=3)])
    h.wait_connected()
    period, n = 1.0 / 30.0, 90  # 30 Hz for 3 s, about 3x faster than the detector
    bad_at = 45
    start = time.monotonic()
    for i in range(1, n + 1):
        h.send(i, P2, bad=(i == bad_at))
        if i == bad_at:
            # Leave the bad frame alone in the mailbox long enough to be taken (a 30 Hz successor
            # would replace it: latest-frame semantics), then carry on at 30 Hz.
            time.sleep(3 * slow.delay_s + 0.2)
            start = time.monotonic() - i * period
        time.sleep(max(0.0, start + i * period - time.monotonic()))
    # Sensor-data QoS is best effort: on a starved machine (CI) the reader's depth-5 history overflows
    # while the executor waits for the GIL, and DDS loses images before the node sees them (47 of 90
    # arrived once). What is tested below holds for whatever arrives.
    settled = h.wait_for(lambda: h.node.stats.snapshot().received >= 0.4 * n and h.node._mailbox is None
                         and len(h.detections) == h.node.stats.processed, 5.0)
    assert settled, (h.node.stats.snapshot(), len(h.detections))
    with h.lock:
        received = list(h.detections)
    stamps = [m.header.stamp.nanosec for _, m in received]
    latencies = [t - h.sent[m.header.stamp.nanosec] for t, m in received]
    processing = statistics.median(slow.durations)
    # How many get processed depends on the machine's speed; what matters is that far fewer than
    # were sent are, each with bounded latency (below), and that the rest are counted as drops.
    assert 3 <= len(received) < n // 2, f"{len(received)} frames processed of {n}"
    assert stamps == sorted(stamps)
    # With a queue, latency would grow by ~(1 - 30 Hz / rate) s per second of input; with the
    # one-slot mailbox every frame waits at most one processing time before its own.
    # The first inference is slower (allocator and kernel warm-up), so bound by the slowest one seen.
    slowest = max(slow.durations)
    assert max(latencies) < 2 * slowest + 0.25, (max(latencies), processing, slowest)
    assert any(s > bad_at for s in stamps), "no frame was processed after the bad image"
    assert bad_at not in stamps

    stats = h.node.stats.snapshot()
    assert stats.rejected >= 1 and "32FC1" in stats.last_error
    # every image that arrived was processed, rejected, skipped for lack of a CameraInfo, or dropped
    # by the mailbox (one may have been in flight when counted)
    accounted = stats.processed + stats.rejected + stats.skipped_no_camera_info + stats.detector_errors
    assert stats.dropped >= stats.received - accounted - 1 and stats.dropped >= stats.received // 2

    def dropped_in_diagnostics() -> bool:
        for s in h.diagnostics:
            values = {kv.key: kv.value for kv in s.values}
            if s.name.startswith("/cam_front/rtm3d") and int(values["frames dropped"]) >= stats.dropped \
                    and int(values["frames rejected"]) >= 1:
                return True
        return False

    assert h.wait_for(dropped_in_diagnostics, 3.0)
    # the node reports its own latency (arrival -> published), which must agree
    assert stats.latency_ms is not None and stats.latency_ms < 3 * processing * 1e3


# ----------------------------------------------------------------------------- the console script
def _run_node(*ros_args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(NODE_SCRIPT), "--ros-args", *ros_args], env=_ros_env(), capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.skipif(not NODE_SCRIPT.exists(), reason="rtm3d_node not installed (pip install -e .)")
def test_missing_checkpoint_is_one_line_and_non_zero_exit():
    t0 = time.monotonic()
    proc = _run_node("-p", "checkpoint:=/nonexistent.pt")
    assert proc.returncode != 0
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines == ["[rtm3d] cannot load checkpoint /nonexistent.pt: no such file"], proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert time.monotonic() - t0 < 30.0
    bad = _run_node("-p", "checkpoint:=/nonexistent.pt", "-p", "score_threshold:=2.0")
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    assert [line for line in bad.stderr.splitlines() if line.strip()][0].startswith(
        "[rtm3d] invalid parameter score_threshold")


@pytest.mark.skipif(not NODE_SCRIPT.exists(), reason="rtm3d_node not installed (pip install -e .)")
def test_a_malformed_qos_override_is_one_line(tiny_checkpoint):
    """Today's main printed two tracebacks (rclpy's bare RuntimeError from create_subscription)."""
    proc = _run_node("-p", f"checkpoint:={tiny_checkpoint}",
                     "-p", "qos_overrides./image.subscription.reliability:=bogus")
    assert proc.returncode == 1 and "Traceback" not in proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip() and not line.startswith("[INFO]")]
    assert lines == ["[rtm3d] invalid parameter qos_overrides./image.subscription.reliability: 'bogus' (allowed: "
                     "system_default, reliable, best_effort, best_available)"], proc.stderr


@pytest.mark.skipif(not NODE_SCRIPT.exists(), reason="rtm3d_node not installed (pip install -e .)")
def test_sigint_is_a_clean_exit(tiny_checkpoint):
    # Started the way the launch file does: the package's YAML, then a command-line override.
    yaml_file = Path(__file__).resolve().parents[1] / "config" / "rtm3d.yaml"
    proc = subprocess.Popen([str(NODE_SCRIPT), "--ros-args", "-r", "__ns:=/sigint_test", "--params-file",
                             str(yaml_file), "-p", f"checkpoint:={tiny_checkpoint}"], env=_ros_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines: List[str] = []
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "rtm3d ready" in line:
                break
        assert any("rtm3d ready" in line for line in lines), "".join(lines)
        ready = next(line for line in lines if "rtm3d ready" in line)
        assert "/sigint_test/image" in ready and "/sigint_test/detections" in ready and "input 320x96" in ready
        assert "score_threshold 0.4" in ready and "classes filter all" in ready
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, "".join(lines) + out
    assert "Traceback" not in out


# ----------------------------------------------------------------------------- input and CameraInfo diagnosis
def _diagnosis(h: Harness, text: str):
    """The first detector status whose message has ``text`` (call with h.lock held: wait_for holds it)."""
    return next((s for s in h.diagnostics if s.name == "/cam_front/rtm3d: detector" and text in s.message), None)


def test_matched_publisher_without_images_is_diagnosed(make_harness, tiny_checkpoint, P2):
    h = make_harness(Detector.from_checkpoint(tiny_checkpoint))
    h.node.input_monitor.starved_after_s = 1.0  # 5 s in service; the logic is test_frame_processor's
    h.wait_connected()
    # CameraInfo arrives (it is small), images do not: what a camera with full-size images over
    # Fast DDS's default transports looks like from the node.
    h.pub_info.publish(projection_to_camera_info(P2, 1242, 375, Header(frame_id="cam_front_optical")))
    assert h.wait_for(lambda: _diagnosis(h, "although 1 publisher is matched") is not None, 10.0), \
        [s.message for s in h.diagnostics]
    with h.lock:
        status = _diagnosis(h, "although 1 publisher is matched")
    assert status.level == DiagnosticStatus.WARN
    assert "1242x375" in status.message and "fastdds_large_images.xml" in status.message
    values = {kv.key: kv.value for kv in status.values}
    assert values["image publishers matched"] == "1" and values["images received"] == "0"


_BEST_EFFORT_CAMERA = """
import time, rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
rclpy.init()
node = rclpy.create_node("best_effort_camera", namespace="/cam_front")
node.create_publisher(Image, "image_rect", qos_profile_sensor_data)
print("up", flush=True)
time.sleep(30)
"""


def test_incompatible_qos_publisher_is_diagnosed(make_harness, tiny_checkpoint):
    # The node made reliable by a QoS override, a best-effort camera in another process (in this
    # process Fast DDS matches the two anyway, so the harness's own camera cannot show it).
    h = make_harness(Detector.from_checkpoint(tiny_checkpoint), [
        Parameter("qos_overrides./cam_front/image_rect.subscription.reliability", value="reliable")])
    camera = subprocess.Popen([sys.executable, "-c", _BEST_EFFORT_CAMERA], env=_ros_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        assert h.wait_for(lambda: _diagnosis(h, "incompatible") is not None, 20.0), \
            [s.message for s in h.diagnostics]
    finally:
        camera.kill()
        camera.wait()
    with h.lock:
        message = _diagnosis(h, "incompatible").message
    assert "RELIABILITY" in message and "/cam_front/image_rect" in message and "best_effort" in message


def test_camera_info_problems_get_a_line_per_kind_and_implausible_ones_are_used(make_harness, tiny_checkpoint, P2,
                                                                            monkeypatch):
    h = make_harness(Detector.from_checkpoint(tiny_checkpoint))
    lines: List[Tuple[str, str]] = []

    class Recorder:
        def error(self, msg, **_):
            lines.append(("error", msg))

        def warning(self, msg, **_):
            lines.append(("warning", msg))

    monkeypatch.setattr(h.node, "get_logger", lambda: Recorder())
    nan = projection_to_camera_info(P2, W, H)
    nan.p = [float("nan")] * 12
    negative = projection_to_camera_info(P2 * np.array([[-1], [1], [1]]), W, H)
    for msg in (nan, negative, nan, negative):  # within 5 s: one line per kind
        h.node._on_camera_info(msg)
    assert [k for k, _ in lines] == ["error", "error"]
    assert "NaN" in lines[0][1] and "fx=-" in lines[1][1]
    lines.clear()
    far = P2.copy()
    far[0, 2] = 5000.0
    h.node._on_camera_info(projection_to_camera_info(far, 1242, 375))
    h.node._on_camera_info(projection_to_camera_info(far, 1242, 375))
    assert len(lines) == 1 and lines[0][0] == "warning" and "5000" in lines[0][1]
    assert np.allclose(h.node.processor.projection, far)  # used anyway


class MovingCars(StubDetector):
    """Two cars on constant courses, one step of 0.1 s per processed frame (the frames are sent one at a
    time, so none is dropped and the stamps advance with them)."""

    def detect(self, image, P, decode=None):
        k = len(self.calls)
        self.detections = [
            Detection("Car", 0.9, np.array([10.0, 20.0, 60.0, 70.0]), np.array([x, 1.65, z]),
                      np.array([1.5, 1.6, 3.9]), 0.0, 0.0, covariance=np.diag([0.2, 0.05, 0.5, 0.05]) ** 2)
            for x, z in ((-3.0, 30.0 - 0.5 * k), (3.0, 15.0 + 0.8 * k))]
        return super().detect(image, P, decode)


def test_tracks_keep_their_ids_across_frames_over_dds(make_harness, P2):
    """Issue 24: with tracking on, every processed frame gives a 'tracks' array whose ids, once the two cars
    are confirmed, are the same in every later frame; the arrays carry the image's header."""
    h = make_harness(MovingCars(), [Parameter("tracking", value=True)])
    received: List[Detection3DArray] = []
    h.peer.create_subscription(Detection3DArray, "tracks", received.append, RELIABLE)
    h.wait_connected()
    assert h.wait_for(lambda: h.node.pub_tracks.get_subscription_count() > 0, 10.0)
    h.pub_info.publish(projection_to_camera_info(P2, W, H, Header(frame_id="cam_front_optical")))
    assert h.wait_for(lambda: h.node.processor.has_camera_info, 10.0)  # no frame waits for its CameraInfo
    for i in range(12):  # 10 Hz stamps, one frame at a time
        header = Header(stamp=Time(sec=2000 + i // 10, nanosec=(i % 10) * 100_000_000), frame_id="cam_front_optical")
        h.pub_info.publish(projection_to_camera_info(P2, W, H, header))
        h.pub_image.publish(bgr_to_image_msg(h.pixels, header))
        assert h.wait_for(lambda: len(received) > i, 20.0), f"no tracks array for frame {i}"
    ids = [sorted(d.id for d in msg.detections) for msg in received]
    assert ids[0] == [] and ids[1] == []  # tentative until the third hit
    assert len(ids[2]) == 2 and all(x == ids[2] for x in ids[2:]), ids
    assert [m.header.stamp.nanosec for m in received[:3]] == [0, 100_000_000, 200_000_000]
    assert all(m.header.frame_id == "cam_front_optical" for m in received)
