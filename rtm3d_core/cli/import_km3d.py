"""rtm3d-import: one of our checkpoints from a file of the authors' KM3D / RTM3D++ release.

    rtm3d-import model_res18.pth km3d_res18.pt [--arch res_18|dla_34] [--classes Car Pedestrian Cyclist]

The authors (github.com/Banconxuan/RTM3D, README "KM3D Baseline and Model Zoo") publish KITTI-trained
ResNet-18 and DLA-34 networks as ``{'epoch', 'state_dict'[, 'optimizer']}`` files. The node,
rtm3d-detect, rtm3d-replay and rtm3d-export read such a file directly; this writes it as one of our
checkpoints, recording what ours record: the config of their network (rtm3d_core.deploy.km3d), the class
names, the training camera (KITTI's at their input transform), the data domain (kitti) and where it
came from. Their optimiser state is not kept (it resumes only their training script). Calibrate the
solver's sigmas on a KITTI-layout val split afterwards with rtm3d-calibrate.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Optional, Sequence

from rtm3d_core.deploy.checkpoint import CheckpointError, load_checkpoint, write_payload
from .common import OneLineParser
from rtm3d_core.deploy.km3d import ARCHS, KM3DFormatError, convert_checkpoint


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="rtm3d-import", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("official", metavar="OFFICIAL.pth", help="a checkpoint of the authors' KM3D release")
    p.add_argument("out", metavar="OUT.pt", help="our checkpoint to write")
    p.add_argument("--arch", choices=sorted(ARCHS), default=None,
                   help="the network the file must hold (default: recognised from its keys)")
    p.add_argument("--classes", nargs="+", default=None, metavar="NAME",
                   help="names of the hm channels, in order (default for 3 channels: Car Pedestrian Cyclist, "
                        "the KITTI release's order)")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = _parser().parse_args(argv)
    import torch

    try:
        if not os.path.isfile(args.official):
            raise KM3DFormatError(f"{args.official}: no such file")
        try:
            data = torch.load(args.official, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 -- unpickling errors come in many types
            raise KM3DFormatError(f"{args.official}: not a readable torch file ({type(exc).__name__})") from None
        payload = convert_checkpoint(data, args.official, args.arch, args.classes)
        out_dir = os.path.dirname(os.path.abspath(args.out))
        if not os.path.isdir(out_dir):
            raise KM3DFormatError(f"{args.out}: folder {out_dir} does not exist")
        write_payload(args.out, payload)
        load_checkpoint(args.out)  # what every entry point will do with it: weights finite, shapes right
    except (KM3DFormatError, CheckpointError, OSError) as exc:
        print(f"rtm3d-import: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    src = payload["extra"]["imported_from"]
    model = payload["config"]["model"]
    print(f"rtm3d-import: wrote {args.out} ({os.path.getsize(args.out) / 1e6:.1f} MB): {src['arch']} "
          f"(epoch {src['epoch']}), classes {payload['class_names']}, input {model['input_size'][0]}x"
          f"{model['input_size'][1]}, data domain {payload['extra']['data_domain']}; the solver's sigmas are "
          f"defaults until rtm3d-calibrate measures them")
    return 0


if __name__ == "__main__":
    sys.exit(main())
