"""What the solver adds: a checkpoint's KITTI AP with the solver off, the paper's energy, the calibrated
energy, with and without its depth and ground terms and keypoint snapping (like the paper's Table 4).
The last row is the default pipeline of one network pass; "ground" is the ground term at each image's
estimated ground height (rtm3d_core.solver.ground), "fixed ground" the calibrated plane for every image;
"heatmap score" scores boxes by the main-centre heatmap alone, as the paper does (the default
multiplies it by the depth confidence, DecodeConfig.depth_score_scale). The far-field pass, which
needs the image, is measured on top of this by benchmarks/far_field.py.

    .venv/bin/python benchmarks/ablation.py CKPT --data SYNTH_ROOT [--split NAME] [--frames N] [--json OUT]

The network runs once per frame (in the checkpoint's precision setting, default auto); each variant
then decodes and solves the same outputs and is scored with rtm3d-eval's rules. Printed: Car /
Pedestrian / Cyclist loose AP_BEV and AP3D, moderate, R40; Car strict AP2D and strict AP3D@0.7.
Make unseen synthetic frames with e.g. ``rtm3d-synth /tmp/test --frames 200 --seed 7777``.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch
from tqdm import tqdm

from rtm3d_core.deploy.checkpoint import load_checkpoint
from rtm3d_core.training.data import KittiDataset
from rtm3d_core.inference.decode import decode_image
from rtm3d_core.core.detection import detections_to_kitti
from rtm3d_core.evaluation import evaluate_objects, moderate_ap
from rtm3d_core.core.precision import PRECISIONS, resolve_precision
from rtm3d_core.core.preprocess import native_transform


def variants(config):
    """(name, decode config, solver config) of every row, in the printed order."""
    d, s = config.decode, config.solver
    on, off = replace(d, snap=True), replace(d, snap=False)
    paper = replace(s, energy="paper")
    cal = replace(s, energy="calibrated", depth_term=True, ground_term=True)
    return [
        ("priors only (no solver)", d, replace(s, max_iterations=0)),
        ("paper energy, snap", on, paper),
        ("paper energy, no snap", off, paper),
        ("calibrated, snap", on, replace(cal, depth_term=False, ground_term=False)),
        ("calibrated + depth, snap", on, replace(cal, ground_term=False)),
        ("calibrated + depth + fixed ground, snap", on, replace(cal, ground_per_image=False)),
        ("calibrated + depth + ground, no snap", off, cal),
        ("calibrated + depth + ground, snap, heatmap score", replace(on, depth_score_scale=0.0), cal),
        ("calibrated + depth + ground, snap", on, cal),
    ]


def row(result):
    def ap(setting, cls, metric):
        return moderate_ap(result, setting, cls, metric)

    return {
        "Car bev": ap("loose", "Car", "bev"), "Car 3d": ap("loose", "Car", "3d"),
        "Ped bev": ap("loose", "Pedestrian", "bev"), "Ped 3d": ap("loose", "Pedestrian", "3d"),
        "Cyc bev": ap("loose", "Cyclist", "bev"), "Cyc 3d": ap("loose", "Cyclist", "3d"),
        "Car 2d strict": ap("strict", "Car", "2d"), "Car 3d@0.7": ap("strict", "Car", "3d"),
    }


def print_row(name: str, r: dict, first: bool, width: int) -> None:
    """One table row (``r``: column -> value), preceded by the header on the ``first`` row."""
    if first:
        print(f"{'pipeline':<{width}}" + "".join(f"{c:>14}" for c in r))
    print(f"{name:<{width}}" + "".join(f"{v:>14.1f}" for v in r.values()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--data", type=Path, required=True, help="KITTI-layout root with labels (e.g. rtm3d-synth output)")
    p.add_argument("--split", default=None, help="split name or file (default: every labelled frame)")
    p.add_argument("--frames", type=int, default=None, help="first N frames only")
    p.add_argument("--precision", default="auto", choices=list(PRECISIONS))
    p.add_argument("--json", type=Path, default=None, help="also write the table as JSON here")
    args = p.parse_args(argv)
    model, config, dim_stats, _ = load_checkpoint(args.checkpoint)
    precision = resolve_precision(args.precision, "cpu")
    precision.prepare_model(model)
    dataset = KittiDataset(args.data, args.split, config, dim_stats, train=False)
    n = len(dataset) if args.frames is None else min(args.frames, len(dataset))
    rows = variants(config)
    preds = [[] for _ in rows]
    gts = []
    with torch.inference_mode():
        for i in tqdm(range(n), desc="ablation", unit="frame"):
            x, _, meta = dataset[i]
            outputs = precision.run(model, x[None])
            transform = native_transform(meta.image_size, tuple(config.model.input_size), config.model.input_convention)
            for k, (_, dcfg, scfg) in enumerate(rows):
                dets = decode_image(outputs, meta.P, transform, config.model.class_names, dim_stats, dcfg, scfg,
                                    config.model.head_layout)
                preds[k].append(detections_to_kitti(dets))
            gts.append(dataset.labels(i))
    table = {}
    print(f"\n{args.checkpoint} on {n} frames of {args.data} ({precision.describe()}); "
          f"sigmas: {config.solver.calibration or 'uncalibrated defaults'}")
    for k, (name, _, _) in enumerate(rows):
        table[name] = r = row(evaluate_objects(gts, preds[k]))
        print_row(name, r, k == 0, 50)
    if args.json:
        args.json.write_text(json.dumps({"checkpoint": str(args.checkpoint), "frames": n, "rows": table}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
