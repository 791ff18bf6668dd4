"""rtm3d-export: an RTM3D checkpoint's network as a self-describing ONNX file (rtm3d_core.deploy.export).

    rtm3d-export CKPT OUT.onnx [--input-size W H] [--dynamic] [--opset N]

The file's metadata carries the config, classes, dimension statistics and calibration, so
``Detector.from_file("OUT.onnx")`` needs nothing else. A bad checkpoint, an unwritable output or an
opset torch cannot emit is one line on stderr and exit status 1; a bad command line exit status 2.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Dict, Optional, Sequence

from rtm3d_core.core.atomic import write_atomic
from rtm3d_core.deploy.checkpoint import CheckpointError
from rtm3d_core.deploy.export import DEFAULT_OPSET, INPUT_NAME, ExportError, export_checkpoint, parse_metadata
from .common import OneLineParser


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="rtm3d-export", description="Export an RTM3D checkpoint's network to ONNX, with "
                       "its config, classes, dimension statistics and calibration in the file's metadata.")
    p.add_argument("checkpoint", metavar="CKPT",
                   help="RTM3D checkpoint (.pt) or a file of the authors' KM3D release (.pth)")
    p.add_argument("out", metavar="OUT.onnx", help="ONNX file to write")
    p.add_argument("--input-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                   help="network input size, multiples of 32 (default: the checkpoint's)")
    p.add_argument("--dynamic", action="store_true", help="symbolic batch, height and width (default: fixed)")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET, help=f"ONNX opset (default {DEFAULT_OPSET})")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Export the checkpoint; returns (and exits with) the process status."""
    args = _parser().parse_args(argv)
    try:
        data = export_checkpoint(args.checkpoint, tuple(args.input_size) if args.input_size else None,
                                 args.dynamic, args.opset)
        out_dir = os.path.dirname(os.path.abspath(args.out))
        if not os.path.isdir(out_dir):
            raise ExportError(f"{args.out}: folder {out_dir} does not exist")
        write_atomic(args.out, data)
        info = parse_metadata(_props(data), args.out)
    except (CheckpointError, ExportError) as exc:
        print(f"rtm3d-export: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    except (OSError, RuntimeError, ValueError) as exc:  # an unwritable file, an opset torch cannot emit
        print(f"rtm3d-export: {args.checkpoint}: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
              file=sys.stderr)
        return 1
    w, h = info.config.model.input_size
    shape = f"N x 3 x H x W (dynamic; exported at {w}x{h})" if info.dynamic else f"1 x 3 x {h} x {w}"
    print(f"rtm3d-export: wrote {args.out} ({len(data) / 1e6:.1f} MB, opset {args.opset}): input {INPUT_NAME} "
          f"{shape}, {info.config.model.backbone}, classes {list(info.class_names)}")
    return 0


def _props(data: bytes) -> Dict[str, str]:
    import onnx

    return {p.key: p.value for p in onnx.load_from_string(data).metadata_props}


if __name__ == "__main__":
    sys.exit(main())
