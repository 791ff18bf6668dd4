"""The far-field pass (rtm3d_core.inference.far_field) and the per-image ground (rtm3d_core.solver.ground), measured:
KITTI AP of a checkpoint on a labelled synthetic set with the pass off, at its defaults and with other
depths and classes, and with the fixed ground plane.

    .venv/bin/python benchmarks/far_field.py CKPT --data SYNTH_ROOT [--frames N] [--json OUT]

Each frame's two network passes (the first pass and the zoomed view) run once; every row then
decodes, solves and merges the same outputs, and is scored with rtm3d-eval's rules in memory.
Printed: Car / Pedestrian / Cyclist moderate loose AP_BEV and AP3D (R40), Car strict AP2D and strict
AP3D@0.7, and how many frames the second pass runs on at each setting.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import torch
from tqdm import tqdm

from benchmarks.ablation import print_row, row
from rtm3d_core.core.detection import detections_to_kitti
from rtm3d_core.inference.detector import Detector
from rtm3d_core.core.precision import PRECISIONS
from rtm3d_core.evaluation import evaluate_objects
from rtm3d_core.inference.far_field import (FarFieldConfig, far_field_solver, far_field_transform, merge_far_field,
                                  needs_far_field, view_box)
from rtm3d_core.kitti import read_calib, read_label

ALL = ("Car", "Pedestrian", "Cyclist")


def variants():
    """(name, FarFieldConfig, ground per image) of every row, in the printed order."""
    return [
        ("fixed ground, one pass", FarFieldConfig(zoom=0), False),
        ("fixed ground, far-field pass", FarFieldConfig(), False),
        ("per-image ground, one pass", FarFieldConfig(zoom=0), True),
        ("per-image ground, far field beyond 30 m", FarFieldConfig(min_depth=30.0), True),
        ("per-image ground, far field beyond 35 m", FarFieldConfig(min_depth=35.0), True),
        ("per-image ground, far field for Ped + Cyc", FarFieldConfig(classes=("Pedestrian", "Cyclist")), True),
        ("per-image ground, far field (default)", FarFieldConfig(), True),
    ]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--data", type=Path, required=True, help="KITTI-layout root with labels (e.g. rtm3d-synth output)")
    p.add_argument("--frames", type=int, default=None, help="first N frames only")
    p.add_argument("--precision", default="auto", choices=list(PRECISIONS))
    p.add_argument("--json", type=Path, default=None, help="also write the table as JSON here")
    args = p.parse_args(argv)
    detector = Detector.from_checkpoint(args.checkpoint, precision=args.precision)
    images = sorted((args.data / "training" / "image_2").glob("*.png"))[: args.frames]
    zoom = FarFieldConfig().zoom
    cache = []
    with torch.inference_mode():
        for path in tqdm(images, desc="network", unit="frame"):
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            P = read_calib(args.data / "training" / "calib" / f"{path.stem}.txt").P2
            x, first = detector.preprocess(image, P)
            zoomed = far_field_transform(first, P[:2, 2] / P[2, 2], zoom)
            x2, _ = detector.preprocess(image, P, zoomed)
            cache.append((P, first, zoomed, detector.runner(x), detector.runner(x2),
                          read_label(args.data / "training" / "label_2" / f"{path.stem}.txt")))
    gts = [c[-1] for c in cache]
    solver, dcfg = detector.config.solver, detector.config.decode
    print(f"\n{args.checkpoint} on {len(cache)} frames of {args.data} ({detector.backend_description}); "
          "per-image ground: "
          f"{'calibrated' if solver.ground_from_image else 'NOT calibrated (fixed plane in every row)'}")
    table = {}
    for name, far, per_image in variants():
        scfg = replace(solver, ground_per_image=per_image)
        preds, ran = [], 0
        for P, first, zoomed, out1, out2, _ in cache:
            dets, ground = detector.decode_outputs(out1, P, first, dcfg, scfg)
            box = view_box(zoomed)
            if far.enabled and needs_far_field(dets, box, far):
                ran += 1
                second, _ = detector.decode_outputs(out2, P, zoomed, dcfg, far_field_solver(scfg, ground),
                                                    depth_scale=zoom)
                dets = merge_far_field(dets, second, box, far)
            preds.append(detections_to_kitti(dets))
        r = row(evaluate_objects(gts, preds))
        r["second pass %"] = 100.0 * ran / max(len(cache), 1)
        print_row(name, r, not table, 44)
        table[name] = r
    if args.json:
        args.json.write_text(json.dumps({"checkpoint": str(args.checkpoint), "frames": len(cache), "rows": table},
                                        indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
