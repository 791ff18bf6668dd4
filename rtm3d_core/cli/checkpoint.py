"""rtm3d-checkpoint: create, inspect, strip or stamp RTM3D checkpoints (rtm3d_core.deploy.checkpoint).

    rtm3d-checkpoint init --backbone resnet18 [--head-width 64] [--input-size 1280 384] OUT
    rtm3d-checkpoint info CKPT
    rtm3d-checkpoint strip CKPT OUT
    rtm3d-checkpoint set-camera CKPT --data ROOT [--split train] [--out OUT]
    rtm3d-checkpoint set-domain CKPT {synthetic,kitti,custom} [--out OUT]
    rtm3d-checkpoint set-image-stats CKPT --data ROOT [--split train] [--frames 1000] [--out OUT]

Each prints one line on success; a bad file or value is one line on stderr and exit status 1, a bad
command line exit status 2.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Any, Dict, Optional, Sequence

import torch

from rtm3d_core.core.config import BACKBONES, ConfigError, ModelConfig, RTM3DConfig
from rtm3d_core.core.encoding import DimensionStats
from rtm3d_core.deploy.checkpoint import (DATA_DOMAINS, FORMAT, CheckpointError, describe_origin, read_checkpoint,
                                         save_checkpoint, set_data_domain, set_training_camera, strip_checkpoint,
                                         write_payload)
from rtm3d_core.model import build_model
from .common import OneLineParser


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="rtm3d-checkpoint", description="Create or inspect RTM3D checkpoints.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    init = sub.add_parser(
        "init",
        help="write an untrained checkpoint (tests, smoke runs, or a training start)",
        description="Write an untrained RTM3D checkpoint with the default config, changed by the options.",
    )
    init.add_argument("out", metavar="OUT", help="checkpoint file to write")
    init.add_argument("--backbone", choices=BACKBONES, required=True, help="network backbone")
    init.add_argument("--head-width", type=int, default=None,
                      help="channels of each head's 3x3 conv (default: config default, 64)")
    init.add_argument("--input-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                      help="network input size, multiples of 32 (default 1280 384)")
    init.add_argument("--classes", nargs="+", default=None, help="class names (default Car Pedestrian Cyclist)")
    init.add_argument("--no-kfpn", action="store_true", help="build without the keypoint feature pyramid")
    init.add_argument("--backbone-weights", default=None,
                      help="ImageNet weights: torchvision resnet18 or dla34-ba72cf86.pth")
    init.add_argument("--seed", type=int, default=0, help="random seed of the initialisation (default 0)")
    info = sub.add_parser("info", help="print a checkpoint's summary", description="Print a checkpoint's summary.")
    info.add_argument("path", metavar="CKPT")
    strip = sub.add_parser(
        "strip", help="copy a checkpoint without its optimiser state (for deployment)",
        description="Copy a training checkpoint (e.g. last.pt) without its optimiser state: "
                    "about a third of the size, same weights and config. The copy cannot resume "
                    "the optimiser (a --resume from it starts a fresh Adam).")
    strip.add_argument("src", metavar="CKPT")
    strip.add_argument("dst", metavar="OUT")
    camera = sub.add_parser(
        "set-camera", help="record the training camera of a checkpoint from its training data",
        description="Measure the camera of a KITTI-layout training split (focal lengths and principal-point "
                    "range in network-input pixels, camera height from the labels) and record it in the "
                    "checkpoint, for checkpoints written before rtm3d-train recorded it.")
    _measured_from_data(camera)
    stats = sub.add_parser(
        "set-image-stats", help="record the training images' brightness and contrast (exposure normalisation)",
        description="Measure the luma statistics of a KITTI-layout training split and record them in the "
                    "checkpoint (rtm3d_core.inference.exposure), for checkpoints written before rtm3d-train "
                    "recorded them.")
    _measured_from_data(stats)
    stats.add_argument("--frames", type=int, default=1000, help="at most this many frames (default 1000)")
    domain = sub.add_parser(
        "set-domain", help="record which data trained a checkpoint (synthetic, kitti, custom)",
        description="Record the data domain of a checkpoint written before rtm3d-train recorded it; the node "
                    "warns at start about a model trained on synthetic scenes only.")
    domain.add_argument("path", metavar="CKPT")
    domain.add_argument("domain", choices=[d for d in DATA_DOMAINS if d != "unknown"])
    domain.add_argument("--out", default=None, metavar="OUT", help="write here (default: in place)")
    return p


def _measured_from_data(parser: argparse.ArgumentParser) -> None:
    """The arguments of a subcommand that measures something of a checkpoint's training data."""
    parser.add_argument("path", metavar="CKPT")
    parser.add_argument("--data", required=True, metavar="ROOT", help="KITTI-layout root the model was trained on")
    parser.add_argument("--split", default="train", help="split name or file (default train)")
    parser.add_argument("--out", default=None, metavar="OUT", help="write here (default: in place)")


def _set_image_stats(args: argparse.Namespace) -> str:
    import cv2

    from rtm3d_core.training.data import resolve_split
    from rtm3d_core.inference.exposure import EXTRA_KEY, measure_reference

    frames = resolve_split(args.data, args.split)[: args.frames]
    folder = os.path.join(args.data, "training", "image_2")
    reference = measure_reference(cv2.imread(os.path.join(folder, f"{frame}.png"), cv2.IMREAD_COLOR)
                                  for frame in frames)
    data = read_checkpoint(args.path)
    data["extra"] = {**(data.get("extra") or {}), EXTRA_KEY: reference.to_dict()}
    out = args.out or args.path
    write_payload(out, data)
    return f"wrote {out}: {reference.describe()}"


def _set_domain(args: argparse.Namespace) -> str:
    out = args.out or args.path
    set_data_domain(args.path, args.domain, out)
    return f"wrote {out}: trained on {args.domain} data"


def _set_camera(args: argparse.Namespace) -> str:
    from rtm3d_core.training.dataset_camera import measure_training_camera

    data = read_checkpoint(args.path)
    input_size = (data["config"].get("model") or {}).get("input_size") or ModelConfig().input_size
    camera = measure_training_camera(args.data, args.split, input_size)
    out = args.out or args.path
    set_training_camera(args.path, camera, out)
    return f"wrote {out}: {camera.describe()}"


def _strip(args: argparse.Namespace) -> str:
    removed = strip_checkpoint(args.src, args.dst)

    def size(f) -> float:
        return os.path.getsize(f) / 1e6

    what = ", ".join(removed) if removed else "nothing (no training state)"
    return f"wrote {args.dst}: {size(args.dst):.1f} MB (from {size(args.src):.1f} MB), removed {what}"


def _init(args: argparse.Namespace) -> str:
    kwargs: Dict[str, Any] = {"backbone": args.backbone, "use_kfpn": not args.no_kfpn}
    if args.head_width is not None:
        kwargs["head_width"] = args.head_width
    if args.input_size is not None:
        kwargs["input_size"] = tuple(args.input_size)
    if args.classes is not None:
        kwargs["class_names"] = tuple(args.classes)
    config = RTM3DConfig(model=ModelConfig(**kwargs))
    torch.manual_seed(args.seed)
    model = build_model(config, backbone_weights=args.backbone_weights)
    save_checkpoint(args.out, model, config, DimensionStats.defaults(config.model.class_names))
    n = sum(p.numel() for p in model.parameters())
    return (f"wrote {args.out}: untrained {config.model.backbone}, head_width {config.model.head_width}, "
            f"input {config.model.input_size[0]}x{config.model.input_size[1]}, {n / 1e6:.2f}M parameters")


def _info(args: argparse.Namespace) -> str:
    data = read_checkpoint(args.path)
    m = data["config"].get("model", {})
    extra = data.get("extra") or {}
    from rtm3d_core.core.training_camera import training_camera

    epoch = f", {int(extra['epoch']) + 1} epochs trained" if "epoch" in extra else ""  # saved 0-based
    input_size = m.get("input_size") or ModelConfig().input_size
    return (
        f"{args.path}: {FORMAT} v{data['version']}, backbone {m.get('backbone')}, head_width {m.get('head_width')}, "
        f"input {m.get('input_size')}, classes {data['class_names']}, {len(data['state_dict'])} tensors{epoch}\n"
        f"{training_camera(data, input_size).describe()}"
        + (f"\nweights: {describe_origin(extra)}" if describe_origin(extra) else "")
    )


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run one subcommand; returns (and exits with) the process status."""
    args = _parser().parse_args(argv)
    try:
        line = {"init": _init, "info": _info, "strip": _strip, "set-camera": _set_camera,
                "set-domain": _set_domain, "set-image-stats": _set_image_stats}[args.command](args)
    except (CheckpointError, ConfigError, ValueError, OSError) as exc:
        print(f"rtm3d-checkpoint: error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
              file=sys.stderr)
        return 1
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
