"""Per-frame logic of the rtm3d node, without DDS: CameraInfo cache, image checks, detector, messages.

The node (rtm3d_ros/node.py) is a thin rclpy shell around :class:`FrameProcessor`: it hands over
CameraInfo and image messages and publishes whatever :meth:`FrameProcessor.process` returns. Keeping
this part free of rclpy.Node means tests (and benchmarks/node.py) can drive the real per-frame path
with real message classes and a real or stub detector, with no executor, no threads and no DDS.

Conversions are msg_adapters' (image_to_bgr, camera_info_to_projection, detections_to_*); this
module only decides *when* to call them and what a bad message costs: it is counted and reported,
never raised, so one broken frame cannot take the node down.
"""
from __future__ import annotations

import enum
import math
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Deque, Dict, List, Optional, Protocol, Sequence, Tuple, Union

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from visualization_msgs.msg import MarkerArray
from vision_msgs.msg import Detection2DArray, Detection3DArray

from msg_adapters import (
    CameraInfoError,
    CameraInfoWarning,
    ImageConversionError,
    bgr_to_image_msg,
    camera_info_size,
    camera_info_to_projection,
    camera_info_warnings,
    detections_to_detection2d_array,
    detections_to_detection3d_array,
    detections_to_marker_array,
    image_to_bgr,
    make_debug_image,
)
from rtm3d_core.config import DecodeConfig
from rtm3d_core.detection import Detection

from .input_monitor import InputHealth
from .package_files import package_file
from .params import NodeSettings, validate

__all__ = [
    "DEMO_MODEL",
    "CameraInfoCheck",
    "CameraInfoIssue",
    "DetectorLike",
    "FrameProcessor",
    "FrameResult",
    "FrameStats",
    "LogThrottle",
    "Skip",
    "SkipReason",
    "StatsSnapshot",
    "default_checkpoint",
    "diagnostic_status",
]

DEMO_MODEL = "rtm3d_demo.pt"


def default_checkpoint() -> str:
    """``<share>/models/rtm3d_demo.pt`` (installed) or ``<repo>/models/rtm3d_demo.pt`` (source tree)
    if that file exists, else "" (the checkpoint parameter must then be given)."""
    return package_file("models", DEMO_MODEL)


class DetectorLike(Protocol):
    """What the processor needs of rtm3d_core.detector.Detector (tests pass stubs)."""

    class_names: Sequence[str]

    def detect(self, image_bgr: np.ndarray, P: np.ndarray,
               decode: Optional[DecodeConfig] = None) -> Tuple[List[Detection], Dict[str, float]]:
        """Detections obeying ``decode`` (thresholds, max_detections, classes), and timings in ms."""


class SkipReason(str, enum.Enum):
    NO_CAMERA_INFO = "no_camera_info"  # waiting for the first usable CameraInfo
    BAD_IMAGE = "bad_image"  # unconvertible message (encoding, sizes, bytes)
    SIZE_MISMATCH = "size_mismatch"  # image size differs from the CameraInfo's delivered size
    DETECTOR_ERROR = "detector_error"  # the network / solver raised


@dataclass(frozen=True)
class Skip:
    reason: SkipReason
    detail: str


@dataclass(frozen=True)
class CameraInfoIssue:
    kind: str  # CameraInfoError.kind / CameraInfoWarning.kind: the key to throttle a log line by
    message: str


@dataclass(frozen=True)
class CameraInfoCheck:
    """What :meth:`FrameProcessor.check_camera_info` made of one CameraInfo."""

    rejected: Optional[CameraInfoIssue] = None  # unusable: ignored, the last good one stays in use
    warnings: Tuple[CameraInfoIssue, ...] = ()  # usable but implausible: used, and worth a warning

    @property
    def accepted(self) -> bool:
        return self.rejected is None


class LogThrottle:
    """At most one line per key per ``period_s``.

    rclpy's ``throttle_duration_sec`` throttles per call site, so one call site logging several
    kinds of problem (a NaN P, then a negative focal) would show only the first: keying by the
    kind gives each problem its own line.
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self._lock = threading.Lock()
        self._last: Dict[str, float] = {}

    def ready(self, key: str, now: float) -> bool:
        """True (and the key's period restarts) if ``key`` was not let through in the last period."""
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self.period_s:
                return False
            self._last[key] = now
            return True


@dataclass
class FrameResult:
    """Everything to publish for one processed frame (headers = the image's header)."""

    detections_3d: Detection3DArray
    detections_2d: Detection2DArray
    markers: MarkerArray
    debug_image: Optional[Image]
    detections: List[Detection]
    # ms: conversion (message -> BGR), preprocess/network/decode (the detector's own split; decode
    # includes the 3D solver), messages (vision_msgs + markers), debug (drawing + Image), total.
    timings: Dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class StatsSnapshot:
    time: float  # time.monotonic() when taken
    received: int
    processed: int
    dropped: int
    skipped_no_camera_info: int
    rejected: int
    detector_errors: int
    camera_info_rejected: int
    latency_ms: Optional[float]  # median over recent frames, arrival -> published
    stamp_age_ms: Optional[float]  # median over recent frames, header stamp -> published
    processing_ms: Optional[float]  # median over recent frames, FrameProcessor.process()
    last_error: str
    camera_info_implausible: int = 0  # accepted CameraInfo messages with warnings
    camera_info_warning: str = ""  # the CameraInfo in use is implausible: why ("" if it is not)


class FrameStats:
    """Counters and recent latencies, shared by the subscriber callback, the worker and diagnostics
    (all on different threads in the node, hence the lock)."""

    def __init__(self, window: int = 100) -> None:
        self._lock = threading.Lock()
        self._latency: Deque[float] = deque(maxlen=window)
        self._stamp_age: Deque[float] = deque(maxlen=window)
        self._processing: Deque[float] = deque(maxlen=window)
        self.received = self.processed = self.dropped = 0
        self.skipped_no_camera_info = self.rejected = self.detector_errors = 0
        self.camera_info_rejected = self.camera_info_implausible = 0
        self.camera_info_warning = ""
        self.last_error = ""

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            setattr(self, name, getattr(self, name) + n)

    def error(self, counter: Optional[str], message: str) -> None:
        with self._lock:
            if counter:
                setattr(self, counter, getattr(self, counter) + 1)
            self.last_error = message

    def set_camera_info_warning(self, warning: str) -> None:
        with self._lock:
            if warning:
                self.camera_info_implausible += 1
            self.camera_info_warning = warning

    def frame_done(self, latency_ms: float, processing_ms: float, stamp_age_ms: Optional[float] = None) -> None:
        with self._lock:
            self._latency.append(latency_ms)
            self._processing.append(processing_ms)
            if stamp_age_ms is not None and math.isfinite(stamp_age_ms):
                self._stamp_age.append(stamp_age_ms)

    def snapshot(self) -> StatsSnapshot:
        def med(values: Deque[float]) -> Optional[float]:
            return statistics.median(values) if values else None

        with self._lock:
            return StatsSnapshot(
                time.monotonic(), self.received, self.processed, self.dropped,
                self.skipped_no_camera_info, self.rejected, self.detector_errors,
                self.camera_info_rejected, med(self._latency), med(self._stamp_age),
                med(self._processing), self.last_error, self.camera_info_implausible,
                self.camera_info_warning,
            )


class FrameProcessor:
    """Detector + cached camera + run-time settings -> the messages of one frame.

    ``on_camera_info`` caches the latest *usable* CameraInfo (a bad one is reported and ignored, so
    a single corrupt message does not stop detection). ``process`` returns a :class:`FrameResult`,
    or a :class:`Skip` (reason and detail, for the node's log line) when the frame is skipped.
    Settings may be changed from another thread (the parameter callback) while ``process`` runs:
    each frame reads one consistent :class:`NodeSettings` snapshot.
    """

    def __init__(self, detector: DetectorLike, settings: Optional[NodeSettings] = None,
                 stats: Optional[FrameStats] = None) -> None:
        self.detector = detector
        self.stats = stats or FrameStats()
        self.class_names: Tuple[str, ...] = tuple(getattr(detector, "class_names", ()) or ())
        self._lock = threading.Lock()
        self._P: Optional[np.ndarray] = None
        self._size: Optional[Tuple[int, int]] = None
        # The checkpoint's decode settings, never modified: each frame's are derived from them.
        self._base_decode: DecodeConfig = getattr(getattr(detector, "config", None), "decode", None) or DecodeConfig()
        self._settings = NodeSettings()
        self.update_settings(**vars(settings or NodeSettings()))

    # ----------------------------------------------------------------- settings
    @property
    def settings(self) -> NodeSettings:
        return self._settings

    def update_settings(self, **values: Any) -> None:
        """Apply (already validated, see params.validate) setting changes; ValueError if invalid."""
        for name, value in values.items():
            reason = validate(name, value, self.class_names)
            if reason:
                raise ValueError(reason)
        with self._lock:  # one assignment: a frame sees the old settings or the new, never a mix
            self._settings = self._settings.updated(values)

    def decode_settings(self, s: NodeSettings) -> DecodeConfig:
        """The decoder settings of a frame processed under ``s``: a value, passed per call."""
        base = self._base_decode
        return replace(base, center_threshold=float(s.score_threshold), vertex_threshold=float(s.keypoint_threshold),
                       top_k=max(base.top_k, int(s.max_detections)), max_detections=int(s.max_detections),
                       classes=tuple(s.classes))

    # ----------------------------------------------------------------- camera
    @property
    def has_camera_info(self) -> bool:
        return self._P is not None

    @property
    def projection(self) -> Optional[np.ndarray]:
        return None if self._P is None else self._P.copy()

    @property
    def image_size(self) -> Optional[Tuple[int, int]]:
        return self._size

    def on_camera_info(self, msg: CameraInfo) -> Optional[str]:
        """Cache P and the delivered size; returns None, or a one-line reason the message was ignored.
        (:meth:`check_camera_info` also says what kind of problem, and warns of implausible ones.)"""
        rejected = self.check_camera_info(msg).rejected
        return None if rejected is None else rejected.message

    def check_camera_info(self, msg: CameraInfo) -> CameraInfoCheck:
        """Cache P and the delivered size of a usable CameraInfo, even an implausible one (it may be
        right for an unusual camera; ``stats.camera_info_warning`` keeps it in /diagnostics while it
        is in use); an unusable one is counted and ignored, the last good one staying in use."""
        frame = getattr(msg.header, "frame_id", "")
        try:
            P = camera_info_to_projection(msg)
            size = camera_info_size(msg)
            found: List[CameraInfoWarning] = camera_info_warnings(msg)
        except (CameraInfoError, ValueError, TypeError) as exc:
            reason = f"ignoring CameraInfo (frame '{frame}'): {exc}"
            self.stats.error("camera_info_rejected", reason)
            return CameraInfoCheck(rejected=CameraInfoIssue(getattr(exc, "kind", type(exc).__name__), reason))
        warnings = tuple(CameraInfoIssue(w.kind, f"implausible CameraInfo (frame '{frame}'), using it anyway: "
                                                 f"{w.message}") for w in found)
        with self._lock:
            self._P, self._size = P, size
        self.stats.set_camera_info_warning("; ".join(w.message for w in warnings))
        return CameraInfoCheck(warnings=warnings)

    # ----------------------------------------------------------------- frames
    def _skip(self, reason: SkipReason, detail: str) -> Skip:
        counter = {
            SkipReason.NO_CAMERA_INFO: "skipped_no_camera_info",
            SkipReason.BAD_IMAGE: "rejected",
            SkipReason.SIZE_MISMATCH: "rejected",
            SkipReason.DETECTOR_ERROR: "detector_errors",
        }[reason]
        if reason is SkipReason.NO_CAMERA_INFO:
            self.stats.count(counter)  # waiting is not an error: keep last_error for real ones
        else:
            self.stats.error(counter, detail)
        return Skip(reason, detail)

    def process(self, image_msg: Union[Image, CompressedImage], debug_image: bool = False) -> Union[FrameResult, Skip]:
        """The messages for one image, or the :class:`Skip` saying why there are none (counters are updated).

        ``debug_image`` asks for the drawn picture too; the node passes True only while the topic
        has subscribers and publish_debug_image is set, because drawing costs milliseconds.
        """
        t0 = time.perf_counter()
        with self._lock:
            P, size, s = self._P, self._size, self._settings
        if P is None or size is None:
            return self._skip(SkipReason.NO_CAMERA_INFO, "waiting for a CameraInfo message")
        # A raw image's size is in its fields: check before paying for the conversion.
        if isinstance(image_msg, Image) and (int(image_msg.width), int(image_msg.height)) != size:
            return self._skip(SkipReason.SIZE_MISMATCH, self._mismatch(image_msg.width, image_msg.height, size))
        try:
            bgr = image_to_bgr(image_msg)
        except (ImageConversionError, ValueError, TypeError) as exc:
            return self._skip(SkipReason.BAD_IMAGE, f"cannot convert image: {exc}")
        if (bgr.shape[1], bgr.shape[0]) != size:  # compressed images: only known after decoding
            return self._skip(SkipReason.SIZE_MISMATCH, self._mismatch(bgr.shape[1], bgr.shape[0], size))
        t1 = time.perf_counter()
        try:
            dets, det_timing = self.detector.detect(bgr, P, decode=self.decode_settings(s))
        except Exception as exc:  # noqa: BLE001 -- a failing frame (e.g. CUDA OOM) must not kill the node
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            return self._skip(SkipReason.DETECTOR_ERROR, f"detector failed: {type(exc).__name__}: {first}")
        t2 = time.perf_counter()
        header = image_msg.header
        try:
            d3 = detections_to_detection3d_array(dets, header)
            d2 = detections_to_detection2d_array(dets, header)
            markers = detections_to_marker_array(dets, header, lifetime_s=s.marker_lifetime)
        except Exception as exc:  # noqa: BLE001 -- e.g. a non-finite box from an untrained model
            return self._skip(SkipReason.DETECTOR_ERROR, f"cannot build messages: {type(exc).__name__}: {exc}")
        t3 = time.perf_counter()
        debug = None
        if debug_image:
            debug = bgr_to_image_msg(make_debug_image(bgr, P, dets), header)
        t4 = time.perf_counter()
        self.stats.count("processed")
        timings = {
            "conversion": (t1 - t0) * 1e3,
            **{k: float(v) for k, v in (det_timing or {}).items()},
            "detector": (t2 - t1) * 1e3,
            "messages": (t3 - t2) * 1e3,
            "debug": (t4 - t3) * 1e3,
            "total": (t4 - t0) * 1e3,
        }
        return FrameResult(d3, d2, markers, debug, list(dets), timings)

    @staticmethod
    def _mismatch(width: int, height: int, size: Tuple[int, int]) -> str:
        return (f"image is {int(width)}x{int(height)} but the CameraInfo describes {size[0]}x{size[1]} "
                f"(after ROI/binning); is the image remapped to the right camera?")


def _fmt(value: Optional[float], digits: int = 1) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def diagnostic_status(now: StatsSnapshot, before: Optional[StatsSnapshot], name: str,
                      hardware_id: str, precision: str = "", input_health: Optional[InputHealth] = None
                      ) -> DiagnosticStatus:
    """One DiagnosticStatus for the interval ``before`` -> ``now`` (the node's ~1 Hz timer).

    Level: ERROR when frames arrived but every one failed (detector errors / rejections) in the
    interval; WARN when waiting for CameraInfo, when some frames were rejected or failed, when no
    image arrived at all, when ``input_health`` (the node's InputMonitor) reports a problem with the
    image subscription (its message then replaces the bare "no images received", because it names
    the likely cause and the fix), or when the CameraInfo in use is implausible; OK otherwise.
    Dropped frames alone are not a warning: under input faster than the detector, dropping all but
    the newest frame is the design.
    """
    dt = (now.time - before.time) if before else 0.0

    def delta(attr: str) -> int:
        return getattr(now, attr) - (getattr(before, attr) if before else 0)

    received, processed = delta("received"), delta("processed")
    failed = delta("rejected") + delta("detector_errors")
    waiting = delta("skipped_no_camera_info")
    rate = processed / dt if dt > 0 else 0.0
    if received > 0 and processed == 0 and failed > 0:
        level, message = DiagnosticStatus.ERROR, "every frame failed: " + (now.last_error or "see log")
    elif waiting > 0 and processed == 0:
        level, message = DiagnosticStatus.WARN, "waiting for CameraInfo"
    elif failed > 0:
        level, message = DiagnosticStatus.WARN, f"{failed} frame(s) rejected or failed"
    elif input_health is not None and input_health.problems:
        level, message = DiagnosticStatus.WARN, input_health.problems[0].message
    elif received == 0 and processed == 0:
        level, message = DiagnosticStatus.WARN, "no images received"
    elif now.camera_info_warning:
        level, message = DiagnosticStatus.WARN, now.camera_info_warning
    else:
        level, message = DiagnosticStatus.OK, f"processing at {rate:.1f} Hz"
    values = [
        ("processing rate (Hz)", f"{rate:.2f}"),
        ("latency (ms, median)", _fmt(now.latency_ms)),
        ("processing time (ms, median)", _fmt(now.processing_ms)),
        ("age of image stamp at publish (ms, median)", _fmt(now.stamp_age_ms)),
        ("frames received", str(now.received)),
        ("frames processed", str(now.processed)),
        ("frames dropped", str(now.dropped)),
        ("frames skipped (no CameraInfo)", str(now.skipped_no_camera_info)),
        ("frames rejected", str(now.rejected)),
        ("detector errors", str(now.detector_errors)),
        ("CameraInfo rejected", str(now.camera_info_rejected)),
        ("CameraInfo implausible", str(now.camera_info_implausible)),
        ("CameraInfo warning", now.camera_info_warning),
        ("last error", now.last_error),
    ]
    if input_health is not None:
        values += list(input_health.values)
        values += [(f"input problem: {p.issue.value}", p.message) for p in input_health.problems]
    if precision:
        values.append(("network precision", precision))
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in values])
