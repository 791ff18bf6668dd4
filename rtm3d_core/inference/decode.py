"""From network outputs to 3D boxes: peaks, keypoint grouping, priors, then the solver (paper §3.2).

Per image:
 1. Main-centre peaks: sigmoid, 3x3 max-pool non-maximum suppression, top-K over all classes,
    score >= ``center_threshold`` (0.4, paper).
 2. Each object's 9 keypoints start at the positions regressed from its main centre
    (``vertex_coords``). Each is then snapped to the nearest peak of its own vertex heatmap channel
    (3x3 max-pool peaks scoring >= ``vertex_threshold``, 0.1, paper, refined by ``vertex_offset``)
    when that peak is *close*: within ``snap_fraction`` (0.3) of the larger side of the box that
    the object's regressed keypoints span, and at least ``snap_min_radius`` output cells. This is
    CenterNet's multi-pose grouping rule: heatmap peaks are sharper than regressed offsets, but a
    peak farther than a third of the object's size away belongs to another object. Added here: the
    peak must also be *mutually* nearest (no other object's regressed keypoint is closer to it), so
    two objects never share a peak.
 3. Keypoint confidences for the solver: a snapped keypoint gets its peak's score, an unsnapped one
    the vertex-heatmap score at its regressed cell (0 when below the vertex threshold: the solver
    then ignores it). Keypoint 8 (the 3D centre) gets the object's main-centre score, as in the
    paper's Sigma = diag(softmax(V(kp_1:8), M(kp_9))). Keypoints outside the image get weight 0
    in the solver (paper: only keypoints within the image are used).
 4. Priors: dimensions (per-class statistics), depth (camera-z of the 3D centre), and the yaw
    prior rotation_y = alpha + azimuth of the ray through keypoint 8 back-projected at the depth
    prior (``decode_objects`` returns these as :class:`DecodedObjects`).
 5. ``solver.solve`` for all objects of the image at once, with the calibrated sigmas of each
    object's class (``solve_objects``); with the ground term, the image's ground height is first
    estimated from its objects (rtm3d_core.solver.ground, ``SolverConfig.ground_from_image``).

Snapping (step 2) is ``DecodeConfig.snap``.

A network of the authors' KM3D layout (``ModelConfig.head_layout == "km3d"``, rtm3d_core.deploy.km3d) is
decoded the same way with their meaning of each head: their output-map coordinates, dimensions in
metres, their orientation decoding and rotation_y, no depth head (the solver starts from the
keypoints' pixel heights), and their box-quality head (``prob``) as a factor on the score.

Keypoints are mapped back to the *original* image's pixels before solving, so the solver works with
the caller's own P and image size; ``InputTransform`` records how the image was resized and padded.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np
import torch

from rtm3d_core.deploy import km3d
from rtm3d_core.core.config import DecodeConfig, SolverConfig
from rtm3d_core.core.detection import Detection
from rtm3d_core.core.encoding import (DimensionStats, decode_alpha, decode_depth, decode_dimensions,
                                     output_to_input_coords)
from rtm3d_core.solver.ground import estimate_ground
from rtm3d_core.core.geometry import alpha_to_rotation_y, backproject, projected_box2d, rotation_y_to_alpha
from rtm3d_core.core.preprocess import InputTransform
from rtm3d_core.solver.solve import SolveResult, prior_sigmas, solve

NUM_KEYPOINTS = 9
_HEATMAP_EPS = 1e-4


# The focal loss sees probabilities clamped to [eps, 1 - eps]; in logit space that is this clamp.
_LOGIT_LIMIT = float(np.log((1.0 - _HEATMAP_EPS) / _HEATMAP_EPS))


def _sigmoid(logits: np.ndarray) -> np.ndarray:
    """Heatmap probabilities, clamped away from 0 and 1 as the focal loss sees them."""
    return np.clip(1.0 / (1.0 + np.exp(-np.asarray(logits, np.float64))), _HEATMAP_EPS, 1.0 - _HEATMAP_EPS)


def _window_max(heat: np.ndarray, kernel: int) -> np.ndarray:
    """Max over each kernel x kernel neighbourhood of every channel of [C, H, W] (outside = -inf),
    i.e. ``F.max_pool2d(heat, kernel, stride=1, padding=kernel // 2)``: OpenCV's dilation per channel
    is about 20x faster than torch's max_pool2d on these small maps (0.05 ms instead of 0.95 ms for
    9 x 48 x 160 on the 2-core development machine) and single-threaded, so it does not stall when
    another process holds the cores."""
    if kernel <= 1:
        return heat
    element = np.ones((kernel, kernel), np.uint8)
    out = np.empty_like(heat)
    for c in range(heat.shape[0]):
        cv2.dilate(heat[c], element, dst=out[c], borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf)
    return out


def _peaks_above(logits: np.ndarray, kernel: int,
                 threshold: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(channel, y, x, score) of every kernel x kernel local maximum of the heatmaps [C, H, W] whose
    score (clamped sigmoid) is at least ``threshold``, best first.

    The same peaks as max-pool NMS on the probabilities followed by a top-K and the threshold, found
    in logit space (the sigmoid is monotonic, the clamp is applied to the logits), so only the few
    peaks get a sigmoid and a sort instead of the whole map (0.1 ms instead of 0.5 ms per map). With
    a threshold, only the cells above it are candidates, and each is compared with its own window:
    a few hundred cells instead of nine dilated maps (0.13 instead of 0.24 ms for the 9 vertex maps
    of a street frame, 0.04 instead of 0.09 ms for the main centres)."""
    x = np.ascontiguousarray(logits, dtype=np.float32)
    if threshold <= _HEATMAP_EPS:  # every cell is a candidate: NMS over the whole maps
        x = np.clip(x, -_LOGIT_LIMIT, _LOGIT_LIMIT)  # saturated cells form a plateau, as probabilities do
        c, y, xx = np.nonzero(_window_max(x, kernel) == x)
        score = _sigmoid(x[c, y, xx])
    else:
        t = np.float32(np.log(threshold / (1.0 - threshold))) if threshold < 1.0 else np.float32(np.inf)
        _, h, w = x.shape
        flat = x.reshape(-1)
        limit = np.float32(_LOGIT_LIMIT)
        # a threshold above the clamp's ceiling is out of reach, as for the clamped probabilities
        cand = np.flatnonzero(flat >= t) if t <= limit else np.zeros(0, np.int64)
        r = kernel // 2
        dy, dx = np.mgrid[-r:r + 1, -r:r + 1].reshape(2, -1)
        c, rest = np.divmod(cand, h * w)
        y, xx = np.divmod(rest, w)
        ny, nx = y[:, None] + dy, xx[:, None] + dx
        inside = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)  # outside the map: -inf, never larger
        window = np.minimum(flat[np.where(inside, cand[:, None] + (dy * w + dx), cand[:, None])], limit)
        centre = window[:, (kernel * kernel) // 2]
        peak = window.max(1) <= centre  # a plateau's cells are all maxima, as with max_pool2d
        c, y, xx = c[peak], y[peak], xx[peak]
        score = _sigmoid(centre[peak])
    order = np.argsort(-score, kind="stable")
    return c[order], y[order], xx[order], score[order]


def _gather(feature: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """feature [C, H, W] at cells (ys, xs) -> [N, C] float64."""
    return feature[:, ys, xs].T.astype(np.float64)


def _snap_keypoints(
    regressed: np.ndarray,
    peak_xy: np.ndarray,
    peak_score: np.ndarray,
    cfg: DecodeConfig,
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Snap regressed keypoints [N, 9, 2] to vertex peaks [9, K, 2] (scores [9, K], 0 = none).

    Returns the keypoints, a boolean [N, 9] of which were snapped, and each one's nearest-peak score.
    """
    n = regressed.shape[0]
    if n == 0 or peak_xy.shape[1] == 0:
        return regressed, np.zeros((n, NUM_KEYPOINTS), dtype=bool), np.zeros((n, NUM_KEYPOINTS))
    d = np.linalg.norm(regressed[:, :, None, :] - peak_xy[None], axis=-1)  # [N, 9, K]
    d = np.where(peak_score[None] > 0, d, np.inf)
    best = d.argmin(-1)  # [N, 9]
    best_d = np.take_along_axis(d, best[..., None], -1)[..., 0]
    span = regressed.max(1) - regressed.min(1)  # [N, 2]
    radius = np.maximum(cfg.snap_fraction * span.max(1), cfg.snap_min_radius)  # [N]
    channel = np.arange(NUM_KEYPOINTS)[None, :]
    # Mutual nearest: a peak goes only to the object whose regressed keypoint is nearest to it. A
    # keypoint whose own peak was swallowed by a neighbour's (max-drawn Gaussians, 3x3 NMS) would
    # otherwise take the neighbour's peak, which that neighbour also takes.
    owner = d.argmin(0)  # [9, K]: the object nearest to each peak
    snapped = (best_d <= radius[:, None]) & (owner[channel, best] == np.arange(n)[:, None])
    chosen = peak_xy[channel, best]  # [N, 9, 2]
    return np.where(snapped[..., None], chosen, regressed), snapped, peak_score[channel, best]


@dataclass
class DecodedObjects:
    """What the network says about each object of one image, before the solver (N rows each).

    Keypoints are in the caller's image pixels; priors in its camera frame.
    """

    class_index: np.ndarray  # [N] int
    score: np.ndarray  # [N] main-centre score
    center_cell: np.ndarray  # [N, 2] output-map cell (x, y) of the main-centre peak
    keypoints: np.ndarray  # [N, 9, 2]
    confidence: np.ndarray  # [N, 9]
    snapped: np.ndarray  # [N, 9] bool
    dimensions: np.ndarray  # [N, 3] (h, w, l) prior
    yaw: np.ndarray  # [N] rotation_y prior
    depth: Optional[np.ndarray]  # [N] camera-z of the 3D centre, or None without a depth head
    # [N] the network's own estimate of the box's quality in [0, 1] (the km3d layout's prob head,
    # sigmoid), a factor on the detection's score; None for our heads
    quality: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return len(self.score)


def _as_numpy(outputs: Dict[str, torch.Tensor]) -> Dict[str, np.ndarray]:
    """One image's maps [C, H, W] as float32 numpy (a view on CPU): decoding works on a few
    thousand numbers, where numpy and OpenCV cost microseconds a call and torch tens, and torch's
    intra-op threads wait for cores that the next frame's network or another process holds."""
    out = {}
    for k, v in outputs.items():
        v = v[0] if v.dim() == 4 else v
        out[k] = v.detach().to("cpu", torch.float32).numpy()
    return out


def decode_image(
    outputs: Dict[str, torch.Tensor],
    P: np.ndarray,
    transform: InputTransform,
    class_names: Sequence[str],
    dim_stats: DimensionStats,
    decode_config: Optional[DecodeConfig] = None,
    solver_config: Optional[SolverConfig] = None,
    layout: str = "rtm3d",
) -> List[Detection]:
    """Detections of ONE image from its outputs (each [ch, H/4, W/4] or [1, ch, H/4, W/4]).

    ``P`` is the caller's projection for the original image; boxes come back in that camera and in
    the original image's pixels. ``layout``: the network's ModelConfig.head_layout.
    """
    objects = decode_objects(outputs, P, transform, dim_stats, decode_config, class_names, layout)
    return solve_objects(objects, P, transform, class_names, decode_config, solver_config)


def _center_peaks(out: Dict[str, np.ndarray], cfg: DecodeConfig, class_names: Optional[Sequence[str]]):
    """Step 1: (class index [N], score [N], cell [N, 2] as float (x, y), ys, xs) of the main-center
    peaks, best first, at most max_detections (and top_k); None when there is none. With
    ``cfg.classes``, other classes' peaks are dropped first, so they neither take top-K places nor
    cost a solve."""
    logits = out["main_center"]
    if cfg.classes and class_names is not None:
        unwanted = [i for i, name in enumerate(class_names) if name not in cfg.classes]
        if unwanted:
            logits = logits.copy()
            logits[unwanted] = -np.inf
    cls, ys, xs, score = _peaks_above(logits, cfg.pool_kernel, cfg.center_threshold)
    keep = min(cfg.top_k, cfg.max_detections)
    cls, ys, xs, score = cls[:keep], ys[:keep], xs[:keep], score[:keep]
    if score.size == 0:
        return None
    return cls, score, np.stack([xs, ys], 1).astype(np.float64), ys, xs


def _vertex_peaks(out: Dict[str, np.ndarray], cfg: DecodeConfig) -> Tuple[np.ndarray, np.ndarray]:
    """Step 2's peaks: (positions [9, K, 2] refined by the vertex offsets, scores [9, K], 0 = none) of
    each vertex-heatmap channel's peaks scoring at least the vertex threshold (its top_k best), best
    first; K = the most peaks any channel has (at least 1)."""
    ch, vys, vxs, vscore = _peaks_above(out["vertex_heatmap"], cfg.pool_kernel, cfg.vertex_threshold)
    # rank within each channel (the list is sorted by score, so a stable sort by channel keeps that)
    order = np.argsort(ch, kind="stable")
    ch, vys, vxs, vscore = ch[order], vys[order], vxs[order], vscore[order]
    counts = np.bincount(ch, minlength=NUM_KEYPOINTS)
    rank = np.arange(ch.size) - np.repeat(np.cumsum(counts) - counts, counts)
    take = rank < cfg.top_k
    ch, vys, vxs, vscore, rank = ch[take], vys[take], vxs[take], vscore[take], rank[take]
    kept = max(int(min(counts.max(initial=0), cfg.top_k)), 1)
    peak_xy = np.zeros((NUM_KEYPOINTS, kept, 2))
    score = np.zeros((NUM_KEYPOINTS, kept))
    xy = np.stack([vxs, vys], -1).astype(np.float64)
    if "vertex_offset" in out:
        off = out["vertex_offset"]
        if off.shape[0] == 2 * NUM_KEYPOINTS:  # one (dx, dy) map per keypoint channel
            xy += np.stack([off[2 * ch, vys, vxs], off[2 * ch + 1, vys, vxs]], -1)
        else:  # the paper's shared map
            xy += np.stack([off[0, vys, vxs], off[1, vys, vxs]], -1)
    peak_xy[ch, rank] = xy
    score[ch, rank] = vscore
    return peak_xy, score


def _keypoint_confidences(regressed: np.ndarray, snapped: np.ndarray, peak_score: np.ndarray,
                          vertex_logits: np.ndarray, center_score: np.ndarray, cfg: DecodeConfig) -> np.ndarray:
    """Step 3: a snapped keypoint's peak score, else the vertex heatmap at its regressed cell (0 below
    the vertex threshold); keypoint 8 takes the main-center score (the paper's M(kp_9))."""
    _, ho, wo = vertex_logits.shape
    rc = np.clip(np.round(regressed), [0, 0], [wo - 1, ho - 1]).astype(np.int64)
    at_regressed = _sigmoid(vertex_logits[np.arange(NUM_KEYPOINTS)[None, :], rc[..., 1], rc[..., 0]])
    at_regressed = np.where(at_regressed >= cfg.vertex_threshold, at_regressed, 0.0)
    confidence = np.where(snapped, peak_score, at_regressed)
    confidence[:, 8] = center_score
    return confidence


def map_to_input(u_out: np.ndarray, layout: str = "rtm3d") -> np.ndarray:
    """Output-map coordinates -> network-input pixels in the convention of ``layout`` (head_layout)."""
    return km3d.output_to_input_coords(u_out) if layout == "km3d" else output_to_input_coords(u_out)


def _km3d_priors(out: Dict[str, np.ndarray], ys, xs, P: np.ndarray, center_kp: np.ndarray):
    """Step 4 for the authors' heads (rtm3d_core.deploy.km3d): (dimensions, rotation_y, None, quality)."""
    dims = km3d.decode_dimensions(_gather(out["dimensions"], ys, xs))
    yaw = km3d.rotation_y(km3d.decode_alpha(_gather(out["orientation"], ys, xs)), center_kp[:, 0], P)
    quality = km3d.box_score(_gather(out["box_score"], ys, xs)[:, 0]) if "box_score" in out else None
    return dims, yaw, None, quality


def _priors(out: Dict[str, np.ndarray], cls: np.ndarray, ys, xs, dim_stats: DimensionStats, P: np.ndarray,
            center_kp: np.ndarray) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    """Step 4: (dimensions [N, 3], rotation_y [N], depth [N] or None) read at the center cells; the yaw
    is the observation angle plus the azimuth of the ray through keypoint 8 (``center_kp``, pixels)."""
    n = len(cls)
    dims = decode_dimensions(_gather(out["dimensions"], ys, xs), cls, dim_stats) if "dimensions" in out \
        else dim_stats.mean[cls].copy()
    # depth is camera-z of the 3D center, invariant to the resize (a resize changes pixels, not
    # metres) as long as the network's focal matches training; no rescaling here.
    depth = decode_depth(_gather(out["depth"], ys, xs)[:, 0]) if "depth" in out else None
    alpha = decode_alpha(_gather(out["orientation"], ys, xs)) if "orientation" in out else np.zeros(n)
    center_guess = backproject(P, center_kp, depth if depth is not None else np.full(n, 20.0))
    return dims, alpha_to_rotation_y(alpha, center_guess), depth


def decode_objects(
    outputs: Dict[str, torch.Tensor],
    P: np.ndarray,
    transform: InputTransform,
    dim_stats: DimensionStats,
    decode_config: Optional[DecodeConfig] = None,
    class_names: Optional[Sequence[str]] = None,
    layout: str = "rtm3d",
) -> Optional[DecodedObjects]:
    """Steps 1-4 of the module docstring: the objects' keypoints and priors (None: no object).
    ``layout``: the network's ModelConfig.head_layout (what its heads mean)."""
    cfg = decode_config or DecodeConfig()
    out = _as_numpy(outputs)
    found = _center_peaks(out, cfg, class_names)
    if found is None:
        return None
    cls, score, cell, ys, xs = found
    n = len(cls)
    regressed = cell[:, None, :] + _gather(out["vertex_coords"], ys, xs).reshape(n, NUM_KEYPOINTS, 2)
    if cfg.snap:
        peak_xy, peak_score = _vertex_peaks(out, cfg)
        keypoints, snapped, best_score = _snap_keypoints(regressed, peak_xy, peak_score, cfg)
    else:
        keypoints, snapped, best_score = (regressed, np.zeros((n, NUM_KEYPOINTS), dtype=bool),
                                          np.zeros((n, NUM_KEYPOINTS)))
    confidence = _keypoint_confidences(regressed, snapped, best_score, out["vertex_heatmap"], score, cfg)
    # Output-map coordinates -> network-input pixels -> original image pixels.
    kp_orig = transform.input_to_original(map_to_input(keypoints, layout))
    P = np.asarray(P, dtype=np.float64)
    if layout == "km3d":
        dims, yaw_prior, depth, quality = _km3d_priors(out, ys, xs, P, kp_orig[:, 8])
    else:
        (dims, yaw_prior, depth), quality = _priors(out, cls, ys, xs, dim_stats, P, kp_orig[:, 8]), None
    return DecodedObjects(cls, score, cell, kp_orig, confidence, snapped, dims, yaw_prior, depth, quality)


def solve_decoded(objects: DecodedObjects, P: np.ndarray, transform: InputTransform,
                  solver_config: Optional[SolverConfig] = None) -> SolveResult:
    """The solver on every decoded object (rows as in ``objects``), with the calibrated sigmas of each
    object's class; the covariance is scaled by the class's ``covariance_scale`` squared. With
    ``SolverConfig.ground_from_image``, the image's ground height is estimated from these objects
    first (rtm3d_core.solver.ground: a solve without the ground term, then one with it); the estimate is
    ``SolveResult.ground``."""
    scfg = solver_config or SolverConfig()
    w, h = transform.original_size
    sigmas = prior_sigmas(scfg, objects.class_index, 1.0 / transform.scale, objects.confidence)

    def run(config: SolverConfig, covariance: bool = True) -> SolveResult:
        res = solve(objects.keypoints, objects.confidence, P, objects.dimensions, objects.yaw, objects.depth,
                    image_size=(w, h), config=config, sigmas=sigmas, covariance=covariance)
        if res.covariance is not None:
            res.covariance *= (_per_class(scfg.covariance_scale, objects.class_index, 1.0) ** 2)[:, None, None]
        return res

    if not scfg.ground_from_image:
        return run(scfg)
    free = run(replace(scfg, ground_term=False), covariance=False)
    # Each box's bottom height is weighted by its class's measured spread, not by the solver's
    # covariance: that grows with distance, the real spread does not (the depth error of a box
    # fitted to its size is a share of its distance, and the bottom's height is that share of the
    # camera height). Measured on the demo model's 600 val frames: 3.0 cm RMS error of the estimate
    # weighted by class against 3.4 cm by covariance (4.2 cm for the fixed plane).
    variance = _per_class(scfg.ground_free_sigma, objects.class_index, max(scfg.ground_free_sigma)) ** 2
    usable = free.converged if sigmas.ground is None else free.converged & sigmas.ground
    ground = estimate_ground(free.location[:, 1], variance, scfg.ground_height, scfg.ground_image_sigma, usable,
                             depth=free.location[:, 2])
    res = run(replace(scfg, ground_height=ground.height,
                      ground_sigma=float(np.hypot(scfg.ground_object_sigma, ground.sigma))))
    res.ground = ground
    return res


def _per_class(values: Sequence[float], class_index: np.ndarray, missing: float) -> np.ndarray:
    """[N] the entry of a per-class table (SolverConfig) for each object's class; ``missing`` for a
    class the table has no entry for (or an empty table)."""
    cls = np.asarray(class_index, dtype=np.int64)
    if not len(values):
        return np.full(len(cls), float(missing))
    table = np.asarray(values, dtype=np.float64)
    return np.where(cls < len(table), table[np.minimum(cls, len(table) - 1)], missing)


def solve_objects(
    objects: Optional[DecodedObjects],
    P: np.ndarray,
    transform: InputTransform,
    class_names: Sequence[str],
    decode_config: Optional[DecodeConfig] = None,
    solver_config: Optional[SolverConfig] = None,
) -> List[Detection]:
    """Step 5: the solver for all objects at once, then the boxes that are detections."""
    if objects is None or len(objects) == 0:
        return []
    P = np.asarray(P, dtype=np.float64)
    return to_detections(objects, solve_decoded(objects, P, transform, solver_config), P, transform, class_names,
                         decode_config)


def to_detections(objects: DecodedObjects, res: SolveResult, P: np.ndarray, transform: InputTransform,
                  class_names: Sequence[str], decode_config: Optional[DecodeConfig] = None) -> List[Detection]:
    """The solved boxes ``res`` of ``objects`` that are detections: in front of the camera, within
    ``max_depth``, with a 2D extent in the image."""
    cfg = decode_config or DecodeConfig()
    P = np.asarray(P, dtype=np.float64)
    cls, score, kp_orig, confidence = objects.class_index, objects.score, objects.keypoints, objects.confidence
    names = [class_names[i] for i in cls]
    w, h = transform.original_size
    box2d = projected_box2d(P, res.location, res.dimensions, res.rotation_y, image_size=(w, h))
    alpha_out = rotation_y_to_alpha(res.rotation_y, res.location)
    # A box the solver could only place wholly behind the camera has no 2D extent: not a detection.
    visible = np.isfinite(box2d).all(1) & (box2d[:, 2] > box2d[:, 0]) & (box2d[:, 3] > box2d[:, 1])
    visible &= (res.location[:, 2] > 0) & (res.location[:, 2] <= cfg.max_depth)
    covariance = res.covariance
    has_covariance = np.isfinite(covariance).all((1, 2)) if covariance is not None else np.zeros(len(res), bool)
    rms = res.reprojection_rms if res.reprojection_rms is not None else np.full(len(res), np.nan)
    final = np.asarray(score, dtype=np.float64)
    if objects.quality is not None:
        final = final * objects.quality
    if cfg.depth_score_scale > 0 and covariance is not None:
        sigma_z = np.sqrt(np.where(has_covariance, covariance[:, 2, 2], 0.0))
        final = np.where(has_covariance, final * np.exp(-sigma_z / cfg.depth_score_scale), final)
    order = [int(i) for i in np.argsort(-final, kind="stable") if visible[i]]  # best first
    return [
        Detection(
            class_name=names[i], score=float(final[i]), box2d=box2d[i], location=res.location[i],
            dimensions=res.dimensions[i], rotation_y=float(res.rotation_y[i]), alpha=float(alpha_out[i]),
            keypoints=kp_orig[i], keypoint_confidences=np.where(res.weights[i] > 0, confidence[i], 0.0),
            solver_cost=float(res.cost[i]), converged=bool(res.converged[i]),
            covariance=covariance[i].copy() if has_covariance[i] else None, reprojection_rms=float(rms[i]),
            center_score=float(score[i]),
        )
        for i in order
    ]
