"""From a read sequence to what is scored for one class: KITTI's filtering of ``rules``.

Everything that does not depend on a frame's matching is computed for the whole sequence at once: the
similarity of every (ground truth, prediction) pair that shares a frame in one vectorised call, the
DontCare overlaps, the heights and depths. Per frame there remains one small Hungarian matching (to find
the predictions of ignored ground truth) and the bookkeeping of what is kept.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from rtm3d_core.evaluation.tracking.class_sequence import ClassSequence
from rtm3d_core.evaluation.tracking.rules import KittiTrackingRules
from rtm3d_core.evaluation.tracking.sequences import SequencePair
from rtm3d_core.evaluation.tracking.similarity import BoxColumns, Similarity, ioa_aligned
from rtm3d_core.kitti.tracking import KittiTracks

_EPS = np.finfo(np.float64).eps


@dataclass(frozen=True)
class FrameIndex:
    """Rows grouped by frame: frame ``t`` holds ``order[start[t] : start[t] + count[t]]`` (file order)."""

    order: np.ndarray
    start: np.ndarray
    count: np.ndarray

    @classmethod
    def of(cls, frames: np.ndarray, num_frames: int) -> "FrameIndex":
        frames = np.asarray(frames, dtype=np.int64)
        count = np.bincount(frames, minlength=num_frames)[:num_frames]
        return cls(np.argsort(frames, kind="stable"), np.cumsum(count) - count, count)

    def rows(self, t: int) -> np.ndarray:
        return self.order[self.start[t]:self.start[t] + self.count[t]]


def frame_pairs(a: FrameIndex, b: FrameIndex) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (a row, b row) pair sharing a frame, frame by frame and row-major within a frame, and the
    offsets: frame ``t``'s pairs are ``offsets[t] : offsets[t + 1]`` (a (count_a, count_b) block)."""
    sizes = a.count * b.count
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    frame = np.repeat(np.arange(len(sizes)), sizes)
    local = np.arange(offsets[-1]) - offsets[frame]
    width = b.count[frame]
    return a.order[a.start[frame] + local // width], b.order[b.start[frame] + local % width], offsets


@dataclass(frozen=True)
class _Side:
    """The rows of one file that take part for the class, as columns (row i = i-th taking part)."""

    frame: np.ndarray
    track_id: np.ndarray
    boxes: BoxColumns
    drop: np.ndarray  # ground truth: ignored (rules, step 2); predictions: beyond the depth limit

    @classmethod
    def take(cls, tracks: KittiTracks, rows: np.ndarray, drop: np.ndarray) -> "_Side":
        o = tracks.objects
        return cls(tracks.frame[rows], tracks.track_id[rows], BoxColumns(o.bbox[rows], o.location[rows]), drop[rows])


def _beyond(tracks: KittiTracks, rules: KittiTrackingRules) -> np.ndarray:
    if rules.max_depth is None:
        return np.zeros(len(tracks), dtype=bool)
    return tracks.objects.location[:, 2] > rules.max_depth


def _sides(pair: SequencePair, class_name: str, rules: KittiTrackingRules) -> Tuple[_Side, _Side, _Side]:
    """Ground truth (class and distractors), predictions (class), DontCare regions of the sequence."""
    gt, pred = pair.gt, pair.pred
    gt_type, pred_type = np.char.lower(gt.objects.type), np.char.lower(pred.objects.type)
    cls = class_name.lower()
    distractors = [d.lower() for d in rules.distractors_of(class_name)]
    of_class = gt_type == cls
    gt_rows = np.flatnonzero((of_class | np.isin(gt_type, distractors)) & (gt.track_id >= 0))
    ignored = (~of_class | (gt.objects.occluded > rules.max_occlusion)
               | (gt.objects.truncated > rules.max_truncation) | _beyond(gt, rules))
    pred_rows = np.flatnonzero((pred_type == cls) & (pred.track_id >= 0))
    dontcare = np.flatnonzero(gt_type == "dontcare")
    return (_Side.take(gt, gt_rows, ignored), _Side.take(pred, pred_rows, _beyond(pred, rules)),
            _Side.take(gt, dontcare, np.zeros(len(gt), dtype=bool)))


def _unmatched_drop(pred: _Side, dontcare: _Side, num_frames: int, rules: KittiTrackingRules) -> np.ndarray:
    """Which predictions are dropped if matched to nothing (rules, step 3), for the whole sequence."""
    bbox = pred.boxes.bbox
    drop = ((bbox[:, 3] - bbox[:, 1]) <= rules.min_height + _EPS) | pred.drop
    p, d, _ = frame_pairs(FrameIndex.of(pred.frame, num_frames), FrameIndex.of(dontcare.frame, num_frames))
    inside = ioa_aligned(bbox[p], dontcare.boxes.bbox[d]) > rules.dontcare_ioa + _EPS
    drop[p[inside]] = True
    return drop


def _frame_keep(sim: np.ndarray, gt_ignored: np.ndarray, unmatched_drop: np.ndarray,
                rules: KittiTrackingRules) -> np.ndarray:
    """Which predictions of a frame are scored (rules, steps 2 and 3)."""
    if sim.size == 0 or not (sim >= rules.match_threshold - _EPS).any():
        return ~unmatched_drop
    scores = np.where(sim < rules.match_threshold - _EPS, 0.0, sim)
    rows, cols = linear_sum_assignment(scores, maximize=True)
    real = scores[rows, cols] > _EPS
    rows, cols = rows[real], cols[real]
    drop = unmatched_drop.copy()
    drop[cols] = gt_ignored[rows]
    return ~drop


def prepare_class_sequence(pair: SequencePair, class_name: str, similarity: Similarity,
                           rules: KittiTrackingRules) -> ClassSequence:
    """The scored ground truth, predictions and similarities of ``class_name`` in ``pair``."""
    num_frames = pair.num_frames
    gt, pred, dontcare = _sides(pair, class_name, rules)
    gt_index, pred_index = FrameIndex.of(gt.frame, num_frames), FrameIndex.of(pred.frame, num_frames)
    g_all, p_all, offsets = frame_pairs(gt_index, pred_index)
    sims = similarity.aligned(BoxColumns(gt.boxes.bbox[g_all], gt.boxes.location[g_all]),
                              BoxColumns(pred.boxes.bbox[p_all], pred.boxes.location[p_all]))
    unmatched_drop = _unmatched_drop(pred, dontcare, num_frames, rules)
    gt_ids: List[np.ndarray] = []
    pred_ids: List[np.ndarray] = []
    frame_sims: List[np.ndarray] = []
    for t in range(num_frames):
        g, p = gt_index.rows(t), pred_index.rows(t)
        sim = sims[offsets[t]:offsets[t + 1]].reshape(len(g), len(p))
        keep_pred = _frame_keep(sim, gt.drop[g], unmatched_drop[p], rules)
        keep_gt = ~gt.drop[g]
        gt_ids.append(gt.track_id[g[keep_gt]])
        pred_ids.append(pred.track_id[p[keep_pred]])
        frame_sims.append(sim[keep_gt][:, keep_pred])
    return ClassSequence.from_original_ids(pair.name, class_name, gt_ids, pred_ids, frame_sims)
