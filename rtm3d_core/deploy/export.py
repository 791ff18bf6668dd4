"""ONNX export of an RTM3D checkpoint: the network only, self-describing.

    rtm3d-export CKPT OUT.onnx [--input-size W H] [--dynamic] [--opset N]

The graph has one input ``images`` [N, 3, H, W] float32 (RGB, normalised with ImageNet mean/std:
``(x / 255 - mean) / std``, exactly what ``Detector.preprocess`` feeds the torch model) and one
output per enabled head, named after it (``main_center``, ``vertex_heatmap``, ``vertex_coords``,
``center_offset``, ``vertex_offset``, ``dimensions``, ``orientation``, ``depth``; [N, C, H/4, W/4],
see rtm3d_core.model.rtm3d_net for their meaning). Fixed size by default (the checkpoint's input
size or ``--input-size``: TensorRT and most accelerators want static shapes); ``--dynamic`` makes
N, H and W symbolic (H and W must still be multiples of 32).

Everything else a Detector needs rides along in the model's ``metadata_props`` (JSON strings), so
the ``.onnx`` file alone is enough to run (``Detector.from_file("model.onnx")``):

    rtm3d_format       "rtm3d-onnx"
    rtm3d_version      ONNX_METADATA_VERSION
    rtm3d_config       RTM3DConfig.to_dict() (model.input_size = the exported size; solver = the calibration)
    rtm3d_class_names  list of str
    rtm3d_dim_stats    DimensionStats.to_dict()
    rtm3d_checkpoint   every other entry of the checkpoint dict (its ``extra`` without training state,
                       and any record a newer release adds, e.g. the training camera), JSON-converted
    rtm3d_dynamic      "true" / "false"

Exporter: torch's TorchScript-based exporter (``dynamo=False``): the network is plain convolutions,
ReLU, bilinear resizing and softmax, which it handles at every opset >= 11 with no custom ops, and it
needs only the ``onnx`` package (the dynamo exporter would also pull in onnxscript and onnx_ir).
"""
from __future__ import annotations

import io
import json
import math
import os
import warnings
from dataclasses import dataclass, replace
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import nn

from rtm3d_core.deploy.checkpoint import TRAINING_STATE_KEYS, load_checkpoint, read_checkpoint
from rtm3d_core.core.config import ConfigError, RTM3DConfig
from rtm3d_core.core.encoding import DimensionStats

ONNX_FORMAT = "rtm3d-onnx"
ONNX_METADATA_VERSION = 1
DEFAULT_OPSET = 17
INPUT_NAME = "images"
# Checkpoint entries the metadata stores under their own keys, or never (the weights are the graph).
_OWN_KEYS = ("config", "class_names", "dim_stats", "state_dict")
# A JSON value is kept when it is small: a stray tensor of weights must not bloat the metadata.
_MAX_ARRAY_ELEMENTS = 4096

PathLike = Union[str, "os.PathLike[str]"]


class ExportError(Exception):
    """A checkpoint cannot be exported or an ONNX file is not an RTM3D export; one line naming the file."""


@dataclass
class OnnxModelInfo:
    """What an exported file says about itself (``read_metadata``)."""

    config: RTM3DConfig
    dim_stats: DimensionStats
    checkpoint: Dict[str, Any]  # the checkpoint's other entries (extra, training camera, ...)
    dynamic: bool

    @property
    def class_names(self) -> Tuple[str, ...]:
        return tuple(self.config.model.class_names)


class _TupleOutputs(nn.Module):
    """The network with its dict output as a tuple in ``head_names`` order (what tracing wants)."""

    def __init__(self, model: nn.Module, head_names: Sequence[str]) -> None:
        super().__init__()
        self.model = model
        self.head_names = tuple(head_names)

    def forward(self, images: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        out = self.model(images)
        return tuple(out[name] for name in self.head_names)


# --------------------------------------------------------------------------- JSON of checkpoint records
def to_json_value(value: Any) -> Any:
    """Plain JSON-able python for a checkpoint record: tensors and arrays become lists (large ones a
    short description), tuples lists, non-finite floats strings ('nan', 'inf'), other objects repr."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        if value.size > _MAX_ARRAY_ELEMENTS:
            return f"<array {value.dtype} {list(value.shape)} not stored>"
        return to_json_value(value.tolist())
    if isinstance(value, np.generic):
        return to_json_value(value.item())
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_value(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def checkpoint_records(data: Mapping[str, Any]) -> Dict[str, Any]:
    """The checkpoint dict's entries besides weights, config, class names and statistics, JSON-ready,
    with the training state (optimiser) left out of ``extra``."""
    records: Dict[str, Any] = {}
    for key, value in data.items():
        if key in _OWN_KEYS:
            continue
        if key == "extra" and isinstance(value, Mapping):
            value = {k: v for k, v in value.items() if k not in TRAINING_STATE_KEYS}
        records[str(key)] = to_json_value(value)
    return records


def metadata_for(config: RTM3DConfig, dim_stats: DimensionStats, records: Mapping[str, Any],
                 dynamic: bool) -> Dict[str, str]:
    """The ``metadata_props`` of an export (key -> JSON string)."""
    return {
        "rtm3d_format": ONNX_FORMAT,
        "rtm3d_version": str(ONNX_METADATA_VERSION),
        "rtm3d_config": json.dumps(config.to_dict()),
        "rtm3d_class_names": json.dumps(list(config.model.class_names)),
        "rtm3d_dim_stats": json.dumps(dim_stats.to_dict()),
        "rtm3d_checkpoint": json.dumps(dict(records)),
        "rtm3d_dynamic": "true" if dynamic else "false",
    }


def parse_metadata(props: Mapping[str, str], where: str) -> OnnxModelInfo:
    """``metadata_props`` (e.g. ``onnxruntime.InferenceSession(...).get_modelmeta().custom_metadata_map``)
    -> OnnxModelInfo, or ExportError naming ``where``."""
    if props.get("rtm3d_format") != ONNX_FORMAT:
        raise ExportError(f"{where}: not an RTM3D export (no rtm3d_format={ONNX_FORMAT!r} in its metadata; "
                          f"make one with rtm3d-export CKPT OUT.onnx)")
    version = props.get("rtm3d_version", "")
    if not version.isdigit() or not 1 <= int(version) <= ONNX_METADATA_VERSION:
        raise ExportError(f"{where}: unsupported rtm3d_version {version!r} "
                          f"(this code reads 1..{ONNX_METADATA_VERSION})")
    try:
        config = RTM3DConfig.from_dict(json.loads(props["rtm3d_config"]), strict=False)
        dim_stats = DimensionStats.from_dict(json.loads(props["rtm3d_dim_stats"]))
        names = json.loads(props["rtm3d_class_names"])
        records = json.loads(props.get("rtm3d_checkpoint", "{}"))
    except KeyError as exc:
        raise ExportError(f"{where}: metadata entry {exc.args[0]} missing") from None
    except (ValueError, TypeError, ConfigError) as exc:  # json.JSONDecodeError is a ValueError
        raise ExportError(f"{where}: bad metadata: {str(exc).splitlines()[0]}") from None
    if tuple(names) != tuple(config.model.class_names) or tuple(dim_stats.class_names) != tuple(names):
        raise ExportError(f"{where}: class names disagree in the metadata (config {list(config.model.class_names)}, "
                          f"class_names {names}, dim_stats {list(dim_stats.class_names)})")
    return OnnxModelInfo(config, dim_stats, records if isinstance(records, dict) else {},
                         props.get("rtm3d_dynamic") == "true")


def read_metadata(path: PathLike) -> OnnxModelInfo:
    """The RTM3D metadata of an exported ``.onnx`` file (reads the protobuf, not the weights' data)."""
    import onnx

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ExportError(f"{path}: no such file")
    try:
        model = onnx.load(path, load_external_data=False)
    except Exception as exc:  # noqa: BLE001 -- protobuf decode errors come in several types
        raise ExportError(f"{path}: not a readable ONNX file ({type(exc).__name__})") from None
    return parse_metadata({p.key: p.value for p in model.metadata_props}, path)


def check_onnx_weights(model: Union[PathLike, bytes], where: str) -> None:
    """ExportError naming the first initialiser (or Constant node) of the graph holding NaN or inf: a
    corrupted file (bytes overwritten in its weights) loads and runs, every output NaN, the model
    finding nothing without a word; a checkpoint's weights are checked the same way on load."""
    import onnx
    from onnx import numpy_helper

    try:
        proto = onnx.load_from_string(model) if isinstance(model, bytes) else onnx.load(os.fspath(model))
    except Exception as exc:  # noqa: BLE001 -- protobuf decode errors come in several types
        raise ExportError(f"{where}: not a readable ONNX file ({type(exc).__name__})") from None
    tensors = [(t.name, t) for t in proto.graph.initializer]
    tensors += [(f"{n.name or n.output[0]} (Constant)", a.t) for n in proto.graph.node if n.op_type == "Constant"
                for a in n.attribute if a.name == "value"]
    for name, tensor in tensors:
        values = numpy_helper.to_array(tensor)
        if values.dtype.kind == "f" and not np.isfinite(values).all():
            bad = int((~np.isfinite(values)).sum())
            raise ExportError(f"{where}: weight {name} has {bad} non-finite value(s) of {values.size}: corrupt "
                              f"file (re-export it with rtm3d-export)")


def check_outputs(output_names: Sequence[str], output_shapes: Sequence[Sequence[Any]], config: RTM3DConfig,
                  where: str) -> None:
    """ExportError when the graph's outputs are not the heads its metadata's config describes (the
    metadata of one export pasted onto another graph: every frame would fail to decode)."""
    from rtm3d_core.model.rtm3d_net import head_channels

    expected = head_channels(config.model)
    shapes = dict(zip(output_names, output_shapes))
    missing = [h for h in expected if h not in shapes]
    if missing:
        raise ExportError(f"{where}: the graph has no output {missing[0]!r} that its metadata's model needs "
                          f"(outputs: {', '.join(output_names)})")
    for head, channels in expected.items():
        shape = shapes[head]
        if len(shape) != 4 or (isinstance(shape[1], int) and shape[1] != channels):
            raise ExportError(f"{where}: output {head!r} has shape {list(shape)}, its metadata's model gives "
                              f"[N, {channels}, H/4, W/4]")


# --------------------------------------------------------------------------- export
def _check_size(size: Tuple[int, int], where: str) -> Tuple[int, int]:
    w, h = (int(v) for v in size)
    if w <= 0 or h <= 0 or w % 32 or h % 32:
        raise ExportError(f"{where}: input size must be positive multiples of 32, got {w}x{h}")
    return w, h


def export_model(model: nn.Module, config: RTM3DConfig, dim_stats: DimensionStats,
                 records: Optional[Mapping[str, Any]] = None, input_size: Optional[Tuple[int, int]] = None,
                 dynamic: bool = False, opset: int = DEFAULT_OPSET, where: str = "model") -> bytes:
    """The serialised ONNX model (bytes) of ``model`` with its metadata; ``config.model.input_size``
    in the metadata is the exported size. The model is exported in fp32 NCHW on the CPU."""
    import onnx

    w, h = _check_size(input_size or config.model.input_size, where)
    config = replace(config, model=replace(config.model, input_size=(w, h)))
    model = model.to("cpu", memory_format=torch.contiguous_format).float().eval()
    heads = tuple(getattr(model, "head_names", ()) or config.model.enabled_heads())
    wrapped = _TupleOutputs(model, heads).eval()
    dummy = torch.zeros(1, 3, h, w)
    axes: Optional[Dict[str, Dict[int, str]]] = None
    if dynamic:
        axes = {INPUT_NAME: {0: "batch", 2: "height", 3: "width"}}
        axes.update({name: {0: "batch", 2: "height_out", 3: "width_out"} for name in heads})
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # TracerWarnings about the shape checks (python ints during tracing) and the exporter's
        # own deprecation notice: neither changes the graph.
        warnings.simplefilter("ignore")
        torch.onnx.export(wrapped, (dummy,), buffer, input_names=[INPUT_NAME], output_names=list(heads),
                          dynamic_axes=axes, opset_version=int(opset), do_constant_folding=True, dynamo=False)
    proto = onnx.load_from_string(buffer.getvalue())
    proto.producer_name = "rtm3d_core.deploy.export"
    del proto.metadata_props[:]
    for key, value in metadata_for(config, dim_stats, records or {}, dynamic).items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    return proto.SerializeToString()


def export_checkpoint(checkpoint: PathLike, input_size: Optional[Tuple[int, int]] = None,
                      dynamic: bool = False, opset: int = DEFAULT_OPSET) -> bytes:
    """The ONNX bytes of a checkpoint file (CheckpointError / ExportError on a bad one)."""
    path = os.fspath(checkpoint)
    model, config, dim_stats, _ = load_checkpoint(path, device="cpu")
    records = checkpoint_records(read_checkpoint(path))
    return export_model(model, config, dim_stats, records, input_size, dynamic, opset, where=path)
