"""From a read sequence to what is scored for one class: KITTI's filtering of ``rules`` applied frame
by frame (one small Hungarian matching per frame to find the predictions of ignored ground truth)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from rtm3d_core.evaluation.tracking.class_sequence import ClassSequence
from rtm3d_core.evaluation.tracking.rules import KittiTrackingRules
from rtm3d_core.evaluation.tracking.sequences import SequencePair
from rtm3d_core.evaluation.tracking.similarity import BoxColumns, Similarity, box_ioa_2d
from rtm3d_core.kitti.tracking import KittiTracks

_EPS = np.finfo(np.float64).eps


def rows_by_frame(frames: np.ndarray, num_frames: int) -> List[np.ndarray]:
    """Row indices of each frame ``0 .. num_frames - 1``, in file order within a frame."""
    frames = np.asarray(frames, dtype=np.int64)
    order = np.argsort(frames, kind="stable")
    bounds = np.searchsorted(frames[order], np.arange(num_frames + 1))
    return [order[bounds[t]:bounds[t + 1]] for t in range(num_frames)]


@dataclass(frozen=True)
class _Side:
    """The rows of one file that take part for the class, as columns (row i = i-th taking part)."""

    frame: np.ndarray
    track_id: np.ndarray
    boxes: BoxColumns
    drop: np.ndarray  # ground truth: ignored (step 2); predictions: beyond the depth limit

    @classmethod
    def take(cls, tracks: KittiTracks, rows: np.ndarray, drop: np.ndarray) -> "_Side":
        o = tracks.objects
        return cls(tracks.frame[rows], tracks.track_id[rows], BoxColumns(o.bbox[rows], o.location[rows]), drop[rows])


def _beyond(tracks: KittiTracks, rules: KittiTrackingRules) -> np.ndarray:
    if rules.max_depth is None:
        return np.zeros(len(tracks), dtype=bool)
    return tracks.objects.location[:, 2] > rules.max_depth


def _sides(pair: SequencePair, class_name: str, rules: KittiTrackingRules) -> Tuple[_Side, _Side, np.ndarray]:
    """Ground truth (class and distractors), predictions (class), DontCare boxes of the sequence."""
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
            np.stack([gt.frame[dontcare], *gt.objects.bbox[dontcare].T], axis=1))


def _frame_keep(sim: np.ndarray, gt_ignored: np.ndarray, pred_bbox: np.ndarray, pred_beyond: np.ndarray,
                dontcare: np.ndarray, rules: KittiTrackingRules) -> np.ndarray:
    """Which predictions of a frame are scored (steps 2 and 3 of ``rules``)."""
    n_gt, n_pred = sim.shape
    drop = np.zeros(n_pred, dtype=bool)
    matched = np.zeros(n_pred, dtype=bool)
    if n_gt and n_pred:
        scores = np.where(sim < rules.match_threshold - _EPS, 0.0, sim)
        rows, cols = linear_sum_assignment(scores, maximize=True)
        real = scores[rows, cols] > _EPS
        rows, cols = rows[real], cols[real]
        matched[cols] = True
        drop[cols[gt_ignored[rows]]] = True
    too_small = (pred_bbox[:, 3] - pred_bbox[:, 1]) <= rules.min_height + _EPS
    in_dontcare = (box_ioa_2d(pred_bbox, dontcare) > rules.dontcare_ioa + _EPS).any(axis=1)
    drop |= ~matched & (too_small | in_dontcare | pred_beyond)
    return ~drop


def prepare_class_sequence(pair: SequencePair, class_name: str, similarity: Similarity,
                           rules: KittiTrackingRules) -> ClassSequence:
    """The scored ground truth, predictions and similarities of ``class_name`` in ``pair``."""
    num_frames = pair.num_frames
    gt, pred, dontcare = _sides(pair, class_name, rules)
    gt_frames, pred_frames = rows_by_frame(gt.frame, num_frames), rows_by_frame(pred.frame, num_frames)
    dc_frames = rows_by_frame(dontcare[:, 0].astype(np.int64), num_frames)
    gt_ids, pred_ids, sims = [], [], []
    for g, p, d in zip(gt_frames, pred_frames, dc_frames):
        sim = similarity(BoxColumns(gt.boxes.bbox[g], gt.boxes.location[g]),
                         BoxColumns(pred.boxes.bbox[p], pred.boxes.location[p]))
        keep_pred = _frame_keep(sim, gt.drop[g], pred.boxes.bbox[p], pred.drop[p], dontcare[d, 1:], rules)
        keep_gt = ~gt.drop[g]
        gt_ids.append(gt.track_id[g[keep_gt]])
        pred_ids.append(pred.track_id[p[keep_pred]])
        sims.append(sim[keep_gt][:, keep_pred])
    return ClassSequence.from_original_ids(pair.name, class_name, gt_ids, pred_ids, sims)
