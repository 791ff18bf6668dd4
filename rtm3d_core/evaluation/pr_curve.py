"""From TP/FP counts at the devkit's thresholds to interpolated curves and average precision.

The devkit stores precision (and orientation similarity) at up to 41 recall
sample points, replaces each by the maximum to its right (so the curve is
monotone), and averages 11 points (0, 0.1, ..., 1: every 4th sample, the
original benchmark) or 40 points (1/40 ... 1: all but recall 0, the metric used
by the leaderboard since 2019). Samples past the last threshold stay 0.
"""
from __future__ import annotations

import numpy as np

from . import devkit_rules as rules
from .matching import PRCounts


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    out = np.zeros(len(num), dtype=np.float64)
    np.divide(num.astype(np.float64), den.astype(np.float64), out=out, where=den > 0)
    return out


def interpolate_right(values: np.ndarray, n_sample_pts: int = rules.N_SAMPLE_PTS) -> np.ndarray:
    """Pad ``values`` (one per threshold) with zeros to ``n_sample_pts`` and take max over ``[i, end]``."""
    curve = np.zeros(n_sample_pts, dtype=np.float64)
    k = min(len(values), n_sample_pts)
    curve[:k] = values[:k]
    return np.maximum.accumulate(curve[::-1])[::-1]


def precision_curve(counts: PRCounts) -> np.ndarray:
    """Interpolated precision at the 41 recall samples."""
    return interpolate_right(_ratio(counts.tp, counts.tp + counts.fp))


def orientation_curve(counts: PRCounts) -> np.ndarray:
    """Interpolated orientation similarity (AOS numerator over TP + FP) at the 41 recall samples."""
    return interpolate_right(_ratio(counts.similarity, counts.tp + counts.fp))


def average_precision_r11(curve: np.ndarray) -> float:
    """Mean of the curve at recall 0, 0.1, ..., 1.0, in percent."""
    return float(np.sum(curve[0::4]) / 11.0 * 100.0)


def average_precision_r40(curve: np.ndarray) -> float:
    """Mean of the curve at recall 1/40, ..., 1.0 (recall 0 excluded), in percent."""
    return float(np.sum(curve[1:]) / 40.0 * 100.0)
