"""KITTI object detection evaluation with the official devkit's semantics (AP2D, AOS, AP_BEV, AP3D).

Entry points:

* :func:`evaluate_objects` on in-memory :class:`~rtm3d_core.kitti.KittiObjects`
  lists (one per frame, ground truth and predictions aligned);
* :func:`evaluate` on a ``label_2``-style ground-truth folder and a folder of
  prediction files (16 fields, the last the score).

Both return ``{"strict": {cls: {"2d"|"aos"|"bev"|"3d": {"R11": [e, m, h],
"R40": [e, m, h]}}}, "loose": {cls: {"bev"|"3d": {...}}}}`` in percent. AOS
entries are ``None`` when some detection has no orientation (alpha = -10),
which is when the devkit skips AOS. Every class is always reported (AP 0 when
it has no detections), whereas the devkit prints only detected classes.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from tqdm import tqdm

from rtm3d_core.kitti.errors import KittiFileNotFoundError, PathLike
from rtm3d_core.kitti.labels import KittiObjects, read_label
from rtm3d_core.kitti.splits import read_split
from . import devkit_rules as rules
from .matching import PRCounts, pr_counts
from .overlaps import StackedFrames, stack_frames
from .pr_curve import average_precision_r11, average_precision_r40, orientation_curve, precision_curve

Result = Dict[str, Dict[str, Dict[str, Dict[str, List[Optional[float]]]]]]

#: (setting, overlap metric) pairs that are matched; "aos" is read off the strict 2D matching.
_EVALUATIONS: Tuple[Tuple[str, str], ...] = (
    ("strict", "2d"), ("strict", "bev"), ("strict", "3d"), ("loose", "bev"), ("loose", "3d"),
)


def class_pr_counts(stack: StackedFrames, cls: str, setting: str, metric: str, ig_gt: np.ndarray,
                    ig_det: np.ndarray, with_aos: bool = False) -> PRCounts:
    """TP/FP/FN at the devkit's thresholds for one class / difficulty (via ``ig_*``) / setting / metric.

    ``ig_gt`` / ``ig_det`` come from :func:`~rtm3d_core.evaluation.devkit_rules.ignore_states`.
    """
    mo = rules.min_overlap(setting, metric, cls)
    if metric == "2d":
        # The devkit also runs its DontCare test for BEV/3D, but through the BEV/3D
        # overlap of DontCare's dummy 3D box (-1000, -1000, -1000), which is never hit.
        swallowed = stack.dontcare_overlap > mo
    else:
        swallowed = np.zeros(stack.n_det, dtype=bool)
    return pr_counts(
        stack.edges[metric], ig_gt, ig_det, stack.det_score, mo, swallowed,
        gt_alpha=stack.gt_alpha if with_aos else None, det_alpha=stack.det_alpha if with_aos else None,
    )


def evaluate_stacked(stack: StackedFrames, compute_aos: bool, progress: bool = False) -> Result:
    """Evaluate pre-stacked frames (see :func:`~rtm3d_core.evaluation.overlaps.stack_frames`)."""
    result: Result = rules.empty_result_table()  # type: ignore[assignment]
    jobs = [(c, k) for c in rules.CLASSES for k in range(len(rules.DIFFICULTIES))]
    with tqdm(total=len(jobs), desc="evaluating", unit="class x difficulty", disable=not progress,
              file=sys.stderr, leave=False) as bar:
        for cls, k in jobs:
            _evaluate_class_difficulty(stack, cls, k, compute_aos, result)
            bar.update(1)
    return result


def _evaluate_class_difficulty(stack: StackedFrames, cls: str, k: int, compute_aos: bool, result: Result) -> None:
    """Append the easy/moderate/hard figure of difficulty ``k`` for ``cls`` to every entry of ``result``."""
    ig_gt, ig_det = rules.ignore_states(stack.gt_type, stack.gt_truncated, stack.gt_occluded,
                                        stack.gt_height, stack.det_type, stack.det_height, cls, k)
    for setting, metric in _EVALUATIONS:
        with_aos = compute_aos and metric == "2d" and setting == "strict"
        counts = class_pr_counts(stack, cls, setting, metric, ig_gt, ig_det, with_aos)
        curve = precision_curve(counts)
        entry = result[setting][cls][metric]
        entry["R11"].append(average_precision_r11(curve))
        entry["R40"].append(average_precision_r40(curve))
        if setting == "strict" and metric == "2d":
            aos = result[setting][cls]["aos"]
            if with_aos:
                ori = orientation_curve(counts)
                aos["R11"].append(average_precision_r11(ori))
                aos["R40"].append(average_precision_r40(ori))
            else:
                aos["R11"].append(None)
                aos["R40"].append(None)


def evaluate_objects(gt: Sequence[KittiObjects], pred: Sequence[KittiObjects], progress: bool = False) -> Result:
    """Evaluate predictions against ground truth, frame by frame (``gt[i]`` with ``pred[i]``).

    Predictions need scores; ground truth may contain DontCare and any KITTI type.
    """
    stack = stack_frames(gt, pred)
    compute_aos = not bool(np.any(stack.det_alpha == rules.INVALID_ALPHA))
    return evaluate_stacked(stack, compute_aos, progress=progress)


def list_frames(gt_dir: PathLike, split: Optional[PathLike] = None) -> List[str]:
    """Frames to evaluate: those of ``split``, else every ``*.txt`` in ``gt_dir`` (sorted)."""
    gt_dir = Path(gt_dir)
    if not gt_dir.is_dir():
        raise KittiFileNotFoundError(gt_dir, "ground-truth folder does not exist")
    if split is not None:
        return read_split(split)
    return sorted(p.stem for p in gt_dir.glob("*.txt"))


def missing_predictions(pred_dir: PathLike, frames: Sequence[str]) -> List[Path]:
    """The prediction files of ``frames`` that do not exist in ``pred_dir``, in frame order."""
    pred_dir = Path(pred_dir)
    present = {p.name for p in pred_dir.iterdir()} if pred_dir.is_dir() else set()
    return [pred_dir / f"{frame}.txt" for frame in frames if f"{frame}.txt" not in present]


def load_frames(gt_dir: PathLike, pred_dir: PathLike, frames: Sequence[str], progress: bool = False,
                missing_as_empty: bool = False) -> Tuple[List[KittiObjects], List[KittiObjects]]:
    """Read ground truth and predictions; every file must exist.

    A missing prediction file raises :class:`KittiFileNotFoundError` naming how many are missing
    and the first, as the devkit refuses to score an incomplete result set (a lost file would
    otherwise count as a frame where every object was missed). ``missing_as_empty=True`` scores
    such frames as having no detections.
    """
    gt_dir, pred_dir = Path(gt_dir), Path(pred_dir)
    if not pred_dir.is_dir():
        raise KittiFileNotFoundError(pred_dir, "prediction folder does not exist")
    missing = missing_predictions(pred_dir, frames)
    if missing and not missing_as_empty:  # before reading anything: the answer would be wrong anyway
        raise KittiFileNotFoundError(
            missing[0], f"no such prediction file ({len(missing)} of {len(frames)} frames have none, this is the "
                        f"first; pass --missing-as-empty to score them as frames without detections)")
    absent = {p.stem for p in missing}
    gts: List[KittiObjects] = []
    preds: List[KittiObjects] = []
    # A context manager, so that the bar is gone before a caller prints an error about a bad file.
    with tqdm(total=len(frames), desc="reading", unit="frame", disable=not progress, file=sys.stderr,
              leave=False) as bar:
        for frame in frames:
            gts.append(read_label(gt_dir / f"{frame}.txt"))
            pred_path = pred_dir / f"{frame}.txt"
            preds.append(KittiObjects.empty(with_score=True) if frame in absent
                         else read_label(pred_path, require_score=True))
            bar.update(1)
    return gts, preds


def evaluate(gt_dir: PathLike, pred_dir: PathLike, split: Optional[PathLike] = None,
             progress: bool = False, missing_as_empty: bool = False) -> Result:
    """Evaluate a prediction folder against a ground-truth folder (optionally only a split's frames).

    Every frame needs a prediction file unless ``missing_as_empty`` (see :func:`load_frames`).
    """
    frames = list_frames(gt_dir, split)
    if not frames:
        raise KittiFileNotFoundError(gt_dir, "no ground-truth files (*.txt) to evaluate")
    gts, preds = load_frames(gt_dir, pred_dir, frames, progress=progress, missing_as_empty=missing_as_empty)
    return evaluate_objects(gts, preds, progress=progress)
