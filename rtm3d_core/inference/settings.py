"""The pipeline's settings: every parameter of the node, its default and its choices, in one table.

The node declares its ROS parameters from :data:`SETTINGS` (rtm3d_ros.params adds only the ROS
types and descriptors), ``rtm3d-replay`` and ``rtm3d-detect`` read the same names from the same
parameters file (:func:`read_params_file`: the YAML ``ros2 run ... --ros-args --params-file`` takes),
and :class:`PipelineSettings` is all of them as one value. :func:`rtm3d_core.inference.pipeline.build_detector`
turns that value plus a model file into a Detector, the same way for every entry point, so a bag
replayed with a vehicle's parameters gives what the node gave.

Thresholds have one rule everywhere: a negative value (the default) means the checkpoint's own
(its ``DecodeConfig``: the paper's 0.4 / 0.1 for the shipped models), anything in [0, 1] overrides it.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Dict, Iterable, Mapping, Optional, Sequence, Tuple, Union

from rtm3d_core.core.camera_normalization import MODES_HELP, CameraNormalization
from rtm3d_core.core.config import RUNTIME_BACKENDS
from rtm3d_core.inference.far_field import FarFieldConfig
from rtm3d_core.inference.far_field_schedule import POLICIES as SCHEDULE_POLICIES
from rtm3d_core.inference.far_field_schedule import FarFieldSchedule
from rtm3d_core.tracking.config import TrackerConfig
from rtm3d_core.core.precision import PRECISIONS

__all__ = [
    "DEFAULT_MAX_INPUT_SIZE",
    "DEVICE_PATTERN",
    "PRECISION_NAMES",
    "Setting",
    "SETTINGS",
    "PipelineSettings",
    "ParamsFileError",
    "read_params_file",
    "validate",
]

#: The largest network input focal normalisation may make (the paper's 1280x384): a camera with a
#: wider view is centre-cropped, one with a longer focal length gets a smaller input.
DEFAULT_MAX_INPUT_SIZE: Tuple[int, int] = (1280, 384)
#: 'cpu', 'cuda' or 'cuda:N'; rtm3d_core.deploy.checkpoint.resolve_device checks that the GPU exists.
DEVICE_PATTERN = re.compile(r"^(cpu|cuda(:\d+)?)$")
#: A ROS 2 topic name, relative or absolute (rcl checks the rest when it subscribes).
TOPIC_PATTERN = re.compile(r"^[~/]?[A-Za-z_][A-Za-z0-9_/]*$")
PRECISION_NAMES: Tuple[str, ...] = PRECISIONS
MAX_DETECTIONS_LIMIT = 1000  # more boxes than this per frame is a configuration mistake
MAX_MARKER_LIFETIME = 3600.0  # seconds; a ROS FloatingPointRange needs a finite upper end
USE_CHECKPOINT = -1.0  # a threshold of "the checkpoint's own"
#: REP 103's forward-looking camera at the odometry child frame's origin: [x, y, z, roll, pitch, yaw] of its
#: optical frame (z forward, x right, y down against x forward, y left, z up).
DEFAULT_CAMERA_MOUNT = [0.0, 0.0, 0.0, -math.pi / 2, 0.0, -math.pi / 2]
MAX_TRAIL_LENGTH = 1000


@dataclass(frozen=True)
class Setting:
    """One parameter: ``kind`` is one of bool, int, float, str, int_array, float_array, str_array."""

    name: str
    default: Any
    kind: str
    description: str
    dynamic: bool = False  # may change while the node runs (ros2 param set)
    float_range: Optional[Tuple[float, float]] = None
    int_range: Optional[Tuple[int, int]] = None
    choices: Tuple[str, ...] = ()
    constraints: str = ""  # said in words, for what a range or a choice list cannot say
    node_only: bool = False  # a property of the ROS node (topics, drawing), not of the boxes

    @property
    def constraint_text(self) -> str:
        if self.choices:
            return " | ".join(self.choices)
        return self.constraints


_FAR = FarFieldConfig()
_TRACKER = TrackerConfig()
_SCHEDULE = FarFieldSchedule()
_THRESHOLD = ("; -1 (default) = the checkpoint's own (the paper's {paper} for the shipped models); "
              "a value in [0, 1] overrides it")

SETTINGS: Tuple[Setting, ...] = (
    Setting("checkpoint", "", "str",
            "RTM3D model file: a .pt checkpoint (rtm3d_core.deploy.checkpoint format), an .onnx export "
            "(rtm3d-export) or a .pth of the authors' KITTI-trained KM3D release as downloaded "
            "(rtm3d_core.deploy.km3d). Empty = the installed demo model models/rtm3d_demo.pt (synthetic "
            "scenes only); without one it must be given."),
    Setting("backend", "auto", "str",
            "Network runtime: auto = an .onnx file runs on onnxruntime; a .pt runs on whichever of torch and "
            "onnxruntime is faster for this model on this machine (timed at warm-up when onnxruntime is "
            "installed); onnxruntime runs fp32 on the best execution provider installed (TensorRT, CUDA, "
            "else CPU) and exports a .pt in memory first.", choices=tuple(RUNTIME_BACKENDS)),
    Setting("device", "cpu", "str", "torch device the network runs on.", constraints="'cpu', 'cuda' or 'cuda:N'"),
    Setting("precision", "auto", "str",
            "Network precision: auto = bf16 + channels_last on a CPU with AMX/AVX512-BF16 (about 3-4x "
            "faster than fp32) or the GPU's AMP dtype, else fp32; decoding and the solver stay fp32.",
            choices=PRECISION_NAMES, constraints="fp16 on CUDA only"),
    Setting("camera_height", 0.0, "float",
            "Camera height above the road in metres, for the solver's ground-plane prior: 0 = the "
            "checkpoint's (measured from its training labels; KITTI 1.65), > 0 = this rig's, < 0 = no "
            "ground prior (e.g. a camera that is not on a vehicle).", float_range=(-1.0, 100.0)),
    Setting("ground_per_image", True, "bool",
            "Estimate each image's ground height from its own objects around camera_height (the "
            "camera moves by centimetres with suspension and load, a 2-3 % error in every distance "
            "otherwise); false = the fixed plane at camera_height. Needs a checkpoint calibrated "
            "with the ground spreads (rtm3d-calibrate)."),
    Setting("far_field_zoom", _FAR.zoom, "float",
            "A second network pass on the centre of the view at this many times the resolution, for "
            "the objects beyond far_field_depth (their depth error halves; the network's time per frame "
            "nearly doubles when far objects are in view); 0 = one pass.", float_range=(0.0, 4.0)),
    Setting("far_field_depth", _FAR.min_depth, "float",
            "Objects beyond this camera depth (m) come from the far-field pass.", float_range=(0.0, 200.0)),
    Setting("far_field_schedule", _SCHEDULE.policy, "str",
            "Which frames get the far-field pass (rtm3d_core.inference.far_field_schedule): every = each frame "
            "with a far candidate in view; every_k = only every far_field_every-th frame, the others one pass "
            "(k = 2: the network's time 1.5x one pass instead of 2x, Car AP_BEV 2-3 points lower on unseen "
            "drives); tracks = when a confirmed track is predicted in the far-field view beyond "
            "far_field_depth, every far_field_every-th frame at least and when the first pass finds a far "
            "candidate (needs tracking; on the drives measured it ran on every frame, as every).",
            choices=SCHEDULE_POLICIES),
    Setting("far_field_every", _SCHEDULE.every, "int",
            "The k of far_field_schedule every_k and tracks.", int_range=(1, 100)),
    Setting("ground_filter", False, "bool",
            "Filter the ground plane over frames (rtm3d_core.solver.ground_filter: a Kalman filter of the "
            "camera's height and pitch against the road, fed by each image's estimate, moved with the ego "
            "motion when odom_topic gives it, reset when the stamps jump): each image's estimate starts from "
            "the frames before instead of camera_height. Needs ground_per_image. Off by default: without "
            "odometry it gains under 1 point of Car AP_BEV on unseen drives; with exact ego poses 6 points "
            "(benchmarks/temporal.py); odometry whose pitch drifts 0.05 degrees a frame makes it worse."),
    Setting("camera_normalization", CameraNormalization.FOCAL.value, "str", MODES_HELP + ".",
            choices=CameraNormalization.names()),
    Setting("max_input_size", list(DEFAULT_MAX_INPUT_SIZE), "int_array",
            "Largest network input [width, height] that focal normalisation may make (wider views "
            "are centre-cropped on the principal point); bounds the per-frame cost.",
            constraints="two integers, each at least 32"),
    Setting("score_threshold", USE_CHECKPOINT, "float",
            "Minimum centre-heatmap score of a detection" + _THRESHOLD.format(paper=0.4) + ".",
            dynamic=True, float_range=(-1.0, 1.0)),
    Setting("keypoint_threshold", USE_CHECKPOINT, "float",
            "Minimum keypoint-heatmap confidence for a keypoint to be used by the 3D solver"
            + _THRESHOLD.format(paper=0.1) + ".", dynamic=True, float_range=(-1.0, 1.0)),
    Setting("max_detections", 100, "int", "At most this many detections per frame (best first).",
            dynamic=True, int_range=(1, MAX_DETECTIONS_LIMIT)),
    Setting("classes", [], "str_array",
            "Publish only these class names (e.g. ['Car']); empty = all classes of the model.",
            dynamic=True, constraints="names of the checkpoint's classes"),
    Setting("suppress_bad_images", True, "bool",
            "A frame the image-quality monitor flags (too dark, low contrast, over-exposed, covered: "
            "rtm3d_core.inference.image_quality) gets an empty Detection3DArray instead of the network's guesses "
            "(black frames gave phantom cars); false = detect anyway. Flagged frames are reported in "
            "/diagnostics (WARN) either way.", dynamic=True),
    Setting("tracking", True, "bool",
            "Track the boxes over frames (rtm3d_core.tracking: a Kalman filter per object on the ground plane, "
            "each box weighted by its solver covariance, Mahalanobis association within a class, confirmed "
            "after 3 hits, dropped after 5 misses, reset when the stamps jump back or the camera changes) and "
            "publish the confirmed tracks on 'tracks' (Detection3D.id = the track id, stable across frames) and "
            "'tracked_objects' (with velocities); 'detections' stays per frame either way. On by default: on "
            "unseen drives the tracks beat the per-frame boxes in every class (README, Figures: Tracking); "
            "false saves a few ms a frame (the tracker 1.4 ms, each track array about 3 ms at 30 tracks).",
            dynamic=True, node_only=True),
    Setting("odom_topic", "", "str",
            "With tracking: nav_msgs/Odometry of the ego (e.g. /odom) to compensate its motion: the tracker "
            "gets the camera's pose at each image's stamp (interpolated between the two nearest messages, "
            "extrapolated at constant velocity up to 1 s past them), so tracked_objects' velocities are over "
            "ground (velocity_over_ground true); without odometry within 1 s of an image they are relative to the "
            "camera. Empty (default) = no odometry.", node_only=True),
    Setting("camera_mount", list(DEFAULT_CAMERA_MOUNT), "float_array",
            "[x, y, z, roll, pitch, yaw] (m, rad; roll, pitch, yaw about the fixed x, y, z axes, as URDF and "
            "tf2_echo write them) of the image's optical frame in the odometry's child_frame_id (e.g. base_link), "
            "to turn the odometry's pose into the camera's; unused when child_frame_id is the image's frame_id. "
            "A parameter because this package's pip ROS has no tf2_ros to look it up. Default: a camera at the "
            "child frame's origin looking forward (REP 103 optical frame: roll -pi/2, yaw -pi/2).",
            node_only=True, constraints="six finite numbers"),
    Setting("track_trail_length", 20, "int",
            "With tracking: each track's trail on track_markers is a line through its last this many filtered "
            "centres; 0 = no trails.", int_range=(0, MAX_TRAIL_LENGTH), node_only=True),
    Setting("track_position_variance_scale", _TRACKER.reported_position_variance_scale, "float",
            "With tracking: the x and z variances of a track's box on 'tracks' / 'tracked_objects' are the filter's "
            "times this (its rows and columns times the square root). The filter assumes white detection noise "
            "but a monocular model's depth errors persist over frames, so its own covariance is too sure; the "
            "default is measured for the shipped model (README, Tracking); benchmarks/tracking.py measures "
            "another's. 1 = the filter's own.", float_range=(0.01, 1000.0), node_only=True),
    Setting("track_velocity_variance_scale", _TRACKER.reported_velocity_variance_scale, "float",
            "With tracking: the velocity covariance on 'tracked_objects' is the filter's times this (as "
            "track_position_variance_scale). 1 = the filter's own.", float_range=(0.01, 1000.0), node_only=True),
    Setting("track_flow", True, "bool",
            "With tracking: cars matched in consecutive frames are also updated with how far their 3D box moved "
            "between the two images, fitted to the optical flow of its own pixels (rtm3d_core.tracking.box_flow): "
            "a measurement of the range rate that does not come from the network's depth, about 1.5 ms a car on "
            "this project's 2-core CPU (benchmarks/box_flow.py). false = the boxes alone.", node_only=True),
    Setting("exposure_normalization", True, "bool",
            "A frame whose brightness or contrast is outside the training images' range (half exposure, "
            "low sun, fog) is mapped back to their median brightness and contrast before the network runs "
            "(rtm3d_core.inference.exposure; needs a checkpoint with the training images' statistics); frames inside "
            "the range are untouched. false = the frame as it comes."),
    Setting("compressed", False, "bool",
            "Subscribe to <image>/compressed (sensor_msgs/CompressedImage) instead of <image>.", node_only=True),
    Setting("marker_lifetime", 0.0, "float",
            "Lifetime of the rviz markers in seconds; 0 = until the next frame replaces them.",
            dynamic=True, float_range=(0.0, MAX_MARKER_LIFETIME), node_only=True),
    Setting("publish_debug_image", True, "bool",
            "Publish debug_image (boxes drawn on the input); it is only drawn while the topic "
            "has subscribers.", dynamic=True, node_only=True),
    Setting("debug_keypoints", False, "bool",
            "Also draw each detection's 9 keypoints on debug_image (filled: used by the 3D solver; "
            "hollow: ignored; the larger one is the projected 3D centre).", dynamic=True, node_only=True),
)
SETTING_BY_NAME: Dict[str, Setting] = {s.name: s for s in SETTINGS}
#: ROS parameters a parameters file may carry that are rclpy's, not ours.
ROS_OWN_PARAMETERS = ("use_sim_time", "qos_overrides", "start_type_description_service", "autostart")


def default(name: str) -> Any:
    """The table's default (lists as tuples): the one place a default is written."""
    value = SETTING_BY_NAME[name].default
    return tuple(value) if isinstance(value, list) else value


def validate(name: str, value: Any, class_names: Sequence[str] = ()) -> Optional[str]:
    """None if ``value`` is acceptable for setting ``name``, else a one-line reason (names that are
    not ours -- use_sim_time, qos_overrides.* -- are None: rclpy handles them)."""
    spec = SETTING_BY_NAME.get(name)
    if spec is None:
        return None
    if spec.kind == "bool" and not isinstance(value, bool):
        return f"{name} must be true or false, got {value!r}"
    if spec.kind == "str" and not isinstance(value, str):
        return f"{name} must be a string, got {value!r}"
    if spec.float_range is not None:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            return f"{name} must be a finite number, got {value!r}"
        lo, hi = spec.float_range
        if spec.name.endswith("_threshold") and not (float(value) == USE_CHECKPOINT or 0.0 <= float(value) <= hi):
            return f"{name} must be in [0, 1], or -1 for the checkpoint's own, got {value!r}"
        if not lo <= float(value) <= hi:
            return f"{name} must be in [{lo:g}, {hi:g}], got {value!r}"
    if spec.int_range is not None:
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{name} must be an integer, got {value!r}"
        lo, hi = spec.int_range
        if not lo <= value <= hi:
            return f"{name} must be in [{lo}, {hi}], got {value!r}"
    if spec.choices and str(value) not in spec.choices:
        return f"{name} must be one of {', '.join(repr(c) for c in spec.choices)}, got {value!r}"
    return _validate_special(name, value, class_names)


def _validate_special(name: str, value: Any, class_names: Sequence[str]) -> Optional[str]:
    """What a range or a choice list cannot say: sizes, device syntax, class names."""
    if name == "max_input_size":
        values = list(value or [])
        if len(values) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 32 for v in values):
            return f"max_input_size must be two integers [width, height], each at least 32, got {value!r}"
    if name == "odom_topic" and value and (not TOPIC_PATTERN.match(str(value)) or "//" in str(value)
                                           or str(value).endswith("/")):
        return f"odom_topic must be empty or a ROS topic name (e.g. /odom), got {value!r}"
    if name == "camera_mount":
        values = list(value or [])
        if len(values) != 6 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                       for v in values):
            return f"camera_mount must be six finite numbers [x, y, z, roll, pitch, yaw], got {value!r}"
    if name == "device" and not DEVICE_PATTERN.match(str(value)):
        return f"device must be 'cpu', 'cuda' or 'cuda:N', got {value!r}"
    if name == "classes":
        values = list(value or [])
        if not all(isinstance(v, str) for v in values):
            return f"classes must be a list of strings, got {value!r}"
        unknown = [v for v in values if class_names and v not in class_names]
        if unknown:
            return f"unknown classes {unknown} (the model has {list(class_names)})"
    return None


@dataclass(frozen=True)
class PipelineSettings:
    """The node's parameters as one value (config/rtm3d.yaml's ``ros__parameters``)."""

    checkpoint: str = default("checkpoint")
    backend: str = default("backend")
    device: str = default("device")
    precision: str = default("precision")
    camera_height: float = default("camera_height")
    ground_per_image: bool = default("ground_per_image")
    far_field_zoom: float = default("far_field_zoom")
    far_field_depth: float = default("far_field_depth")
    far_field_schedule: str = default("far_field_schedule")
    far_field_every: int = default("far_field_every")
    ground_filter: bool = default("ground_filter")
    camera_normalization: str = default("camera_normalization")
    max_input_size: Tuple[int, int] = default("max_input_size")
    score_threshold: float = default("score_threshold")
    keypoint_threshold: float = default("keypoint_threshold")
    max_detections: int = default("max_detections")
    classes: Tuple[str, ...] = default("classes")
    suppress_bad_images: bool = default("suppress_bad_images")
    exposure_normalization: bool = default("exposure_normalization")
    tracking: bool = default("tracking")
    odom_topic: str = default("odom_topic")
    camera_mount: Tuple[float, ...] = default("camera_mount")
    track_trail_length: int = default("track_trail_length")
    track_position_variance_scale: float = default("track_position_variance_scale")
    track_velocity_variance_scale: float = default("track_velocity_variance_scale")
    track_flow: bool = default("track_flow")
    compressed: bool = default("compressed")
    marker_lifetime: float = default("marker_lifetime")
    publish_debug_image: bool = default("publish_debug_image")
    debug_keypoints: bool = default("debug_keypoints")

    @classmethod
    def from_values(cls, values: Mapping[str, Any], class_names: Sequence[str] = ()) -> "PipelineSettings":
        """The defaults updated with ``values`` (names that are not settings are ignored); ValueError
        with the first reason if a value is not acceptable."""
        return cls().updated(values, class_names)

    def updated(self, values: Mapping[str, Any], class_names: Sequence[str] = ()) -> "PipelineSettings":
        known = {f.name for f in fields(self)}
        changes: Dict[str, Any] = {}
        for name, value in values.items():
            if name not in known:
                continue
            value = _coerce(SETTING_BY_NAME[name], value)
            reason = validate(name, value, class_names)
            if reason:
                raise ValueError(reason)
            changes[name] = tuple(value) if isinstance(value, list) else value
        return replace(self, **changes)

    def values(self) -> Dict[str, Any]:
        """name -> value, lists as lists (as a parameters file or rclpy holds them)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}

    @property
    def far_field(self) -> FarFieldConfig:
        return FarFieldConfig(zoom=float(self.far_field_zoom), min_depth=float(self.far_field_depth))

    @property
    def far_field_scheduling(self) -> FarFieldSchedule:
        """The FarFieldScheduler's policy (rtm3d_core.inference.far_field_schedule)."""
        return FarFieldSchedule(str(self.far_field_schedule), int(self.far_field_every))


def _coerce(spec: Setting, value: Any) -> Any:
    """What YAML or argparse hand over, as the table's kind: an int where a float is expected
    (``camera_height: 2``) is the float; a tuple is a list."""
    if spec.kind == "float" and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if spec.kind.endswith("_array") and not isinstance(value, (list, str)) and hasattr(value, "__iter__"):
        value = list(value)  # a tuple, or rclpy's array.array of a DOUBLE_ARRAY parameter
    if spec.kind == "float_array" and isinstance(value, list):
        return [float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value]
    return value


class ParamsFileError(ValueError):
    """A parameters file that cannot be used: ``str()`` is one line naming the file and the problem."""


def _node_matches(key: str, node_name: str) -> bool:
    """Whether a parameters-file key (``/**``, ``rtm3d``, ``/rtm3d``, ``/ns/rtm3d``, ``/**/rtm3d``)
    addresses a node called ``node_name`` (any namespace)."""
    key = key.strip()
    return key in ("/**", "**") or key.lstrip("/").split("/")[-1] == node_name


def read_params_file(path: Union[str, Path], node_names: Iterable[str] = ("rtm3d",)) -> Dict[str, Any]:
    """The parameters a ROS 2 parameters file gives a node called one of ``node_names``, merged in the
    file's order (a later section wins), as ``--ros-args --params-file`` applies them; ours only
    (rclpy's own -- use_sim_time, qos_overrides -- are left out), each validated.

    ParamsFileError (one line) for an unreadable file, no section for the node, or a bad value.
    """
    import yaml

    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ParamsFileError(f"{path}: cannot read parameters file: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0]
        raise ParamsFileError(f"{path}: not YAML: {first}") from None
    names = tuple(node_names)
    if not isinstance(doc, dict):
        raise ParamsFileError(f"{path}: a parameters file is a mapping of node names to ros__parameters")
    sections = [(key, section) for key, section in doc.items() if any(_node_matches(str(key), n) for n in names)]
    if not sections:
        raise ParamsFileError(f"{path}: no section for the node ({', '.join(names)} or /**)")
    merged: Dict[str, Any] = {}
    for key, section in sections:
        params = section.get("ros__parameters") if isinstance(section, dict) else None
        if not isinstance(params, dict):
            raise ParamsFileError(f"{path}: section {key!r} has no ros__parameters mapping")
        merged.update(params)
    unknown = sorted(k for k in merged if k not in SETTING_BY_NAME and k not in ROS_OWN_PARAMETERS)
    if unknown:
        raise ParamsFileError(f"{path}: unknown parameter(s) {', '.join(unknown)} "
                              f"(the node has {', '.join(s.name for s in SETTINGS)})")
    ours = {k: v for k, v in merged.items() if k in SETTING_BY_NAME}
    for name, value in ours.items():
        reason = validate(name, _coerce(SETTING_BY_NAME[name], value))
        if reason:
            raise ParamsFileError(f"{path}: {reason}")
    return ours


def settings_from_params_file(path: Optional[Union[str, Path]], overrides: Mapping[str, Any] = (),
                              node_names: Iterable[str] = ("rtm3d",)) -> PipelineSettings:
    """Defaults, then the parameters file (if any), then ``overrides`` (a command line's explicit
    options; None values are not overrides): the one order every entry point applies."""
    values: Dict[str, Any] = dict(read_params_file(path, node_names)) if path is not None else {}
    given = {k: v for k, v in dict(overrides).items() if v is not None}
    for name, value in given.items():  # a command line's own mistake names its option
        reason = validate(name, _coerce(SETTING_BY_NAME[name], value)) if name in SETTING_BY_NAME else None
        if reason:
            raise ParamsFileError(f"--{name.replace('_', '-')}: {reason}")
    values.update(given)
    try:
        return PipelineSettings.from_values(values)
    except ValueError as exc:
        raise ParamsFileError(str(exc) if path is None else f"{path}: {exc}") from None


def help_text(name: str) -> str:
    """The table's description plus its choices, for a command line's --help."""
    spec = SETTING_BY_NAME[name]
    extra = spec.constraint_text
    return f"{spec.description} ({extra})" if extra and extra not in spec.description else spec.description


def add_setting_options(parser: Any, names: Sequence[str]) -> None:
    """``--NAME`` options for these settings (help, choices and types from the table; default None:
    then the parameters file's value, else the table's default) and ``--params-file``."""
    import argparse

    parser.add_argument("--params-file", type=Path, default=None, metavar="YAML",
                        help="the node's ROS 2 parameters file (config/rtm3d.yaml; the sections for /** and "
                             "the node rtm3d): its values apply, the options below override them")
    for name in names:
        spec = SETTING_BY_NAME[name]
        shown = spec.default if spec.default not in ("", []) else "none"
        kw: Dict[str, Any] = {"dest": name, "default": None,
                              "help": (help_text(name) + f" (default {shown})").replace("%", "%%")}
        if spec.kind == "bool":
            kw["action"] = argparse.BooleanOptionalAction
        elif spec.kind == "int_array":
            kw.update(type=int, nargs=2, metavar=("W", "H"))
        elif spec.kind == "str_array":
            kw.update(nargs="+", metavar="NAME")
        elif spec.kind == "float_array":
            kw.update(type=float, nargs="+", metavar="X")
        else:
            kw.update(type={"float": float, "int": int, "str": str}[spec.kind])
            if spec.choices:
                kw["choices"] = list(spec.choices)
        parser.add_argument("--" + name.replace("_", "-"), **kw)


def settings_from_args(args: Any, names: Sequence[str], node_names: Iterable[str] = ("rtm3d",)) -> PipelineSettings:
    """The settings of a command line made by :func:`add_setting_options`: defaults, then
    ``--params-file``, then the options given. ParamsFileError (one line) on a bad file or value."""
    return settings_from_params_file(args.params_file, {n: getattr(args, n) for n in names}, node_names)
