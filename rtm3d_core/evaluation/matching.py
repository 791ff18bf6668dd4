"""The devkit's ``computeStatistics`` for every frame and every score threshold at once.

The devkit walks each frame's ground truth in order and lets each pick a
detection (highest score when collecting thresholds; largest overlap, ignored
detections only as a fallback, when counting TP/FP/FN at a threshold), once per
frame and per threshold. Running that literally in Python costs
frames x thresholds x configurations loops, far too slow for KITTI val.

Here the *candidate graph* (edges: overlap > minimum, both ends not of state -1)
is split into connected components. A gt only ever looks at its own
neighbours and a detection is only taken by a neighbour, so components are
independent and the frame-wise greedy equals the component-wise greedy.

* A lone gt or lone detection, or a gt with exactly one candidate that has no
  other gt (by far the common case): the outcome at threshold ``t`` is a fixed
  function of ``score >= t``, so all frames are counted with one ``searchsorted``.
* Any other component (duplicates, crowds) is replayed exactly with the
  devkit's rules in Python, once per distinct set of detections above the
  thresholds, which is at most the component's detection count plus one.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import devkit_rules as rules
from .overlaps import Edges

_NO_DETECTION = -10000000.0


@dataclass(frozen=True, eq=False)
class PRCounts:
    """Totals over all frames at each threshold (``thresholds`` descending, as the devkit produces them)."""

    thresholds: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray
    similarity: np.ndarray  # sum over TPs of (1 + cos(delta alpha)) / 2; FPs add 0
    n_gt: int


def get_thresholds(scores: np.ndarray, n_gt: int, n_sample_pts: int = rules.N_SAMPLE_PTS) -> np.ndarray:
    """The devkit's ``getThresholds``: TP scores closest to ``n_sample_pts`` evenly spaced recalls.

    Reproduces the devkit's running sum ``current_recall += 1/(N-1)`` (not ``k/(N-1)``)
    so that floating-point ties go the same way.
    """
    v = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    out: List[float] = []
    if n_gt <= 0 or len(v) == 0:
        return np.zeros(0)
    step = 1.0 / (n_sample_pts - 1.0)
    current = 0.0
    last = len(v) - 1
    for i in range(len(v)):
        l_recall = (i + 1) / n_gt
        r_recall = (i + 2) / n_gt if i < last else l_recall
        if (r_recall - current) < (current - l_recall) and i < last:
            continue
        out.append(v[i])
        current += step
    return np.asarray(out[:n_sample_pts], dtype=np.float64)


def _count_at_least(sorted_values: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    return len(sorted_values) - np.searchsorted(sorted_values, thresholds, side="left")


class _Component:
    """One non-trivial connected component, replayed with the devkit's per-frame loop."""

    __slots__ = ("gts", "dets", "adj", "scores")

    def __init__(self, gts: List[int], dets: List[int], adj: Dict[int, List[Tuple[int, float]]],
                 scores: Dict[int, float]):
        self.gts, self.dets, self.adj, self.scores = gts, dets, adj, scores

    def first_pass(self, ig_gt: np.ndarray, ig_det: np.ndarray) -> List[float]:
        """TP scores when every detection is allowed and each gt takes its best-scored candidate."""
        assigned = set()
        tp_scores: List[float] = []
        for g in self.gts:
            best, best_score = -1, _NO_DETECTION
            for d, _ in self.adj[g]:
                if d in assigned:
                    continue
                if self.scores[d] > best_score:
                    best, best_score = d, self.scores[d]
            if best < 0:
                continue
            assigned.add(best)
            if ig_gt[g] != 1 and ig_det[best] != 1:
                tp_scores.append(self.scores[best])
        return tp_scores

    def outcome(self, active: set, ig_gt: np.ndarray, ig_det: np.ndarray, swallowed: np.ndarray,
                similarity: Optional[Dict[Tuple[int, int], float]]) -> Tuple[int, int, int, float]:
        """(tp, fp, fn, similarity) of this component when only the ``active`` detections pass the threshold."""
        assigned = set()
        tp = fn = 0
        sim = 0.0
        for g in self.gts:
            best, max_overlap, took_ignored = -1, 0.0, False
            for d, ov in self.adj[g]:
                if d in assigned or d not in active:
                    continue
                if ig_det[d] == 0 and (ov > max_overlap or took_ignored):
                    best, max_overlap, took_ignored = d, ov, False
                elif ig_det[d] == 1 and best < 0:
                    best, took_ignored = d, True
            if best < 0:
                if ig_gt[g] == 0:
                    fn += 1
                continue
            assigned.add(best)
            if ig_gt[g] == 0 and ig_det[best] == 0:
                tp += 1
                if similarity is not None:
                    sim += similarity[(g, best)]
        fp = sum(1 for d in active if ig_det[d] == 0 and d not in assigned and not swallowed[d])
        return tp, fp, fn, sim

    def events(self, min_threshold: float, ig_gt: np.ndarray, ig_det: np.ndarray, swallowed: np.ndarray,
               similarity: Optional[Dict[Tuple[int, int], float]],
               out: List[Tuple[float, int, int, int, float]]) -> int:
        """Append ``(score, dtp, dfp, dfn, dsim)`` steps as detections join in descending score order.

        The counts at threshold ``t`` are the no-detection counts plus the steps of
        scores ``>= t``; tied detections join together, so any split between them
        telescopes away. Steps below ``min_threshold`` are never read and skipped.
        Returns the no-detection FN count (this component's valid gts).
        """
        active: set = set()
        prev = self.outcome(active, ig_gt, ig_det, swallowed, similarity)
        for d in sorted(self.dets, key=lambda k: -self.scores[k]):
            score = self.scores[d]
            if score < min_threshold:
                break
            active.add(d)
            cur = self.outcome(active, ig_gt, ig_det, swallowed, similarity)
            out.append((score, cur[0] - prev[0], cur[1] - prev[1], cur[2] - prev[2], cur[3] - prev[3]))
            prev = cur
        return sum(1 for g in self.gts if ig_gt[g] == 0)


def _components(g: np.ndarray, d: np.ndarray, ov: np.ndarray, det_score: np.ndarray, n_gt_total: int,
                n_det_total: int) -> List[_Component]:
    if len(g) == 0:
        return []
    n_nodes = n_gt_total + n_det_total
    graph = coo_matrix((np.ones(len(g)), (g, n_gt_total + d)), shape=(n_nodes, n_nodes))
    _, labels = connected_components(graph, directed=False)
    lab = labels[g]
    order = np.argsort(lab, kind="stable")  # edges arrive sorted by (gt, det); keep that inside a component
    lab, g, d, ov = lab[order], g[order], d[order], ov[order]
    bounds = [0] + (np.flatnonzero(np.diff(lab)) + 1).tolist() + [len(lab)]
    gl, dl, ol, sl = g.tolist(), d.tolist(), ov.tolist(), det_score[d].tolist()
    comps: List[_Component] = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        adj: Dict[int, List[Tuple[int, float]]] = {}
        scores: Dict[int, float] = {}
        for k in range(a, b):
            adj.setdefault(gl[k], []).append((dl[k], ol[k]))
            scores[dl[k]] = sl[k]
        comps.append(_Component(sorted(adj), sorted(scores), adj, scores))
    return comps


def pr_counts(edges: Edges, ig_gt: np.ndarray, ig_det: np.ndarray, det_score: np.ndarray,
              min_overlap: float, swallowed: np.ndarray, gt_alpha: Optional[np.ndarray] = None,
              det_alpha: Optional[np.ndarray] = None) -> PRCounts:
    """TP/FP/FN (and orientation similarity when alphas are given) at the devkit's thresholds.

    ``swallowed[d]``: the detection lies in a DontCare area (only used for the 2D
    metric by the caller; pass all-False otherwise).
    """
    n_gt_total, n_det_total = len(ig_gt), len(ig_det)
    keep = (edges.overlap > min_overlap) & (ig_gt[edges.gt] != -1) & (ig_det[edges.det] != -1)
    g, d, ov = edges.gt[keep], edges.det[keep], edges.overlap[keep]
    deg_g = np.bincount(g, minlength=n_gt_total)
    deg_d = np.bincount(d, minlength=n_det_total)
    simple = (deg_g[g] == 1) & (deg_d[d] == 1)
    n_valid = int(np.count_nonzero(ig_gt == 0))
    alphas = (gt_alpha, det_alpha) if gt_alpha is not None and det_alpha is not None else None
    comps = _components(g[~simple], d[~simple], ov[~simple], det_score, n_gt_total, n_det_total)

    # Simple pairs: the gt takes its only candidate whenever that candidate is above the threshold.
    sg, sd = g[simple], d[simple]
    tp_mask = (ig_gt[sg] == 0) & (ig_det[sd] == 0)
    tp_scores = det_score[sd][tp_mask]
    first_pass = [np.asarray(comp.first_pass(ig_gt, ig_det), dtype=np.float64) for comp in comps]
    thresholds = get_thresholds(np.concatenate([tp_scores] + first_pass), n_valid)
    tp, sim = _simple_true_positives(thresholds, tp_scores, sg[tp_mask], sd[tp_mask], alphas)
    # A lone detection is an FP above the threshold; a valid gt is missed when it has no candidate
    # at all, or when its only candidate is cut.
    fp = _count_at_least(np.sort(det_score[(ig_det == 0) & (deg_d == 0) & ~swallowed]), thresholds).astype(np.int64)
    covered_scores = np.sort(det_score[sd][ig_gt[sg] == 0])
    fn_always = int(np.count_nonzero((ig_gt == 0) & (deg_g == 0)))
    fn = (fn_always + len(covered_scores) - _count_at_least(covered_scores, thresholds)).astype(np.int64)

    if comps and len(thresholds):
        sim_lookup = None if alphas is None else _pair_similarity(g[~simple], d[~simple], *alphas)
        _add_component_counts(comps, thresholds, ig_gt, ig_det, swallowed, sim_lookup, (tp, fp, fn, sim))
    return PRCounts(thresholds=thresholds, tp=tp, fp=fp, fn=fn, similarity=sim, n_gt=n_valid)


def _simple_true_positives(thresholds: np.ndarray, tp_scores: np.ndarray, tp_gt: np.ndarray, tp_det: np.ndarray,
                           alphas: Optional[Tuple[np.ndarray, np.ndarray]]) -> Tuple[np.ndarray, np.ndarray]:
    """(TP count, orientation similarity) at each threshold of the simple pairs that are TPs when
    their detection passes (scores ``tp_scores``, gts ``tp_gt``, detections ``tp_det``); the
    similarity stays 0 without ``alphas`` (gt, detection)."""
    order = np.argsort(tp_scores, kind="stable")
    tp_sorted = tp_scores[order]
    tp = _count_at_least(tp_sorted, thresholds).astype(np.int64)
    sim = np.zeros(len(thresholds))
    if alphas is not None and len(tp_sorted):
        gt_alpha, det_alpha = alphas
        s = (1.0 + np.cos(gt_alpha[tp_gt] - det_alpha[tp_det])) / 2.0
        # suffix sums over ascending scores: total similarity of TPs with score >= t
        suffix = np.concatenate([np.cumsum(s[order][::-1])[::-1], [0.0]])
        sim = suffix[np.searchsorted(tp_sorted, thresholds, side="left")]
    return tp, sim


def _pair_similarity(g: np.ndarray, d: np.ndarray, gt_alpha: np.ndarray,
                     det_alpha: np.ndarray) -> Dict[Tuple[int, int], float]:
    """{(gt, detection): (1 + cos(delta alpha)) / 2} of the edges (g, d), for the components' replay."""
    sims = (1.0 + np.cos(gt_alpha[g] - det_alpha[d])) / 2.0
    return dict(zip(zip(g.tolist(), d.tolist()), sims.tolist()))


def _add_component_counts(comps: List[_Component], thresholds: np.ndarray, ig_gt: np.ndarray, ig_det: np.ndarray,
                          swallowed: np.ndarray, sim_lookup: Optional[Dict[Tuple[int, int], float]],
                          totals: Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Add the non-trivial components' counts to ``totals`` (tp, fp, fn, similarity at each threshold),
    in place: each component's no-detection FNs, then the steps of its detections at or above each
    threshold (one sort and suffix sum over all components' steps)."""
    tp, fp, fn, sim = totals
    steps: List[Tuple[float, int, int, int, float]] = []
    for comp in comps:
        fn += comp.events(float(thresholds[-1]), ig_gt, ig_det, swallowed, sim_lookup, steps)
    if steps:
        ev = np.array(steps, dtype=np.float64)
        ev = ev[np.argsort(ev[:, 0], kind="stable")]
        suffix = np.vstack([np.cumsum(ev[::-1, 1:], axis=0)[::-1], np.zeros((1, 4))])
        at = suffix[np.searchsorted(ev[:, 0], thresholds, side="left")]
        tp += np.rint(at[:, 0]).astype(np.int64)
        fp += np.rint(at[:, 1]).astype(np.int64)
        fn += np.rint(at[:, 2]).astype(np.int64)
        sim += at[:, 3]
