"""Overlap measures of the KITTI benchmark: 2D image boxes, rotated bird's-eye-view boxes, 3D boxes.

Everything is vectorised over *pairs* of boxes (``a[i]`` against ``b[i]``) because
the evaluator only needs the few gt x detection pairs of a frame that can touch,
gathered for all frames at once; dense ``N x M`` helpers are built on top.

Conventions follow the devkit (``evaluate_object.cpp``):

* BEV boxes live on the ground plane ``(x, z)`` of the rectified camera frame and
  are ``(x, z, l, w, ry)``; the box's length axis is ``(cos ry, -sin ry)``.
* 3D boxes are KITTI label columns ``(x, y, z, h, w, l, ry)``, ``(x, y, z)`` the
  *bottom* centre with y pointing down, so the box spans ``[y - h, y]`` vertically.

The intersection of two convex quadrilaterals is the convex polygon whose
vertices are the corners of each lying inside the other plus the pairwise edge
crossings; we collect those (at most 4 + 4 + 16 candidates), order them by angle
about their centroid and take the shoelace area. This is exact for convex input
and has no data-dependent branching, so it runs as a handful of array operations.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

# Tolerances in metres (coordinates are made relative to each pair first, so
# they are absolute distances at the scale of a box, not of the scene).
_INSIDE_TOL = 1e-9
_PARAM_TOL = 1e-12


def image_box_overlap_pairs(a: np.ndarray, b: np.ndarray, criterion: int = -1) -> np.ndarray:
    """Overlap of aligned pairs of ``(x1, y1, x2, y2)`` boxes.

    ``criterion`` -1: intersection over union; 0: over the area of ``a`` (the
    devkit's DontCare test, ``a`` = detection); 1: over the area of ``b``.
    Non-overlapping pairs (zero width or height) give 0, as in the devkit.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    iw = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    ih = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    touching = (iw > 0) & (ih > 0)
    inter = np.where(touching, iw * ih, 0.0)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    if criterion == -1:
        denom = area_a + area_b - inter
    elif criterion == 0:
        denom = area_a
    elif criterion == 1:
        denom = area_b
    else:
        raise ValueError(f"criterion must be -1, 0 or 1, got {criterion}")
    out = np.zeros(inter.shape)
    np.divide(inter, denom, out=out, where=touching & (denom > 0))
    return out


def image_box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dense ``N x M`` IoU of 2D boxes."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ia, ib = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    return image_box_overlap_pairs(a[ia.ravel()], b[ib.ravel()]).reshape(len(a), len(b))


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners ``(N, 4, 2)`` of BEV boxes ``(x, z, l, w, ry)``, counter-clockwise in ``(x, z)``."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    half_l = np.abs(boxes[:, 2]) / 2
    half_w = np.abs(boxes[:, 3]) / 2
    local = np.stack([
        np.stack([half_l, half_w], -1), np.stack([-half_l, half_w], -1),
        np.stack([-half_l, -half_w], -1), np.stack([half_l, -half_w], -1),
    ], axis=1)  # (N, 4, 2), CCW
    c, s = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    # Proper rotation [[c, s], [-s, c]] (the devkit's), so orientation stays CCW.
    x = c[:, None] * local[..., 0] + s[:, None] * local[..., 1]
    z = -s[:, None] * local[..., 0] + c[:, None] * local[..., 1]
    return np.stack([x + boxes[:, None, 0], z + boxes[:, None, 1]], axis=-1)


def _cross(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    return ax * by - ay * bx


def convex_quad_intersection_area(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Area of the intersection of aligned pairs of convex CCW quadrilaterals ``(P, 4, 2)``."""
    qa = np.asarray(qa, dtype=np.float64)
    qb = np.asarray(qb, dtype=np.float64)
    n = qa.shape[0]
    if n == 0:
        return np.zeros(0)
    origin = qa.mean(axis=1, keepdims=True)
    qa = qa - origin
    qb = qb - origin
    ea = np.roll(qa, -1, axis=1) - qa  # edge k: qa[k] -> qa[k+1]
    eb = np.roll(qb, -1, axis=1) - qb
    len_a = np.hypot(ea[..., 0], ea[..., 1])
    len_b = np.hypot(eb[..., 0], eb[..., 1])

    # Corners of b inside a: left of (or on) every edge of a. rel[p, k, j] = qb[j] - qa[k].
    rel = qb[:, None, :, :] - qa[:, :, None, :]
    side = _cross(ea[:, :, None, 0], ea[:, :, None, 1], rel[..., 0], rel[..., 1])
    b_in_a = (side >= -_INSIDE_TOL * len_a[:, :, None]).all(axis=1)  # (P, 4)
    rel = qa[:, None, :, :] - qb[:, :, None, :]
    side = _cross(eb[:, :, None, 0], eb[:, :, None, 1], rel[..., 0], rel[..., 1])
    a_in_b = (side >= -_INSIDE_TOL * len_b[:, :, None]).all(axis=1)

    # Crossings of edge k of a with edge m of b: qa[k] + t ea[k] = qb[m] + u eb[m].
    eax, eay = ea[:, :, None, 0], ea[:, :, None, 1]
    ebx, eby = eb[:, None, :, 0], eb[:, None, :, 1]
    dx = qb[:, None, :, 0] - qa[:, :, None, 0]
    dy = qb[:, None, :, 1] - qa[:, :, None, 1]
    denom = _cross(eax, eay, ebx, eby)
    ok = np.abs(denom) > 1e-15 * (len_a[:, :, None] * len_b[:, None, :] + 1e-300)
    safe = np.where(ok, denom, 1.0)
    t = _cross(dx, dy, ebx, eby) / safe
    u = _cross(dx, dy, eax, eay) / safe
    ok &= (t >= -_PARAM_TOL) & (t <= 1 + _PARAM_TOL) & (u >= -_PARAM_TOL) & (u <= 1 + _PARAM_TOL)
    cross_pts = np.stack([qa[:, :, None, 0] + t * eax, qa[:, :, None, 1] + t * eay], axis=-1).reshape(n, 16, 2)

    pts = np.concatenate([qa, qb, cross_pts], axis=1)  # (P, 24, 2)
    valid = np.concatenate([a_in_b, b_in_a, ok.reshape(n, 16)], axis=1)
    count = valid.sum(axis=1)
    w = valid.astype(np.float64)
    center = (pts * w[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    ang = np.arctan2(pts[..., 1] - center[:, None, 1], pts[..., 0] - center[:, None, 0])
    ang = np.where(valid, ang, np.inf)
    order = np.argsort(ang, axis=1, kind="stable")
    ordered = np.take_along_axis(pts, order[..., None], axis=1)
    # Pad the tail (invalid slots) with the first vertex: those shoelace terms vanish.
    slot = np.arange(pts.shape[1])[None, :]
    ordered = np.where((slot < count[:, None])[..., None], ordered, ordered[:, :1, :])
    nxt = np.roll(ordered, -1, axis=1)
    area = 0.5 * np.abs(_cross(ordered[..., 0], ordered[..., 1], nxt[..., 0], nxt[..., 1]).sum(axis=1))
    return np.where(count >= 3, area, 0.0)


def bev_aabb(boxes: np.ndarray) -> np.ndarray:
    """Axis-aligned ``(x_min, z_min, x_max, z_max)`` of BEV boxes ``(x, z, l, w, ry)``, for cheap prefilters."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    c, s = np.abs(np.cos(boxes[:, 4])), np.abs(np.sin(boxes[:, 4]))
    hl, hw = np.abs(boxes[:, 2]) / 2, np.abs(boxes[:, 3]) / 2
    ex, ez = hl * c + hw * s, hl * s + hw * c
    return np.stack([boxes[:, 0] - ex, boxes[:, 1] - ez, boxes[:, 0] + ex, boxes[:, 1] + ez], axis=1)


def _aabb_overlap(ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    lo_a, hi_a = ca.min(axis=1), ca.max(axis=1)
    lo_b, hi_b = cb.min(axis=1), cb.max(axis=1)
    return ((np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b)) > 0).all(axis=1)


def bev_intersection_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Ground-plane intersection area of aligned pairs of BEV boxes ``(x, z, l, w, ry)``.

    Pairs whose axis-aligned footprints do not overlap are skipped (area 0)
    before the polygon clipping, which is where the time goes.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 5)
    out = np.zeros(len(a))
    if len(a) == 0:
        return out
    ca, cb = bev_corners(a), bev_corners(b)
    near = _aabb_overlap(ca, cb)
    if near.any():
        out[near] = convex_quad_intersection_area(ca[near], cb[near])
    return out


def bev_iou_pairs(a: np.ndarray, b: np.ndarray, inter: Optional[np.ndarray] = None) -> np.ndarray:
    """BEV IoU of aligned pairs ``(x, z, l, w, ry)`` (``inter``: precomputed intersection areas)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 5)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 5)
    if inter is None:
        inter = bev_intersection_pairs(a, b)
    union = np.abs(a[:, 2] * a[:, 3]) + np.abs(b[:, 2] * b[:, 3]) - inter
    out = np.zeros(len(a))
    np.divide(inter, union, out=out, where=(union > 0) & (inter > 0))
    return out


def kitti_to_bev(boxes3d: np.ndarray) -> np.ndarray:
    """``(x, y, z, h, w, l, ry)`` -> ``(x, z, l, w, ry)``."""
    boxes3d = np.asarray(boxes3d, dtype=np.float64).reshape(-1, 7)
    return boxes3d[:, [0, 2, 5, 4, 6]]


def iou_3d_pairs(a: np.ndarray, b: np.ndarray, inter_bev: Optional[np.ndarray] = None) -> np.ndarray:
    """3D IoU of aligned pairs of KITTI boxes ``(x, y, z, h, w, l, ry)`` (bottom centre, y down).

    Volume of intersection = BEV intersection x vertical overlap of ``[y - h, y]``;
    divided by the union of the two volumes (the devkit's ``box3DOverlap``).
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    if inter_bev is None:
        inter_bev = bev_intersection_pairs(kitti_to_bev(a), kitti_to_bev(b))
    y_max = np.minimum(a[:, 1], b[:, 1])
    y_min = np.maximum(a[:, 1] - a[:, 3], b[:, 1] - b[:, 3])
    inter = inter_bev * np.maximum(0.0, y_max - y_min)
    vol_a = np.abs(a[:, 3] * a[:, 4] * a[:, 5])
    vol_b = np.abs(b[:, 3] * b[:, 4] * b[:, 5])
    union = vol_a + vol_b - inter
    out = np.zeros(len(a))
    np.divide(inter, union, out=out, where=(union > 0) & (inter > 0))
    return out


def _dense(fn, a: np.ndarray, b: np.ndarray, width: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64).reshape(-1, width)
    b = np.asarray(b, dtype=np.float64).reshape(-1, width)
    ia, ib = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    return fn(a[ia.ravel()], b[ib.ravel()]).reshape(len(a), len(b))


def bev_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dense ``N x M`` BEV IoU of ``(x, z, l, w, ry)`` boxes."""
    return _dense(bev_iou_pairs, a, b, 5)


def iou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dense ``N x M`` 3D IoU of KITTI ``(x, y, z, h, w, l, ry)`` boxes."""
    return _dense(iou_3d_pairs, a, b, 7)
