"""RTM3D checkpoints: one torch file holding everything needed to run (and resume) a model.

The file is ``torch.save`` of a plain dict, loadable with ``torch.load(weights_only=True)``::

    format        "rtm3d-checkpoint"
    version       int (CHECKPOINT_VERSION)
    config        RTM3DConfig.to_dict() (model, loss, target, decode, solver, train)
    class_names   list of str (== config["model"]["class_names"])
    dim_stats     DimensionStats.to_dict()
    state_dict    the network's state_dict (CPU tensors)
    extra         optional dict, e.g. {"epoch": int, "optimizer": optimizer.state_dict()}

A checkpoint of the authors' KM3D release (github.com/Banconxuan/RTM3D: ``{'epoch', 'state_dict'}``)
is recognised by its keys and converted in memory (rtm3d_core.deploy.km3d); ``rtm3d-import`` writes the
conversion as one of ours.

Every problem loading a file (missing, truncated, not a torch file, a torch file of something
else, a newer version, a state_dict that does not fit its config, NaN/inf weights or optimiser
state, an unavailable device) raises :class:`CheckpointError` with a one-line message naming the
file.

Command line (rtm3d_core.cli.checkpoint)::

    rtm3d-checkpoint init --backbone resnet18 [--head-width 64] [--input-size 1280 384] OUT
    rtm3d-checkpoint info CKPT
    rtm3d-checkpoint strip CKPT OUT
    rtm3d-checkpoint set-camera CKPT --data ROOT [--split train] [--out OUT]
    rtm3d-checkpoint set-domain CKPT {synthetic,kitti,custom} [--out OUT]
    rtm3d-checkpoint set-image-stats CKPT --data ROOT [--split train] [--frames 1000] [--out OUT]
"""
from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any, Dict, Iterator, List, Optional, Tuple, Union

import torch
from torch import nn

from rtm3d_core.core.atomic import write_atomic
from rtm3d_core.core.config import ConfigError, RTM3DConfig, SolverConfig
from rtm3d_core.core.encoding import DimensionStats
from rtm3d_core.model import RTM3DNet, build_model

if TYPE_CHECKING:
    from rtm3d_core.core.training_camera import TrainingCamera

FORMAT = "rtm3d-checkpoint"
CHECKPOINT_VERSION = 1
PathLike = Union[str, "os.PathLike[str]"]


class CheckpointError(Exception):
    """A checkpoint file cannot be used; the message is one line and names the file."""


class DeviceError(ValueError):
    """A requested torch device is malformed or not available."""


def resolve_device(device: Union[str, torch.device]) -> torch.device:
    """'cpu', 'cuda' or 'cuda:N' -> torch.device, checking that CUDA (and GPU N) exists."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise DeviceError(f"invalid device {device!r}: {exc}") from None
    if dev.type == "cpu":
        return dev
    if dev.type != "cuda":
        raise DeviceError(f"unsupported device {device!r} (use 'cpu' or 'cuda[:N]')")
    if not torch.cuda.is_available():
        raise DeviceError(f"device {device!r} requested but CUDA is not available (torch {torch.__version__})")
    count = torch.cuda.device_count()
    if dev.index is not None and dev.index >= count:
        raise DeviceError(f"device {device!r} requested but only {count} CUDA device(s) exist")
    return dev


def save_checkpoint(
    path: PathLike,
    model: nn.Module,
    config: RTM3DConfig,
    dim_stats: DimensionStats,
    extra: Optional[Dict[str, Any]] = None,
) -> None:
    """Write the checkpoint atomically (a crash mid-write leaves any old file intact)."""
    path = os.fspath(path)
    if tuple(dim_stats.class_names) != tuple(config.model.class_names):
        raise ValueError(f"dim_stats classes {dim_stats.class_names} differ from the config's "
                         f"{config.model.class_names}")
    payload = {
        "format": FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": config.to_dict(),
        "class_names": list(config.model.class_names),
        "dim_stats": dim_stats.to_dict(),
        # fp32, NCHW-contiguous on disk whatever precision and memory layout trained the model.
        "state_dict": {k: (v.detach().cpu().float() if v.is_floating_point() else v.detach().cpu()).contiguous()
                       for k, v in model.state_dict().items()},
        "extra": extra if extra is not None else {},
    }
    write_payload(path, payload)


# Training state in ``extra`` that inference never reads: the bulk of a resumable checkpoint.
TRAINING_STATE_KEYS = ("optimizer",)


def strip_checkpoint(src: PathLike, dst: PathLike) -> List[str]:
    """Copy ``src`` to ``dst`` without its training state (the optimiser): what one ships
    for deployment. Weights, config and statistics are copied bit for bit; epoch and history stay.
    Returns the names of the entries removed."""
    data = read_checkpoint(src)
    extra = dict(data.get("extra") or {})
    removed = [k for k in TRAINING_STATE_KEYS if k in extra]
    for k in removed:
        del extra[k]
    data["extra"] = extra
    write_payload(os.fspath(dst), data)
    return removed


def update_solver_config(src: PathLike, solver: "SolverConfig", dst: PathLike) -> None:
    """Copy ``src`` to ``dst`` (may be the same file) with its config's solver section replaced:
    how rtm3d_core.training.calibrate stores measured sigmas. Weights and everything else are kept."""
    from rtm3d_core.core.config import _to_plain

    data = read_checkpoint(src)
    # Only the solver section is rewritten: the rest stays as written (an older file's missing keys
    # keep meaning what they meant when it was saved).
    data["config"] = {**data["config"], "solver": _to_plain(solver)}
    write_payload(os.fspath(dst), data)


def set_training_camera(src: PathLike, camera: "TrainingCamera", dst: PathLike) -> None:
    """Copy ``src`` to ``dst`` (may be the same file) with ``camera`` as its recorded training camera
    (rtm3d_core.core.training_camera); everything else is kept."""
    from rtm3d_core.core.training_camera import EXTRA_KEY

    data = read_checkpoint(src)
    data["extra"] = {**(data.get("extra") or {}), EXTRA_KEY: camera.to_dict()}
    write_payload(os.fspath(dst), data)


def set_data_domain(src: PathLike, domain: str, dst: PathLike) -> None:
    """Copy ``src`` to ``dst`` (may be the same file) recording ``domain`` (DATA_DOMAINS) as the data
    that trained it, for checkpoints written before rtm3d-train recorded it."""
    if domain not in DATA_DOMAINS:
        raise ValueError(f"data domain must be one of {', '.join(DATA_DOMAINS)}, got {domain!r}")
    data = read_checkpoint(src)
    data["extra"] = {**(data.get("extra") or {}), "data_domain": domain}
    write_payload(os.fspath(dst), data)


def write_payload(path: PathLike, payload: Dict[str, Any]) -> None:
    """``torch.save`` of a checkpoint dict, atomically (rtm3d_core.core.atomic)."""
    write_atomic(path, lambda tmp: torch.save(payload, tmp))


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0]}" if text else type(exc).__name__


def _state_dict_problems(model: nn.Module, state: Dict[str, Any]) -> List[str]:
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [
        f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
        for k in own
        if k in state and (not isinstance(state[k], torch.Tensor) or state[k].shape != own[k].shape)
    ]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing key(s) (e.g. {missing[0]})")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected key(s) (e.g. {unexpected[0]})")
    if shapes:
        problems.append(f"{len(shapes)} shape mismatch(es) (e.g. {shapes[0]})")
    return problems


def _tensors(tree: Any, prefix: str) -> Iterator[Tuple[str, torch.Tensor]]:
    """(dotted name, tensor) of every tensor in nested dicts/lists, e.g. an optimiser state_dict."""
    if isinstance(tree, torch.Tensor):
        yield prefix, tree
    elif isinstance(tree, dict):
        for key, value in tree.items():
            yield from _tensors(value, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(tree, (list, tuple)):
        for i, value in enumerate(tree):
            yield from _tensors(value, f"{prefix}.{i}" if prefix else str(i))


def non_finite_tensor(tree: Any, prefix: str = "") -> Optional[str]:
    """Name and counts of the first floating tensor holding NaN or inf, None when all are finite.

    A diverged training run saves such weights; they load and run, and every heatmap comes out
    NaN, so the model finds nothing without a word. One pass of ``isfinite`` over the weights
    costs milliseconds.
    """
    for name, tensor in _tensors(tree, prefix):
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            nan = int(torch.isnan(tensor).sum())
            inf = int(torch.isinf(tensor).sum())
            return f"{name} ({nan} NaN, {inf} inf of {tensor.numel()} values)"
    return None


def check_finite(path: PathLike, data: Dict[str, Any]) -> None:
    """CheckpointError naming the first tensor of ``data`` (weights, then optimiser state) that is not finite."""
    bad = non_finite_tensor(data["state_dict"], "state_dict")
    if bad is None:
        bad = non_finite_tensor((data.get("extra") or {}).get("optimizer"), "extra.optimizer")
    if bad is not None:
        raise CheckpointError(f"checkpoint {os.fspath(path)}: tensor {bad} is not finite: unusable weights "
                              f"(a diverged training run?)")


def read_checkpoint(path: PathLike) -> Dict[str, Any]:
    """The validated raw dict of a checkpoint (no model built)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise CheckpointError(f"checkpoint {path}: no such file")
    if not os.path.isfile(path):
        raise CheckpointError(f"checkpoint {path}: not a regular file")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if not head:
        raise CheckpointError(f"checkpoint {path}: empty file")
    # torch.save writes a zip archive (legacy files: a pickle, starting with the PROTO opcode);
    # anything else (text, images, ...) gets a plain message instead of an unpickler's riddle.
    if not (head.startswith(b"PK") or head.startswith(b"\x80")):
        raise CheckpointError(f"checkpoint {path}: not a readable torch file (neither a zip archive nor a pickle)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- truncated zip, foreign pickle: many exception types
        reason = _first_line(exc)
        if "central directory" in reason or "zip archive" in reason:
            reason = "truncated or corrupt zip archive"
        elif "Weights only load failed" in reason or "weights_only" in reason:
            reason = "holds objects other than tensors and plain python types"
        raise CheckpointError(f"checkpoint {path}: not a readable torch file ({reason[:200]})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        from rtm3d_core.deploy import km3d
        if km3d.official_state_dict(data) is not None:  # the authors' release: converted in memory
            try:
                data = km3d.convert_checkpoint(data, path)
            except km3d.KM3DFormatError as exc:
                raise CheckpointError(f"checkpoint {exc}") from None
        else:
            what = type(data).__name__ if not isinstance(data, dict) else f"dict with keys {sorted(map(str, data))[:6]}"
            raise CheckpointError(f"checkpoint {path}: neither an RTM3D checkpoint (format {FORMAT!r}) nor one of the "
                                  "authors' KM3D release ({'epoch', 'state_dict'} with hm.*/hps.* keys): "
                                  f"found a {what}")
    version = data.get("version")
    if not isinstance(version, int) or version < 1 or version > CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path}: unsupported version {version!r} "
                              f"(this code reads 1..{CHECKPOINT_VERSION})")
    for key, kind in (("config", dict), ("state_dict", dict), ("dim_stats", dict), ("class_names", list)):
        if not isinstance(data.get(key), kind):
            raise CheckpointError(f"checkpoint {path}: missing or malformed {key!r}")
    return data


#: What a checkpoint may say trained it: every frame from rtm3d-synth, KITTI, anything else, not recorded.
DATA_DOMAINS = ("synthetic", "kitti", "custom", "unknown")


def data_domain(extra: Dict[str, Any]) -> str:
    """The checkpoint's ``extra['data_domain']``; 'unknown' for files written before it was recorded."""
    value = extra.get("data_domain")
    return value if value in DATA_DOMAINS else "unknown"


def describe_origin(extra: Dict[str, Any]) -> str:
    """One phrase for logs: where a checkpoint's weights come from and which data trained them, from
    its ``extra`` ('' when it records neither)."""
    source, domain = extra.get("imported_from"), extra.get("data_domain")
    if isinstance(source, dict) and source.get("format") == "km3d":
        epoch = f", epoch {source['epoch']}" if source.get("epoch") is not None else ""
        return f"the authors' KM3D release ({source.get('arch')}{epoch}), trained on {domain or 'kitti'} data"
    return f"trained on {domain} data" if domain else ""


def load_checkpoint(
    path: PathLike, device: Union[str, torch.device] = "cpu", strict_config: bool = True
) -> Tuple[RTM3DNet, RTM3DConfig, DimensionStats, Dict[str, Any]]:
    """-> (model in eval mode on ``device``, config, dimension statistics, extra).

    ``strict_config=False`` tolerates unknown config keys (written by a newer release).
    """
    path = os.fspath(path)
    try:
        dev = resolve_device(device)
    except DeviceError as exc:
        raise CheckpointError(f"checkpoint {path}: {exc}") from None
    data = read_checkpoint(path)
    raw = data["config"]
    if isinstance(raw.get("model"), dict) and "vertex_offset_per_keypoint" not in raw["model"]:
        # written before the option existed: the paper's shared 2-channel vertex offset
        raw = {**raw, "model": {**raw["model"], "vertex_offset_per_keypoint": False}}
    try:
        config = RTM3DConfig.from_dict(raw, strict=strict_config)
    except ConfigError as exc:
        raise CheckpointError(f"checkpoint {path}: bad config: {exc}") from None
    try:
        dim_stats = DimensionStats.from_dict(data["dim_stats"])
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path}: bad dim_stats: {_first_line(exc)}") from None
    names = tuple(config.model.class_names)
    if tuple(data["class_names"]) != names or tuple(dim_stats.class_names) != names:
        raise CheckpointError(
            f"checkpoint {path}: class names disagree (config {list(names)}, class_names {data['class_names']}, "
            f"dim_stats {list(dim_stats.class_names)})"
        )
    model = build_model(config.model)
    state = data["state_dict"]
    problems = _state_dict_problems(model, state)
    if problems:
        raise CheckpointError(
            f"checkpoint {path}: state_dict does not match its config "
            f"(backbone {config.model.backbone}, head_width {config.model.head_width}): {'; '.join(problems)}"
        )
    check_finite(path, data)
    model.load_state_dict(state, strict=True)
    model.to(dev).eval()
    extra = data.get("extra") or {}
    return model, config, dim_stats, extra
