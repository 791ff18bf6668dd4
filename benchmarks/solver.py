"""Batched keypoint solver vs per-object scipy least_squares on the same energy, in one run.

    .venv/bin/python benchmarks/solver.py [--repeats 200] [--noise-table]

Prints ms/frame for 1, 10, 30 and 100 objects (medians), the ratio, and with --noise-table the
solver's location error against keypoint noise at 5-50 m for both energies (``--energy``: the default
calibrated one, with sigmas matching the simulated noise, or the paper's). Targets on the 2-core dev machine:
30 objects <= 2 ms per frame and >= 30x faster than per-object scipy.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # tiny matrices: threads only add overhead
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from scipy.optimize import least_squares

from rtm3d_core.core.geometry import project_keypoints, wrap_angle
from rtm3d_core.core.config import SolverConfig
from rtm3d_core.solver.solve import PriorSigmas, initial_parameters, residuals_single, solve

P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791],
               [0.0, 0.0, 1.0, 0.002745884]])


def make_objects(rng, n, noise_px, z_range=(5.0, 50.0)):
    """Random cars, their noisy keypoints and noisy network-like priors."""
    z = rng.uniform(*z_range, n)
    loc = np.stack([rng.uniform(-0.35, 0.35, n) * z, rng.uniform(1.4, 1.8, n), z], 1)
    dims = np.stack([rng.normal(1.53, 0.13, n), rng.normal(1.62, 0.1, n), rng.normal(3.89, 0.41, n)], 1)
    ry = rng.uniform(-np.pi, np.pi, n)
    kp = project_keypoints(P2, loc, dims, ry) + rng.normal(0.0, noise_px, (n, 9, 2))
    conf = rng.uniform(0.3, 1.0, (n, 9))
    priors = (dims + rng.normal(0, 0.05, dims.shape), wrap_angle(ry + rng.normal(0, 0.05, n)),
              z * rng.uniform(0.9, 1.1, n))
    return loc, kp, conf, priors


def sigmas(n, noise_px):
    """The calibrated energy's sigmas for make_objects' noise (what rtm3d_core.training.calibrate would measure)."""
    return PriorSigmas.uniform(n, keypoint=max(noise_px, 0.5), dimensions=(0.05, 0.05, 0.05), yaw=0.05,
                               log_depth=0.058)  # uniform 0.9-1.1 depth factor: std of log ~ 0.058


def time_batched(kp, conf, priors, repeats, cfg):
    sig = sigmas(len(kp), 2.0)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        solve(kp, conf, P2, *priors, config=cfg, sigmas=sig)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def time_scipy(kp, conf, priors, repeats, cfg):
    p0, w = initial_parameters(kp, conf, P2, *priors, config=cfg, sigmas=sigmas(len(kp), 2.0))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(len(kp)):
            least_squares(residuals_single, p0[i], method="lm",
                          args=(kp[i], w.row(i), P2, priors[0][i], priors[1][i]))
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def noise_table(rng, cfg, n=400):
    print(f"\nlocation error (median / 90th percentile, metres) vs keypoint noise, {cfg.energy} energy"
          + (" with depth term" if cfg.energy == "calibrated" and cfg.depth_term else ""))
    print(f"{'noise px':>9} " + " ".join(f"{f'{a}-{b} m':>16}" for a, b in [(5, 15), (15, 30), (30, 50)]))
    for noise in (0.0, 1.0, 2.0, 4.0):
        cells = []
        for z_range in [(5, 15), (15, 30), (30, 50)]:
            loc, kp, conf, priors = make_objects(rng, n, noise, z_range)
            res = solve(kp, conf, P2, *priors, config=cfg, sigmas=sigmas(n, noise))
            err = np.linalg.norm(res.location - loc, axis=1)
            cells.append(f"{np.median(err):7.3f} / {np.percentile(err, 90):6.3f}")
        print(f"{noise:9.1f} " + " ".join(f"{c:>16}" for c in cells))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=200, help="timed repeats per size (median reported)")
    parser.add_argument("--noise-table", action="store_true", help="also print location error vs noise")
    parser.add_argument("--energy", choices=["calibrated", "paper"], default="calibrated")
    args = parser.parse_args(argv)
    cfg = SolverConfig(energy=args.energy)
    rng = np.random.default_rng(0)
    print(f"{args.energy} energy")
    print(f"{'objects':>7} {'batched ms':>11} {'scipy ms':>10} {'ratio':>7}")
    for n in (1, 10, 30, 100):
        _, kp, conf, priors = make_objects(rng, n, 2.0)
        ours = time_batched(kp, conf, priors, args.repeats, cfg)
        ref = time_scipy(kp, conf, priors, max(3, args.repeats // max(1, n)), cfg)
        print(f"{n:7d} {ours:11.3f} {ref:10.2f} {ref / ours:6.1f}x")
    if args.noise_table:
        noise_table(rng, cfg)
        if args.energy == "calibrated":
            noise_table(rng, SolverConfig(energy="paper"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
