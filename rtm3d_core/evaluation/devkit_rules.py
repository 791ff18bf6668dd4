"""The KITTI object benchmark's fixed rules (``evaluate_object.cpp``): classes, difficulties, overlaps.

Kept apart from the algorithm so the numbers that define the benchmark are in
one place and can be read against the devkit line by line.
"""
from __future__ import annotations

from typing import Dict, Mapping, Tuple

import numpy as np

#: Evaluated classes, in the devkit's order.
CLASSES: Tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
#: Ground-truth type that is "neither TP nor FP" for a class (matched detections are simply absorbed).
NEIGHBOUR_CLASS: Mapping[str, str] = {"car": "van", "pedestrian": "person_sitting"}
#: Ground-truth type whose 2D boxes swallow otherwise-false detections.
DONTCARE = "dontcare"

DIFFICULTIES: Tuple[str, ...] = ("easy", "moderate", "hard")
MIN_HEIGHT: Tuple[float, ...] = (40.0, 25.0, 25.0)  # pixels, 2D box height
MAX_OCCLUSION: Tuple[int, ...] = (0, 1, 2)
MAX_TRUNCATION: Tuple[float, ...] = (0.15, 0.3, 0.5)

#: Recall sample points of the devkit's PR curve (getThresholds / N_SAMPLE_PTS).
N_SAMPLE_PTS = 41

#: Overlap metrics on which matching is done; "aos" rides on the 2D matching.
OVERLAP_METRICS: Tuple[str, ...] = ("2d", "bev", "3d")

#: Minimum overlap (strictly greater than) per setting, metric and class (Car, Pedestrian, Cyclist).
MIN_OVERLAP: Mapping[str, Mapping[str, Tuple[float, float, float]]] = {
    "strict": {"2d": (0.7, 0.5, 0.5), "bev": (0.7, 0.5, 0.5), "3d": (0.7, 0.5, 0.5)},
    "loose": {"2d": (0.5, 0.5, 0.5), "bev": (0.5, 0.25, 0.25), "3d": (0.5, 0.25, 0.25)},
}
#: Reported metrics per setting (the loose setting is only used for BEV and 3D).
SETTING_METRICS: Mapping[str, Tuple[str, ...]] = {"strict": ("2d", "aos", "bev", "3d"), "loose": ("bev", "3d")}

#: Alpha value meaning "orientation not estimated"; one such detection disables AOS (as in the devkit).
INVALID_ALPHA = -10.0


def ignore_states(gt_type: np.ndarray, gt_truncated: np.ndarray, gt_occluded: np.ndarray,
                  gt_height: np.ndarray, det_type: np.ndarray, det_height: np.ndarray,
                  cls: str, difficulty: int) -> Tuple[np.ndarray, np.ndarray]:
    """The devkit's ``cleanData``: per-object states for one class and difficulty.

    Ground truth: 0 = counts (recall denominator), 1 = ignored (neighbour class,
    or the class but too hard for this difficulty: a match absorbs the detection,
    a miss is no FN), -1 = other class (invisible). Detections: 0 = of the class,
    1 = ignored because shorter than the difficulty's minimum height (of *any*
    type: the devkit tests the height first), -1 = other class.
    ``*_type`` are lower-case strings; ``gt_height`` is ``y2 - y1``, ``det_height``
    is ``|y2 - y1|``.
    """
    name = cls.lower()
    own = gt_type == name
    neighbour = (gt_type == NEIGHBOUR_CLASS[name]) if name in NEIGHBOUR_CLASS else np.zeros(len(gt_type), bool)
    too_hard = ((gt_occluded > MAX_OCCLUSION[difficulty]) | (gt_truncated > MAX_TRUNCATION[difficulty])
                | (gt_height <= MIN_HEIGHT[difficulty]))
    ig_gt = np.full(len(gt_type), -1, dtype=np.int8)
    ig_gt[neighbour | (own & too_hard)] = 1
    ig_gt[own & ~too_hard] = 0
    ig_det = np.full(len(det_type), -1, dtype=np.int8)
    ig_det[det_type == name] = 0
    ig_det[det_height < MIN_HEIGHT[difficulty]] = 1
    return ig_gt, ig_det


def class_index(cls: str) -> int:
    """Index of ``cls`` in :data:`CLASSES` (case-insensitive)."""
    lowered = [c.lower() for c in CLASSES]
    try:
        return lowered.index(cls.lower())
    except ValueError:
        raise ValueError(f"unknown class {cls!r}; evaluated classes are {', '.join(CLASSES)}") from None


def min_overlap(setting: str, metric: str, cls: str) -> float:
    """Overlap a match must exceed for ``setting`` ("strict"/"loose"), ``metric`` and ``cls``."""
    return MIN_OVERLAP[setting][metric][class_index(cls)]


def empty_result_table() -> Dict[str, Dict[str, Dict[str, Dict[str, list]]]]:
    """Skeleton of the result dict (see :func:`rtm3d_core.evaluation.evaluate_objects`)."""
    return {s: {c: {m: {"R11": [], "R40": []} for m in ms} for c in CLASSES} for s, ms in SETTING_METRICS.items()}
