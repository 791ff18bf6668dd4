"""How quantities are encoded for the network and decoded back: the single place that defines it.

Targets (rtm3d_core.training.targets), losses and the decoder all go through these functions, so an
encoding change happens here and nowhere else. Every function accepts numpy arrays; the decode
functions also accept torch tensors (and return the same kind).

Output-map coordinates
    The network's maps have stride S = 4. A continuous input-image pixel coordinate u (pixel
    centres at integers, as in KITTI's P and in cv2) maps to ``u_out = (u + 0.5) / S - 0.5``, so
    output cell j is centred on the centre of the S x S input block it covers. This (rather than
    CenterNet's u / S) makes the horizontal flip u -> W - 1 - u an exact mirror of the output map
    (j -> W/S - 1 - j), which the flip augmentation relies on. An object's cell is
    ``round(u_out)`` and its sub-pixel offset ``u_out - cell`` lies in [-0.5, 0.5).

Orientation (multi-bin, 2 bins, 8 channels; CenterNet "ddd" layout)
    channels [0:2] bin-0 classification logits (outside, inside), [2:4] bin-0 (sin, cos) of the
    residual, [4:6] bin-1 logits, [6:8] bin-1 (sin, cos). Bin centres -pi/2 and +pi/2; each bin
    covers 2*pi/3 either side of its centre, so the bins overlap around alpha = 0 and pi and an
    angle near the border is regressed in both bins. The encoded angle is the observation angle
    alpha (what the image shows), not rotation_y.

Dimensions (3 channels, (h, w, l))
    The standardised residual r = (D - mean_c) / std_c with per-class statistics. The paper writes
    log((D - mean) / std), which is undefined for every object smaller than the mean (half of
    them); the standardised residual keeps both of the paper's statistics, is defined for all D,
    and gives the three dimensions unit-variance targets so none dominates the L2 loss (log(D/mean)
    would give w, with std 0.1 m, a ~4x smaller target spread than l). Decoding clamps to a small
    positive size so a wild prediction cannot give a negative dimension.

Depth (1 channel)
    log of the camera-z of the 3D box centre (keypoint 8), trained with the paper's L2 on log depth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Iterable, Sequence, Tuple, Union

import numpy as np
import torch

ArrayOrTensor = Union[np.ndarray, torch.Tensor]

OUTPUT_STRIDE = 4
ORIENTATION_CHANNELS = 8
NUM_BINS = 2
BIN_CENTERS = (-0.5 * math.pi, 0.5 * math.pi)
# Half-width of each bin: 2*pi/3 gives CenterNet's ranges (bin 0: alpha < pi/6 or > 5pi/6,
# bin 1: alpha > -pi/6 or < -5pi/6), overlapping by pi/3 around 0 and pi.
BIN_HALF_WIDTH = 2.0 * math.pi / 3.0
MIN_DIMENSION = 0.05  # metres; decode floor


# --------------------------------------------------------------------------- coordinates
def input_to_output_coords(u: ArrayOrTensor, stride: int = OUTPUT_STRIDE) -> ArrayOrTensor:
    """Input-image pixel coordinates -> continuous output-map coordinates (see module doc)."""
    return (u + 0.5) / stride - 0.5


def output_to_input_coords(u_out: ArrayOrTensor, stride: int = OUTPUT_STRIDE) -> ArrayOrTensor:
    """Continuous output-map coordinates -> input-image pixel coordinates."""
    return (u_out + 0.5) * stride - 0.5


# --------------------------------------------------------------------------- image
# ImageNet statistics (RGB, 0..1 scale) that both backbones' pretrained weights expect.
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)


def normalize_image(image: np.ndarray) -> np.ndarray:
    """RGB uint8 image [H, W, 3] -> float32 network input [3, H, W] (ImageNet mean/std).

    Images read with cv2 are BGR: convert (``image[..., ::-1]``) before calling this.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"normalize_image expects [H, W, 3], got {img.shape}")
    x = (img.astype(np.float32) / 255.0 - np.asarray(IMAGE_MEAN, np.float32)) / np.asarray(IMAGE_STD, np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1))


# --------------------------------------------------------------------------- orientation
def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def encode_alpha(alpha: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Multi-bin targets of observation angles alpha [N].

    Returns (bin_label [N, 2] int64, residual [N, 2] float32): bin_label[:, b] is 1 when alpha lies
    within BIN_HALF_WIDTH of bin centre b; residual[:, b] = alpha - centre_b wrapped to [-pi, pi)
    (the loss regresses its sin/cos only where bin_label is 1).
    """
    a = _wrap(np.asarray(alpha, dtype=np.float64).reshape(-1))
    centers = np.asarray(BIN_CENTERS)[None, :]
    residual = _wrap(a[:, None] - centers)
    inside = np.abs(residual) < BIN_HALF_WIDTH
    return inside.astype(np.int64), residual.astype(np.float32)


def decode_alpha(orientation: ArrayOrTensor) -> ArrayOrTensor:
    """Observation angle from the 8 orientation channels, channels LAST: [..., 8] -> [...].

    Picks the bin whose 'inside' logit is larger and adds its atan2(sin, cos) to the bin centre;
    the result is wrapped to [-pi, pi).
    """
    if orientation.shape[-1] != ORIENTATION_CHANNELS:
        raise ValueError(f"decode_alpha expects {ORIENTATION_CHANNELS} channels last, "
                         f"got shape {tuple(orientation.shape)}")
    o = orientation
    if isinstance(o, torch.Tensor):
        a0 = torch.atan2(o[..., 2], o[..., 3]) + BIN_CENTERS[0]
        a1 = torch.atan2(o[..., 6], o[..., 7]) + BIN_CENTERS[1]
        a = torch.where(o[..., 1] - o[..., 0] > o[..., 5] - o[..., 4], a0, a1)
        return torch.remainder(a + math.pi, 2.0 * math.pi) - math.pi
    o = np.asarray(o, dtype=np.float64)
    a0 = np.arctan2(o[..., 2], o[..., 3]) + BIN_CENTERS[0]
    a1 = np.arctan2(o[..., 6], o[..., 7]) + BIN_CENTERS[1]
    # Compare the bins by their (inside - outside) logit margin: with a 2-way softmax per bin this
    # is the bin with the larger 'inside' probability.
    return _wrap(np.where(o[..., 1] - o[..., 0] > o[..., 5] - o[..., 4], a0, a1))


def orientation_vector(alpha: np.ndarray, logit: float = 4.0) -> np.ndarray:
    """An ideal 8-channel orientation output for alpha [N] -> [N, 8] (tests, synthetic data)."""
    bins, res = encode_alpha(alpha)
    out = np.zeros((len(bins), ORIENTATION_CHANNELS), dtype=np.float32)
    for b in range(NUM_BINS):
        out[:, 4 * b] = np.where(bins[:, b] == 1, -logit, logit)
        out[:, 4 * b + 1] = -out[:, 4 * b]
        out[:, 4 * b + 2] = np.sin(res[:, b])
        out[:, 4 * b + 3] = np.cos(res[:, b])
    return out


# --------------------------------------------------------------------------- dimensions
# Per-class (h, w, l) mean and std in metres. Car is the paper's (Sec. 4.1); Pedestrian and
# Cyclist are approximate KITTI training-set statistics. Recompute with DimensionStats.from_labels.
DEFAULT_DIMENSION_STATS: Dict[str, Tuple[Tuple[float, float, float], Tuple[float, float, float]]] = {
    "Car": ((1.53, 1.62, 3.89), (0.13, 0.10, 0.41)),
    "Pedestrian": ((1.76, 0.66, 0.84), (0.11, 0.14, 0.23)),
    "Cyclist": ((1.74, 0.60, 1.76), (0.09, 0.12, 0.18)),
    "Van": ((2.21, 1.90, 5.08), (0.32, 0.15, 0.54)),
    "Truck": ((3.25, 2.59, 10.11), (0.45, 0.22, 2.54)),
    "Person_sitting": ((1.27, 0.59, 0.80), (0.12, 0.12, 0.20)),
    "Tram": ((3.53, 2.54, 16.09), (0.19, 0.18, 3.76)),
}
_FALLBACK_STATS = ((1.53, 1.62, 3.89), (0.13, 0.10, 0.41))
MIN_STD = 0.02  # metres; a class with (near) constant size would otherwise divide by ~0


@dataclass
class DimensionStats:
    """Per-class mean and std of (h, w, l), rows in ``class_names`` order."""

    class_names: Tuple[str, ...]
    mean: np.ndarray  # [C, 3]
    std: np.ndarray  # [C, 3]

    def __post_init__(self) -> None:
        self.class_names = tuple(self.class_names)
        self.mean = np.asarray(self.mean, dtype=np.float64).reshape(-1, 3)
        self.std = np.maximum(np.asarray(self.std, dtype=np.float64).reshape(-1, 3), MIN_STD)
        if not (len(self.mean) == len(self.std) == len(self.class_names)):
            raise ValueError(
                f"DimensionStats: {len(self.class_names)} classes but mean has {len(self.mean)} rows, "
                f"std {len(self.std)}"
            )
        if np.any(self.mean <= 0) or not np.all(np.isfinite(self.mean)) or not np.all(np.isfinite(self.std)):
            raise ValueError("DimensionStats: means must be positive and finite")

    @classmethod
    def defaults(cls, class_names: Sequence[str]) -> "DimensionStats":
        """Built-in statistics (paper's for Car); unknown class names get the Car values."""
        rows = [DEFAULT_DIMENSION_STATS.get(c, _FALLBACK_STATS) for c in class_names]
        return cls(tuple(class_names), np.array([r[0] for r in rows]), np.array([r[1] for r in rows]))

    @classmethod
    def from_labels(
        cls,
        class_names: Sequence[str],
        class_index: Iterable[int],
        dimensions: np.ndarray,
        min_count: int = 2,
    ) -> "DimensionStats":
        """Statistics of labelled objects (class_index [N], dimensions [N, 3] (h, w, l)).

        Classes with fewer than ``min_count`` objects keep the built-in defaults.
        """
        idx = np.asarray(list(class_index) if not isinstance(class_index, np.ndarray) else class_index).reshape(-1)
        dims = np.asarray(dimensions, dtype=np.float64).reshape(-1, 3)
        if len(idx) != len(dims):
            raise ValueError(f"from_labels: {len(idx)} class indices but {len(dims)} dimensions")
        stats = cls.defaults(class_names)
        mean, std = stats.mean.copy(), stats.std.copy()
        for c in range(len(class_names)):
            sel = dims[idx == c]
            if len(sel) >= min_count:
                mean[c], std[c] = sel.mean(0), sel.std(0)
        return cls(tuple(class_names), mean, std)

    def to_dict(self) -> Dict[str, list]:
        return {"class_names": list(self.class_names), "mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, data: Dict[str, list]) -> "DimensionStats":
        return cls(tuple(data["class_names"]), np.asarray(data["mean"]), np.asarray(data["std"]))


def encode_dimensions(dimensions: np.ndarray, class_index: np.ndarray, stats: DimensionStats) -> np.ndarray:
    """(h, w, l) [N, 3] -> standardised residuals [N, 3] float32."""
    idx = np.asarray(class_index, dtype=np.int64).reshape(-1)
    d = np.asarray(dimensions, dtype=np.float64).reshape(-1, 3)
    return ((d - stats.mean[idx]) / stats.std[idx]).astype(np.float32)


def decode_dimensions(encoded: ArrayOrTensor, class_index: ArrayOrTensor, stats: DimensionStats) -> ArrayOrTensor:
    """Standardised residuals [N, 3] -> (h, w, l) [N, 3] in metres, at least MIN_DIMENSION."""
    if isinstance(encoded, torch.Tensor):
        idx = torch.as_tensor(class_index, dtype=torch.long, device=encoded.device).reshape(-1)
        mean = torch.as_tensor(stats.mean, dtype=encoded.dtype, device=encoded.device)[idx]
        std = torch.as_tensor(stats.std, dtype=encoded.dtype, device=encoded.device)[idx]
        return torch.clamp(mean + std * encoded.reshape(-1, 3), min=MIN_DIMENSION)
    idx = np.asarray(class_index, dtype=np.int64).reshape(-1)
    e = np.asarray(encoded, dtype=np.float64).reshape(-1, 3)
    return np.maximum(stats.mean[idx] + stats.std[idx] * e, MIN_DIMENSION)


# --------------------------------------------------------------------------- depth
def encode_depth(depth: np.ndarray) -> np.ndarray:
    """Camera-z of the 3D centre (metres, > 0) -> log depth, float32."""
    d = np.asarray(depth, dtype=np.float64)
    if np.any(d <= 0):
        raise ValueError("encode_depth: depth must be positive")
    return np.log(d).astype(np.float32)


def decode_depth(encoded: ArrayOrTensor) -> ArrayOrTensor:
    """Log depth -> depth in metres."""
    if isinstance(encoded, torch.Tensor):
        return torch.exp(encoded)
    return np.exp(np.asarray(encoded, dtype=np.float64))
