"""HOTA (Luiten et al., "HOTA: A Higher Order Metric for Evaluating Multi-Object Tracking", IJCV 2020).

For a localisation threshold alpha, a true positive (TP) is a matched pair with similarity >= alpha.
Detection accuracy ``DetA = |TP| / (|TP| + |FN| + |FP|)``; for each TP ``c`` between ground-truth track
``g`` and predicted track ``p``, the association accuracy ``A(c) = |TPA| / (|TPA| + |FNA| + |FPA|)`` --
the frames where ``g`` and ``p`` are matched, over those where either is present -- and
``AssA = mean of A(c) over the TPs``; ``HOTA_alpha = sqrt(DetA * AssA)``. The reported HOTA, DetA, AssA
and LocA (mean similarity of the TPs) are averages over alpha = 0.05, 0.10, .. 0.95.

Matching in each frame maximises ``sum(similarity * global alignment)`` where the global alignment of
two tracks is their Jaccard overlap over the whole sequence, each frame's pair weighted by its share of
its row and column of the similarity matrix (the paper's choice, which TrackEval implements): it
prefers pairs that are together for long. One Hungarian matching per frame serves every alpha; the
alpha thresholds are applied to all matched pairs of the sequence at once.

:class:`HotaCounts` holds additive sums (per alpha), so sequences combine by addition and the
figures of a combination are those of TrackEval's (AssA weighted by the TPs of each sequence).
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Dict, List, Tuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from rtm3d_core.evaluation.tracking.class_sequence import ClassSequence

#: The localisation thresholds alpha = 0.05 .. 0.95 (step 0.05), built as TrackEval builds them so that a
#: similarity exactly at a threshold falls on the same side.
ALPHAS: np.ndarray = np.arange(0.05, 0.99, 0.05)
_EPS = np.finfo(np.float64).eps


@dataclass(frozen=True)
class HotaCounts:
    """Per-alpha sums over frames (arrays of len(ALPHAS)): TP, FN, FP counts; the association scores
    summed over the TPs (``ass_*_sum``); the similarity summed over the TPs (``loc_sum``)."""

    tp: np.ndarray
    fn: np.ndarray
    fp: np.ndarray
    ass_a_sum: np.ndarray
    ass_re_sum: np.ndarray
    ass_pr_sum: np.ndarray
    loc_sum: np.ndarray

    @classmethod
    def zeros(cls) -> "HotaCounts":
        return cls(*(np.zeros(len(ALPHAS)) for _ in fields(cls)))

    def __add__(self, other: "HotaCounts") -> "HotaCounts":
        return HotaCounts(*(getattr(self, f.name) + getattr(other, f.name) for f in fields(self)))

    def per_alpha(self) -> Dict[str, np.ndarray]:
        """The figures at each alpha (fractions): HOTA, DetA, AssA, LocA, DetRe, DetPr, AssRe, AssPr."""
        tp1 = np.maximum(1.0, self.tp)
        det_a = self.tp / np.maximum(1.0, self.tp + self.fn + self.fp)
        ass_a = self.ass_a_sum / tp1
        return {
            "HOTA": np.sqrt(det_a * ass_a), "DetA": det_a, "AssA": ass_a,
            # With no TP the localisation is undefined; it reads 1 (TrackEval's convention).
            "LocA": np.maximum(1e-10, self.loc_sum) / np.maximum(1e-10, self.tp),
            "DetRe": self.tp / np.maximum(1.0, self.tp + self.fn),
            "DetPr": self.tp / np.maximum(1.0, self.tp + self.fp),
            "AssRe": self.ass_re_sum / tp1, "AssPr": self.ass_pr_sum / tp1,
        }

    def summary(self) -> Dict[str, float]:
        """The alpha-averaged figures (fractions), plus HOTA(0) and LocA(0) at the lowest alpha."""
        curves = self.per_alpha()
        out = {name: float(np.mean(values)) for name, values in curves.items()}
        out["HOTA(0)"], out["LocA(0)"] = float(curves["HOTA"][0]), float(curves["LocA"][0])
        return out


def _alignment(seq: ClassSequence) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The global alignment (G, P) of every gt / predicted track pair, and the per-id frame counts."""
    overlap = np.zeros((seq.num_gt_ids, seq.num_pred_ids))
    for g, p, sim in zip(seq.gt_ids, seq.pred_ids, seq.similarity):
        # Each pair's share of its row and column: sim / (row sum + column sum - sim).
        denom = sim.sum(0)[None, :] + sim.sum(1)[:, None] - sim
        share = np.zeros_like(sim)
        ok = denom > _EPS
        share[ok] = sim[ok] / denom[ok]
        overlap[g[:, None], p[None, :]] += share  # ids are unique within a frame: no repeated index
    gt_count = np.bincount(np.concatenate(seq.gt_ids), minlength=seq.num_gt_ids).astype(np.float64)
    pred_count = np.bincount(np.concatenate(seq.pred_ids), minlength=seq.num_pred_ids).astype(np.float64)
    return overlap / (gt_count[:, None] + pred_count[None, :] - overlap), gt_count, pred_count


def _matched_pairs(seq: ClassSequence, alignment: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gt id, predicted id, similarity) of every pair the per-frame matchings chose."""
    gs: List[np.ndarray] = []
    ps: List[np.ndarray] = []
    sims: List[np.ndarray] = []
    for g, p, sim in zip(seq.gt_ids, seq.pred_ids, seq.similarity):
        if len(g) == 0 or len(p) == 0:
            continue
        rows, cols = linear_sum_assignment(alignment[g[:, None], p[None, :]] * sim, maximize=True)
        gs.append(g[rows])
        ps.append(p[cols])
        sims.append(sim[rows, cols])
    if not gs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(gs), np.concatenate(ps), np.concatenate(sims)


def hota_counts(seq: ClassSequence) -> HotaCounts:
    """The HOTA sums of one class sequence."""
    n_gt, n_pred = seq.num_gt_dets, seq.num_pred_dets
    if n_gt == 0 or n_pred == 0:
        zero = np.zeros(len(ALPHAS))
        return HotaCounts(zero, zero + n_gt, zero + n_pred, zero, zero, zero, zero)
    alignment, gt_count, pred_count = _alignment(seq)
    g, p, sim = _matched_pairs(seq, alignment)
    is_tp = sim[None, :] >= ALPHAS[:, None] - _EPS  # (A, M)
    tp = is_tp.sum(axis=1).astype(np.float64)
    # Frames each (gt, predicted) pair is a TP, per alpha: (A, G, P).
    a_index, m_index = np.nonzero(is_tp)
    size = seq.num_gt_ids * seq.num_pred_ids
    key = a_index * size + g[m_index] * seq.num_pred_ids + p[m_index]
    together = np.bincount(key, minlength=len(ALPHAS) * size).astype(np.float64)
    together = together.reshape(len(ALPHAS), seq.num_gt_ids, seq.num_pred_ids)
    union = gt_count[None, :, None] + pred_count[None, None, :] - together
    return HotaCounts(
        tp=tp, fn=n_gt - tp, fp=n_pred - tp,
        ass_a_sum=(together * (together / np.maximum(1.0, union))).sum(axis=(1, 2)),
        ass_re_sum=(together * (together / np.maximum(1.0, gt_count)[None, :, None])).sum(axis=(1, 2)),
        ass_pr_sum=(together * (together / np.maximum(1.0, pred_count)[None, None, :])).sum(axis=(1, 2)),
        loc_sum=(is_tp * sim[None, :]).sum(axis=1),
    )
