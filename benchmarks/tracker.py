"""Time of one Tracker.update (rtm3d_core.tracking) for 30 objects: 30 detections a frame, 200 frames.

    .venv/bin/python benchmarks/tracker.py [--objects 30] [--frames 200] [--repeats 3]

Simulated cars on a 60 x 60 m patch ahead of the camera, each at constant velocity, detected every
frame with noise drawn from the covariance they carry (sigma growing with depth), at 10 Hz. Prints the
median milliseconds per frame (after the first min_hits frames, while every track is confirmed and
matched) without ego poses and with them (the node with odometry: a pose per frame, the camera turning
slowly, so every detection and covariance is rotated into the tracking frame and back), the target
(<= 1 ms per frame on the 2-core dev machine), the CPU model (lscpu's Model name) and whether
/proc/cpuinfo lists AMX.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # tiny matrices: threads only add overhead
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from rtm3d_core.core.detection import Detection
from rtm3d_core.tracking import Tracker

TARGET_MS = 1.0


def cpu_model() -> str:
    """lscpu's Model name, and whether the CPU flags include AMX."""
    try:
        lines = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout.splitlines()
    except OSError:
        lines = []
    model = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("Model name")), "unknown")
    try:
        amx = " amx" in Path("/proc/cpuinfo").read_text()
    except OSError:
        amx = False
    return f"{model} (AMX {'yes' if amx else 'no'}, {os.cpu_count()} logical CPUs)"


def simulate(rng: np.random.Generator, objects: int, frames: int, dt: float):
    """Per frame, the detections of ``objects`` cars spread on a grid (so they stay apart) moving at
    constant velocity, heading where they go; their covariance's sigma grows with depth."""
    grid = int(np.ceil(np.sqrt(objects)))
    cells = np.stack(np.meshgrid(np.arange(grid), np.arange(grid)), -1).reshape(-1, 2)[:objects]
    start = np.stack([-30.0 + 60.0 * (cells[:, 0] + 0.5) / grid, 5.0 + 60.0 * (cells[:, 1] + 0.5) / grid], 1)
    velocity = rng.uniform(-1.0, 1.0, (objects, 2))
    yaw = np.arctan2(-velocity[:, 1], velocity[:, 0])  # cars head where they go: heading (cos yaw, -sin yaw)
    out = []
    for k in range(frames):
        xz = start + velocity * dt * k
        sigma = np.stack([0.02 * xz[:, 1] + 0.05, 0.05 * xz[:, 1] + 0.1], 1)
        noisy = xz + rng.normal(0.0, 1.0, xz.shape) * sigma
        dets = []
        for i in range(objects):
            cov = np.diag([sigma[i, 0] ** 2, 0.05 ** 2, sigma[i, 1] ** 2, 0.1 ** 2])
            dets.append(Detection("Car", 0.8, np.array([100.0, 100.0, 200.0, 160.0]),
                                  np.array([noisy[i, 0], 1.6, noisy[i, 1]]), np.array([1.5, 1.6, 3.9]),
                                  float(yaw[i] + rng.normal(0.0, 0.1)), 0.0, covariance=cov))
        out.append(dets)
    return out


def ego_pose(k: int, dt: float) -> np.ndarray:
    """World_from_camera of frame ``k``: the camera turning at 0.02 rad/s, nearly still so the simulated
    cars (in the camera frame) stay where they are."""
    a = 0.02 * k * dt
    pose = np.eye(4)
    pose[[0, 0, 2, 2], [0, 2, 0, 2]] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
    pose[2, 3] = 0.01 * k
    return pose


def time_updates(frames, dt: float, min_hits: int, posed: bool = False) -> list:
    """Seconds of each update after the first min_hits frames (one fresh tracker)."""
    tracker = Tracker()
    times = []
    for k, dets in enumerate(frames):
        pose = ego_pose(k, dt) if posed else None
        start = time.perf_counter()
        tracker.update(dets, k * dt, ego_pose=pose)
        elapsed = time.perf_counter() - start
        if k >= min_hits:
            times.append(elapsed)
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=30)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3, help="runs over the same frames; the best median counts")
    args = parser.parse_args(argv)
    dt = 0.1
    frames = simulate(np.random.default_rng(0), args.objects, args.frames, dt)
    min_hits = Tracker().config.min_hits
    print(f"CPU: {cpu_model()}")
    for posed in (False, True):
        medians = [statistics.median(time_updates(frames, dt, min_hits, posed)) * 1e3 for _ in range(args.repeats)]
        tracker = Tracker()
        for k, dets in enumerate(frames):
            tracks = tracker.update(dets, k * dt, ego_pose=ego_pose(k, dt) if posed else None)
        print(f"{'with ego poses' if posed else 'without poses '}: {args.objects} objects, {args.frames} frames, "
              f"{len(tracks)} tracks out in the last frame; Tracker.update median {min(medians):.3f} ms per frame "
              f"(runs: {', '.join(f'{m:.3f}' for m in medians)}); target <= {TARGET_MS:.1f} ms on the 2-core "
              "dev machine")
    return 0


if __name__ == "__main__":
    sys.exit(main())
