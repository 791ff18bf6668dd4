"""Speed of the tracking evaluator (rtm3d_core.evaluation.tracking) on generated sequences.

    .venv/bin/python benchmarks/eval_tracking_speed.py [--sequences 20] [--frames 100] [--objects 12] [--seed 0]

Writes ``--sequences`` sequences of ``--frames`` frames with ``--objects`` ground-truth tracks alive at a
time (Car, Pedestrian, Cyclist, some Van, DontCare regions) and perturbed predictions (10 % dropped,
jitter, false boxes, id changes) as KITTI tracking files in a temporary folder, then times, for each
similarity: reading and scoring (evaluate_tracking, what the command does) and scoring alone
(evaluate_pairs on sequences already read). Best of ``--repeat`` runs.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from rtm3d_core.evaluation.tracking import (TrackingEvalConfig, evaluate_pairs, evaluate_tracking, make_similarity,
                                            read_sequence_pair)
from rtm3d_core.kitti.labels import KittiObjects
from rtm3d_core.kitti.tracking import KittiTracks, write_tracking_label

CLASSES = np.array(["Car", "Car", "Car", "Van", "Pedestrian", "Cyclist"])


def _ground_truth(rng: np.random.Generator, frames: int, objects: int) -> KittiTracks:
    rows = []
    next_id = 0
    for _ in range(objects * 2):  # tracks of random span: about ``objects`` alive per frame
        start = int(rng.integers(0, frames))
        span = int(rng.integers(frames // 4, frames))
        cls = str(rng.choice(CLASSES))
        x, z, vx, vz = rng.uniform(-15, 15), rng.uniform(5, 70), rng.normal(0, 0.1), rng.normal(0, 0.5)
        for t in range(start, min(frames, start + span)):
            zt = max(3.0, z + vz * (t - start))
            u, h = 610 + 720 * (x + vx * (t - start)) / zt, 720 * 1.5 / zt
            rows.append((t, next_id, cls, (u - h, 180 - h / 2, u + h, 180 + h / 2), (x, 1.6, zt)))
        next_id += 1
    for t in range(frames):
        rows.append((t, -1, "DontCare", (1000, 150, 1100, 200), (-1000, -1000, -1000)))
    rows.sort(key=lambda r: r[0])
    return _tracks(rows, None)


def _tracks(rows, score) -> KittiTracks:
    n = len(rows)
    objects = KittiObjects([r[2] for r in rows], np.zeros(n), np.zeros(n, np.int64), np.zeros(n),
                           [r[3] for r in rows], np.tile([1.5, 1.6, 3.9], (n, 1)), [r[4] for r in rows], np.zeros(n),
                           score)
    return KittiTracks([r[0] for r in rows], [r[1] for r in rows], objects)


def _predictions(rng: np.random.Generator, gt: KittiTracks) -> KittiTracks:
    real = gt[(gt.track_id >= 0) & (rng.random(len(gt)) > 0.1)]
    o = real.objects
    size = np.concatenate([o.bbox[:, 2:] - o.bbox[:, :2]] * 2, axis=1)
    bbox = o.bbox + rng.normal(0, 0.06, o.bbox.shape) * size
    location = o.location + rng.normal(0, 0.04, o.location.shape) * o.location[:, 2:3]
    ids = real.track_id.copy()
    ids[(ids % 5 == 0) & (real.frame > real.frame.max() // 2)] += 10000  # some tracks change id
    types = np.where(o.type == "Van", "Car", o.type)
    rows = [(int(f), int(i), str(c), b, loc) for f, i, c, b, loc in zip(real.frame, ids, types, bbox, location)]
    for k in range(len(rows) // 10):  # false boxes
        u, h = rng.uniform(50, 1150), rng.uniform(20, 120)
        rows.append((int(rng.integers(0, real.frame.max() + 1)), 20000 + k, str(rng.choice(CLASSES[[0, 4, 5]])),
                     (u, 150, u + h, 150 + h), (rng.uniform(-10, 10), 1.6, rng.uniform(5, 60))))
    rows.sort(key=lambda r: r[0])
    return _tracks(rows, rng.uniform(0.3, 1.0, len(rows)))


def _best(fn, repeat: int) -> str:
    """Best wall and CPU time of ``repeat`` runs (CPU time is the steadier one on a shared machine)."""
    wall, cpu = [], []
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return f"{min(wall):.2f} s wall / {min(cpu):.2f} s CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=20)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--objects", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        gt_dir, pred_dir = Path(tmp, "gt"), Path(tmp, "pred")
        gt_dir.mkdir()
        pred_dir.mkdir()
        for s in range(args.sequences):
            gt = _ground_truth(rng, args.frames, args.objects)
            write_tracking_label(gt_dir / f"{s:04d}.txt", gt)
            write_tracking_label(pred_dir / f"{s:04d}.txt", _predictions(rng, gt))
        pairs = [read_sequence_pair(f"{s:04d}", gt_dir / f"{s:04d}.txt", pred_dir / f"{s:04d}.txt")
                 for s in range(args.sequences)]
        n_gt = sum(int((p.gt.track_id >= 0).sum()) for p in pairs)
        n_pred = sum(len(p.pred) for p in pairs)
        print(f"{args.sequences} sequences x {args.frames} frames: {n_gt} ground-truth boxes, {n_pred} predicted; "
              f"classes Car, Pedestrian, Cyclist; best of {args.repeat}")
        for name in ("iou2d", "ground"):
            config = TrackingEvalConfig(similarity=make_similarity(name))
            total = _best(lambda: evaluate_tracking(gt_dir, pred_dir, config=config), args.repeat)
            scoring = _best(lambda: evaluate_pairs(pairs, config), args.repeat)
            car = evaluate_pairs(pairs, config).figures("Car")
            print(f"  {name:6s}: read + score {total}; score alone {scoring}; "
                  f"Car HOTA {100 * car['HOTA']:.1f} MOTA {100 * car['MOTA']:.1f} IDF1 {100 * car['IDF1']:.1f}")


if __name__ == "__main__":
    main()
