"""What the metrics score: one class of one sequence after KITTI's filtering (see ``rules``), frame by
frame -- the ground-truth and predicted track ids present and the similarity matrix between them.

Ids are relabelled to ``0 .. num_gt_ids - 1`` and ``0 .. num_pred_ids - 1`` (in order of the original
ids, kept in ``gt_track_ids`` / ``pred_track_ids``) so the metrics can index count arrays with them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Sequence, Tuple

import numpy as np


@dataclass(frozen=True, eq=False)
class ClassSequence:
    """Per frame ``t``: ``gt_ids[t]`` (G_t,), ``pred_ids[t]`` (P_t,), ``similarity[t]`` (G_t, P_t)."""

    sequence: str
    class_name: str
    gt_ids: Tuple[np.ndarray, ...]
    pred_ids: Tuple[np.ndarray, ...]
    similarity: Tuple[np.ndarray, ...]
    gt_track_ids: np.ndarray  # original id of each relabelled ground-truth id
    pred_track_ids: np.ndarray  # original id of each relabelled predicted id

    def __post_init__(self) -> None:
        n = len(self.gt_ids)
        if len(self.pred_ids) != n or len(self.similarity) != n:
            raise ValueError(f"ClassSequence {self.sequence}: {n} gt frames, {len(self.pred_ids)} prediction "
                             f"frames, {len(self.similarity)} similarity frames")
        for t, (g, p, s) in enumerate(zip(self.gt_ids, self.pred_ids, self.similarity)):
            if s.shape != (len(g), len(p)):
                raise ValueError(f"ClassSequence {self.sequence} frame {t}: similarity {s.shape} for "
                                 f"{len(g)} gt and {len(p)} predictions")

    @property
    def num_frames(self) -> int:
        return len(self.gt_ids)

    @property
    def num_gt_ids(self) -> int:
        return len(self.gt_track_ids)

    @property
    def num_pred_ids(self) -> int:
        return len(self.pred_track_ids)

    @property
    def num_gt_dets(self) -> int:
        return int(sum(len(g) for g in self.gt_ids))

    @property
    def num_pred_dets(self) -> int:
        return int(sum(len(p) for p in self.pred_ids))

    @classmethod
    def from_original_ids(cls, sequence: str, class_name: str, gt_ids: Sequence[np.ndarray],
                          pred_ids: Sequence[np.ndarray], similarity: Sequence[np.ndarray]) -> "ClassSequence":
        """Build from per-frame *original* track ids, relabelling them to contiguous ones."""
        gt_new, gt_orig = _relabel(gt_ids)
        pred_new, pred_orig = _relabel(pred_ids)
        return cls(sequence, class_name, tuple(gt_new), tuple(pred_new),
                   tuple(np.asarray(s, dtype=np.float64) for s in similarity), gt_orig, pred_orig)


def _relabel(ids_per_frame: Sequence[np.ndarray]) -> Tuple[List[np.ndarray], np.ndarray]:
    """Per-frame ids mapped to their rank among all the sequence's ids, and the sorted originals."""
    arrays = [np.asarray(ids, dtype=np.int64).reshape(-1) for ids in ids_per_frame]
    if not arrays:
        return [], np.zeros(0, np.int64)
    flat = np.concatenate(arrays)
    originals, new = np.unique(flat, return_inverse=True)
    bounds = np.cumsum([len(a) for a in arrays])[:-1]
    return [part.astype(np.int64) for part in np.split(new.reshape(-1), bounds)], originals
