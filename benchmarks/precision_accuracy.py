"""Does bf16 change the boxes? One checkpoint on the same frames in fp32 and in bf16 (one run).

    .venv/bin/python benchmarks/precision_accuracy.py CKPT --data SYNTH_ROOT [--frames N]

Prints Car / Pedestrian / Cyclist AP2D, AP_BEV and AP3D (moderate, R40, loose and strict) in both
precisions with their difference, the median |location difference| of the boxes matched between the
two (same class, nearest projected centre), and the network time per frame of each. Targets (issue 9):
every AP within 1.0 point, median |delta location| <= 2 cm.

Why an AP moves while the boxes hardly do: a box counts as found when its IoU with its label is at
least the class's threshold (loose 3D: 0.5 Car, 0.25 Pedestrian/Cyclist), so a centimetre can move a
box that sits just at the threshold across it. For each class the script counts the boxes matched
between the precisions whose best loose-3D IoU with a label of their class lies on different sides of
the threshold ("crossings": found only in bf16 / only in fp32, out of the boxes that have a label
with IoU > 0): an AP difference made of a handful of crossings in both directions is the noise of
that frame set, not a shift of the boxes.
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np
from tqdm import tqdm

from rtm3d_core.training.data import resolve_split
from rtm3d_core.core.detection import detections_to_kitti
from rtm3d_core.inference.detector import Detector
from rtm3d_core.evaluation import evaluate_objects, moderate_ap
from rtm3d_core.evaluation.rotated_iou import iou_3d
from rtm3d_core.kitti import read_calib, read_label

CLASSES = ("Car", "Pedestrian", "Cyclist")
CELLS = [("strict", "2d"), ("loose", "bev"), ("loose", "3d"), ("strict", "bev"), ("strict", "3d")]
LOOSE_3D = {"Car": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25}


def best_label_iou(det, labels) -> float:
    """The detection's largest 3D IoU with a label of its class (0 without one)."""
    same = np.flatnonzero(labels.type == det.class_name)
    if not same.size:
        return 0.0
    box = np.r_[det.location, det.dimensions, det.rotation_y][None]
    gt = np.c_[labels.location[same], labels.dimensions[same], labels.rotation_y[same]]
    return float(iou_3d(box, gt).max())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--split", default=None)
    p.add_argument("--frames", type=int, default=None)
    p.add_argument("--low", default="bf16", help="the reduced precision to compare with fp32 (default bf16)")
    args = p.parse_args(argv)
    frames = resolve_split(args.data, args.split)[: args.frames]
    detectors = {name: Detector.from_checkpoint(args.checkpoint, precision=name) for name in ("fp32", args.low)}
    preds = {name: [] for name in detectors}
    net_ms = {name: [] for name in detectors}
    deltas, gts = [], []
    crossings = {c: [0, 0, 0] for c in CLASSES}  # found only in low, found only in fp32, boxes near a label
    for frame in tqdm(frames, desc="frames"):
        image = cv2.imread(str(args.data / "training" / "image_2" / f"{frame}.png"), cv2.IMREAD_COLOR)
        P = read_calib(args.data / "training" / "calib" / f"{frame}.txt").P2
        gts.append(read_label(args.data / "training" / "label_2" / f"{frame}.txt"))
        dets = {}
        for name, det in detectors.items():
            dets[name], timing = det.detect(image, P)
            net_ms[name].append(timing["network"])
            preds[name].append(detections_to_kitti(dets[name]))
        for a in dets["fp32"]:
            same = [b for b in dets[args.low] if b.class_name == a.class_name]
            if same:
                b = min(same, key=lambda b: np.linalg.norm(b.keypoints[8] - a.keypoints[8]))
                deltas.append(float(np.linalg.norm(b.location - a.location)))
                if a.class_name in crossings:
                    ia, ib = best_label_iou(a, gts[-1]), best_label_iou(b, gts[-1])
                    t, count = LOOSE_3D[a.class_name], crossings[a.class_name]
                    count[0] += ib >= t > ia
                    count[1] += ia >= t > ib
                    count[2] += max(ia, ib) > 0
    results = {name: evaluate_objects(gts, preds[name]) for name in detectors}
    print(f"\n{args.checkpoint} on {len(frames)} frames of {args.data}; moderate, R40")
    print(f"{'class':<11}{'metric':<12}{'fp32':>8}{args.low:>8}{'delta':>8}")
    worst = 0.0
    for cls in CLASSES:
        for setting, metric in CELLS:
            v = [moderate_ap(results[n], setting, cls, metric) for n in ("fp32", args.low)]
            worst = max(worst, abs(v[1] - v[0]))
            print(f"{cls:<11}{setting + ' ' + metric:<12}{v[0]:>8.2f}{v[1]:>8.2f}{v[1] - v[0]:>+8.2f}")
    print(f"largest |delta AP| {worst:.2f} points (target <= 1.0)")
    if deltas:
        print(f"boxes matched: {len(deltas)}; |delta location| median {100 * statistics.median(deltas):.2f} cm, "
              f"90th percentile {100 * np.percentile(deltas, 90):.2f} cm (target median <= 2 cm)")
    print(f"loose-3D threshold crossings between the precisions (found only in {args.low} / only in fp32, "
          "of the matched boxes overlapping a label): "
          + ", ".join(f"{c} {v[0]} / {v[1]} of {v[2]}" for c, v in crossings.items()))
    print("network ms/frame (median): " + ", ".join(f"{n} {statistics.median(v):.1f}" for n, v in net_ms.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
