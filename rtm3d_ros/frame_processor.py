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
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np
from nav_msgs.msg import Odometry
from rtm3d_msgs.msg import TrackedObject3DArray
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from visualization_msgs.msg import MarkerArray
from vision_msgs.msg import Detection2DArray, Detection3DArray

from msg_adapters import (
    CameraInfoError,
    CameraInfoWarning,
    ImageConversionError,
    OdometryError,
    bgr_to_image_msg,
    stamp_to_seconds,
    camera_info_size,
    camera_info_to_projection,
    camera_info_warnings,
    detections_to_detection2d_array,
    detections_to_detection3d_array,
    detections_to_marker_array,
    image_to_bgr,
    make_debug_image,
    odometry_to_pose,
    optical_frame_offset,
    tracks_to_detection3d_array,
    tracks_to_marker_array,
    tracks_to_tracked_objects,
)
from rtm3d_core.core.config import DecodeConfig
from rtm3d_core.inference.pipeline import DetectorInterface, frame_decode
from rtm3d_core.core.detection import Detection
from rtm3d_core.inference.image_quality import ImageQuality
from rtm3d_core.inference.image_quality import assess as assess_image
from rtm3d_core.inference.stream_context import StreamContext
from rtm3d_core.tracking import Track, Tracker, TrackerConfig

from .diagnostics import FrameStats
from .ego_motion import EgoMotion, EgoPose, EgoStatus, describe_ego
from .params import NodeSettings

__all__ = [
    "CameraInfoCheck",
    "CameraInfoIssue",
    "DetectorLike",
    "FrameProcessor",
    "FrameResult",
    "LogThrottle",
    "Skip",
    "SkipReason",
]

#: What the processor needs of a detector: rtm3d_core.inference.pipeline's declared interface (tests implement it).
DetectorLike = DetectorInterface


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
    # False: a property of the camera, not of one message (the training-camera mismatch): log it once
    # per distinct message, not every few seconds; /diagnostics keeps it while it lasts.
    repeat: bool = True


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
    detections_2d: Optional[Detection2DArray]  # None: not asked for (nobody subscribed)
    markers: Optional[MarkerArray]  # None: not asked for
    debug_image: Optional[Image]
    detections: List[Detection]
    # ms: conversion (message -> BGR), preprocess/network/decode (the detector's own split; decode
    # includes the 3D solver), messages (vision_msgs + markers; split into messages_3d, messages_2d
    # and markers), debug (drawing + Image), total.
    timings: Dict[str, float] = field(default_factory=dict)
    # The image-quality monitor's verdict (rtm3d_core.inference.image_quality); with suppress_bad_images a
    # flagged frame's arrays are empty and the network did not run.
    quality: Optional[ImageQuality] = None
    # The confirmed tracks after this frame (setting ``tracking``), Detection3D.id = track id; None: off.
    tracks: Optional[Detection3DArray] = None
    # The same tracks as the tracker's Track objects (boxes in the image's optical frame, as the message's).
    track_list: Optional[List[Track]] = None
    # The same tracks with their velocities (rtm3d_msgs; over ground with odometry); None: tracking off.
    tracked_objects: Optional[TrackedObject3DArray] = None
    # Their rviz labels, velocity arrows and trails; None: tracking off or not asked for.
    track_markers: Optional[MarkerArray] = None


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
        self.class_names: Tuple[str, ...] = tuple(detector.class_names)
        self._lock = threading.Lock()
        self._P: Optional[np.ndarray] = None
        self._size: Optional[Tuple[int, int]] = None
        # The checkpoint's decode settings, never modified: each frame's are derived from them.
        self._base_decode: DecodeConfig = detector.config.decode
        self._settings = NodeSettings()
        self.update_settings(**vars(settings or NodeSettings()))
        # Tracks of the camera in use (setting ``tracking``): made when tracking is turned on, dropped
        # when it is turned off or the camera changes (a track's frame is the camera's).
        self._tracker: Optional[Tracker] = None
        # The ego's odometry (on_odometry), made at the first message; the tracker's poses come from it.
        self._ego: Optional[EgoMotion] = None
        self._ego_epoch = 0  # the odometry epoch the tracker's tracks belong to
        # The ground filter and far-field schedule of the stream (settings ground_filter, far_field_schedule:
        # fixed at start-up), made at the first frame that needs them and dropped with the camera.
        self._stream: Optional[StreamContext] = None

    # ----------------------------------------------------------------- settings
    @property
    def settings(self) -> NodeSettings:
        return self._settings

    def update_settings(self, **values: Any) -> None:
        """Apply setting changes; ValueError (params.validate's reason) if one is invalid, nothing applied."""
        with self._lock:  # one assignment: a frame sees the old settings or the new, never a mix
            self._settings = self._settings.updated(values, self.class_names)

    def decode_settings(self, s: NodeSettings) -> DecodeConfig:
        """The decoder settings of a frame processed under ``s``: a value, passed per call."""
        return frame_decode(self._base_decode, s.score_threshold, s.keypoint_threshold, s.max_detections, s.classes)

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
        frame = msg.header.frame_id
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
        # Not the camera the model was trained for (focal length, principal point, aspect): the
        # boxes will be off by a predictable amount, which the user can usually fix.
        warnings += tuple(CameraInfoIssue("training_camera", f"camera (frame '{frame}') differs from the "
                                          f"model's training camera: {m}", repeat=False)
                          for m in self.detector.camera_mismatch(P, size))
        with self._lock:
            if self._P is not None and (self._size != size or not np.allclose(self._P, P)):
                self._tracker = None  # another camera: its tracks are not this one's
                self._stream = None  # nor its ground plane
            self._P, self._size = P, size
        self.stats.set_camera_info_warning("; ".join(w.message for w in warnings))
        return CameraInfoCheck(warnings=warnings)

    # ----------------------------------------------------------------- odometry
    def on_odometry(self, msg: Odometry) -> Optional[str]:
        """Buffer the ego's pose (rtm3d_ros.ego_motion); None, or a one-line reason the message was ignored."""
        try:
            odom = odometry_to_pose(msg)
        except (OdometryError, ValueError, TypeError) as exc:
            reason = f"ignoring Odometry (frame '{msg.child_frame_id}'): {exc}"
            self.stats.error("odometry_rejected", reason)
            return reason
        with self._lock:
            if self._ego is None:
                self._ego = EgoMotion(self._settings.camera_mount)
            ego = self._ego
        ego.add(odom)
        self.stats.count("odometry_received")
        return None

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

    def process(self, image_msg: Union[Image, CompressedImage], debug_image: bool = False,
                detections_2d: bool = True, markers: bool = True,
                track_markers: bool = False) -> Union[FrameResult, Skip]:
        """The messages for one image, or the :class:`Skip` saying why there are none (counters are updated).

        ``debug_image`` asks for the drawn picture too; the node passes True only while the topic
        has subscribers and publish_debug_image is set, because drawing costs milliseconds.
        ``detections_2d`` and ``markers`` likewise: the node builds them only for subscribers (rviz's
        markers are 60 % of the message-building time: 28 points a box). The 3D array is always built.
        ``track_markers`` (with tracking): the tracks' rviz markers, for the same reason.
        """
        t0 = time.perf_counter()
        with self._lock:
            P, size, s = self._P, self._size, self._settings
        if P is None or size is None:
            return self._skip(SkipReason.NO_CAMERA_INFO, "waiting for a CameraInfo message")
        bgr = self._convert(image_msg, size)
        if isinstance(bgr, Skip):
            return bgr
        # A frame with nothing to see (black, a covered lens, saturated): the network's answer would be
        # phantoms; an empty array says "no detections from this frame" and /diagnostics says why.
        quality = assess_image(bgr)
        suppress = not quality.ok and s.suppress_bad_images
        if not quality.ok:
            self.stats.bad_image(quality.message, suppress)
        t1 = time.perf_counter()
        stream = None if suppress else self._stream_context(s)
        ego = self._pose_at(image_msg.header)  # once: the stream's context and the tracker see the same pose
        try:
            dets, det_timing = ([], {}) if suppress else self._detect(bgr, P, size, image_msg.header, s, stream,
                                                                       ego.pose)
        except Exception as exc:  # noqa: BLE001 -- a failing frame (e.g. CUDA OOM) must not kill the node
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            return self._skip(SkipReason.DETECTOR_ERROR, f"detector failed: {type(exc).__name__}: {first}")
        t2 = time.perf_counter()
        messages = self._messages(image_msg.header, P, dets, s, detections_2d, markers, track_markers, ego, bgr)
        if isinstance(messages, Skip):
            return messages
        d3, d2, marker_array, tracks, message_times = messages
        if stream is not None:
            stream.after(tracks[1] or ())
        t3 = time.perf_counter()
        debug = None
        if debug_image:
            debug = bgr_to_image_msg(make_debug_image(bgr, P, dets, keypoints=s.debug_keypoints), image_msg.header)
        t4 = time.perf_counter()
        self.stats.count("processed")
        ground = self.detector.last_ground
        self.stats.frame_estimates(ground.height if ground is not None and ground.objects else None,
                                   bool((det_timing or {}).get("far_field", 0.0)))
        timings = {
            "conversion": (t1 - t0) * 1e3,
            **{k: float(v) for k, v in (det_timing or {}).items()},
            "detector": (t2 - t1) * 1e3,
            "messages": (t3 - t2) * 1e3,
            **message_times,
            "debug": (t4 - t3) * 1e3,
            "total": (t4 - t0) * 1e3,
        }
        return FrameResult(d3, d2, marker_array, debug, list(dets), timings, quality, *tracks)

    def _detect(self, bgr: np.ndarray, P: np.ndarray, size: Tuple[int, int], header, s: NodeSettings,
                stream: Optional[StreamContext],
                pose: Optional[np.ndarray]) -> Tuple[List[Detection], Dict[str, float]]:
        """The detector on one image, with the stream's context (ground prior, far-field decision) if any."""
        if stream is None:
            return self.detector.detect(bgr, P, decode=self.decode_settings(s))
        context = stream.before(stamp_to_seconds(header.stamp), P, size, pose)
        return self.detector.detect(bgr, P, decode=self.decode_settings(s), context=context)

    def _stream_context(self, s: NodeSettings) -> Optional[StreamContext]:
        """The stream's ground filter and far-field schedule, None when the settings use neither (made
        with both off, it asks nothing of the detector)."""
        if self._stream is None:
            self._stream = StreamContext(self.detector, s.ground_filter, s.far_field_scheduling)
        return self._stream if self._stream.needed else None

    def _pose_at(self, header) -> EgoPose:
        """The camera's pose at the image's stamp from the odometry (pose None without any)."""
        with self._lock:
            ego = self._ego
        if ego is None:
            return EgoPose(None, EgoStatus.NONE, None)
        return ego.pose_at(stamp_to_seconds(header.stamp), header.frame_id)

    def _convert(self, image_msg: Union[Image, CompressedImage], size: Tuple[int, int]) -> Union[np.ndarray, Skip]:
        """The image as BGR, or the Skip saying why it cannot be used."""
        # A raw image's size is in its fields: check before paying for the conversion.
        if isinstance(image_msg, Image) and (int(image_msg.width), int(image_msg.height)) != size:
            return self._skip(SkipReason.SIZE_MISMATCH, self._mismatch(image_msg.width, image_msg.height, size))
        try:
            bgr = image_to_bgr(image_msg)
        except (ImageConversionError, ValueError, TypeError) as exc:
            return self._skip(SkipReason.BAD_IMAGE, f"cannot convert image: {exc}")
        if (bgr.shape[1], bgr.shape[0]) != size:  # compressed images: only known after decoding
            return self._skip(SkipReason.SIZE_MISMATCH, self._mismatch(bgr.shape[1], bgr.shape[0], size))
        return bgr

    def _messages(self, header, P: np.ndarray, dets: List[Detection], s: NodeSettings, detections_2d: bool,
                  markers: bool, track_markers: bool, ego: EgoPose, bgr: np.ndarray):
        """(Detection3DArray, Detection2DArray or None, MarkerArray or None, their times in ms), or a Skip."""
        t0 = time.perf_counter()
        # The boxes are in the frame P projects from (a stereo right camera's P: the left camera's);
        # the messages are in the image's own optical frame, the one its header names.
        offset = optical_frame_offset(P)
        in_frame = [d.translated(offset) for d in dets] if np.any(offset) else dets
        try:
            d3 = detections_to_detection3d_array(in_frame, header)
            t_3d = time.perf_counter()
            d2 = detections_to_detection2d_array(in_frame, header) if detections_2d else None
            t_2d = time.perf_counter()
            marker_array = None
            if markers:
                marker_array = detections_to_marker_array(in_frame, header, lifetime_s=s.marker_lifetime)
            t_markers = time.perf_counter()
            # The boxes were moved into the optical frame: there P's own offset is zero.
            camera = np.column_stack([P[:, :3], np.zeros(3)]) if np.any(offset) else P
            tracks = self._track(in_frame, header, s, track_markers, ego, bgr, camera)
        except Exception as exc:  # noqa: BLE001 -- e.g. a non-finite box from an untrained model
            return self._skip(SkipReason.DETECTOR_ERROR, f"cannot build messages: {type(exc).__name__}: {exc}")
        t3 = time.perf_counter()
        return d3, d2, marker_array, tracks, {"messages_3d": (t_3d - t0) * 1e3, "messages_2d": (t_2d - t_3d) * 1e3,
                                              "markers": (t_markers - t_2d) * 1e3, "tracking": (t3 - t_markers) * 1e3}

    def _track(self, detections: List[Detection], header, s: NodeSettings, track_markers: bool, ego: EgoPose,
               bgr: np.ndarray, camera: np.ndarray):
        """The tracks after this frame's boxes (in the image's optical frame): the Detection3DArray, the
        Track list, the TrackedObject3DArray and (``track_markers``) their MarkerArray; all None with
        tracking off. With odometry (on_odometry) the tracker gets the camera's pose at the image's stamp; with
        track_flow, the image and the camera matrix of the boxes (the flow of the cars' boxes between frames)."""
        if not s.tracking:
            self._tracker = None
            return None, None, None, None
        wanted = {"trail_length": s.track_trail_length,
                  "reported_position_variance_scale": s.track_position_variance_scale,
                  "reported_velocity_variance_scale": s.track_velocity_variance_scale,
                  "flow_classes": TrackerConfig.flow_classes if s.track_flow else ()}
        # Compared field by field: a TrackerConfig built every frame only to compare it would cost more.
        if self._tracker is None or any(getattr(self._tracker.config, k) != v for k, v in wanted.items()):
            self._tracker = Tracker(TrackerConfig(**wanted))
        restarted = self._follow_odometry(ego, s)
        tracks = self._tracker.update(detections, stamp_to_seconds(header.stamp), ego_pose=ego.pose,
                                      image=bgr if s.track_flow else None, camera_matrix=camera,
                                      image_size=(bgr.shape[1], bgr.shape[0]))
        step = self._tracker.stats
        self.stats.tracking(len(tracks), step.born, step.deleted, step.mean_association_cost, step.reset or restarted,
                            step.flow_updates, step.flow_tried)
        marker_array = tracks_to_marker_array(tracks, header, lifetime_s=s.marker_lifetime) if track_markers else None
        return (tracks_to_detection3d_array(tracks, header), tracks,
                tracks_to_tracked_objects(tracks, header, velocity_over_ground=ego.pose is not None), marker_array)

    def _follow_odometry(self, pose: EgoPose, s: NodeSettings) -> bool:
        """Report this frame's ego pose and restart the tracks when the odometry's world changed
        (EgoMotion.epoch: another frame, a looped bag); whether they were restarted."""
        with self._lock:
            ego = self._ego
        restarted = ego is not None and ego.epoch != self._ego_epoch
        if restarted:
            self._tracker.reset()
            self._ego_epoch = ego.epoch
        self.stats.ego_motion(*describe_ego(pose, ego is not None, s.odom_topic), pose.gap_s)
        return restarted

    @staticmethod
    def _mismatch(width: int, height: int, size: Tuple[int, int]) -> str:
        return (f"image is {int(width)}x{int(height)} but the CameraInfo describes {size[0]}x{size[1]} "
                f"(after ROI/binning); is the image remapped to the right camera?")
