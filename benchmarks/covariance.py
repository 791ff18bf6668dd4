"""Are the solver's per-object sigmas honest? Coverage of the box-centre errors on labelled frames.

    .venv/bin/rtm3d-synth /tmp/synth13 --frames 100 --seed 7777        # frames the demo model never saw
    .venv/bin/python benchmarks/covariance.py models/rtm3d_demo.pt --data /tmp/synth13 [--class Car]

Each detection of the class is matched to a label of the same class (greedy, best score first, 2D
IoU of the projected box with the label's box >= 0.5 — a 2D criterion, so large 3D errors are not
dropped from the statistics). For every match it compares the error of the box centre's x and z
with the sigma of ``Detection.covariance`` and prints the share within 1 sigma and 2 sigma (a
calibrated Gaussian: 68.3 % and 95.4 %; issue 13's target: 55-80 % and 85-99 %), by depth too, and
the scalar ``inflation`` that would make the 1-sigma share 68.3 % (the median of |error| / sigma
over 0.6745).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np
from tqdm import tqdm

from rtm3d_core.training.data import resolve_split
from rtm3d_core.inference.detector import Detector
from rtm3d_core.evaluation.rotated_iou import image_box_iou
from rtm3d_core.kitti import read_calib, read_label
from rtm3d_core.solver.uncertainty import sigma_shares

MIN_IOU = 0.5
HALF_NORMAL_MEDIAN = 0.6745  # median of |N(0, 1)|
DEPTH_BINS = ((0.0, 20.0), (20.0, 40.0), (40.0, np.inf))


def matched_errors(detector: Detector, root: Path, frames: List[str], class_name: str, progress: bool = True):
    """(errors [M, 2], sigmas [M, 2], true depth [M]) of x and z of the matched box centres."""
    errors, sigmas, depth = [], [], []
    for frame in tqdm(frames, desc="frames", disable=not progress):
        image = cv2.imread(str(root / "training" / "image_2" / f"{frame}.png"), cv2.IMREAD_COLOR)
        P = read_calib(root / "training" / "calib" / f"{frame}.txt").P2
        labels = read_label(root / "training" / "label_2" / f"{frame}.txt")
        gt = np.flatnonzero(labels.type == class_name)
        dets = sorted((d for d in detector(image, P) if d.class_name == class_name and d.covariance is not None),
                      key=lambda d: -d.score)
        if not len(gt) or not dets:
            continue
        iou = image_box_iou(np.stack([d.box2d for d in dets]), labels.bbox[gt])
        used = set()
        for i, det in enumerate(dets):
            order = [j for j in np.argsort(-iou[i]) if iou[i, j] >= MIN_IOU and j not in used]
            if not order:
                continue
            j = order[0]
            used.add(j)
            truth = labels.location[gt[j]].copy()  # x and z of the centre equal the bottom centre's
            errors.append(det.center[[0, 2]] - truth[[0, 2]])
            sigmas.append(np.sqrt(np.diag(det.covariance)[[0, 2]]))
            depth.append(truth[2])
    return np.array(errors).reshape(-1, 2), np.array(sigmas).reshape(-1, 2), np.array(depth)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--data", type=Path, required=True, help="KITTI-layout root with labels")
    p.add_argument("--split", default=None, help="split name or file (default: every labelled frame)")
    p.add_argument("--frames", type=int, default=None)
    p.add_argument("--class", dest="class_name", default="Car")
    p.add_argument("--precision", default="auto")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    frames = resolve_split(args.data, args.split)[: args.frames]
    detector = Detector.from_checkpoint(args.checkpoint, precision=args.precision)
    errors, sigmas, depth = matched_errors(detector, args.data, frames, args.class_name, not args.quiet)
    print(f"{args.checkpoint} on {len(frames)} frames of {args.data}: {len(errors)} matched {args.class_name}s "
          f"(2D IoU >= {MIN_IOU}); calibration: {detector.config.solver.calibration or 'none'}")
    if not len(errors):
        print("no matches")
        return 1
    print(f"{'axis':<5}{'depth':<10}{'n':>5}{'<=1 sigma':>11}{'<=2 sigma':>11}{'median sigma m':>16}{'inflation':>11}")
    for k, axis in enumerate(("x", "z")):
        for lo, hi in ((0.0, np.inf),) + DEPTH_BINS:
            sel = (depth >= lo) & (depth < hi)
            if not sel.any():
                continue
            one, two = sigma_shares(errors[sel, k], sigmas[sel, k])
            inflation = float(np.median(np.abs(errors[sel, k]) / sigmas[sel, k])) / HALF_NORMAL_MEDIAN
            label = "all" if hi == np.inf and lo == 0 else f"{lo:.0f}-{hi:.0f} m"
            print(f"{axis:<5}{label:<10}{int(sel.sum()):>5}{one:>11.1%}{two:>11.1%}"
                  f"{float(np.median(sigmas[sel, k])):>16.3f}{inflation:>11.2f}")
    print("target: 55-80 % within 1 sigma, 85-99 % within 2 sigma (Gaussian: 68.3 %, 95.4 %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
