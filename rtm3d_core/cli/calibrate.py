"""rtm3d-calibrate: measure the solver's standard deviations on validation data and store them in the checkpoint.

    rtm3d-calibrate CKPT --data ROOT --split val [--out OUT.pt] [--frames N]

What is measured, and how, is rtm3d_core.training.calibrate's (its docstring is the --help text).
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Optional, Sequence

from rtm3d_core.core.config import ConfigError
from rtm3d_core.core.precision import PRECISIONS
from rtm3d_core.deploy.checkpoint import CheckpointError, DeviceError
from rtm3d_core.kitti import KittiFormatError
from rtm3d_core.training import calibrate
from .common import OneLineParser


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="rtm3d-calibrate", description=calibrate.__doc__,
                      formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path, metavar="CKPT", help="RTM3D checkpoint to calibrate")
    p.add_argument("--data", type=Path, required=True, metavar="ROOT", help="KITTI-layout root with labels")
    p.add_argument("--split", default="val", help="split name or file (default val)")
    p.add_argument("--out", type=Path, default=None, metavar="OUT.pt",
                   help="write the calibrated checkpoint here (default: in place)")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="use the first N frames only")
    p.add_argument("--device", default="cpu", help="'cpu', 'cuda' or 'cuda:N' (default cpu)")
    p.add_argument("--precision", default="auto", choices=list(PRECISIONS), help="network precision (default auto)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Calibrate the checkpoint; returns (and exits with) the process status."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[rtm3d-calibrate] %(message)s")
    try:
        cal = calibrate.calibrate_checkpoint(args.checkpoint, args.data, args.split, args.out, args.frames,
                                             args.device, args.precision, progress=not args.quiet)
    except (CheckpointError, DeviceError, ConfigError, KittiFormatError, OSError, ValueError) as exc:
        print(f"rtm3d-calibrate: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 1
    print(cal.table())
    print(f"rtm3d-calibrate: sigmas of {cal.source} written to {args.out or args.checkpoint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
