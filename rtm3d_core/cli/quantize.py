"""rtm3d-quantize: int8 static quantisation of an rtm3d-export model with ONNX Runtime (rtm3d_core.deploy.quantize).

    rtm3d-quantize MODEL.onnx OUT.onnx [--frames 16] [--seed 4242] [--all-ops]

Calibrates on synthetic frames rendered like rtm3d-synth's, pre-processed as the Detector does;
convolutions only unless --all-ops. The RTM3D metadata is copied, so OUT.onnx runs wherever MODEL.onnx
does. A bad model or an unwritable output is one line on stderr and exit status 1; a bad command line
exit status 2.
"""
from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from rtm3d_core.core.atomic import write_atomic
from rtm3d_core.deploy.export import ExportError, read_metadata
from rtm3d_core.deploy.quantize import CONV_ONLY, quantize_static_bytes, synthetic_calibration
from .common import OneLineParser


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="rtm3d-quantize", description="int8 static quantisation (QDQ, ONNX Runtime, CPU) of an "
                      "rtm3d-export model, calibrated on synthetic frames; the RTM3D metadata is kept.")
    p.add_argument("model", metavar="MODEL.onnx", help="fp32 rtm3d-export model")
    p.add_argument("out", metavar="OUT.onnx", help="int8 model to write")
    p.add_argument("--frames", type=int, default=16, help="synthetic calibration frames (default 16)")
    p.add_argument("--seed", type=int, default=4242,
                   help="their seed (default 4242: pick one the evaluation never uses)")
    p.add_argument("--all-ops", action="store_true", help="quantise every op type, not only convolutions")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Quantise the model; returns (and exits with) the process status."""
    args = _parser().parse_args(argv)
    try:
        info = read_metadata(args.model)
        with open(args.model, "rb") as fh:
            data = fh.read()
        calib = synthetic_calibration(info.config.model.input_size, args.frames, args.seed)
        write_atomic(args.out, quantize_static_bytes(data, calib, None if args.all_ops else CONV_ONLY))
    except (ExportError, OSError, ValueError) as exc:
        print(f"rtm3d-quantize: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 1
    print(f"rtm3d-quantize: wrote {args.out}: int8 static ({'all ops' if args.all_ops else 'convolutions'}), "
          f"{args.frames} calibration frames (seed {args.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
