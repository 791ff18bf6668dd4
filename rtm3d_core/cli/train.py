"""rtm3d-train: train RTM3D on a KITTI-layout dataset (real KITTI or rtm3d-synth output).

Defaults are the paper's: Adam, lr 2e-4, 300 epochs with x0.1 steps at 150 and 180, flip and
right-image augmentation, 1280x384 input. Each epoch writes OUT/last.pt (resumable), OUT/log.csv
and OUT/curves.png; validation (every --val-every epochs) scores the val split with the KITTI
evaluator and keeps OUT/best.pt by loose Car moderate AP_BEV (R40).

Multi-GPU: torchrun --nproc_per_node 2 -m rtm3d_core.cli.train --device cuda ...
(on CPU the same with gloo, e.g. for a test).

SIGINT, SIGTERM (timeout, schedulers, docker stop) and SIGHUP (a closed terminal) stop the run
alike: one line on stderr saying which epoch OUT/last.pt holds, exit status 128 + the signal
number. Checkpoints are written atomically, so last.pt is the last completed epoch's, resumable
with --resume OUT/last.pt.
"""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Optional

from rtm3d_core.deploy.checkpoint import CheckpointError, DeviceError
from rtm3d_core.core.config import ConfigError, RTM3DConfig
from rtm3d_core.kitti import KittiFormatError
from rtm3d_core.core.precision import PRECISIONS
from rtm3d_core.cli.signals import interrupt_signum, terminate_as_interrupt
from rtm3d_core.training.train import TrainOptions, train


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rtm3d-train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="KITTI root: training/{image_2,calib,label_2}, ImageSets/")
    p.add_argument("--train-split", default="train", help="split name (ImageSets/NAME.txt) or file (default train)")
    p.add_argument("--val-split", default="val", help="split for validation; 'none' to skip (default val)")
    p.add_argument("--out", type=Path, default=Path("runs/rtm3d"), help="output folder (default runs/rtm3d)")
    m = p.add_argument_group("model")
    m.add_argument("--backbone", choices=["resnet18", "dla34"], default="resnet18")
    m.add_argument("--head-width", type=int, default=None,
                   help="head conv width (default 64; CenterNet used 256 for DLA)")
    m.add_argument("--input-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                   help="network input, multiples of 32 (default 1280 384, the paper's)")
    m.add_argument("--shared-vertex-offset", action="store_true",
                   help="the paper's single 2-channel vertex offset map (default: one per keypoint)")
    m.add_argument("--depth-weight", type=float, default=None, help="depth loss weight (default 1.0; paper 0.1)")
    m.add_argument("--classes", nargs="+", default=None, help="class names (default Car Pedestrian Cyclist)")
    m.add_argument("--backbone-weights", type=Path, default=None,
                   help="ImageNet weights: torchvision resnet18 or the public dla34 .pth")
    t = p.add_argument_group("optimisation")
    t.add_argument("--epochs", type=int, default=None, help="default 300 (paper)")
    t.add_argument("--batch-size", type=int, default=None, help="default 16 (paper, ResNet-18)")
    t.add_argument("--lr", type=float, default=None, help="Adam learning rate (default 2e-4, paper)")
    t.add_argument("--lr-steps", type=int, nargs="*", default=None,
                   help="x0.1 after each of these epochs (default 150 180)")
    t.add_argument("--seed", type=int, default=None, help="random seed (default 0)")
    t.add_argument("--workers", type=int, default=None, help="DataLoader workers (default 2)")
    _add_augmentation_options(p.add_argument_group("augmentation"))
    r = p.add_argument_group("run")
    r.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    r.add_argument("--precision", choices=list(PRECISIONS), default="auto",
                   help="network precision (default auto: bf16 + channels_last on a CPU with AMX/AVX512-BF16, "
                        "the GPU's AMP dtype on CUDA, else fp32); weights and checkpoints stay fp32")
    r.add_argument("--no-amp", action="store_true", help="same as --precision fp32")
    r.add_argument("--no-cache", action="store_true",
                   help="read and resize each image from disk every step instead of caching them in memory "
                        "at the input scale (the cache needs about N x W x H x 3 bytes per camera)")
    r.add_argument("--init-from", type=Path, default=None,
                   help="start from this checkpoint's weights where names and shapes match (fresh optimiser "
                        "and schedule; e.g. fine-tune with a changed head)")
    r.add_argument("--resume", type=Path, default=None,
                   help="continue from OUT/last.pt (config, optimiser, epoch); --epochs, --lr and --lr-steps "
                        "given with it replace the saved schedule")
    r.add_argument("--data-domain", choices=["synthetic", "kitti", "custom"], default=None,
                   help="what the training data is, recorded in every checkpoint (default: synthetic when "
                        "rtm3d-synth rendered --data, else custom); the node warns at start about a "
                        "synthetic-only model")
    r.add_argument("--val-every", type=int, default=1, help="validate every N epochs (default 1)")
    r.add_argument("--val-frames", type=int, default=None, help="validate on the first N val frames only")
    r.add_argument("--max-steps", type=int, default=None, help="stop after N optimiser steps of this run (smoke runs)")
    r.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def _add_augmentation_options(a: argparse._ArgumentGroup) -> None:
    a.add_argument("--no-flip", action="store_true", help="disable horizontal flip augmentation")
    a.add_argument("--no-right-image", action="store_true", help="disable the right-image (P3) augmentation")
    a.add_argument("--random-affine", action="store_true", help="random scale/shift augmentation (not in the paper)")
    a.add_argument("--photometric", type=float, default=0.0, metavar="P",
                   help="probability of a photometric corruption per image: exposure, contrast, noise, blur, JPEG, "
                        "fog (not in the paper; default 0)")
    a.add_argument("--blank", type=float, default=0.0, metavar="P",
                   help="probability of an image with nothing to see (dark, black, partly covered) with the hidden "
                        "objects' labels dropped (not in the paper; default 0)")
    a.add_argument("--band", type=float, default=0.0, metavar="P",
                   help="probability of a padding band above or below a random row, as focal normalisation gives a "
                        "camera whose principal point is on another row (not in the paper; default 0)")


def config_from_args(args: argparse.Namespace) -> RTM3DConfig:
    cfg = RTM3DConfig()
    cfg.model.backbone = args.backbone
    if args.head_width is not None:
        cfg.model.head_width = args.head_width
    if args.input_size is not None:
        cfg.model.input_size = tuple(args.input_size)
    if args.classes is not None:
        cfg.model.class_names = tuple(args.classes)
    cfg.model.vertex_offset_per_keypoint = not args.shared_vertex_offset
    if args.depth_weight is not None:
        cfg.loss.depth = args.depth_weight
    t = cfg.train
    for name, value in (("epochs", args.epochs), ("batch_size", args.batch_size), ("learning_rate", args.lr),
                        ("seed", args.seed), ("num_workers", args.workers)):
        if value is not None:
            setattr(t, name, value)
    if args.lr_steps is not None:
        t.lr_steps = tuple(args.lr_steps)
    t.flip = not args.no_flip
    t.right_image = not args.no_right_image
    t.random_affine = args.random_affine
    t.photometric_probability = float(args.photometric)
    t.blank_probability = float(args.blank)
    t.band_probability = float(args.band)
    # Re-run validation of the whole config (e.g. input size multiple of 32).
    return RTM3DConfig.from_dict(cfg.to_dict())


def _epochs_in(path: Path) -> Optional[int]:
    """Completed epochs stored in a checkpoint, read without loading its tensors (mmap); None if unreadable."""
    import torch

    try:
        extra = torch.load(path, map_location="cpu", weights_only=True, mmap=True).get("extra") or {}
        return int(extra["epoch"]) + 1  # saved 0-based
    except Exception:  # noqa: BLE001 -- only for the message: a damaged file is reported when it is loaded
        return None


def _interrupted_message(out: Path, signame: str, started: float) -> str:
    """One line: which signal stopped the run and what last.pt now holds."""
    last = out / "last.pt"
    head = f"rtm3d-train: interrupted by {signame}"
    if last.is_file() and last.stat().st_mtime >= started:
        epochs = _epochs_in(last)
        held = f"{epochs} completed epoch(s)" if epochs is not None else "the last completed epoch"
        return f"{head}; {last} holds {held}, continue with --resume {last}"
    if last.is_file():
        return f"{head} before this run completed an epoch; {last} is unchanged"
    return f"{head} before the first epoch completed; no checkpoint written"


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[rtm3d-train] %(message)s")
    started = time.time()
    quiet_rank = os.environ.get("RANK", "0") != "0"  # under torchrun, rank 0 speaks for all

    def interrupted(signum: int) -> int:
        if not quiet_rank:
            print(_interrupted_message(args.out, signal.Signals(signum).name, started), file=sys.stderr)
        return 128 + signum

    with terminate_as_interrupt() as termination:
        try:
            config = config_from_args(args)
            options = TrainOptions(
                data=args.data, out=args.out, train_split=args.train_split,
                val_split=None if str(args.val_split).lower() == "none" else args.val_split,
                device=args.device, resume=args.resume, backbone_weights=args.backbone_weights,
                val_every=args.val_every, precision="fp32" if args.no_amp else args.precision,
                init_from=args.init_from, cache_images=not args.no_cache, max_steps=args.max_steps,
                progress=not args.quiet, val_frames=args.val_frames, data_domain=args.data_domain,
                schedule_overrides=tuple(name for name, value in (
                    ("epochs", args.epochs), ("learning_rate", args.lr), ("lr_steps", args.lr_steps))
                    if value is not None),
            )
            last = train(config, options)
        except KeyboardInterrupt as exc:
            return interrupted(interrupt_signum(exc))
        except Exception as exc:
            # After SIGTERM/SIGHUP to the whole process group (timeout, a closed terminal) the
            # DataLoader's workers die too, and torch reports that as an error of its own: the
            # cause is still the signal.
            if termination.signum is not None:
                return interrupted(termination.signum)
            if isinstance(exc, (KittiFormatError, CheckpointError, DeviceError, ConfigError, OSError, ValueError)):
                print(f"rtm3d-train: {exc}", file=sys.stderr)
                return 1
            raise
    print(f"rtm3d-train: done, {last.get('epoch', 0)} epochs; checkpoints in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
