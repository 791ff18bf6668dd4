"""All frames' objects stacked into flat arrays, with the sparse gt x detection overlaps per metric.

Overlaps do not depend on the class, difficulty, setting or score threshold, so
they are computed once here and every (class, difficulty, metric, setting)
evaluation only filters the edge lists. Only pairs within the same frame that
could ever matter are formed: ground truth of an evaluated class or its
neighbour, and detections of an evaluated class or short enough to be an
"ignored" detection (the devkit lets those absorb ground truth of any class).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Sequence, Tuple

import numpy as np

from rtm3d_core.kitti.labels import KittiObjects
from . import devkit_rules as rules
from .rotated_iou import (bev_aabb, bev_intersection_pairs, bev_iou_pairs, image_box_overlap_pairs, iou_3d_pairs,
                          kitti_to_bev)


@dataclass(frozen=True, eq=False)
class Edges:
    """Sparse overlaps: ``overlap[k]`` between ground truth ``gt[k]`` and detection ``det[k]`` (> 0 only).

    Sorted by (gt, det) so that a ground truth's candidates come in detection
    order, the order in which the devkit scans them (ties go to the first).
    """

    gt: np.ndarray
    det: np.ndarray
    overlap: np.ndarray


@dataclass(frozen=True, eq=False)
class StackedFrames:
    """Ground truth and detections of all frames, flattened, plus their overlaps."""

    n_frames: int
    gt_type: np.ndarray  # lower-case
    gt_truncated: np.ndarray
    gt_occluded: np.ndarray
    gt_height: np.ndarray  # y2 - y1
    gt_alpha: np.ndarray
    det_type: np.ndarray  # lower-case
    det_height: np.ndarray  # |y2 - y1|
    det_alpha: np.ndarray
    det_score: np.ndarray
    edges: Dict[str, Edges]  # per overlap metric "2d" / "bev" / "3d"
    dontcare_overlap: np.ndarray  # per detection: max over its frame's DontCare of inter / det area

    @property
    def n_gt(self) -> int:
        return len(self.gt_type)

    @property
    def n_det(self) -> int:
        return len(self.det_type)


def _frame_index(objects: Sequence[KittiObjects]) -> np.ndarray:
    counts = np.fromiter((len(o) for o in objects), dtype=np.int64, count=len(objects))
    return np.repeat(np.arange(len(objects)), counts)


def _same_frame_pairs(a_idx: np.ndarray, a_frame: np.ndarray, b_idx: np.ndarray, b_frame: np.ndarray,
                      n_frames: int) -> Tuple[np.ndarray, np.ndarray]:
    """All (a, b) index pairs with equal frame, ordered by a then b (inputs sorted by frame)."""
    b_count = np.bincount(b_frame, minlength=n_frames)
    b_start = np.concatenate([[0], np.cumsum(b_count)[:-1]])
    reps = b_count[a_frame]
    pa = np.repeat(a_idx, reps)
    block_start = np.repeat(np.cumsum(reps) - reps, reps)
    within = np.arange(len(pa)) - block_start
    pb = b_idx[np.repeat(b_start[a_frame], reps) + within]
    return pa, pb


def _as_edges(pa: np.ndarray, pb: np.ndarray, ov: np.ndarray) -> Edges:
    keep = ov > 0
    return Edges(gt=pa[keep], det=pb[keep], overlap=ov[keep])


def stack_frames(gt: Sequence[KittiObjects], det: Sequence[KittiObjects]) -> StackedFrames:
    """Flatten ``gt[i]`` / ``det[i]`` (frame ``i``) and compute every overlap the evaluation needs."""
    if len(gt) != len(det):
        raise ValueError(f"{len(gt)} ground-truth frames but {len(det)} detection frames")
    for i, d in enumerate(det):
        if d.score is None and len(d):
            raise ValueError(f"detections of frame {i} have no score")
    n_frames = len(gt)
    g = KittiObjects.cat(gt) if gt else KittiObjects.empty()
    d = KittiObjects.cat([x if x.score is not None else x.with_score(0.0) for x in det]) if det else \
        KittiObjects.empty(with_score=True)
    g_frame, d_frame = _frame_index(gt), _frame_index(det)
    g_type = np.char.lower(g.type.astype(str))
    d_type = np.char.lower(d.type.astype(str))
    g_height = g.bbox[:, 3] - g.bbox[:, 1]
    d_height = np.abs(d.bbox[:, 3] - d.bbox[:, 1])
    d_score = d.score if d.score is not None else np.zeros(len(d))

    eval_names = [c.lower() for c in rules.CLASSES]
    g_keep = np.flatnonzero(np.isin(g_type, eval_names + list(rules.NEIGHBOUR_CLASS.values())))
    d_keep = np.flatnonzero(np.isin(d_type, eval_names) | (d_height < max(rules.MIN_HEIGHT)))
    pa, pb = _same_frame_pairs(g_keep, g_frame[g_keep], d_keep, d_frame[d_keep], n_frames)

    edges: Dict[str, Edges] = {"2d": _as_edges(pa, pb, image_box_overlap_pairs(d.bbox[pb], g.bbox[pa]))}
    g3 = np.concatenate([g.location, g.dimensions, g.rotation_y[:, None]], axis=1)
    d3 = np.concatenate([d.location, d.dimensions, d.rotation_y[:, None]], axis=1)
    # Cheap per-box footprint bounds first: most same-frame pairs are metres apart.
    g_box, d_box = bev_aabb(kitti_to_bev(g3)), bev_aabb(kitti_to_bev(d3))
    lo = np.maximum(g_box[pa, :2], d_box[pb, :2])
    hi = np.minimum(g_box[pa, 2:], d_box[pb, 2:])
    near = np.flatnonzero((hi > lo).all(axis=1))
    inter = bev_intersection_pairs(kitti_to_bev(d3[pb[near]]), kitti_to_bev(g3[pa[near]]))
    touching = inter > 0
    pa_t, pb_t, inter_t = pa[near][touching], pb[near][touching], inter[touching]
    edges["bev"] = _as_edges(pa_t, pb_t, bev_iou_pairs(kitti_to_bev(d3[pb_t]), kitti_to_bev(g3[pa_t]), inter_t))
    edges["3d"] = _as_edges(pa_t, pb_t, iou_3d_pairs(d3[pb_t], g3[pa_t], inter_t))

    # DontCare: only detections of an evaluated class can be swallowed (others are never FP).
    dc_idx = np.flatnonzero(g_type == rules.DONTCARE)
    d_cls = np.flatnonzero(np.isin(d_type, eval_names))
    dc_overlap = np.zeros(len(d))
    if len(dc_idx) and len(d_cls):
        qd, qc = _same_frame_pairs(d_cls, d_frame[d_cls], dc_idx, g_frame[dc_idx], n_frames)
        ov = image_box_overlap_pairs(d.bbox[qd], g.bbox[qc], criterion=0)
        np.maximum.at(dc_overlap, qd, ov)

    return StackedFrames(
        n_frames=n_frames, gt_type=g_type, gt_truncated=g.truncated, gt_occluded=g.occluded,
        gt_height=g_height, gt_alpha=g.alpha, det_type=d_type, det_height=d_height, det_alpha=d.alpha,
        det_score=d_score, edges=edges, dontcare_overlap=dc_overlap,
    )
