"""Training targets from KITTI-style labels and the projection matrix of the network input.

``build_targets(labels, P, input_size, dim_stats, config, num_classes)`` returns a dict of numpy
arrays for one image (H_o = H / 4, W_o = W / 4, M = config.max_objects, C classes):

=====================  ===============  =======================================================
key                    shape / dtype    meaning
=====================  ===============  =======================================================
main_center            [C, H_o, W_o] f  Gaussian heatmap of 2D box centres (peak exactly 1)
vertex_heatmap         [9, H_o, W_o] f  Gaussian heatmap of the 9 projected keypoints
indices                [M] int64        flat cell index y * W_o + x of each object's main centre
mask                   [M] f            1 for the objects present, 0 for padding
class_index            [M] int64        class of each object (0 for padding)
center_offset          [M, 2] f         (dx, dy) of the main centre from its cell
vertex_coords          [M, 18] f        keypoint k minus the main-centre CELL, (dx, dy) per k
vertex_coords_mask     [M, 18] f        1 where keypoint k is inside the output map
vertex_indices         [M, 9] int64     flat cell index of each keypoint
vertex_offset          [M, 9, 2] f      (dx, dy) of each keypoint from its cell
vertex_mask            [M, 9] f         1 where the keypoint is inside the map (and in front)
dimensions             [M, 3] f         encoded (h, w, l) (encoding.encode_dimensions)
orientation_bin        [M, 2] int64     multi-bin labels (encoding.encode_alpha)
orientation_residual   [M, 2] f         alpha minus bin centre
alpha                  [M] f            observation angle (kept for flips and debugging)
depth                  [M] f            log camera-z of the 3D centre (encoding.encode_depth)
=====================  ===============  =======================================================

All coordinates are continuous output-map coordinates (encoding.input_to_output_coords).

Choices where the paper is ambiguous
    * sigma. The paper writes sigma = A (s_max - s_min) / (A_max - A_min), which is not within
      [s_min, s_max] (it is ~0 for small boxes and exceeds s_max for A > A_max - A_min). We use
      the linear map sigma = s_min + (A - A_min)(s_max - s_min)/(A_max - A_min), clipped to
      [s_min, s_max], which is what the two hyper-parameters suggest.
    * The paper's kernel exp(-(x^2 + y^2) / (2 sigma)) is read as a Gaussian with STANDARD
      DEVIATION sigma (exp(-r^2 / (2 sigma^2))), and sigma is in INPUT-image pixels (divided by
      the stride for the output map): sigma = 19 output pixels would spread one car's peak over
      a quarter of the map, while 19 input pixels (4.75 output pixels) is close to CenterNet's
      Gaussian radius for large objects.
    * One sigma per object (from its 2D box) for its main centre and its 9 keypoints.
    * vertex_coords are relative to the main centre's integer cell, not the sub-pixel centre,
      so the decoder adds them to the peak cell it reads them at (CenterNet's multi-pose
      convention); keypoints outside the output map are not supervised (the paper sends only
      in-image keypoints to the solver).
    * The depth target is the camera-frame z of the 3D box centre (keypoint 8).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
import torch

from rtm3d_core.core import geometry
from rtm3d_core.core.config import TargetConfig
from rtm3d_core.core.encoding import (
    OUTPUT_STRIDE,
    DimensionStats,
    encode_alpha,
    encode_depth,
    encode_dimensions,
    input_to_output_coords,
)

NUM_KEYPOINTS = geometry.NUM_KEYPOINTS
# Keypoints closer than this to the camera plane do not project meaningfully.
_NEAR = 0.1


@dataclass
class ObjectLabels:
    """Labels of one image in the camera frame of P (KITTI conventions, see rtm3d_core.core.geometry).

    ``box2d`` (x1, y1, x2, y2) in network-input pixels; None means "use the projected 3D box
    clipped to the image" (needed for the right image, which has no 2D labels).
    """

    class_index: np.ndarray  # [N] int
    dimensions: np.ndarray  # [N, 3] (h, w, l)
    location: np.ndarray  # [N, 3] bottom-face centre
    rotation_y: np.ndarray  # [N]
    box2d: Optional[np.ndarray] = None  # [N, 4]

    def __post_init__(self) -> None:
        self.class_index = np.asarray(self.class_index, dtype=np.int64).reshape(-1)
        n = len(self.class_index)
        self.dimensions = np.asarray(self.dimensions, dtype=np.float64).reshape(n, 3)
        self.location = np.asarray(self.location, dtype=np.float64).reshape(n, 3)
        self.rotation_y = np.asarray(self.rotation_y, dtype=np.float64).reshape(n)
        if self.box2d is not None:
            self.box2d = np.asarray(self.box2d, dtype=np.float64).reshape(n, 4)

    def __len__(self) -> int:
        return len(self.class_index)

    def subset(self, keep: np.ndarray) -> "ObjectLabels":
        return ObjectLabels(
            self.class_index[keep], self.dimensions[keep], self.location[keep], self.rotation_y[keep],
            None if self.box2d is None else self.box2d[keep],
        )


def gaussian_sigma(area: np.ndarray, config: TargetConfig) -> np.ndarray:
    """Gaussian standard deviation (input pixels) for 2D box areas (input pixels^2)."""
    span = max(config.area_max - config.area_min, 1e-6)
    s = (config.sigma_min
         + (np.asarray(area, dtype=np.float64) - config.area_min) * (config.sigma_max - config.sigma_min) / span)
    return np.clip(s, config.sigma_min, config.sigma_max)


def box_area_range(boxes2d: Sequence[np.ndarray], quantile: float = 0.0) -> Tuple[float, float]:
    """(A_min, A_max) of 2D boxes [N, 4] over a data set, for TargetConfig.area_min/area_max.

    ``quantile`` > 0 uses the q and 1 - q quantiles instead of the extremes (robust to outliers).
    """
    b = np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1, 4) for x in boxes2d])
    area = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    area = area[np.isfinite(area) & (area > 0)]
    if len(area) == 0:
        raise ValueError("box_area_range: no non-empty box")
    return float(np.quantile(area, quantile)), float(np.quantile(area, 1.0 - quantile))


def draw_gaussian(heatmap: np.ndarray, cx: int, cy: int, sigma: float) -> None:
    """Max-draw exp(-r^2 / (2 sigma^2)) centred on cell (cx, cy) into ``heatmap`` [H, W] in place.

    Centred on the integer cell so the peak is exactly 1 (the focal loss's positive) and the
    kernel is symmetric (a mirrored object draws the mirrored kernel). Truncated at 3 sigma.
    """
    h, w = heatmap.shape
    r = max(int(np.ceil(3.0 * sigma)), 1)
    x0, x1 = max(cx - r, 0), min(cx + r + 1, w)
    y0, y1 = max(cy - r, 0), min(cy + r + 1, h)
    if x0 >= x1 or y0 >= y1:
        return
    ys = np.arange(y0, y1, dtype=np.float64)[:, None] - cy
    xs = np.arange(x0, x1, dtype=np.float64)[None, :] - cx
    g = np.exp(-(xs * xs + ys * ys) / (2.0 * sigma * sigma))
    np.maximum(heatmap[y0:y1, x0:x1], g.astype(heatmap.dtype), out=heatmap[y0:y1, x0:x1])


def empty_targets(num_classes: int, output_size: Tuple[int, int], max_objects: int) -> Dict[str, np.ndarray]:
    wo, ho = output_size
    m, k = max_objects, NUM_KEYPOINTS
    f, i = np.float32, np.int64
    return {
        "main_center": np.zeros((num_classes, ho, wo), f),
        "vertex_heatmap": np.zeros((k, ho, wo), f),
        "indices": np.zeros(m, i),
        "mask": np.zeros(m, f),
        "class_index": np.zeros(m, i),
        "center_offset": np.zeros((m, 2), f),
        "vertex_coords": np.zeros((m, 2 * k), f),
        "vertex_coords_mask": np.zeros((m, 2 * k), f),
        "vertex_indices": np.zeros((m, k), i),
        "vertex_offset": np.zeros((m, k, 2), f),
        "vertex_mask": np.zeros((m, k), f),
        "dimensions": np.zeros((m, 3), f),
        "orientation_bin": np.zeros((m, 2), i),
        "orientation_residual": np.zeros((m, 2), f),
        "alpha": np.zeros(m, f),
        "depth": np.zeros(m, f),
    }


class _Projected(NamedTuple):
    """Per-object geometry of one image's labels, computed once for all of them."""

    boxes: np.ndarray  # [N, 4] 2D boxes, network-input pixels
    keypoints: np.ndarray  # [N, 9, 3] camera frame
    uv: np.ndarray  # [N, 9, 2] their projections, network-input pixels
    depth: np.ndarray  # [N, 9] their camera-frame depths
    alpha: np.ndarray  # [N] observation angles
    sigma: np.ndarray  # [N] Gaussian standard deviation, output cells


def build_targets(
    labels: ObjectLabels,
    P: np.ndarray,
    input_size: Tuple[int, int],
    dim_stats: DimensionStats,
    config: TargetConfig,
    num_classes: int,
    stride: int = OUTPUT_STRIDE,
) -> Dict[str, np.ndarray]:
    """Targets of one image; ``input_size`` = (W, H) of the network input that P projects into.

    Objects are taken in label order; skipped are: class index outside [0, num_classes), an empty
    or non-finite 2D box, a main centre outside the output map, a 3D centre closer than
    config.min_depth, and everything after the first config.max_objects.
    """
    w, h = input_size
    if w % stride or h % stride:
        raise ValueError(f"input size {w}x{h} is not a multiple of the stride {stride}")
    output_size = (w // stride, h // stride)
    out = empty_targets(num_classes, output_size, config.max_objects)
    if len(labels) == 0:
        return out
    geo = _project_labels(labels, P, input_size, config, stride)
    slot = 0
    for i in range(len(labels)):
        if slot >= config.max_objects:
            break
        c = int(labels.class_index[i])
        depth = geo.keypoints[i, 8, 2]
        placed = _main_center_cell(geo.boxes[i], c, depth, num_classes, config.min_depth, output_size, stride)
        if placed is None:
            continue
        center, cell = placed
        sigma = float(geo.sigma[i])
        _write_main_center(out, slot, c, center, cell, sigma, output_size)
        _write_keypoints(out, slot, geo.uv[i], geo.depth[i], cell, sigma, output_size, stride)
        _write_box(out, slot, labels.dimensions[i : i + 1], c, geo.alpha[i], depth, dim_stats)
        slot += 1
    return out


def _project_labels(labels: ObjectLabels, P: np.ndarray, input_size: Tuple[int, int], config: TargetConfig,
                    stride: int) -> _Projected:
    """The labels' 2D boxes (projected 3D boxes clipped to the input where none are given), keypoints,
    observation angles and Gaussian sigmas."""
    w, h = input_size
    P = np.asarray(P, dtype=np.float64)
    if labels.box2d is not None:
        boxes = labels.box2d
    else:
        boxes = geometry.projected_box2d(P, labels.location, labels.dimensions, labels.rotation_y, (w, h))
    kp3d = geometry.box_keypoints(labels.location, labels.dimensions, labels.rotation_y)  # [N, 9, 3]
    kp_uv, kp_depth = geometry.project_points(P, kp3d)
    alpha = geometry.rotation_y_to_alpha(labels.rotation_y, labels.location)
    area = np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0, None)
    sigma_out = gaussian_sigma(area, config) / stride
    return _Projected(boxes, kp3d, kp_uv, kp_depth, alpha, sigma_out)


def _main_center_cell(box: np.ndarray, c: int, depth: float, num_classes: int, min_depth: float,
                      output_size: Tuple[int, int], stride: int) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """(main centre, its cell) in output-map coordinates of an object with 2D box ``box``, class ``c``
    and centre depth ``depth``; None for an object build_targets skips."""
    if not (0 <= c < num_classes) or not np.all(np.isfinite(box)) or box[2] <= box[0] or box[3] <= box[1]:
        return None
    if not depth >= min_depth:  # also refuses a NaN depth
        return None
    center = input_to_output_coords(np.array([(box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0]), stride)
    cell = np.floor(center + 0.5).astype(np.int64)
    wo, ho = output_size
    if not (0 <= cell[0] < wo and 0 <= cell[1] < ho):
        return None
    return center, cell


def _write_main_center(out: Dict[str, np.ndarray], slot: int, c: int, center: np.ndarray, cell: np.ndarray,
                       sigma: float, output_size: Tuple[int, int]) -> None:
    """The main-centre heatmap peak and the centre's entries of object ``slot``."""
    wo = output_size[0]
    draw_gaussian(out["main_center"][c], int(cell[0]), int(cell[1]), sigma)
    out["indices"][slot] = cell[1] * wo + cell[0]
    out["mask"][slot] = 1.0
    out["class_index"][slot] = c
    out["center_offset"][slot] = center - cell


def _write_keypoints(out: Dict[str, np.ndarray], slot: int, uv: np.ndarray, depth: np.ndarray, cell: np.ndarray,
                     sigma: float, output_size: Tuple[int, int], stride: int) -> None:
    """The keypoint heatmaps and entries of object ``slot`` (keypoints ``uv`` [9, 2] in input pixels at
    camera depths ``depth`` [9]); only keypoints in front of the camera and inside the map count."""
    wo, ho = output_size
    with np.errstate(invalid="ignore"):
        kp = input_to_output_coords(uv, stride)  # [9, 2]
    kcell = np.floor(np.nan_to_num(kp, nan=-1e6, posinf=-1e6, neginf=-1e6) + 0.5)
    inside = (
        (depth > _NEAR) & np.all(np.isfinite(kp), 1)
        & (kcell[:, 0] >= 0) & (kcell[:, 0] < wo) & (kcell[:, 1] >= 0) & (kcell[:, 1] < ho)
    )
    for k in np.flatnonzero(inside):
        kx, ky = int(kcell[k, 0]), int(kcell[k, 1])
        draw_gaussian(out["vertex_heatmap"][k], kx, ky, sigma)
        out["vertex_indices"][slot, k] = ky * wo + kx
        out["vertex_offset"][slot, k] = kp[k] - kcell[k]
        out["vertex_coords"][slot, 2 * k : 2 * k + 2] = kp[k] - cell
    out["vertex_mask"][slot] = inside
    out["vertex_coords_mask"][slot] = np.repeat(inside, 2)


def _write_box(out: Dict[str, np.ndarray], slot: int, dimensions: np.ndarray, c: int, alpha: float, depth: float,
               dim_stats: DimensionStats) -> None:
    """The encoded dimensions ([1, 3] (h, w, l)), orientation and depth of object ``slot``."""
    out["dimensions"][slot] = encode_dimensions(dimensions, np.array([c]), dim_stats)[0]
    bins, res = encode_alpha(np.array([alpha]))
    out["orientation_bin"][slot] = bins[0]
    out["orientation_residual"][slot] = res[0]
    out["alpha"][slot] = alpha
    out["depth"][slot] = encode_depth(np.array([depth]))[0]


def flip_targets(targets: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """The targets of the horizontally mirrored image, computed from the targets alone.

    Mirrors the maps, the cell indices and every x component, and renames the keypoints with
    geometry.MIRROR_PERMUTATION (a mirror swaps the left and right corners of a box). Equal to
    build_targets of the flipped labels (rtm3d_core.training.augment.hflip) up to ties at half cells.
    """
    perm = geometry.MIRROR_PERMUTATION
    ho, wo = targets["main_center"].shape[-2:]
    out = {k: v.copy() for k, v in targets.items()}
    out["main_center"] = targets["main_center"][:, :, ::-1].copy()
    vh = np.empty_like(targets["vertex_heatmap"])
    vh[perm] = targets["vertex_heatmap"][:, :, ::-1]
    out["vertex_heatmap"] = vh

    def mirror_index(idx: np.ndarray) -> np.ndarray:
        y, x = np.divmod(idx, wo)
        return y * wo + (wo - 1 - x)

    mask = targets["mask"] > 0
    out["indices"] = np.where(mask, mirror_index(targets["indices"]), 0)
    out["center_offset"][:, 0] = -targets["center_offset"][:, 0]

    m = len(mask)
    vc = targets["vertex_coords"].reshape(m, NUM_KEYPOINTS, 2).copy()
    vc[..., 0] *= -1
    vcm = targets["vertex_coords_mask"].reshape(m, NUM_KEYPOINTS, 2)
    vo = targets["vertex_offset"].copy()
    vo[..., 0] *= -1
    vmask = targets["vertex_mask"] > 0
    vidx = np.where(vmask, mirror_index(targets["vertex_indices"]), 0)
    for key, value in (("vertex_coords", vc), ("vertex_coords_mask", vcm), ("vertex_offset", vo),
                       ("vertex_indices", vidx), ("vertex_mask", targets["vertex_mask"])):
        permuted = np.empty_like(value)
        permuted[:, perm] = value
        out[key] = permuted.reshape(targets[key].shape)

    alpha = geometry.wrap_angle(np.pi - targets["alpha"].astype(np.float64))
    bins, res = encode_alpha(alpha)
    out["alpha"] = np.where(mask, alpha, 0).astype(np.float32)
    out["orientation_bin"] = np.where(mask[:, None], bins, 0)
    out["orientation_residual"] = np.where(mask[:, None], res, 0).astype(np.float32)
    return out


def collate_targets(batch: List[Dict[str, np.ndarray]]) -> Dict[str, torch.Tensor]:
    """Stack per-image target dicts into a batch of tensors (same keys, leading batch axis)."""
    return {k: torch.from_numpy(np.stack([t[k] for t in batch])) for k in batch[0]}
