"""Measure the solver's standard deviations on validation data and store them in the checkpoint.

The calibrated energy (rtm3d_core.solver.solve) divides every residual by its standard deviation. These are
properties of a trained network, so they are measured, not guessed: the network runs on a labelled
split, each decoded object is matched to its labelled object (same class, main-centre peak nearest
the label's 2D box centre), and the errors of what the solver is given are collected per class:

* keypoints: the decoded keypoints (after snapping, if on) vs the projected labelled keypoints, per
  coordinate, in network-input pixels (the decoder rescales to the caller's image): for keypoint 8
  per class, for the 8 vertices per heatmap-confidence bin (0.1 wide, pooled over classes), since
  their accuracy follows the confidence far more steeply than the paper's softmax assumes;
* dimensions (h, w, l) in metres, yaw (rotation_y prior, wrapped) in radians, log depth;
* the ground plane, from the labels alone: the median and robust spread of the bottom-face centres'
  height y in the camera frame (camera height above the road and how flat the road is), and that
  spread split into the part shared by one image's objects (the camera's height moving from frame
  to frame) and the objects' own around their image's ground, for the per-image ground estimate
  (rtm3d_core.solver.ground), with the spread per class of a box's bottom height solved without the
  ground term around its image's ground (the weight of each box in that estimate);
* the covariance scale per class: with the sigmas above, the matched objects are solved again and
  their box-centre x and z errors compared with the solver's covariance (rtm3d_core.solver.uncertainty);
  the factor on its sigmas that puts the median |error| / sigma at a Gaussian's 0.6745 (network
  errors are correlated and heavy-tailed, so the energy's own covariance is too confident);
* which classes the ground term is for: the matched objects solved with and without it, and a class
  whose share of boxes overlapping their label in the bird's-eye view above KITTI's loose threshold
  (0.5 cars, 0.25 others: what its loose AP_BEV counts) is at least 2 points higher without it is
  listed in ``SolverConfig.ground_skip_classes``.

Each sigma is the robust standard deviation 1.4826 x median absolute error: keypoint and yaw errors
have heavy tails (a swapped keypoint, a flipped heading) that a plain RMS would let decide the
weight of every well-behaved object. A class with fewer than ``min_objects`` matches keeps the
default sigmas.

    rtm3d-calibrate CKPT --data ROOT --split val [--out OUT.pt] [--frames N]
"""
from __future__ import annotations

import datetime
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from tqdm import tqdm

from rtm3d_core.core.config import CONFIDENCE_BINS, RTM3DConfig, SolverConfig
from rtm3d_core.inference.decode import decode_objects, map_to_input, solve_decoded
from rtm3d_core.core.encoding import DimensionStats
from rtm3d_core.evaluation.devkit_rules import min_overlap
from rtm3d_core.evaluation.rotated_iou import bev_iou_pairs
from rtm3d_core.core.geometry import project_keypoints, wrap_angle
from rtm3d_core.core.precision import Precision, resolve_precision
from rtm3d_core.core.preprocess import native_transform

log = logging.getLogger("rtm3d.calibrate")
MAD_TO_SIGMA = 1.4826
# Never trust a sigma below these (a perfect validation set must not make one term infinitely stiff).
SIGMA_FLOOR = {"keypoint": 0.25, "dimension": 0.01, "yaw": 0.01, "log_depth": 0.01}
HALF_NORMAL_MEDIAN = 0.6745  # median of |N(0, 1)|


@dataclass
class Calibration:
    """Per-class robust sigmas (rows in class order) and how many objects each was measured on."""

    class_names: Sequence[str]
    keypoint: np.ndarray  # [C] network-input pixels (keypoint 8)
    keypoint_by_confidence: np.ndarray  # [CONFIDENCE_BINS] network-input pixels (keypoints 0-7)
    dimensions: np.ndarray  # [C, 3]
    yaw: np.ndarray  # [C]
    log_depth: np.ndarray  # [C]
    counts: np.ndarray  # [C] matched objects
    ground_height: float = 0.0  # metres (camera frame y of the ground); 0 = unknown
    ground_sigma: float = 0.0
    ground_image_sigma: float = 0.0  # of each image's ground height around ground_height; 0 = unknown
    ground_object_sigma: float = 0.0  # of objects around their image's ground
    ground_free: Optional[np.ndarray] = None  # [C] bottom of a box solved without the ground term, around it
    source: str = ""
    covariance_scale: Optional[np.ndarray] = None  # [C] factor on the solver's pose sigmas; None = 1
    ground_skip: Sequence[int] = ()  # class indices the ground term makes worse
    ground_hits: Optional[np.ndarray] = None  # [C, 2] share of loose BEV hits with / without it

    def apply(self, solver: SolverConfig) -> SolverConfig:
        """The solver config with these sigmas. A ground plane too few labels could measure keeps the
        config's (an imported model's KITTI prior survives a calibration on a small split)."""
        measured = self.ground_sigma > 0
        return replace(solver, keypoint_sigma=tuple(self.keypoint.tolist()),
                       keypoint_sigma_by_confidence=tuple(self.keypoint_by_confidence.tolist()),
                       dimension_sigma=tuple(self.dimensions.reshape(-1).tolist()),
                       yaw_sigma=tuple(self.yaw.tolist()), log_depth_sigma=tuple(self.log_depth.tolist()),
                       ground_height=float(self.ground_height) if measured else solver.ground_height,
                       ground_sigma=float(self.ground_sigma) if measured else solver.ground_sigma,
                       ground_image_sigma=float(self.ground_image_sigma),
                       ground_object_sigma=float(self.ground_object_sigma),
                       ground_free_sigma=() if self.ground_free is None else tuple(self.ground_free.tolist()),
                       covariance_scale=() if self.covariance_scale is None else tuple(self.covariance_scale.tolist()),
                       ground_skip_classes=tuple(int(c) for c in self.ground_skip), calibration=self.source)

    def table(self) -> str:
        lines = [f"{'class':<11}{'objects':>8}{'kp px':>8}{'h m':>7}{'w m':>7}{'l m':>7}{'yaw rad':>9}{'log z':>7}"]
        for c, name in enumerate(self.class_names):
            d = self.dimensions[c]
            lines.append(f"{name:<11}{int(self.counts[c]):>8}{self.keypoint[c]:>8.2f}{d[0]:>7.3f}{d[1]:>7.3f}"
                         f"{d[2]:>7.3f}{self.yaw[c]:>9.3f}{self.log_depth[c]:>7.3f}")
        lines.append("vertex keypoint sigma (px) by confidence: " + " ".join(
            f"{i / len(self.keypoint_by_confidence):.1f}+:{v:.2f}" for i, v in enumerate(self.keypoint_by_confidence)))
        lines.append(f"ground plane: y = {self.ground_height:.3f} m, sigma {self.ground_sigma:.3f} m "
                     f"(between images {self.ground_image_sigma:.3f}, "
                     f"objects within an image {self.ground_object_sigma:.3f})")
        if self.ground_free is not None:
            lines.append("bottom height of a box solved without the ground term, sigma around its image's ground (m): "
                         + " ".join(f"{name} {v:.3f}" for name, v in zip(self.class_names, self.ground_free)))
        if self.covariance_scale is not None:
            lines.append("covariance scale (factor on the solver's pose sigmas): " + " ".join(
                f"{name} {v:.2f}" for name, v in zip(self.class_names, self.covariance_scale)))
        if self.ground_hits is not None:
            lines.append("loose BEV hits with / without the ground term: " + ", ".join(
                f"{name} {100 * a:.1f} / {100 * b:.1f} %" + (" (not used)" if c in self.ground_skip else "")
                for c, (name, (a, b)) in enumerate(zip(self.class_names, self.ground_hits))))
        return "\n".join(lines)


def _robust_sigma(values: np.ndarray, floor: float) -> float:
    values = values[np.isfinite(values)]
    return max(MAD_TO_SIGMA * float(np.median(np.abs(values))), floor) if len(values) else np.nan


def match_objects(centers: np.ndarray, classes: np.ndarray, scores: np.ndarray, gt_centers: np.ndarray,
                  gt_classes: np.ndarray, radius: np.ndarray) -> List[tuple]:
    """Greedy one-to-one matches (decoded i, label j), best score first: same class, the decoded
    main centre within ``radius[j]`` pixels of label j's 2D box centre, nearest first."""
    pairs, used = [], set()
    for i in np.argsort(-scores):
        d = np.linalg.norm(gt_centers - centers[i], axis=1)
        d[(gt_classes != classes[i]) | (d > radius)] = np.inf
        for j in used:
            d[j] = np.inf
        j = int(np.argmin(d)) if len(d) else -1
        if j >= 0 and np.isfinite(d[j]):
            used.add(j)
            pairs.append((int(i), j))
    return pairs


@dataclass
class _Collected:
    """What ``measure`` gathers frame by frame before it turns the errors into sigmas."""

    errors: Dict[str, List[List[np.ndarray]]]  # "kp", "dim", "yaw", "logz" -> per class, one array per object
    vertex_err: List[np.ndarray] = field(default_factory=list)  # [k, 2] per matched object: its usable vertices
    vertex_conf: List[np.ndarray] = field(default_factory=list)
    ground_y: List[np.ndarray] = field(default_factory=list)  # per frame: the labels' bottom heights
    ground_class: List[np.ndarray] = field(default_factory=list)
    solved: List[tuple] = field(default_factory=list)  # per frame (objects, P, transform, labels, pairs)

    @classmethod
    def empty(cls, classes: int) -> "_Collected":
        return cls({k: [[] for _ in range(classes)] for k in ("kp", "dim", "yaw", "logz")})


@torch.inference_mode()
def measure(model: torch.nn.Module, dataset, config: RTM3DConfig, dim_stats: DimensionStats,
            device: torch.device, precision: Optional[Precision] = None, limit: Optional[int] = None,
            min_objects: int = 20, progress: bool = False, source: str = "") -> Calibration:
    """Calibration of ``model`` on ``dataset`` (a KittiDataset with train=False)."""
    model.eval()
    precision = precision or resolve_precision("fp32", device)
    names = tuple(config.model.class_names)
    collected = _Collected.empty(len(names))
    n = len(dataset) if limit is None else min(limit, len(dataset))
    for index in tqdm(range(n), desc="calibrate", disable=not progress, leave=False):
        _collect_frame(model, dataset, index, config, dim_stats, device, precision, collected)
    cal = _measured_sigmas(collected, names, min_objects, source)
    if config.solver.energy == "calibrated":
        _calibrate_energy_terms(cal, collected, config.solver, min_objects)
    return cal


def _collect_frame(model: torch.nn.Module, dataset, index: int, config: RTM3DConfig, dim_stats: DimensionStats,
                   device: torch.device, precision: Precision, collected: _Collected) -> None:
    """Run the network on frame ``index``, match its decoded objects to the labels and collect the errors
    (and the frame, to be solved again once the sigmas are known)."""
    from rtm3d_core.training.data import labels_to_objects

    names = tuple(config.model.class_names)
    x, _, meta = dataset[index]
    outputs = precision.run(model, x[None].to(device))
    transform = native_transform(meta.image_size, tuple(config.model.input_size), config.model.input_convention)
    objs = decode_objects(outputs, meta.P, transform, dim_stats, config.decode, names, config.model.head_layout)
    labels = labels_to_objects(dataset.labels(index), names)
    # The ground plane comes from the labels alone: every frame counts, whatever the network found.
    collected.ground_y.append(labels.location[:, 1])
    collected.ground_class.append(labels.class_index)
    if objs is None or len(labels) == 0:
        return
    pairs = _match_frame(objs, labels, transform, config.model.head_layout)
    collected.solved.append((objs, meta.P, transform, labels, pairs))
    _collect_errors(objs, labels, pairs, meta.P, meta.image_size, transform, collected)


def _match_frame(objs, labels, transform, head_layout) -> List[tuple]:
    """match_objects on one frame, in the caller's pixels: a decoded main centre may lie up to 30 % of
    its label's larger box side from the box centre (at least 8 network-input pixels)."""
    centers = transform.input_to_original(map_to_input(objs.center_cell, head_layout))
    gt_centers = np.stack([(labels.box2d[:, 0] + labels.box2d[:, 2]) / 2,
                           (labels.box2d[:, 1] + labels.box2d[:, 3]) / 2], 1)
    size = np.maximum(labels.box2d[:, 2] - labels.box2d[:, 0], labels.box2d[:, 3] - labels.box2d[:, 1])
    radius = np.maximum(0.3 * size, 8.0 / transform.scale)
    return match_objects(centers, objs.class_index, objs.score, gt_centers, labels.class_index, radius)


def _collect_errors(objs, labels, pairs: Sequence[tuple], P: np.ndarray, image_size: Tuple[int, int], transform,
                    collected: _Collected) -> None:
    """The errors of what the solver is given, per matched pair (decoded i, label j). Keypoints count only
    where the label's projection lies in the image and the network gave them a confidence."""
    gt_kp = project_keypoints(P, labels.location, labels.dimensions, labels.rotation_y)
    w, h = image_size
    errors = collected.errors
    for i, j in pairs:
        c = int(labels.class_index[j])
        usable = (objs.confidence[i] > 0) & (gt_kp[j, :, 0] >= 0) & (gt_kp[j, :, 0] <= w - 1) \
            & (gt_kp[j, :, 1] >= 0) & (gt_kp[j, :, 1] <= h - 1)
        err = (objs.keypoints[i] - gt_kp[j]) * transform.scale  # network-input pixels
        if usable[8]:
            errors["kp"][c].append(err[8])
        collected.vertex_err.append(err[:8][usable[:8]])
        collected.vertex_conf.append(objs.confidence[i, :8][usable[:8]])
        errors["dim"][c].append((objs.dimensions[i] - labels.dimensions[j])[None])
        errors["yaw"][c].append(np.array([wrap_angle(objs.yaw[i] - labels.rotation_y[j])]))
        if objs.depth is not None:
            errors["logz"][c].append(np.array([np.log(objs.depth[i]) - np.log(labels.location[j, 2])]))


def _measured_sigmas(collected: _Collected, names: Sequence[str], min_objects: int, source: str) -> Calibration:
    """The Calibration of the collected errors: per-class and per-confidence sigmas, the ground plane."""
    kp, dims, yaw, logz, counts = _class_sigmas(collected.errors, names, min_objects)
    table = _sigma_by_confidence(np.concatenate(collected.vertex_err) if collected.vertex_err else np.zeros((0, 2)),
                                 np.concatenate(collected.vertex_conf) if collected.vertex_conf else np.zeros(0),
                                 min_objects)
    y = np.concatenate(collected.ground_y) if collected.ground_y else np.zeros(0)
    ground = (float(np.median(y)), _robust_sigma(y - np.median(y), 0.02)) if len(y) >= min_objects else (0.0, 0.0)
    return Calibration(names, np.array(kp), table, np.array(dims), np.array(yaw), np.array(logz), np.array(counts),
                       ground[0], ground[1], source=source)


def _class_sigmas(errors: Dict[str, List[List[np.ndarray]]], names: Sequence[str], min_objects: int) -> tuple:
    """(keypoint 8, dimensions, yaw, log depth, matched count) lists, one entry per class; a class with
    fewer than ``min_objects`` matches keeps SolverConfig's default sigmas."""
    defaults = SolverConfig()
    kp, dims, yaw, logz, counts = [], [], [], [], []
    for c in range(len(names)):
        count = len(errors["yaw"][c])
        counts.append(count)
        if count < min_objects:
            log.warning("calibrate: %s has %d matched objects (< %d): default sigmas", names[c], count, min_objects)
            kp.append(defaults.default_keypoint_sigma)
            dims.append(list(defaults.default_dimension_sigma))
            yaw.append(defaults.default_yaw_sigma)
            logz.append(defaults.default_log_depth_sigma)
            continue
        kp.append(_robust_sigma(np.concatenate(errors["kp"][c]), SIGMA_FLOOR["keypoint"]))
        d = np.concatenate(errors["dim"][c])
        dims.append([_robust_sigma(d[:, k], SIGMA_FLOOR["dimension"]) for k in range(3)])
        yaw.append(_robust_sigma(np.concatenate(errors["yaw"][c]), SIGMA_FLOOR["yaw"]))
        z = np.concatenate(errors["logz"][c]) if errors["logz"][c] else np.zeros(0)
        logz.append(_robust_sigma(z, SIGMA_FLOOR["log_depth"]) if len(z) else defaults.default_log_depth_sigma)
    return kp, dims, yaw, logz, counts


def _calibrate_energy_terms(cal: Calibration, collected: _Collected, solver: SolverConfig, min_objects: int) -> None:
    """Fill in ``cal``'s terms that need the matched objects solved again with its sigmas: which classes
    skip the ground term, the per-image ground estimate's spreads, and the covariance scale."""
    names = cal.class_names
    # Which classes keep the ground term first (tested on the fixed plane: whether the class
    # stands on the road at all); the per-image estimate then rests on those classes, and the
    # covariance scale is measured last, on the energy the Detector will solve.
    if solver.ground_term and cal.ground_sigma > 0:
        cal.ground_hits = _ground_hits(collected.solved, replace(cal.apply(solver), ground_per_image=False), names)
        cal.ground_skip = tuple(int(c) for c in range(len(names)) if cal.counts[c] >= min_objects
                                and cal.ground_hits[c, 1] >= cal.ground_hits[c, 0] + GROUND_SKIP_GAIN)
        grounded = [y[~np.isin(k, cal.ground_skip)] for y, k in zip(collected.ground_y, collected.ground_class)]
        cal.ground_image_sigma, cal.ground_object_sigma = ground_spreads(grounded, min_objects)
        if cal.ground_image_sigma > 0:
            cal.ground_free = _ground_free_sigma(collected.solved, cal.apply(solver), len(names), min_objects)
    cal.covariance_scale = _covariance_scale(collected.solved, cal.apply(replace(solver, covariance_scale=())),
                                             len(names), min_objects)


#: The smallest ground spread calibration reports (metres): label files round to a centimetre.
GROUND_SIGMA_FLOOR = 0.005


def ground_spreads(heights: Sequence[np.ndarray], min_images: int = 20) -> tuple:
    """(between images, within an image) robust spreads of the labelled bottom heights ``heights``
    (one array per image): the within-image one from the images with two or more objects (each
    residual from its image's mean corrected for the mean's own share), the between-image one from
    the images' mean heights less what their objects' spread contributes to a mean of n. (0, 0) with
    fewer than ``min_images`` images of two or more objects: the per-image estimate stays off."""
    groups = [np.asarray(y, dtype=np.float64) for y in heights if len(y)]
    within = [(y - y.mean()) * np.sqrt(len(y) / (len(y) - 1)) for y in groups if len(y) >= 2]
    if len(within) < min_images:
        return 0.0, 0.0
    objects = _robust_sigma(np.concatenate(within), GROUND_SIGMA_FLOOR)
    means = np.array([y.mean() for y in groups])
    spread = _robust_sigma(means - np.median(means), 0.0) ** 2 - float(np.mean([objects ** 2 / len(y) for y in groups]))
    return float(np.sqrt(max(spread, GROUND_SIGMA_FLOOR ** 2))), float(objects)


def _ground_free_sigma(solved: Sequence[tuple], solver: SolverConfig, classes: int, min_objects: int) -> np.ndarray:
    """Per class, the robust spread of the matched objects' bottom height solved without the ground
    term around their image's labelled ground (the mean bottom height of its labels); classes with
    fewer than ``min_objects`` matches take the largest measured value."""
    free = replace(solver, ground_term=False)
    errors: List[List[np.ndarray]] = [[] for _ in range(classes)]
    for objs, P, transform, labels, pairs in solved:
        if not pairs:
            continue
        grounded = ~np.isin(labels.class_index, solver.ground_skip_classes)
        if not grounded.any():
            continue
        res = solve_decoded(objs, P, transform, free)
        i, j = (np.array(v) for v in zip(*pairs))
        ok = res.converged[i]
        for c in range(classes):
            sel = ok & (labels.class_index[j] == c)
            errors[c].append(res.location[i[sel], 1] - labels.location[grounded, 1].mean())
    values = np.full(classes, np.nan)
    for c in range(classes):
        e = np.concatenate(errors[c]) if errors[c] else np.zeros(0)
        if len(e) >= min_objects:
            values[c] = _robust_sigma(e - np.median(e), 0.01)
    if np.isnan(values).all():
        return np.full(classes, 0.1)  # nothing matched: a weak vote per object
    return np.where(np.isnan(values), np.nanmax(values), values)


#: A class skips the ground term when it gains at least this share of loose BEV hits without it.
GROUND_SKIP_GAIN = 0.02


def _loose_bev_threshold(name: str) -> float:
    try:
        return min_overlap("loose", "bev", name)
    except ValueError:
        return 0.5  # a class KITTI's metric does not know: the car rule


def _ground_hits(solved: Sequence[tuple], solver: SolverConfig, names: Sequence[str]) -> np.ndarray:
    """[C, 2]: per class, the share of matched objects whose solved box overlaps its label in the
    bird's-eye view above the class's loose threshold, with the ground term (every class) and
    without it; NaN for a class without matches."""
    hits = [[[], []] for _ in names]
    for k, cfg in enumerate((replace(solver, ground_skip_classes=()), replace(solver, ground_term=False))):
        for objs, P, transform, labels, pairs in solved:
            if not pairs:
                continue
            res = solve_decoded(objs, P, transform, cfg)
            i, j = (np.array(v) for v in zip(*pairs))
            # BEV boxes (x, z, l, w, ry): KITTI dimensions are (h, w, l).
            pred = np.column_stack([res.location[i][:, [0, 2]], res.dimensions[i][:, [2, 1]], res.rotation_y[i]])
            gt = np.column_stack([labels.location[j][:, [0, 2]], labels.dimensions[j][:, [2, 1]], labels.rotation_y[j]])
            iou = bev_iou_pairs(pred, gt)
            for c, name in enumerate(names):
                sel = labels.class_index[j] == c
                hits[c][k].append(iou[sel] > _loose_bev_threshold(name))
    out = np.full((len(names), 2), np.nan)
    for c in range(len(names)):
        for k in range(2):
            h = np.concatenate(hits[c][k]) if hits[c][k] else np.zeros(0)
            if len(h):
                out[c, k] = float(h.mean())
    return out


def _covariance_scale(solved: Sequence[tuple], solver: SolverConfig, classes: int, min_objects: int) -> np.ndarray:
    """Per class, median(|error| / sigma) / 0.6745 of the matched objects' box-centre x and z (pooled),
    solved with ``solver``; 1 for a class with fewer than ``min_objects`` matches."""
    ratios: List[List[np.ndarray]] = [[] for _ in range(classes)]
    for objs, P, transform, labels, pairs in solved:
        if not pairs:
            continue
        res = solve_decoded(objs, P, transform, solver)
        i, j = (np.array(v) for v in zip(*pairs))
        # x and z of the box centre are those of the bottom-face centre.
        error = np.abs(res.location[i][:, [0, 2]] - labels.location[j][:, [0, 2]])
        sigma = np.sqrt(np.stack([res.covariance[i, 0, 0], res.covariance[i, 2, 2]], 1))
        for c in range(classes):
            sel = labels.class_index[j] == c
            ratios[c].append((error[sel] / sigma[sel]).reshape(-1))
    scale = np.ones(classes)
    for c in range(classes):
        r = np.concatenate(ratios[c]) if ratios[c] else np.zeros(0)
        r = r[np.isfinite(r)]
        if len(r) >= 2 * min_objects:
            scale[c] = float(np.median(r)) / HALF_NORMAL_MEDIAN
    return scale


def _sigma_by_confidence(errors: np.ndarray, confidence: np.ndarray, min_samples: int) -> np.ndarray:
    """Robust sigma per confidence bin; a bin with too few samples takes its nearest populated bin's
    value, and sigma never grows with confidence (a higher score is never less trustworthy)."""
    bins = np.clip((confidence * CONFIDENCE_BINS).astype(np.int64), 0, CONFIDENCE_BINS - 1)
    table = np.full(CONFIDENCE_BINS, np.nan)
    for b in range(CONFIDENCE_BINS):
        sel = errors[bins == b].reshape(-1)
        if len(sel) >= 2 * min_samples:
            table[b] = _robust_sigma(sel, SIGMA_FLOOR["keypoint"])
    known = np.flatnonzero(np.isfinite(table))
    if len(known) == 0:
        return np.full(CONFIDENCE_BINS, SolverConfig().default_keypoint_sigma)
    for b in np.flatnonzero(~np.isfinite(table)):
        table[b] = table[known[np.argmin(np.abs(known - b))]]
    return np.minimum.accumulate(table)


def calibrate_checkpoint(path: Path, data: Path, split: str = "val", out: Optional[Path] = None,
                         frames: Optional[int] = None, device: str = "cpu", precision: str = "auto",
                         progress: bool = True) -> Calibration:
    """Measure the sigmas of checkpoint ``path`` on ``data``/``split`` and write them into ``out``
    (default: ``path`` itself), keeping everything else of the file."""
    from rtm3d_core.deploy.checkpoint import load_checkpoint, resolve_device, update_solver_config
    from rtm3d_core.training.data import KittiDataset

    dev = resolve_device(device)
    model, config, dim_stats, _ = load_checkpoint(path, device=dev)
    prec = resolve_precision(precision, dev)
    prec.prepare_model(model)
    dataset = KittiDataset(data, split, config, dim_stats, train=False)
    n = len(dataset) if frames is None else min(frames, len(dataset))
    source = f"{n} frames of {data}/{split} ({datetime.date.today().isoformat()})"
    cal = measure(model, dataset, config, dim_stats, dev, prec, limit=frames, progress=progress, source=source)
    update_solver_config(path, cal.apply(config.solver), out or path)
    return cal
