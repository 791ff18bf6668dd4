"""Time the KITTI evaluation (strict + loose settings) on a synthetic KITTI-val-sized set.

Generates ``--frames`` (default 3769, KITTI val) frames of plausible scenes: about
ten ground-truth objects per frame (cars, vans, pedestrians, cyclists, trucks,
DontCare areas) projected with a KITTI-like camera, and predictions made of
jittered ground truth (some missed) plus false positives, with scores. Files are
written into a temporary folder in KITTI format and evaluated through the public
:func:`rtm3d_core.evaluation.evaluate`, so file reading is part of the figure.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/eval_speed.py [--frames N] [--repeat R]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import List, Tuple

import numpy as np

from rtm3d_core.evaluation import evaluate, format_table
from rtm3d_core.kitti import KittiObjects, write_label

_P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]])
_IMAGE_W, _IMAGE_H = 1242, 375
# type, probability, mean (h, w, l)
_TYPES: Tuple[Tuple[str, float, Tuple[float, float, float]], ...] = (
    ("Car", 0.55, (1.53, 1.63, 3.88)), ("Van", 0.05, (2.21, 1.90, 5.08)),
    ("Pedestrian", 0.14, (1.76, 0.66, 0.84)), ("Person_sitting", 0.01, (1.27, 0.54, 0.80)),
    ("Cyclist", 0.06, (1.74, 0.60, 1.76)), ("Truck", 0.03, (3.25, 2.59, 10.1)),
    ("Misc", 0.03, (1.91, 1.51, 3.58)), ("DontCare", 0.13, (1.0, 1.0, 1.0)),
)


def _image_boxes(loc: np.ndarray, dims: np.ndarray, ry: np.ndarray) -> np.ndarray:
    """2D boxes of 3D boxes (bottom centre, y down) projected with P2, clipped to the image."""
    h, w, length = dims[:, 0:1], dims[:, 1:2], dims[:, 2:3]
    xs = np.concatenate([length, length, -length, -length, length, length, -length, -length], 1) / 2
    ys = np.concatenate([0 * h, 0 * h, 0 * h, 0 * h, -h, -h, -h, -h], 1)
    zs = np.concatenate([w, -w, -w, w, w, -w, -w, w], 1) / 2
    c, s = np.cos(ry)[:, None], np.sin(ry)[:, None]
    X = c * xs + s * zs + loc[:, 0:1]
    Y = ys + loc[:, 1:2]
    Z = -s * xs + c * zs + loc[:, 2:3]
    pts = np.stack([X, Y, Z, np.ones_like(X)], -1) @ _P2.T
    u, v = pts[..., 0] / pts[..., 2], pts[..., 1] / pts[..., 2]
    box = np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], 1)
    return np.clip(box, [0, 0, 0, 0], [_IMAGE_W - 1, _IMAGE_H - 1, _IMAGE_W - 1, _IMAGE_H - 1])


def synthetic_frame(rng: np.random.Generator, n_objects: int, duplicates: float = 0.0,
                    mean_fp: float = 2.0) -> Tuple[KittiObjects, KittiObjects]:
    """One frame: ground truth and predictions (jittered matches + false positives).

    ``duplicates``: mean number of extra jittered copies per detected object (a
    detector without NMS), which exercises the evaluator's slow path.
    """
    names = [t[0] for t in _TYPES]
    probs = np.array([t[1] for t in _TYPES])
    kinds = rng.choice(len(names), size=n_objects, p=probs / probs.sum())
    mean_dims = np.array([_TYPES[k][2] for k in kinds])
    dims = mean_dims * rng.normal(1.0, 0.08, size=mean_dims.shape)
    loc = np.stack([rng.uniform(-14, 14, n_objects), rng.normal(1.65, 0.1, n_objects),
                    rng.uniform(5, 65, n_objects)], 1)
    ry = rng.uniform(-np.pi, np.pi, n_objects)
    bbox = _image_boxes(loc, dims, ry)
    types = np.array([names[k] for k in kinds])
    dc = types == "DontCare"
    gt = KittiObjects(
        type=types, truncated=np.where(dc, -1, np.round(rng.uniform(0, 0.4, n_objects) ** 2, 2)),
        occluded=np.where(dc, -1, rng.integers(0, 3, n_objects)),
        alpha=np.where(dc, -10, ry - np.arctan2(loc[:, 0], loc[:, 2])), bbox=bbox,
        dimensions=np.where(dc[:, None], -1, dims), location=np.where(dc[:, None], -1000, loc),
        rotation_y=np.where(dc, -10, ry),
    )
    # predictions: 85% of the real objects, jittered, plus a few false positives
    real = np.flatnonzero(~dc & (rng.uniform(size=n_objects) < 0.85))
    real = np.repeat(real, 1 + rng.poisson(duplicates, len(real)))
    n_fp = int(rng.poisson(mean_fp))
    k = len(real)
    p_dims = np.concatenate([dims[real] * rng.normal(1.0, 0.05, (k, 3)),
                             np.array([_TYPES[0][2]] * n_fp).reshape(-1, 3)])
    jitter = rng.normal(0, 1, (k, 3)) * np.stack([np.full(k, 0.1), np.full(k, 0.03), 0.01 * loc[real, 2]], 1)
    p_loc = np.concatenate([loc[real] + jitter,
                            np.stack([rng.uniform(-14, 14, n_fp), np.full(n_fp, 1.65), rng.uniform(5, 65, n_fp)], 1)])
    p_ry = np.concatenate([ry[real] + rng.normal(0, 0.15, k), rng.uniform(-np.pi, np.pi, n_fp)])
    p_types = np.concatenate([types[real], rng.choice(["Car", "Pedestrian", "Cyclist"], n_fp)])
    p_types = np.where(p_types == "Van", "Car", p_types)
    p_box = np.concatenate([bbox[real] + rng.normal(0, 3, (k, 4)), _image_boxes(p_loc[k:], p_dims[k:], p_ry[k:])])
    pred = KittiObjects(
        type=p_types, truncated=np.zeros(k + n_fp), occluded=np.zeros(k + n_fp, dtype=int),
        alpha=p_ry - np.arctan2(p_loc[:, 0], p_loc[:, 2]), bbox=p_box, dimensions=p_dims, location=p_loc,
        rotation_y=p_ry, score=np.concatenate([rng.uniform(0.3, 1.0, k), rng.uniform(0.0, 0.7, n_fp)]),
    )
    return gt, pred


def write_dataset(root: Path, n_frames: int, seed: int = 0, duplicates: float = 0.0,
                  mean_fp: float = 2.0) -> Tuple[Path, Path]:
    """Write ``n_frames`` synthetic frames as ``root/label_2`` and ``root/pred``."""
    rng = np.random.default_rng(seed)
    gt_dir, pred_dir = root / "label_2", root / "pred"
    gt_dir.mkdir(parents=True)
    pred_dir.mkdir(parents=True)
    for i in range(n_frames):
        gt, pred = synthetic_frame(rng, int(rng.integers(6, 15)), duplicates, mean_fp)
        write_label(gt_dir / f"{i:06d}.txt", gt)
        write_label(pred_dir / f"{i:06d}.txt", pred)
    return gt_dir, pred_dir


def main(argv: List[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=3769)
    parser.add_argument("--repeat", type=int, default=1, help="runs; the median is reported")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duplicates", type=float, default=0.0,
                        help="mean extra copies per detected object (stress test; default 0)")
    parser.add_argument("--fp", type=float, default=2.0, help="mean false positives per frame (default 2)")
    parser.add_argument("--table", action="store_true", help="print the result table too")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        gt_dir, pred_dir = write_dataset(Path(tmp), args.frames, args.seed, args.duplicates, args.fp)
        n_gt = sum(1 for p in gt_dir.iterdir() for _ in p.open())
        n_pred = sum(1 for p in pred_dir.iterdir() for _ in p.open())
        print(f"generated {args.frames} frames ({n_gt} gt, {n_pred} predicted boxes) "
              f"in {time.perf_counter() - t0:.1f} s")
        times = []
        result = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            result = evaluate(gt_dir, pred_dir)
            times.append(time.perf_counter() - t0)
        if args.table and result is not None:
            print(format_table(result))
        print(f"evaluate (read + strict + loose), {args.frames} frames: median {statistics.median(times):.2f} s "
              f"over {len(times)} run(s): {', '.join(f'{t:.2f}' for t in times)}")


if __name__ == "__main__":
    main()
