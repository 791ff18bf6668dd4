"""Maneuvers against a smooth motion model: a track's process noise scaled up while its filter lags.

A constant-velocity filter with the small process noise that gives smooth velocities from noisy
monocular depth lags behind a brake or a turn, and its detections drift out of its gate. The sign of
the innovations tells a lag from noise: a fitting filter's whitened innovations are white, a lagging
one's keep pointing the same way. So each track keeps an exponential average of its whitened
ground-plane innovation; scaled by its variance, its squared length T is chi-square with 2 degrees
of freedom (mean 2) while the model fits. The track's process-noise factor is multiplied by
T / threshold every update (within [1, max_scale]): it grows fast while T stays above the threshold
and falls back to 1 within a few frames once the filter has caught up.
"""
from __future__ import annotations

import numpy as np


def whitened(innovation: np.ndarray, S: np.ndarray) -> np.ndarray:
    """L^-1 innovation [K, 2] with L the Cholesky factor of each innovation covariance S [K, 2, 2]
    (closed form: the 2x2 case)."""
    l11 = np.sqrt(S[:, 0, 0])
    l21 = S[:, 0, 1] / l11
    l22 = np.sqrt(np.maximum(S[:, 1, 1] - l21 * l21, 1e-300))
    e1 = innovation[:, 0] / l11
    return np.stack([e1, (innovation[:, 1] - l21 * e1) / l22], axis=1)


def adapt(scale: np.ndarray, mean: np.ndarray, innovation: np.ndarray, memory: float, threshold: float,
          max_scale: float):
    """(noise factors, averaged whitened innovations) [K], [K, 2] after one update with whitened
    innovations [K, 2]."""
    mean = memory * mean + (1.0 - memory) * innovation
    # Var of the average of white unit innovations: (1 - memory) / (1 + memory) per axis.
    T = np.einsum("ki,ki->k", mean, mean) * (1.0 + memory) / max(1.0 - memory, 1e-12)
    return np.clip(scale * T / threshold, 1.0, max_scale), mean
