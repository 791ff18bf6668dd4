"""``rtm3d-replay``: run the detector over a recorded camera bag, offline, and record what it finds.

The per-frame work is the node's own :class:`rtm3d_ros.frame_processor.FrameProcessor` (CameraInfo
cache, image checks, detector, msg_adapters messages), so a replayed bag holds exactly what the
live node would have published for the same input. Only the plumbing differs: messages come from a
rosbag2 bag in log-time order instead of DDS, and go to another bag.

Pairing: each image uses the latest usable CameraInfo whose log time is not after the image's
(messages with equal log times count as simultaneous, whichever the storage returns first, since
rtm3d-make-bag and many drivers stamp both alike).

Outputs, next to the image topic's namespace ``NS`` (``/camera/image_raw`` -> ``/camera``;
``.../compressed`` is stripped first), written at the image's log time with the image's header:

* ``NS/detections``     vision_msgs/msg/Detection3DArray (empty array when nothing was found)
* ``NS/detections_2d``  vision_msgs/msg/Detection2DArray
* ``NS/markers``        visualization_msgs/msg/MarkerArray (rviz boxes + labels)
* ``NS/tracked_objects`` rtm3d_msgs/msg/TrackedObject3DArray: the same tracks with their velocities;
* ``NS/tracks``         vision_msgs/msg/Detection3DArray of the confirmed tracks, Detection3D.id = the
  track id (only with the node's setting ``tracking`` on, as the node publishes it)

With tracking on, ``tracking_results`` (``--tracking-results DIR``) also writes KITTI tracking result
files: DIR/SSSS.txt for the bag's drive (rtm3d-make-bag --sequence records SSSS and each image's frame
number; else 0000.txt and the image index), 18 columns per track and frame (rtm3d_core.kitti.tracking.
write_tracking_results) in the labels' camera-0 frame, as --kitti-out's files are; a track without a
2D box this frame gets its 3D box's projection.

Ego poses: with tracking on, the bag's odometry (nav_msgs/msg/Odometry: the node's ``odom_topic``
setting when given, else the bag's only Odometry topic, e.g. rtm3d-make-bag's ``/odom`` of a drive)
goes to the FrameProcessor in log-time order like the CameraInfo (FrameProcessor.on_odometry: the
camera's pose at each image's stamp, so the tracks' motion is over the ground); without one the
tracks are relative to the camera, as the node's are without odometry.

A frame that cannot be processed (image before any CameraInfo, undecodable image, size mismatch
with the CameraInfo, detector failure) gets no output message; it is listed with its reason in the
summary instead, so every input image is accounted for.
"""
from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from rtm3d_core.inference.pipeline import build_detector, synthetic_only_warning
from rtm3d_core.inference.settings import (SETTINGS, ParamsFileError, PipelineSettings, add_setting_options,
                                 settings_from_args)
from rtm3d_core.core.detection import Detection, detections_to_kitti
from rtm3d_core.cli.signals import deferred, exit_status, interrupt_name, terminate_as_interrupt

from .params import NODE_NAME
from .bags import (DEFAULT_QOS, KITTI_IDS_KEY, KITTI_SEQUENCE_FRAMES_KEY, KITTI_SEQUENCE_KEY, STORAGES, BagError,
                   BagMessage, BagTopic, BagWriter, bag_custom_data, bag_storage, deserialize, list_topics,
                   message_class, open_bag, read_messages, topics_of_type)

__all__ = [
    "CAMERA_INFO_TYPE", "IMAGE_TYPES", "OUTPUT_TOPICS", "ReplayError", "ReplaySummary", "SkippedFrame",
    "TrackingResults", "build_parser", "choose_topics", "detections_to_kitti", "labels_frame_box", "main",
    "output_namespace", "output_topics", "replay",
]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
#: role -> (topic name under the output namespace, message type)
OUTPUT_TOPICS: Dict[str, Tuple[str, str]] = {
    "detections_3d": ("detections", "vision_msgs/msg/Detection3DArray"),
    "detections_2d": ("detections_2d", "vision_msgs/msg/Detection2DArray"),
    "markers": ("markers", "visualization_msgs/msg/MarkerArray"),
    "tracks": ("tracks", "vision_msgs/msg/Detection3DArray"),  # only with tracking on
    "tracked_objects": ("tracked_objects", "rtm3d_msgs/msg/TrackedObject3DArray"),  # only with tracking on
}
TRACKING_ROLES = ("tracks", "tracked_objects")
# Reasons a frame can be skipped (the FrameProcessor's SkipReason values, plus our own for CDR).
UNDECODABLE = "bad_image"


class ReplayError(Exception):
    """A problem with the inputs of a replay (bag topics, checkpoint): one line for the user."""


@dataclass(frozen=True)
class SkippedFrame:
    index: int  # image index in bag order (0-based)
    log_time: int  # ns
    reason: str  # no_camera_info | bad_image | size_mismatch | detector_error
    detail: str


@dataclass
class ReplaySummary:
    input_bag: Path
    output_bag: Path
    storage: str
    image_topic: str
    camera_info_topic: str
    output_topics: Dict[str, str]
    frames: int = 0  # images read
    processed: int = 0  # images with output messages
    detections: int = 0
    skipped: List[SkippedFrame] = field(default_factory=list)
    camera_info_rejected: List[str] = field(default_factory=list)
    copied: Dict[str, int] = field(default_factory=dict)  # --copy-input: topic -> messages
    not_copied: Dict[str, str] = field(default_factory=dict)  # topic -> why
    kitti_names: str = ""  # "" (no --kitti-out), "index" or "kitti ids"
    track_boxes: int = 0  # tracked boxes written on NS/tracks (tracking on)
    track_ids: int = 0  # distinct track ids among them
    tracking_results: str = ""  # the KITTI tracking result file written ("" none)
    odometry_topic: str = ""  # the odometry given to the tracker ("" none)
    odometry_messages: int = 0
    odometry_rejected: List[str] = field(default_factory=list)
    seconds: float = 0.0
    interrupted: bool = False
    interrupted_by: str = ""  # SIGINT, SIGTERM or SIGHUP
    frame_ms: List[float] = field(default_factory=list)  # FrameProcessor time per processed frame

    @property
    def frames_per_second(self) -> float:
        """Processed frames per second of wall time (reading, detecting and writing)."""
        return self.processed / self.seconds if self.seconds > 0 else 0.0

    def skip_counts(self) -> Dict[str, int]:
        return dict(Counter(s.reason for s in self.skipped))

    def format(self, max_listed: int = 20) -> str:
        lines = [f"rtm3d-replay: {self.input_bag} -> {self.output_bag} ({self.storage})"
                 + (f"  [INTERRUPTED by {self.interrupted_by or 'SIGINT'}: output holds the frames so far]"
                    if self.interrupted else ""),
                 f"  input: {self.image_topic} with {self.camera_info_topic}: {self.frames} images"]
        ms = f", {float(np.median(self.frame_ms)):.1f} ms/frame median in the detector path" if self.frame_ms else ""
        lines.append(f"  processed {self.processed} frames, {self.detections} detections, "
                     f"{self.frames_per_second:.2f} frames/s over {self.seconds:.2f} s{ms}")
        if self.skipped:
            counts = ", ".join(f"{n} {reason}" for reason, n in sorted(self.skip_counts().items()))
            lines.append(f"  skipped {len(self.skipped)} frames (no output message): {counts}")
            for s in self.skipped[:max_listed]:
                lines.append(f"    frame {s.index} (log time {s.log_time / 1e9:.9f}): {s.reason}: {s.detail}")
            if len(self.skipped) > max_listed:
                lines.append(f"    ... and {len(self.skipped) - max_listed} more")
        for reason in self.camera_info_rejected[:max_listed]:
            lines.append(f"  {reason}")
        lines.append("  wrote " + ", ".join(self.output_topics.values())
                     + (f"; copied {sum(self.copied.values())} input messages on {len(self.copied)} topics"
                        if self.copied else ""))
        for topic, why in self.not_copied.items():
            lines.append(f"  not copied: {topic}: {why}")
        if self.kitti_names:
            lines.append(f"  KITTI files named by {self.kitti_names}")
        if "tracks" in self.output_topics:
            ego = (f"ego poses from {self.odometry_topic} ({self.odometry_messages} messages)" if self.odometry_topic
                   else "no odometry: motion relative to the camera")
            lines.append(f"  tracking: {self.track_boxes} tracked boxes of {self.track_ids} tracks on "
                         f"{self.output_topics['tracks']}, {ego}"
                         + (f"; KITTI tracking results {self.tracking_results}" if self.tracking_results else ""))
            lines += [f"  {reason}" for reason in self.odometry_rejected[:max_listed]]
        return "\n".join(lines)


# ------------------------------------------------------------------------------ topics
def output_namespace(image_topic: str) -> str:
    """``/camera/image_raw`` -> ``/camera``; ``/camera/image_raw/compressed`` -> ``/camera``; ``/image`` -> ``""``."""
    parts = [p for p in image_topic.split("/") if p]
    if parts and parts[-1] == "compressed":
        parts = parts[:-1]
    return "/" + "/".join(parts[:-1]) if len(parts) > 1 else ""


def output_topics(namespace: str, tracking: bool = False) -> Dict[str, str]:
    """role -> topic of the outputs under ``namespace``; ``tracks`` and ``tracked_objects`` only with
    ``tracking``."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return {role: f"{ns}/{name}" for role, (name, _) in OUTPUT_TOPICS.items()
            if tracking or role not in TRACKING_ROLES}


def _listing(topics: Sequence[BagTopic]) -> str:
    return ", ".join(t.describe() for t in topics) or "none"


def _pick_topic(bag: Path, topics: Dict[str, BagTopic], requested: Optional[str], types: Sequence[str],
                flag: str, what: str, not_a: str, missing: str, sibling: Optional[str] = None) -> BagTopic:
    """The topic of one of ``types`` to use: ``requested`` (checked), else the only candidate, else
    the one named ``sibling``; ReplayError listing the candidates when that leaves no single choice.
    ``what`` names the kind in messages, ``not_a`` what a wrong type is not, ``missing`` the lack."""
    candidates = topics_of_type(topics, types)
    if requested is not None:
        chosen = topics.get(requested)
        if chosen is None or chosen.msgtype not in types:
            why = "is not in the bag" if chosen is None else f"is {chosen.msgtype}, not {not_a}"
            raise ReplayError(f"{bag}: {flag} {requested} {why}; {what} topics: {_listing(candidates)}")
        return chosen
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise ReplayError(f"{bag}: {missing}; topics: {_listing(list(topics.values()))}")
    match = [t for t in candidates if sibling is not None and t.name == sibling]
    if not match:
        near = f" and none is {sibling}" if sibling is not None else ""
        raise ReplayError(f"{bag}: several {what} topics{near}, choose one with {flag}: {_listing(candidates)}")
    return match[0]


def choose_topics(bag: Path, topics: Dict[str, BagTopic], image_topic: Optional[str] = None,
                  camera_info_topic: Optional[str] = None) -> Tuple[BagTopic, BagTopic]:
    """The image and camera-info topics to use; ReplayError listing the candidates when unclear.

    A camera-info topic is found without help when the bag has one, or when one of several sits
    next to the image (``NS/camera_info``, as image_transport's camera subscribers pair them).
    """
    image = _pick_topic(bag, topics, image_topic, IMAGE_TYPES, "--image-topic", "image", "an image",
                        f"no image topic ({' or '.join(IMAGE_TYPES)}) in the bag")
    info = _pick_topic(bag, topics, camera_info_topic, [CAMERA_INFO_TYPE], "--camera-info-topic", "camera info",
                       CAMERA_INFO_TYPE,
                       f"no {CAMERA_INFO_TYPE} topic in the bag (the detector needs the camera's P)",
                       sibling=f"{output_namespace(image.name)}/camera_info")
    return image, info


# ------------------------------------------------------------------------------ exports
# KITTI rows and pictures are rtm3d_core's (shared with rtm3d-detect), so a replayed bag's
# predictions and renders match what rtm3d-detect writes for the same images.
def _kitti_ids(bag: Path, image: BagTopic) -> Optional[List[str]]:
    """rtm3d-make-bag's frame ids, when they describe this image topic's messages one to one."""
    ids = bag_custom_data(bag).get(KITTI_IDS_KEY, "").split()
    return ids if ids and len(ids) == image.count and all(i.isdigit() for i in ids) else None


def _sequence_frames(bag: Path, image: BagTopic) -> Tuple[str, Optional[List[int]]]:
    """(SSSS, each image's frame number) as rtm3d-make-bag --sequence recorded them; ("0000", None)
    (the image index then) for a bag without them or whose numbers do not match its images."""
    custom = bag_custom_data(bag)
    frames = custom.get(KITTI_SEQUENCE_FRAMES_KEY, "").split()
    numbers = [int(f) for f in frames] if len(frames) == image.count and all(f.isdigit() for f in frames) else None
    return custom.get(KITTI_SEQUENCE_KEY, "").strip() or "0000", numbers


def labels_frame_box(box: Detection, P: np.ndarray, image_size: Tuple[int, int]) -> Detection:
    """A track's box, which the FrameProcessor keeps in the image's optical frame, in the frame P projects
    from (the labels' camera 0, as --kitti-out writes), its alpha from there; its 2D box the matched
    detection's, else (coasting) the projection of the 3D box clipped to the image."""
    from msg_adapters import optical_frame_offset
    from rtm3d_core.core.geometry import projected_box2d, rotation_y_to_alpha

    box = box.translated(-optical_frame_offset(P))
    box2d = np.asarray(box.box2d, dtype=np.float64)
    if not np.isfinite(box2d).all():
        box2d = projected_box2d(P, box.location[None], np.asarray(box.dimensions)[None], [box.rotation_y],
                                image_size)[0]
    return dataclasses.replace(box, box2d=box2d, alpha=float(rotation_y_to_alpha(box.rotation_y, box.location)))


class TrackingResults:
    """A replay's KITTI tracking result rows, frame by frame, written to ``path`` at its end."""

    def __init__(self, path: Path, frame_numbers: Optional[List[int]]) -> None:
        self.path, self.frame_numbers = path, frame_numbers
        self.frames: List[Tuple[int, List[Tuple[int, Detection]]]] = []

    def add(self, index: int, tracks: Sequence[Any], P: np.ndarray, image_size: Tuple[int, int]) -> None:
        """The tracks (rtm3d_core.tracking.Track) after image ``index`` of the bag."""
        frame = self.frame_numbers[index] if self.frame_numbers else index
        self.frames.append((frame, [(int(t.id), labels_frame_box(t.box, P, image_size)) for t in tracks]))

    def write(self) -> int:
        from rtm3d_core.kitti.tracking import write_tracking_results

        return write_tracking_results(self.path, self.frames)


# ------------------------------------------------------------------------------ replay
#: The node's parameters that change what a replay writes (the others -- compressed, debug_image -- are
#: about the node's topics; a parameters file may still carry them).
REPLAY_SETTINGS = tuple(s.name for s in SETTINGS if s.name not in ("compressed", "publish_debug_image",
                                                                    "debug_keypoints"))


def _load_detector(settings: PipelineSettings):
    """rtm3d_core.inference.pipeline.build_detector, as the node builds it; ReplayError (one line) on a bad model."""
    from rtm3d_core.inference.backends import BackendError
    from rtm3d_core.deploy.checkpoint import CheckpointError
    from rtm3d_core.deploy.export import ExportError
    from rtm3d_core.core.precision import PrecisionError

    from .params import DEMO_MODEL, default_checkpoint

    checkpoint = settings.checkpoint or default_checkpoint()
    if not checkpoint:
        raise ReplayError(f"no checkpoint given and the demo model models/{DEMO_MODEL} is missing "
                          f"(pass --checkpoint FILE)")
    try:
        detector = build_detector(settings, checkpoint)
    except (CheckpointError, ExportError) as err:
        raise ReplayError(str(err)) from None
    except (PrecisionError, BackendError, ValueError) as err:  # e.g. a malformed device string
        raise ReplayError(f"{checkpoint}: {err}") from None
    warning = synthetic_only_warning(checkpoint, detector.data_domain)
    if warning:
        print(f"rtm3d-replay: warning: {warning}", file=sys.stderr)
    return detector


def _add_output_topics(writer: BagWriter, outputs: Dict[str, str], copied: Dict[str, BagTopic],
                       summary: ReplaySummary) -> None:
    """The detection topics, and the input topics to copy (a type neither the bag nor our typestore
    defines is listed in the summary instead)."""
    for role, topic in outputs.items():  # the node's order: tracks (with tracking) last
        writer.add_topic(topic, OUTPUT_TOPICS[role][1], qos=(DEFAULT_QOS,))
    for t in copied.values():
        try:
            writer.add_topic(t.name, t.msgtype, qos=t.qos or (DEFAULT_QOS,), msgdef=t.msgdef, digest=t.digest)
        except BagError as err:
            summary.not_copied[t.name] = err.problem


class _FrameSink:
    """The per-frame half of a replay: each image through the FrameProcessor, its messages into the
    output bag and its KITTI file / PNG / tracking rows beside it, the summary kept up to date."""

    def __init__(self, processor, image: BagTopic, writer: BagWriter, outputs: Dict[str, str],
                 summary: ReplaySummary, bar, kitti_dir: Optional[Path], render_dir: Optional[Path],
                 kitti_ids: Optional[List[str]], labels_dir: Optional[Path] = None,
                 tracking_results: Optional[TrackingResults] = None, odometry: Optional[BagTopic] = None) -> None:
        self.processor, self.image, self.writer, self.outputs = processor, image, writer, outputs
        self.summary, self.bar = summary, bar
        self.kitti_dir, self.render_dir, self.kitti_ids = kitti_dir, render_dir, kitti_ids
        self.labels_dir = labels_dir
        self.tracking_results = tracking_results
        self.odometry = odometry
        self.track_ids: set = set()
        self.image_cls = message_class(image.msgtype)

    def run(self, reader, info: BagTopic, copy_input: bool) -> None:
        """Every message of the bag in log order: camera infos update P between frames, images that
        share a log time are processed together after any camera info logged with them."""
        info_cls = message_class(CAMERA_INFO_TYPE)
        odometry = self.odometry.name if self.odometry is not None else None
        pending: List[BagMessage] = []
        wanted = [t for t in (self.image.name, info.name, odometry) if t]
        for msg in read_messages(reader, None if copy_input else wanted):
            if pending and msg.log_time > pending[0].log_time:
                self.frames(pending)
                pending = []
            if msg.topic == info.name:
                self.camera_info(msg, info_cls)
            elif msg.topic == odometry:
                self.odometry_message(msg)
            elif msg.topic == self.image.name:
                pending.append(msg)
            if copy_input and self.writer.has_topic(msg.topic):
                self.writer.write(msg.topic, msg.log_time, msg.data)
                self.summary.copied[msg.topic] = self.summary.copied.get(msg.topic, 0) + 1
        self.frames(pending)

    def odometry_message(self, msg: BagMessage) -> None:
        try:
            reason = self.processor.on_odometry(deserialize(msg.data, ODOMETRY_TYPE))
        except Exception as exc:  # noqa: BLE001 -- corrupt CDR
            reason = f"ignoring Odometry: cannot deserialize: {type(exc).__name__}: {exc}"
        self.summary.odometry_messages += 1
        if reason:
            self.summary.odometry_rejected.append(f"log time {msg.log_time / 1e9:.9f}: {reason}")

    def camera_info(self, msg: BagMessage, info_cls) -> None:
        try:
            reason = self.processor.on_camera_info(deserialize(msg.data, info_cls))
        except Exception as exc:  # noqa: BLE001 -- corrupt CDR
            reason = f"ignoring CameraInfo: cannot deserialize: {type(exc).__name__}: {exc}"
        if reason:
            self.summary.camera_info_rejected.append(f"log time {msg.log_time / 1e9:.9f}: {reason}")

    def frames(self, pending: List[BagMessage]) -> None:
        for msg in pending:
            self.frame(msg)

    def tracks(self, index: int, log_time: int, result) -> None:
        """The frame's tracks (both arrays) into the bag, their rows into the tracking results."""
        self.writer.write(self.outputs["tracks"], log_time, result.tracks)
        if result.tracked_objects is not None:
            self.writer.write(self.outputs["tracked_objects"], log_time, result.tracked_objects)
        self.summary.track_boxes += len(result.tracks.detections)
        self.track_ids.update(d.id for d in result.tracks.detections)
        self.summary.track_ids = len(self.track_ids)
        if self.tracking_results is not None and result.track_list is not None:
            self.tracking_results.add(index, result.track_list, self.processor.projection, self.processor.image_size)

    def frame(self, msg: BagMessage) -> None:
        from msg_adapters import image_to_bgr
        from rtm3d_core.kitti import write_label

        from .frame_processor import FrameResult, Skip

        summary = self.summary
        index = summary.frames
        summary.frames += 1
        self.bar.update(1)
        name = self.kitti_ids[index] if self.kitti_ids else f"{index:06d}"
        result = None
        try:
            image_msg = deserialize(msg.data, self.image_cls)
        except Exception as exc:  # noqa: BLE001 -- truncated/corrupt CDR: report, go on
            detail = f"cannot deserialize {self.image.msgtype}: {type(exc).__name__}: {exc}"
            summary.skipped.append(SkippedFrame(index, msg.log_time, UNDECODABLE, detail))
        else:
            result = self.processor.process(image_msg)
            if isinstance(result, Skip):
                summary.skipped.append(SkippedFrame(index, msg.log_time, result.reason.value, result.detail))
        # A frame's outputs are written whole or not at all: an interrupt here waits, so an
        # interrupted bag never holds a frame's detections without its markers.
        with deferred():
            if self.kitti_dir is not None:
                # Skipped frames get an empty file too: evaluation then counts their objects as
                # missed instead of silently dropping the frame.
                write_label(self.kitti_dir / f"{name}.txt",
                            detections_to_kitti(result.detections if isinstance(result, FrameResult) else []))
            if not isinstance(result, FrameResult):
                return
            for role in ("detections_3d", "detections_2d", "markers"):
                self.writer.write(self.outputs[role], msg.log_time, getattr(result, role))
            summary.processed += 1
            summary.detections += len(result.detections)
            summary.frame_ms.append(float(result.timings.get("total", 0.0)))
            if result.tracks is not None and "tracks" in self.outputs:
                self.tracks(index, msg.log_time, result)
        if self.render_dir is not None:
            import cv2

            from rtm3d_core.inference.visualize import render_detections, truth_boxes

            # Converting again costs a little, only with --render; P is the one the processor just
            # used (camera infos are applied between frames only).
            truth = truth_boxes(self.labels_dir / f"{name}.txt") if self.labels_dir is not None else None
            picture = render_detections(image_to_bgr(image_msg), self.processor.projection, result.detections, truth)
            cv2.imwrite(str(self.render_dir / f"{name}.png"), picture)


def replay(input_bag: Union[str, Path], output_bag: Union[str, Path], *, image_topic: Optional[str] = None,
           camera_info_topic: Optional[str] = None, settings: Optional[PipelineSettings] = None,
           detector: Any = None,
           kitti_out: Optional[Union[str, Path]] = None, render: Optional[Union[str, Path]] = None,
           copy_input: bool = False, storage: Optional[str] = None, namespace: Optional[str] = None,
           overwrite: bool = False, progress: bool = False,
           labels: Optional[Union[str, Path]] = None,
           tracking_results: Optional[Union[str, Path]] = None) -> ReplaySummary:
    """Run the detector over ``input_bag`` and write ``output_bag``; see the module docstring.

    ``labels``: a KITTI label_2 folder of the bag's frames (files named like the KITTI outputs); the
    ``render`` pictures then show the ground truth too. ``tracking_results``: a folder for the KITTI
    tracking result file of the bag's drive (needs ``settings.tracking``).

    ``settings``: the node's parameters (rtm3d_core.inference.settings.PipelineSettings, e.g. from its parameters
    file): the detector is built and each frame decoded from them exactly as the node does.
    ``detector`` (anything with rtm3d_core.inference.pipeline.DetectorInterface) replaces loading
    ``settings.checkpoint``, so tests and scripts can reuse one loaded model; ``settings`` still apply.
    Raises BagError / ReplayError (one line) for bad
    inputs; a KeyboardInterrupt stops the run cleanly (``interrupted`` in the summary) -- SIGTERM and
    SIGHUP too when the caller turns them into one (:func:`rtm3d_core.cli.signals.terminate_as_interrupt`,
    as :func:`main` does).
    """
    from .frame_processor import FrameProcessor

    input_bag, output_bag = Path(input_bag), Path(output_bag)
    storage = _check_output(input_bag, output_bag, storage, overwrite)
    settings = settings if settings is not None else PipelineSettings()
    kitti_dir, render_dir, labels_dir = _output_folders(kitti_out, render, labels)
    _check_tracking(settings, tracking_results)
    with open_bag(input_bag) as reader:
        topics = list_topics(reader)
        image, info = choose_topics(input_bag, topics, image_topic, camera_info_topic)
        outputs = output_topics(output_namespace(image.name) if namespace is None else namespace,
                                tracking=bool(settings.tracking))
        if copy_input and (clash := sorted(set(outputs.values()) & set(topics))):
            raise ReplayError(f"{input_bag}: output topics {', '.join(clash)} already exist in the input; "
                              f"--copy-input would mix them (choose --output-namespace)")
        if detector is None:
            detector = _load_detector(settings)
        else:
            detector.configure(settings)
        processor = FrameProcessor(detector, settings)
        kitti_ids = _kitti_ids(input_bag, image) if kitti_dir is not None or labels_dir is not None else None
        summary = ReplaySummary(input_bag, output_bag, storage, image.name, info.name, outputs,
                                kitti_names="" if kitti_dir is None else
                                ("KITTI frame ids from the bag (rtm3d-make-bag)" if kitti_ids else "image index"))
        results = _tracking_results(tracking_results, input_bag, image)
        odometry = _odometry_topic(input_bag, topics, settings) if settings.tracking else None
        summary.odometry_topic = odometry.name if odometry is not None else ""
        with BagWriter(output_bag, storage, overwrite=overwrite) as writer:
            _add_output_topics(writer, outputs, topics if copy_input else {}, summary)
            _run_frames(reader, info, copy_input, progress, summary, image.count,
                        lambda bar: _FrameSink(processor, image, writer, outputs, summary, bar, kitti_dir, render_dir,
                                               kitti_ids, labels_dir, results, odometry))
    if results is not None:  # also after an interrupt: the rows of the frames replayed
        results.write()
        summary.tracking_results = str(results.path)
    return summary


def _check_tracking(settings: PipelineSettings, tracking_results) -> None:
    if tracking_results is not None and not settings.tracking:
        raise ReplayError("--tracking-results needs the tracker, which --no-tracking (or tracking: false in the "
                          "parameters file) turned off")


def _odometry_topic(bag: Path, topics: Dict[str, BagTopic], settings: PipelineSettings) -> Optional[BagTopic]:
    """The odometry for the tracker: the ``odom_topic`` setting's (checked), else the bag's only one, else None."""
    requested = settings.odom_topic or None
    if requested is None and not topics_of_type(topics, [ODOMETRY_TYPE]):
        return None
    return _pick_topic(bag, topics, requested, [ODOMETRY_TYPE], "--odom-topic", "odometry", ODOMETRY_TYPE,
                       "no odometry")


def _tracking_results(folder: Optional[Union[str, Path]], bag: Path, image: BagTopic) -> Optional[TrackingResults]:
    """The result file DIR/SSSS.txt of the bag's drive (its folder created), None without a folder."""
    if folder is None:
        return None
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name, numbers = _sequence_frames(bag, image)
    return TrackingResults(folder / f"{name}.txt", numbers)


def _check_output(input_bag: Path, output_bag: Path, storage: Optional[str], overwrite: bool) -> str:
    """The output storage; ReplayError / BagError before any model is loaded (fail fast)."""
    storage = storage or bag_storage(input_bag)
    if storage not in STORAGES:
        raise ReplayError(f"unknown storage {storage!r} (choose {' or '.join(STORAGES)})")
    if output_bag.resolve() == input_bag.resolve():
        raise ReplayError(f"{output_bag}: the output bag cannot be the input bag")
    if output_bag.exists() and not overwrite:
        raise BagError(output_bag, "output bag exists already (pass --overwrite to replace it)")
    return storage


def _output_folders(kitti_out, render, labels) -> Tuple[Optional[Path], Optional[Path], Optional[Path]]:
    """(KITTI files, PNGs, ground-truth labels) folders, the first two created."""
    kitti_dir = Path(kitti_out) if kitti_out is not None else None
    render_dir = Path(render) if render is not None else None
    for folder in (kitti_dir, render_dir):
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
    labels_dir = Path(labels) if labels is not None else None
    if labels_dir is not None and not labels_dir.is_dir():
        raise ReplayError(f"{labels_dir}: --labels is not a folder")
    return kitti_dir, render_dir, labels_dir


def _run_frames(reader, info: BagTopic, copy_input: bool, progress: bool, summary: ReplaySummary, frames: int,
                make_sink) -> None:
    """Every frame through the sink ``make_sink(bar)``; an interrupt ends the run with a valid bag."""
    from tqdm import tqdm

    bar = tqdm(total=frames, desc="rtm3d-replay", unit="frame", file=sys.stderr, disable=not progress)
    t0 = time.perf_counter()
    try:
        make_sink(bar).run(reader, info, copy_input)
    except KeyboardInterrupt as exc:
        summary.interrupted = True
        summary.interrupted_by = interrupt_name(exc)
    finally:
        summary.seconds = time.perf_counter() - t0
        bar.close()


# ------------------------------------------------------------------------------ command line
_DESCRIPTION = """\
Run RTM3D over the images of a rosbag2 bag (sqlite3 or MCAP, as ros2 bag writes them) and write
a new bag with the detections, exactly as the rtm3d node would publish them:

  NS/detections     vision_msgs/msg/Detection3DArray   (empty array when nothing is found)
  NS/detections_2d  vision_msgs/msg/Detection2DArray
  NS/markers        visualization_msgs/msg/MarkerArray
  NS/tracks         vision_msgs/msg/Detection3DArray, the confirmed tracks (tracking is on unless
                    --no-tracking; Detection3D.id = the track id, stable across frames)
  NS/tracked_objects rtm3d_msgs/msg/TrackedObject3DArray, the same tracks with velocities

NS is the image topic's namespace (/camera/image_raw -> /camera). Each output has the image's
header and log time. The image topic (sensor_msgs/msg/Image or CompressedImage) and the
CameraInfo topic are found automatically when the bag has one of each; each image uses the latest
CameraInfo logged at or before it. Images that cannot be processed (before any CameraInfo,
undecodable, size differing from the CameraInfo) produce no output message and are listed with
their reason in the summary. With tracking, the bag's odometry (--odom-topic, else its only
nav_msgs/msg/Odometry topic, e.g. rtm3d-make-bag's /odom of a drive) gives the tracker the camera's
pose at each image, as the node's odom_topic does.
"""

_EPILOG = """\
--kitti-out writes one KITTI prediction file per image (also empty ones, and for skipped images),
named by the frame ids rtm3d-make-bag stored in the bag, else by image index (000000.txt, ...),
ready for rtm3d-eval. --render writes PNGs: boxes on the image plus a bird's-eye view.
--tracking-results DIR writes DIR/SSSS.txt, KITTI's tracking results format (frame,
track id, type, -1, -1, alpha, bbox, dimensions, location, rotation_y, score per tracked box),
frames numbered as rtm3d-make-bag --sequence recorded them.

exit status: 0 success, 1 unreadable bag / unclear topics / bad checkpoint (one line on stderr
naming the file), 2 bad command line, 128 + the signal number when stopped by SIGINT (130),
SIGTERM (143, e.g. from timeout) or SIGHUP (129): all three stop alike, the output bag is closed
and valid with every frame processed so far, and the KITTI files written so far are kept.

example:
  rtm3d-make-bag data/synth --out bags/synth
  rtm3d-replay bags/synth --out bags/synth_det --checkpoint models/rtm3d.pt --kitti-out pred/
  rtm3d-eval --gt data/synth/training/label_2 --pred pred/
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtm3d-replay", description=_DESCRIPTION, epilog=_EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("input", type=Path, metavar="IN_BAG", help="input bag folder (with metadata.yaml)")
    parser.add_argument("--out", required=True, type=Path, metavar="OUT_BAG", help="output bag folder to create")
    parser.add_argument("--image-topic", metavar="TOPIC", help="image topic (default: the bag's only one)")
    parser.add_argument("--camera-info-topic", metavar="TOPIC",
                        help="CameraInfo topic (default: the bag's only one, or NS/camera_info)")
    settings = parser.add_argument_group(
        "the node's parameters", "as the node takes them (rtm3d_core.inference.settings): --params-file, then these "
        "options")
    add_setting_options(settings, REPLAY_SETTINGS)
    parser.add_argument("--kitti-out", type=Path, metavar="DIR", help="also write KITTI prediction files here")
    parser.add_argument("--render", type=Path, metavar="DIR", help="also write pictures of the detections here")
    parser.add_argument("--tracking-results", type=Path, metavar="DIR",
                        help="with tracking (the default): also write the KITTI tracking result file of the bag's "
                             "drive here "
                             "(DIR/SSSS.txt, SSSS as rtm3d-make-bag --sequence recorded it, else 0000)")
    parser.add_argument("--labels", type=Path, metavar="DIR",
                        help="KITTI label_2 folder of the bag's frames: --render draws the ground truth too")
    parser.add_argument("--copy-input", action="store_true",
                        help="copy every input topic into the output bag too (one bag for rviz / Foxglove)")
    parser.add_argument("--storage", choices=STORAGES, help="output storage plugin (default: the input's)")
    parser.add_argument("--output-namespace", metavar="NS", help="namespace of the outputs (default: the image's)")
    parser.add_argument("--overwrite", action="store_true", help="replace OUT_BAG if it exists (a bag folder only)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (drawn only on a terminal)")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with terminate_as_interrupt():
            settings = settings_from_args(args, REPLAY_SETTINGS, (NODE_NAME,))
            summary = replay(args.input, args.out, image_topic=args.image_topic,
                             camera_info_topic=args.camera_info_topic, settings=settings,
                             kitti_out=args.kitti_out, render=args.render,
                             labels=args.labels, tracking_results=args.tracking_results,
                             copy_input=args.copy_input, storage=args.storage, namespace=args.output_namespace,
                             overwrite=args.overwrite, progress=not args.no_progress and sys.stderr.isatty())
    except (BagError, ReplayError, ParamsFileError) as err:
        print(f"rtm3d-replay: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:
        print(f"rtm3d-replay: error: {err.filename or ''}: {err.strerror or err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # outside the frame loop: while loading the model, or closing the bag
        print(f"rtm3d-replay: interrupted by {interrupt_name(exc)}", file=sys.stderr)
        return exit_status(exc)
    print(summary.format())
    if summary.interrupted:
        return 128 + int(signal.Signals[summary.interrupted_by or "SIGINT"])
    if summary.frames and not summary.processed:
        reasons = ", ".join(f"{n} {r}" for r, n in summary.skip_counts().items()) or "see above"
        print(f"rtm3d-replay: error: none of the {summary.frames} images could be processed ({reasons})",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
