"""The node's health: frame counters and latencies (:class:`FrameStats`, shared by its threads) and
the /diagnostics status built from two snapshots of them (:func:`diagnostic_status`)."""
from __future__ import annotations

import math
import statistics
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Deque, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from .input_monitor import InputHealth

__all__ = ["FrameStats", "StatsSnapshot", "diagnostic_status"]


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
    ground_height_m: Optional[float] = None  # median over recent frames of the per-image ground estimate
    far_field_frames: int = 0  # processed frames that took the far-field pass
    bad_images: int = 0  # frames the image-quality monitor flagged (rtm3d_core.inference.image_quality)
    suppressed: int = 0  # of those, published empty (suppress_bad_images)
    image_problem: str = ""  # the last flagged frame's one line
    tracks: Optional[int] = None  # confirmed tracks after the last frame (None: tracking off)
    tracks_born: int = 0  # tracks started, over the node's life
    tracks_ended: int = 0  # tracks dropped after their misses
    tracker_resets: int = 0  # time jumps backwards, gaps, camera changes
    association_cost: Optional[float] = None  # median over recent frames of the mean squared Mahalanobis distance
    ego_motion: str = ""  # with tracking: whether the last frame's tracks had the ego pose (ego_motion.describe_ego)
    ego_problem: str = ""  # ... and the warning when odometry is expected but missing or stale ("" if none)
    odometry_gap_s: Optional[float] = None  # last frame's image stamp minus the nearest odometry stamp
    odometry_received: int = 0
    odometry_rejected: int = 0
    flow_updates: int = 0  # track updates from the flow of their boxes (track_flow), over the node's life
    flow_tried: int = 0  # ... and the measurements tried (a car matched now and at its key frame)


class FrameStats:
    """Counters and recent latencies, shared by the subscriber callback, the worker and diagnostics
    (all on different threads in the node, hence the lock)."""

    def __init__(self, window: int = 100) -> None:
        self._lock = threading.Lock()
        self._latency: Deque[float] = deque(maxlen=window)
        self._stamp_age: Deque[float] = deque(maxlen=window)
        self._processing: Deque[float] = deque(maxlen=window)
        self._ground: Deque[float] = deque(maxlen=window)
        self.far_field_frames = 0
        self.received = self.processed = self.dropped = 0
        self.skipped_no_camera_info = self.rejected = self.detector_errors = 0
        self.camera_info_rejected = self.camera_info_implausible = 0
        self.camera_info_warning = ""
        self.last_error = ""
        self.bad_images = self.suppressed = 0
        self.image_problem = ""
        self.tracks: Optional[int] = None
        self.tracks_born = self.tracks_ended = self.tracker_resets = 0
        self.flow_updates = self.flow_tried = 0
        self._association: Deque[float] = deque(maxlen=window)
        self.ego_state = self.ego_problem = ""
        self.odometry_gap_s: Optional[float] = None
        self.odometry_received = self.odometry_rejected = 0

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

    def bad_image(self, message: str, suppressed: bool) -> None:
        """A frame the image-quality monitor flagged (``message``: its one line)."""
        with self._lock:
            self.bad_images += 1
            self.suppressed += bool(suppressed)
            self.image_problem = message

    def frame_done(self, latency_ms: float, processing_ms: float, stamp_age_ms: Optional[float] = None) -> None:
        with self._lock:
            self._latency.append(latency_ms)
            self._processing.append(processing_ms)
            if stamp_age_ms is not None and math.isfinite(stamp_age_ms):
                self._stamp_age.append(stamp_age_ms)

    def frame_estimates(self, ground_height_m: Optional[float], far_field: bool) -> None:
        """What the detector estimated for a processed frame: its ground height (None: no estimate)
        and whether the far-field pass ran."""
        with self._lock:
            if ground_height_m is not None and math.isfinite(ground_height_m):
                self._ground.append(ground_height_m)
            self.far_field_frames += bool(far_field)

    def tracking(self, tracks: int, born: int, ended: int, association_cost: float, reset: bool,
                 flow_updates: int = 0, flow_tried: int = 0) -> None:
        """What the tracker did with a frame: its confirmed tracks, births, deaths, mean association cost,
        and the box-flow measurements it used / tried."""
        with self._lock:
            self.flow_updates += int(flow_updates)
            self.flow_tried += int(flow_tried)
            self.tracks = int(tracks)
            self.tracks_born += int(born)
            self.tracks_ended += int(ended)
            self.tracker_resets += int(bool(reset))
            if math.isfinite(association_cost):
                self._association.append(float(association_cost))

    def ego_motion(self, state: str, problem: str, gap_s: Optional[float]) -> None:
        """Whether the tracker had the ego pose for a frame (``state``, ``problem``: ego_motion.describe_ego)
        and the image stamp minus the nearest odometry stamp (None: no odometry)."""
        with self._lock:
            self.ego_state, self.ego_problem, self.odometry_gap_s = state, problem, gap_s

    def snapshot(self) -> StatsSnapshot:
        def med(values: Deque[float]) -> Optional[float]:
            return statistics.median(values) if values else None

        with self._lock:
            return StatsSnapshot(
                time.monotonic(), self.received, self.processed, self.dropped,
                self.skipped_no_camera_info, self.rejected, self.detector_errors,
                self.camera_info_rejected, med(self._latency), med(self._stamp_age),
                med(self._processing), self.last_error, self.camera_info_implausible,
                self.camera_info_warning, med(self._ground), self.far_field_frames,
                self.bad_images, self.suppressed, self.image_problem, self.tracks, self.tracks_born,
                self.tracks_ended, self.tracker_resets, med(self._association), self.ego_state,
                self.ego_problem if self.tracks is not None else "", self.odometry_gap_s, self.odometry_received,
                self.odometry_rejected, self.flow_updates, self.flow_tried,
            )


def _fmt(value: Optional[float], digits: int = 1) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def diagnostic_status(now: StatsSnapshot, before: Optional[StatsSnapshot], name: str,
                      hardware_id: str, precision: str = "", input_health: Optional[InputHealth] = None,
                      backend: str = "", inactive: bool = False, model_warning: str = "") -> DiagnosticStatus:
    """One DiagnosticStatus for the interval ``before`` -> ``now`` (the node's ~1 Hz timer).

    Level: ERROR when frames arrived but every one failed (detector errors / rejections) in the
    interval; WARN when waiting for CameraInfo, when some frames were rejected or failed, when the
    image-quality monitor flagged frames (too dark, flat, over-exposed, covered), when no
    image arrived at all, when ``input_health`` (the node's InputMonitor) reports a problem with the
    image subscription (its message then replaces the bare "no images received", because it names
    the likely cause and the fix), or when the CameraInfo in use is implausible; OK otherwise.
    Dropped frames alone are not a warning: under input faster than the detector, dropping all but
    the newest frame is the design. ``inactive`` (a configured managed node that is not subscribed:
    a state its manager chose) is OK with a message saying so. ``model_warning`` (a model trained on
    synthetic scenes only) is a value of every status.
    """
    dt = (now.time - before.time) if before else 0.0

    def delta(attr: str) -> int:
        return getattr(now, attr) - (getattr(before, attr) if before else 0)

    level, message = _level_and_message(now, delta, dt, input_health, inactive)
    values = _values(now, dt, delta("processed"), input_health)
    values += [(k, v) for k, v in (("network precision", precision), ("network backend", backend),
                                   ("model warning", model_warning)) if v]
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in values])


def _level_and_message(now: StatsSnapshot, delta, dt: float, input_health: Optional[InputHealth],
                       inactive: bool) -> Tuple[int, str]:
    """The status's level and message, by the rules of :func:`diagnostic_status`, first match wins."""
    received, processed = delta("received"), delta("processed")
    failed = delta("rejected") + delta("detector_errors")
    if inactive:
        return DiagnosticStatus.OK, "inactive: model loaded, not subscribed to images (activate to detect)"
    if received > 0 and processed == 0 and failed > 0:
        return DiagnosticStatus.ERROR, "every frame failed: " + (now.last_error or "see log")
    if delta("skipped_no_camera_info") > 0 and processed == 0:
        return DiagnosticStatus.WARN, "waiting for CameraInfo"
    if failed > 0:
        return DiagnosticStatus.WARN, f"{failed} frame(s) rejected or failed"
    if delta("bad_images") > 0:
        suppressed = delta("suppressed")
        what = f"{delta('bad_images')} frame(s) flagged, last: {now.image_problem}"
        return DiagnosticStatus.WARN, what + (f"; {suppressed} published empty" if suppressed else "")
    if input_health is not None and input_health.problems:
        return DiagnosticStatus.WARN, input_health.problems[0].message
    if received == 0 and processed == 0:
        return DiagnosticStatus.WARN, "no images received"
    if now.camera_info_warning:
        return DiagnosticStatus.WARN, now.camera_info_warning
    if now.ego_problem:  # tracking with odometry expected: velocities not over ground, or from a stale pose
        return DiagnosticStatus.WARN, now.ego_problem
    return DiagnosticStatus.OK, f"processing at {processed / dt if dt > 0 else 0.0:.1f} Hz"


def _values(now: StatsSnapshot, dt: float, processed: int,
            input_health: Optional[InputHealth]) -> List[Tuple[str, str]]:
    values = [
        ("processing rate (Hz)", f"{processed / dt if dt > 0 else 0.0:.2f}"),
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
        # The camera's height above the road as the solver estimated it from each image's objects
        # (rtm3d_core.solver.ground): a drift from the rig's height is a loaded car, a slope, or a bad calibration.
        ("ground height below camera (m, median)", _fmt(now.ground_height_m, 3)),
        ("frames with the far-field pass", str(now.far_field_frames)),
        ("frames flagged by the image-quality monitor", str(now.bad_images)),
        ("flagged frames published empty", str(now.suppressed)),
        ("last image-quality problem", now.image_problem),
    ]
    if now.tracks is not None:  # tracking on: what a planner's consumer of 'tracks' wants to watch
        values += [("live tracks", str(now.tracks)), ("tracks born", str(now.tracks_born)),
                   ("tracks ended", str(now.tracks_ended)), ("tracker resets", str(now.tracker_resets)),
                   ("association cost (mean squared Mahalanobis, median)", _fmt(now.association_cost, 2)),
                   ("box-flow updates / measurements tried", f"{now.flow_updates} / {now.flow_tried}"),
                   ("ego motion", now.ego_motion or "n/a"),
                   ("odometry gap at the last image (s, image stamp - nearest odometry)", _fmt(now.odometry_gap_s, 3)),
                   ("odometry messages received", str(now.odometry_received)),
                   ("odometry rejected", str(now.odometry_rejected))]
    if input_health is not None:
        values += list(input_health.values)
        values += [(f"input problem: {p.issue.value}", p.message) for p in input_health.problems]
    return values
