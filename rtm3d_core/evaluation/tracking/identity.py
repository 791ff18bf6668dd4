"""Identity metrics (Ristani et al., "Performance Measures and a Data Set for Multi-Target, Multi-Camera
Tracking", 2016): IDF1, IDP (precision), IDR (recall).

Each ground-truth track is paired with at most one predicted track for the whole sequence, the pairing
chosen to maximise the identity true positives ``IDTP`` -- the frames in which paired tracks are both
present with similarity >= ``threshold`` (0.5). ``IDFN`` = ground-truth detections - IDTP,
``IDFP`` = predicted detections - IDTP, ``IDF1 = 2 IDTP / (2 IDTP + IDFN + IDFP)``.

Maximising IDTP directly (a rectangular assignment on the co-occurrence counts) gives the same optimum
as the paper's formulation, which minimises IDFN + IDFP over an assignment padded with "unpaired"
entries: both error counts are the detection totals minus IDTP.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Dict

import numpy as np
from scipy.optimize import linear_sum_assignment

from rtm3d_core.evaluation.tracking.class_sequence import ClassSequence


@dataclass(frozen=True)
class IdentityCounts:
    """Additive identity counts of one or more class sequences."""

    idtp: int = 0
    idfn: int = 0
    idfp: int = 0

    def __add__(self, other: "IdentityCounts") -> "IdentityCounts":
        return IdentityCounts(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))

    def summary(self) -> Dict[str, float]:
        """IDF1, IDP, IDR (fractions) and the counts."""
        return {
            "IDF1": self.idtp / max(1.0, self.idtp + 0.5 * self.idfp + 0.5 * self.idfn),
            "IDP": self.idtp / max(1, self.idtp + self.idfp), "IDR": self.idtp / max(1, self.idtp + self.idfn),
            "IDTP": self.idtp, "IDFP": self.idfp, "IDFN": self.idfn,
        }


def identity_counts(seq: ClassSequence, threshold: float = 0.5) -> IdentityCounts:
    """The identity counts of one class sequence."""
    n_gt, n_pred = seq.num_gt_dets, seq.num_pred_dets
    if n_gt == 0 or n_pred == 0:
        return IdentityCounts(0, n_gt, n_pred)
    keys = []
    for g, p, sim in zip(seq.gt_ids, seq.pred_ids, seq.similarity):
        rows, cols = np.nonzero(sim >= threshold)
        keys.append(g[rows] * seq.num_pred_ids + p[cols])
    together = np.bincount(np.concatenate(keys), minlength=seq.num_gt_ids * seq.num_pred_ids)
    together = together.reshape(seq.num_gt_ids, seq.num_pred_ids)
    rows, cols = linear_sum_assignment(together, maximize=True)
    idtp = int(together[rows, cols].sum())
    return IdentityCounts(idtp=idtp, idfn=n_gt - idtp, idfp=n_pred - idtp)
