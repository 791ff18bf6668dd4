"""The node's parameters in one table: defaults, ranges, descriptions, which may change at run time.

Kept apart from the node so that the FrameProcessor, the tests and ``config/rtm3d.yaml`` agree on
one set of names and defaults without importing rclpy.Node. Validation lives here too: the node's
``add_on_set_parameters_callback`` and the start-up path both call :func:`validate`, so a value that
is rejected at run time is also rejected on the command line, with the same reason.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from typing import Any, Dict, List, Optional, Sequence, Tuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from rtm3d_core.camera_normalization import MODES_HELP, CameraNormalization
from rtm3d_core.config import RUNTIME_BACKENDS

from .package_files import package_file

__all__ = [
    "ParamSpec",
    "PARAMS",
    "LIFECYCLE_PARAMS",
    "DYNAMIC",
    "DEMO_MODEL",
    "DEVICE_PATTERN",
    "NodeSettings",
    "default_checkpoint",
    "descriptor",
    "validate",
]

# 'cpu', 'cuda' or 'cuda:N'; rtm3d_core.checkpoint.resolve_device checks that the GPU exists.
DEVICE_PATTERN = re.compile(r"^(cpu|cuda(:\d+)?)$")

DEMO_MODEL = "rtm3d_demo.pt"


def default_checkpoint() -> str:
    """``<share>/models/rtm3d_demo.pt`` (installed) or ``<repo>/models/rtm3d_demo.pt`` (source tree)
    if that file exists, else "" (the checkpoint parameter must then be given)."""
    return package_file("models", DEMO_MODEL)


MAX_DETECTIONS_LIMIT = 1000  # more boxes than this per frame is a configuration mistake
MAX_MARKER_LIFETIME = 3600.0  # seconds; FloatingPointRange needs a finite upper end


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: Any
    type: int  # rcl_interfaces ParameterType
    description: str
    dynamic: bool
    float_range: Optional[Tuple[float, float]] = None
    int_range: Optional[Tuple[int, int]] = None
    constraints: str = ""


def _specs(default_checkpoint: str) -> List[ParamSpec]:
    T = ParameterType
    return [
        ParamSpec("checkpoint", default_checkpoint, T.PARAMETER_STRING,
                  "RTM3D model file: a .pt checkpoint (rtm3d_core.checkpoint format), an .onnx export "
                  "(rtm3d-export) or a .pth of the authors' KITTI-trained KM3D release as downloaded "
                  "(rtm3d_core.km3d). Empty = the installed demo model models/rtm3d_demo.pt (synthetic "
                  "scenes only); without one it must be given.", dynamic=False),
        ParamSpec("backend", "auto", T.PARAMETER_STRING,
                  "Network runtime: auto = by the checkpoint's extension (.onnx -> onnxruntime, else torch); "
                  "onnxruntime runs fp32 on the best execution provider installed (TensorRT, CUDA, else CPU) "
                  "and exports a .pt in memory first.", dynamic=False,
                  constraints="'auto', 'torch' or 'onnxruntime'"),
        ParamSpec("device", "cpu", T.PARAMETER_STRING, "torch device the network runs on.",
                  dynamic=False, constraints="'cpu', 'cuda' or 'cuda:N'"),
        ParamSpec("precision", "auto", T.PARAMETER_STRING,
                  "Network precision: auto = bf16 + channels_last on a CPU with AMX/AVX512-BF16 (about 3-4x "
                  "faster than fp32) or the GPU's AMP dtype, else fp32; decoding and the solver stay fp32.",
                  dynamic=False, constraints="'auto', 'fp32', 'bf16' or 'fp16' (CUDA only)"),
        ParamSpec("camera_height", 0.0, T.PARAMETER_DOUBLE,
                  "Camera height above the road in metres, for the solver's ground-plane prior: 0 = the "
                  "checkpoint's (measured from its training labels; KITTI 1.65), > 0 = this rig's, < 0 = no "
                  "ground prior (e.g. a camera that is not on a vehicle).", dynamic=False,
                  float_range=(-1.0, 100.0)),
        ParamSpec("ground_per_image", True, T.PARAMETER_BOOL,
                  "Estimate each image's ground height from its own objects around camera_height (the "
                  "camera moves by centimetres with suspension and load, a 2-3 % error in every distance "
                  "otherwise); false = the fixed plane at camera_height. Needs a checkpoint calibrated "
                  "with the ground spreads (rtm3d-calibrate).", dynamic=False),
        ParamSpec("far_field_zoom", 2.0, T.PARAMETER_DOUBLE,
                  "A second network pass on the centre of the view at this many times the resolution, for "
                  "the objects beyond far_field_depth (their depth error halves; the network's time per frame "
                  "nearly doubles when far objects are in view); 0 = one pass.", dynamic=False,
                  float_range=(0.0, 4.0)),
        ParamSpec("far_field_depth", 25.0, T.PARAMETER_DOUBLE,
                  "Objects beyond this camera depth (m) come from the far-field pass.", dynamic=False,
                  float_range=(0.0, 200.0)),
        ParamSpec("camera_normalization", "focal", T.PARAMETER_STRING, MODES_HELP + ".", dynamic=False,
                  constraints=" | ".join(CameraNormalization.names())),
        ParamSpec("max_input_size", [1280, 384], T.PARAMETER_INTEGER_ARRAY,
                  "Largest network input [width, height] that focal normalisation may make (wider views "
                  "are centre-cropped on the principal point); bounds the per-frame cost.", dynamic=False,
                  constraints="two integers, each at least 32"),
        ParamSpec("score_threshold", 0.4, T.PARAMETER_DOUBLE,
                  "Minimum centre-heatmap score of a detection.", dynamic=True, float_range=(0.0, 1.0)),
        ParamSpec("keypoint_threshold", 0.1, T.PARAMETER_DOUBLE,
                  "Minimum keypoint-heatmap confidence for a keypoint to be used by the 3D solver.",
                  dynamic=True, float_range=(0.0, 1.0)),
        ParamSpec("max_detections", 100, T.PARAMETER_INTEGER,
                  "At most this many detections per frame (best first).", dynamic=True,
                  int_range=(1, MAX_DETECTIONS_LIMIT)),
        ParamSpec("classes", [], T.PARAMETER_STRING_ARRAY,
                  "Publish only these class names (e.g. ['Car']); empty = all classes of the model.",
                  dynamic=True, constraints="names of the checkpoint's classes"),
        ParamSpec("compressed", False, T.PARAMETER_BOOL,
                  "Subscribe to <image>/compressed (sensor_msgs/CompressedImage) instead of <image>.",
                  dynamic=False),
        ParamSpec("marker_lifetime", 0.0, T.PARAMETER_DOUBLE,
                  "Lifetime of the rviz markers in seconds; 0 = until the next frame replaces them.",
                  dynamic=True, float_range=(0.0, MAX_MARKER_LIFETIME)),
        ParamSpec("publish_debug_image", True, T.PARAMETER_BOOL,
                  "Publish debug_image (boxes drawn on the input); it is only drawn while the topic "
                  "has subscribers.", dynamic=True),
        ParamSpec("debug_keypoints", False, T.PARAMETER_BOOL,
                  "Also draw each detection's 9 keypoints on debug_image (filled: used by the 3D solver; "
                  "hollow: ignored; the larger one is the projected 3D centre).", dynamic=True),
        ParamSpec("suppress_bad_images", True, T.PARAMETER_BOOL,
                  "A frame the image-quality monitor flags (too dark, low contrast, over-exposed, covered: "
                  "rtm3d_core.image_quality) gets an empty Detection3DArray instead of the network's guesses "
                  "(black frames gave phantom cars); false = detect anyway. Flagged frames are reported in "
                  "/diagnostics (WARN) either way.", dynamic=True),
    ]


def params(default_checkpoint: str = "") -> List[ParamSpec]:
    """The parameter table, with the checkpoint default filled in by the caller."""
    return _specs(default_checkpoint)


PARAMS: List[ParamSpec] = _specs("")
# rtm3d_lifecycle_node's own, besides PARAMS.
LIFECYCLE_PARAMS: List[ParamSpec] = [
    ParamSpec("autostart", False, ParameterType.PARAMETER_BOOL,
              "rtm3d_lifecycle_node: configure and activate by itself at start (false = wait for a lifecycle "
              "manager's ChangeState calls).", dynamic=False),
]
DYNAMIC = frozenset(p.name for p in PARAMS if p.dynamic)


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The rcl_interfaces descriptor rclpy enforces (type, range, read-only) for one parameter."""
    d = ParameterDescriptor(name=spec.name, type=spec.type, description=spec.description,
                            read_only=not spec.dynamic, additional_constraints=spec.constraints)
    if spec.float_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.float_range[0]),
                                                     to_value=float(spec.float_range[1]), step=0.0)]
    if spec.int_range is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.int_range[0]), to_value=int(spec.int_range[1]),
                                        step=1)]
    return d


_SPEC_BY_NAME = {p.name: p for p in PARAMS}


def _default(name: str) -> Any:
    """The parameter table's default: the one place a default is written."""
    value = _SPEC_BY_NAME[name].default
    return tuple(value) if isinstance(value, list) else value


@dataclass(frozen=True)
class NodeSettings:
    """The run-time settings the FrameProcessor applies per frame (the dynamic parameters), an
    immutable value: a frame reads one snapshot; an update makes a new one."""

    score_threshold: float = _default("score_threshold")
    keypoint_threshold: float = _default("keypoint_threshold")
    max_detections: int = _default("max_detections")
    classes: Tuple[str, ...] = _default("classes")
    marker_lifetime: float = _default("marker_lifetime")
    publish_debug_image: bool = _default("publish_debug_image")
    debug_keypoints: bool = _default("debug_keypoints")
    suppress_bad_images: bool = _default("suppress_bad_images")

    def updated(self, values: Dict[str, Any]) -> "NodeSettings":
        """A copy with ``values`` (names that are not settings are ignored)."""
        known = {k: (tuple(v) if k == "classes" else v) for k, v in values.items() if k in self.__dataclass_fields__}
        return replace(self, **known)




def validate(name: str, value: Any, class_names: Sequence[str] = ()) -> Optional[str]:
    """None if ``value`` is acceptable for parameter ``name``, else a one-line reason.

    rclpy already enforces descriptor ranges and types; this repeats them (so the FrameProcessor and
    tests get the same answer without rclpy) and adds what a descriptor cannot say: finite floats,
    device syntax and known class names.
    """
    spec = _SPEC_BY_NAME.get(name)
    if spec is None:
        return None  # not ours (use_sim_time, qos_overrides.*): rclpy handles it
    if spec.float_range is not None:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            return f"{name} must be a finite number, got {value!r}"
        lo, hi = spec.float_range
        if not lo <= float(value) <= hi:
            return f"{name} must be in [{lo:g}, {hi:g}], got {value!r}"
    if spec.int_range is not None:
        if isinstance(value, bool) or not isinstance(value, int):
            return f"{name} must be an integer, got {value!r}"
        lo, hi = spec.int_range
        if not lo <= value <= hi:
            return f"{name} must be in [{lo}, {hi}], got {value!r}"
    if name == "precision" and str(value) not in ("auto", "fp32", "bf16", "fp16"):
        return f"precision must be 'auto', 'fp32', 'bf16' or 'fp16', got {value!r}"
    if name == "camera_normalization":
        try:
            CameraNormalization.parse(str(value))
        except ValueError as exc:
            return str(exc)
    if name == "max_input_size":
        values = list(value or [])
        if len(values) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 32 for v in values):
            return f"max_input_size must be two integers [width, height], each at least 32, got {value!r}"
    if name == "backend" and str(value) not in RUNTIME_BACKENDS:
        return f"backend must be 'auto', 'torch' or 'onnxruntime', got {value!r}"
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
