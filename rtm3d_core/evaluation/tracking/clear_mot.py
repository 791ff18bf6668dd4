"""CLEAR MOT (Bernardin & Stiefelhagen, "Evaluating Multiple Object Tracking Performance: The CLEAR MOT
Metrics", 2008): MOTA, MOTP, ID switches, fragmentations, mostly tracked / partly tracked / mostly lost.

In each frame ground truth and predictions are matched one-to-one among the pairs with similarity
>= ``threshold`` (0.5); a pair that continues the previous frame's match of that ground truth wins over
any other (weight 1000 + similarity), and otherwise the matching maximises the summed similarity.

* An ID switch: a ground truth matched to a different predicted id than at its last match (however
  many frames back).
* A fragmentation: a ground-truth track's matched stretch resuming after an interruption (the number
  of matched stretches minus one, per track).
* MT / PT / ML: matched in more than 80 % / at least 20 % / less than 20 % of the frames it is present.
* MOTA = 1 - (FN + FP + IDSW) / GT detections; MOTP = mean similarity of the matches.

A frame where the class has no ground truth or no prediction is counted (FP or FN) but does not reset
"the previous frame's match": TrackEval does the same, and with it a frame in which a tracker output
nothing for the class breaks neither the continuation preference nor a matched stretch. Kept, so that
figures agree with TrackEval's to the last digit.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Dict

import numpy as np
from scipy.optimize import linear_sum_assignment

from rtm3d_core.evaluation.tracking.class_sequence import ClassSequence

_EPS = np.finfo(np.float64).eps
_CONTINUATION_BONUS = 1000.0  # larger than any similarity sum of a frame's alternative


@dataclass(frozen=True)
class ClearCounts:
    """Additive CLEAR MOT counts of one or more class sequences."""

    tp: int = 0
    fn: int = 0
    fp: int = 0
    idsw: int = 0
    frag: int = 0
    mt: int = 0
    pt: int = 0
    ml: int = 0
    motp_sum: float = 0.0
    frames: int = 0

    def __add__(self, other: "ClearCounts") -> "ClearCounts":
        return ClearCounts(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))

    @property
    def gt_tracks(self) -> int:
        return self.mt + self.pt + self.ml

    def summary(self) -> Dict[str, float]:
        """MOTA, MOTP, MODA, sMOTA, recall, precision, MT/PT/ML ratios (fractions); the counts; and
        ID switches per 100 ground-truth tracks."""
        gt_dets = max(1, self.tp + self.fn)
        tracks = max(1, self.gt_tracks)
        return {
            "MOTA": (self.tp - self.fp - self.idsw) / gt_dets, "MOTP": self.motp_sum / max(1, self.tp),
            "MODA": (self.tp - self.fp) / gt_dets, "sMOTA": (self.motp_sum - self.fp - self.idsw) / gt_dets,
            "CLR_Re": self.tp / gt_dets, "CLR_Pr": self.tp / max(1, self.tp + self.fp),
            "MTR": self.mt / tracks, "PTR": self.pt / tracks, "MLR": self.ml / tracks,
            "IDSW": self.idsw, "IDSW_per_100_gt_tracks": 100.0 * self.idsw / tracks, "Frag": self.frag,
            "MT": self.mt, "PT": self.pt, "ML": self.ml, "TP": self.tp, "FP": self.fp, "FN": self.fn,
            "GT_tracks": self.gt_tracks, "Frames": self.frames,
        }


def _mt_pt_ml(present: np.ndarray, matched: np.ndarray) -> tuple:
    ratio = matched[present > 0] / present[present > 0]
    mt = int(np.sum(ratio > 0.8))
    pt = int(np.sum(ratio >= 0.2)) - mt
    return mt, pt, len(present) - mt - pt


def clear_counts(seq: ClassSequence, threshold: float = 0.5) -> ClearCounts:
    """The CLEAR MOT counts of one class sequence."""
    n = seq.num_gt_ids
    present, matched, starts = np.zeros(n), np.zeros(n), np.zeros(n, np.int64)
    last_pred = np.full(n, -1)  # predicted id of each gt's last match (for ID switches)
    prev_pred = np.full(n, -1)  # predicted id matched in the previous scored frame (-1: none)
    tp = fn = fp = idsw = 0
    motp_sum = 0.0
    for g, p, sim in zip(seq.gt_ids, seq.pred_ids, seq.similarity):
        if len(g) == 0 or len(p) == 0:
            fp, fn = fp + len(p), fn + len(g)
            present[g] += 1
            continue
        scores = _CONTINUATION_BONUS * (p[None, :] == prev_pred[g][:, None]) + sim
        scores[sim < threshold - _EPS] = 0.0
        rows, cols = linear_sum_assignment(scores, maximize=True)
        real = scores[rows, cols] > _EPS
        rows, cols = rows[real], cols[real]
        mg, mp = g[rows], p[cols]
        idsw += int(np.sum((last_pred[mg] >= 0) & (last_pred[mg] != mp)))
        present[g] += 1
        matched[mg] += 1
        was_untracked = prev_pred < 0
        last_pred[mg] = mp
        prev_pred[:] = -1
        prev_pred[mg] = mp
        starts += was_untracked & (prev_pred >= 0)
        tp, fn, fp = tp + len(mg), fn + len(g) - len(mg), fp + len(p) - len(mg)
        motp_sum += float(sim[rows, cols].sum())
    mt, pt, ml = _mt_pt_ml(present, matched)
    return ClearCounts(tp=tp, fn=fn, fp=fp, idsw=idsw, frag=int(np.sum(np.maximum(starts - 1, 0))), mt=mt, pt=pt,
                       ml=ml, motp_sum=motp_sum, frames=seq.num_frames)
