"""The node's ROS parameters: rtm3d_core.inference.settings' table with ROS types, ranges and descriptors.

Every name, default, range and choice list is written once, in :data:`rtm3d_core.inference.settings.SETTINGS`;
this module only says how rclpy sees them. The FrameProcessor, the tests, ``config/rtm3d.yaml`` and
``rtm3d-replay --params-file`` agree on one set of names and defaults without importing rclpy.Node.
Validation is the core's too: the node's ``add_on_set_parameters_callback`` and the start-up path both
call :func:`validate`, so a value rejected at run time is also rejected on the command line or in a
parameters file, with the same reason.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, List, Optional, Tuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from rtm3d_core.inference.settings import SETTINGS, PipelineSettings, Setting, validate

from .package_files import package_file

__all__ = [
    "ParamSpec",
    "PARAMS",
    "LIFECYCLE_PARAMS",
    "DEMO_MODEL",
    "NODE_NAME",
    "NodeSettings",
    "default_checkpoint",
    "descriptor",
    "params",
    "validate",
]

DEMO_MODEL = "rtm3d_demo.pt"
NODE_NAME = "rtm3d"  # both nodes' default name: the section of a parameters file they read


def default_checkpoint() -> str:
    """``<share>/models/rtm3d_demo.pt`` (installed) or ``<repo>/models/rtm3d_demo.pt`` (source tree)
    if that file exists, else "" (the checkpoint parameter must then be given)."""
    return package_file("models", DEMO_MODEL)


_ROS_TYPES = {
    "bool": ParameterType.PARAMETER_BOOL,
    "int": ParameterType.PARAMETER_INTEGER,
    "float": ParameterType.PARAMETER_DOUBLE,
    "str": ParameterType.PARAMETER_STRING,
    "int_array": ParameterType.PARAMETER_INTEGER_ARRAY,
    "float_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
    "str_array": ParameterType.PARAMETER_STRING_ARRAY,
}


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: a :class:`rtm3d_core.inference.settings.Setting` with its rcl_interfaces type."""

    name: str
    default: Any
    type: int  # rcl_interfaces ParameterType
    description: str
    dynamic: bool
    float_range: Optional[Tuple[float, float]] = None
    int_range: Optional[Tuple[int, int]] = None
    constraints: str = ""

    @classmethod
    def of(cls, setting: Setting) -> "ParamSpec":
        return cls(setting.name, setting.default, _ROS_TYPES[setting.kind], setting.description, setting.dynamic,
                   setting.float_range, setting.int_range, setting.constraint_text)


def params(default_checkpoint: str = "") -> List[ParamSpec]:
    """The parameter table, with the checkpoint default filled in by the caller."""
    specs = [ParamSpec.of(s) for s in SETTINGS]
    return [replace(p, default=default_checkpoint) if p.name == "checkpoint" else p for p in specs]


PARAMS: List[ParamSpec] = params("")
# rtm3d_lifecycle_node's own, besides PARAMS.
LIFECYCLE_PARAMS: List[ParamSpec] = [
    ParamSpec("autostart", False, ParameterType.PARAMETER_BOOL,
              "rtm3d_lifecycle_node: configure and activate by itself at start (false = wait for a lifecycle "
              "manager's ChangeState calls).", dynamic=False),
]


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


#: The FrameProcessor's per-frame snapshot: the whole settings value (rtm3d_core.inference.settings); only the
#: dynamic parameters change while the node runs, each update making a new value.
NodeSettings = PipelineSettings
