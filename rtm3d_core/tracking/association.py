"""Which detection belongs to which track: gated optimal assignment on the Mahalanobis distance.

The cost of a (track, detection) pair is the squared Mahalanobis distance of the detection's
ground-plane position (x, z) from the track's predicted one under the innovation covariance
S = H P H^T + R (the track's predicted position covariance plus the detection's own). Pairs of
different classes, or farther than the gate, are never matched; among the rest the assignment with
the most pairs, then the least total cost, is taken (scipy's linear_sum_assignment with a prohibitive
cost in place of the forbidden pairs).

The tracker runs it in rounds (Tracker._associate): confirmed tracks first, then confirmed tracks
left without a detection with a wider gate, then the tentative tracks. In one round a track born
last frame beside an established track that had just outrun its gate (a brake, a turn: the motion
model lags) would be as close to the next detection, take it, and the established track would die
and live on under a new id.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Tuple

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass
class Association:
    """The result of one frame's assignment."""

    matches: np.ndarray  # [K, 2] (track index, detection index)
    costs: np.ndarray  # [K] their squared Mahalanobis distances
    unmatched_tracks: np.ndarray  # [N - K]
    unmatched_detections: np.ndarray  # [M - K]

    @property
    def mean_cost(self) -> float:
        """Mean squared Mahalanobis distance of the matched pairs (NaN without any): about 2, the number
        of measured dimensions, when the motion and measurement noise models fit the data."""
        return float(self.costs.mean()) if len(self.costs) else float("nan")


def mahalanobis_sq(track_xz: np.ndarray, track_cov: np.ndarray, det_xz: np.ndarray, det_cov: np.ndarray):
    """[N, M] squared Mahalanobis distances of the detections' (x, z) [M, 2] (covariances [M, 2, 2])
    from the tracks' predicted (x, z) [N, 2] (covariances [N, 2, 2]), the 2x2 inverses in closed form."""
    a = track_cov[:, 0, 0][:, None] + det_cov[:, 0, 0][None, :]  # S = [[a, b], [b, c]] per pair
    b = track_cov[:, 0, 1][:, None] + det_cov[:, 0, 1][None, :]
    c = track_cov[:, 1, 1][:, None] + det_cov[:, 1, 1][None, :]
    dx = det_xz[:, 0][None, :] - track_xz[:, 0][:, None]
    dz = det_xz[:, 1][None, :] - track_xz[:, 1][:, None]
    # S is positive definite (the detection's part has a floor); the bound only keeps a degenerate
    # input from dividing by zero.
    det = np.maximum(a * c - b * b, 1e-300)
    return (c * dx * dx - 2.0 * b * dx * dz + a * dz * dz) / det


def unmatched(n: int, m: int) -> Association:
    """Nothing matched."""
    return Association(np.zeros((0, 2), np.int64), np.zeros(0), np.arange(n), np.arange(m))


def assign(cost: np.ndarray, allowed: np.ndarray, gate: float):
    """The optimal assignment among the pairs of a cost matrix [N, M] where ``allowed`` [N, M] is True
    (each allowed cost at most ``gate``): (matches [K, 2], their costs [K])."""
    if not allowed.any():
        return np.zeros((0, 2), np.int64), np.zeros(0)
    # Above every sum of allowed costs, so no forbidden pair ever replaces an allowed one: the most
    # pairs first, then the least cost.
    prohibitive = 1.0 + 2.0 * (max(gate, 0.0) + 1.0) * min(cost.shape)
    r, c = linear_sum_assignment(np.where(allowed, cost, prohibitive))
    keep = allowed[r, c]
    r, c = r[keep], c[keep]
    return np.stack([r, c], axis=1), cost[r, c]


def associate(track_xz: np.ndarray, track_cov: np.ndarray, track_class: np.ndarray, det_xz: np.ndarray,
              det_cov: np.ndarray, det_class: np.ndarray, rounds: Sequence[Tuple[np.ndarray, float]]) -> Association:
    """Match tracks to detections of the same class (integer class codes), in rounds: each round is
    (which tracks [N] bool, gate) and shares out the detections the earlier rounds left among its
    tracks that are still without one."""
    n, m = len(track_xz), len(det_xz)
    if n == 0 or m == 0:
        return unmatched(n, m)
    cost = mahalanobis_sq(track_xz, track_cov, det_xz, det_cov)
    same_class = track_class[:, None] == det_class[None, :]
    track_free, det_free = np.ones(n, bool), np.ones(m, bool)
    found, found_costs = [], []
    for tracks, gate in rounds:
        rows = tracks & track_free
        if not rows.any() or not det_free.any():
            continue
        matches, costs = assign(cost, same_class & (cost <= gate) & rows[:, None] & det_free[None, :], gate)
        track_free[matches[:, 0]] = False
        det_free[matches[:, 1]] = False
        found.append(matches)
        found_costs.append(costs)
    if not found:
        return unmatched(n, m)
    matches = np.concatenate(found) if len(found) > 1 else found[0]
    costs = np.concatenate(found_costs) if len(found) > 1 else found_costs[0]
    return Association(matches, costs, np.flatnonzero(track_free), np.flatnonzero(det_free))
