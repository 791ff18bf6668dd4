"""What the box flow (rtm3d_core.tracking.box_flow) costs and how well it measures, on rendered drives.

    .venv/bin/python benchmarks/box_flow.py [--sequences 2] [--frames 40] [--seed 9300]

For every labelled car seen in two consecutive frames of ``--sequences`` coherent drives (rtm3d-synth's
renderer, KITTI's camera, 10 fps), measures the flow of its labelled box from the first frame to the
second (the other labelled boxes as occluders, the camera's rotation from the drive's poses) and prints,
per range: how often a measurement came back, the robust sigma and median of its error as a range rate
(m/s, against the labels' motion), the median NEES of the depth component with the tracker's default
sigma factor (0.45 when it fits: chi-square, 1 degree of freedom), and the time per car (median, ms).
No network runs: this is the flow alone, with the labels' boxes; benchmarks/tracking.py measures it
inside the tracker on the model's boxes.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np

from rtm3d_core.synth.sequences import render_drive
from rtm3d_core.tracking import TrackerConfig
from rtm3d_core.tracking.box_flow import measure_box_flow

RANGES = ((0.0, 20.0), (20.0, 30.0), (30.0, 40.0), (40.0, 60.0))


def measure_drive(seed: int, sequence: int, frames: int, rows: list, times: list) -> None:
    previous = None
    for frame in render_drive(seed, sequence, frames, 10.0):
        gray = cv2.cvtColor(frame.image_left, cv2.COLOR_BGR2GRAY)
        if previous is not None:
            (a, a_gray), b = previous, frame
            rotation = b.pose[:, :3].T @ a.pose[:, :3]
            later = {int(t): j for j, t in enumerate(b.tracks.track_id) if t >= 0}
            oa, ob = a.tracks.objects, b.tracks.objects
            boxes = np.column_stack([oa.location, oa.dimensions, oa.rotation_y])
            for i, tid in enumerate(a.tracks.track_id):
                if tid < 0 or int(tid) not in later or oa.type[i] != "Car" or oa.location[i][2] > 60.0:
                    continue
                j = later[int(tid)]
                t0 = time.perf_counter()
                m = measure_box_flow(a_gray, gray, a.calib.P2, oa.bbox[i], ob.bbox[j], oa.location[i],
                                     oa.dimensions[i], float(oa.rotation_y[i]), rotation,
                                     np.delete(boxes, i, axis=0))
                times.append((time.perf_counter() - t0) * 1e3)
                true = ob.location[j] - rotation @ oa.location[i]
                rows.append((oa.location[i][2], np.nan if m is None else 10.0 * (m.translation[2] - true[2]),
                             np.nan if m is None else (m.translation[2] - true[2]) ** 2 / m.covariance[2, 2]))
        previous = (frame, gray)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequences", type=int, default=2)
    p.add_argument("--frames", type=int, default=40, help="frames per drive (10 fps)")
    p.add_argument("--seed", type=int, default=9300, help="drives' seed (default 9300: tuning drives)")
    args = p.parse_args()
    cv2.setNumThreads(1)
    rows, times = [], []
    for s in range(args.sequences):
        measure_drive(args.seed, s, args.frames, rows, times)
    r = np.array(rows)
    factor = TrackerConfig().flow_sigma_scale ** 2
    print(f"box flow of the labelled cars, {args.sequences} drives x {args.frames} frames (seed {args.seed}):")
    for lo, hi in RANGES:
        m = (r[:, 0] >= lo) & (r[:, 0] < hi)
        if not m.any():
            continue
        ok = m & np.isfinite(r[:, 1])
        e = r[ok, 1]
        sigma = 1.4826 * np.median(np.abs(e - np.median(e))) if len(e) else float("nan")
        print(f"  {lo:4.0f}-{hi:3.0f} m: {ok.sum():4d} of {m.sum():4d} measured; range-rate error robust sigma "
              f"{sigma:.2f} m/s, median {np.median(e):+.2f}; median NEES {np.median(r[ok, 2]) / factor:.2f} "
              "(0.45 fits)")
    print(f"time: median {statistics.median(times):.2f} ms a car ({len(times)} cars)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
