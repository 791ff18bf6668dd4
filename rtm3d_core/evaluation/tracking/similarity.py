"""How alike a ground-truth box and a predicted box are, in [0, 1]: the score every tracking metric
thresholds (a CLEAR / IDF1 match needs >= 0.5; HOTA sweeps the threshold alpha over 0.05 .. 0.95).

Two similarities, chosen with ``--similarity``:

``iou2d`` (:class:`BoxIoU2D`) -- the intersection over union of the image-plane boxes (the ``bbox``
columns), as KITTI's 2D tracking benchmark and TrackEval's Kitti2DBox score it. Degenerate boxes (zero
or negative area) have IoU 0 with everything.

``ground`` (:class:`GroundCentreSimilarity`) -- the distance ``d`` between the two boxes' bottom-face
centres on the ground plane (``x`` and ``z`` of the location; ``y``, the height, left out), scaled with
the ground truth's depth::

    sim = max(0, 1 - d / (tau * max(z_gt, z0)))        tau = 0.1, z0 = 10 m by default

Why scaled with depth: a monocular detector measures depth from the apparent size and position of an
object, so its depth error grows roughly in proportion to the depth (a pixel of error at 40 m is four
times the metres of a pixel at 10 m). A fixed metre threshold (TrackEval's MOT15-3D similarity is
``1 - d / 2 m``) therefore either forgives everything near by or matches nothing far away. With the
defaults a CLEAR / IDF1 match (sim >= 0.5) needs the centre within 5 % of the depth: 0.5 m up to 10 m,
1 m at 20 m, 2.5 m at 50 m; the similarity reaches 0 at twice that. ``z0`` keeps near objects from
being held to centimetres (and the scale away from 0). The scale uses the *ground truth's* depth only,
so a prediction cannot widen its own tolerance by placing itself farther away, and the matrix is the
same whichever way a tracker errs.

Both are plain functions of whole columns (one broadcast per frame, no Python loop over boxes).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, NamedTuple, Tuple, Union

import numpy as np

_EPS = np.finfo(np.float64).eps


class BoxColumns(NamedTuple):
    """The columns a similarity reads of N boxes: ``bbox`` (N, 4) x1 y1 x2 y2 pixels and ``location``
    (N, 3) bottom-face centre x y z in metres (camera frame), as in KITTI's files."""

    bbox: np.ndarray
    location: np.ndarray


def _area(boxes: np.ndarray) -> np.ndarray:
    return (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])


def _intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Overlap areas of aligned (K, 4) x1 y1 x2 y2 boxes, (K,)."""
    width = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    height = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    return np.maximum(width, 0.0) * np.maximum(height, 0.0)


def _boxes(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).reshape(-1, 4)


def _all_pairs(n: int, m: int) -> Tuple[np.ndarray, np.ndarray]:
    """Row indices (n * m,) of every (i, j) pair, row-major: (0, 0), (0, 1), ..."""
    return np.repeat(np.arange(n), m), np.tile(np.arange(m), n)


def iou_aligned(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of aligned image boxes ``a[k]``, ``b[k]`` (x1 y1 x2 y2), (K,); 0 for a degenerate box."""
    a, b = _boxes(a), _boxes(b)
    inter = _intersection(a, b)
    area_a, area_b = _area(a), _area(b)
    union = area_a + area_b - inter
    inter[(area_a <= _EPS) | (area_b <= _EPS) | (union <= _EPS)] = 0.0
    union[union <= _EPS] = 1.0
    return inter / union


def ioa_aligned(a: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """Share of box ``a[k]`` inside region ``regions[k]``, (K,): the overlap over the box's own area (0 for
    a degenerate box). KITTI uses it to drop predictions in DontCare areas."""
    a, regions = _boxes(a), _boxes(regions)
    inter = _intersection(a, regions)
    area_a = _area(a)
    out = np.zeros_like(inter)
    valid = area_a > _EPS
    out[valid] = inter[valid] / area_a[valid]
    return out


def box_iou_2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU of (N, 4) and (M, 4) image boxes, (N, M)."""
    a, b = _boxes(a), _boxes(b)
    i, j = _all_pairs(len(a), len(b))
    return iou_aligned(a[i], b[j]).reshape(len(a), len(b))


def box_ioa_2d(a: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """Pairwise :func:`ioa_aligned` of (N, 4) boxes and (M, 4) regions, (N, M)."""
    a, regions = _boxes(a), _boxes(regions)
    i, j = _all_pairs(len(a), len(regions))
    return ioa_aligned(a[i], regions[j]).reshape(len(a), len(regions))


def ground_aligned(gt_location: np.ndarray, pred_location: np.ndarray, tau: float = 0.1,
                   z0: float = 10.0) -> np.ndarray:
    """``max(0, 1 - d / (tau * max(z_gt, z0)))`` of aligned (K, 3) camera-frame locations, (K,); ``d`` is
    the distance in the ground plane (x, z)."""
    gt_location = np.asarray(gt_location, dtype=np.float64).reshape(-1, 3)
    pred_location = np.asarray(pred_location, dtype=np.float64).reshape(-1, 3)
    distance = np.hypot(gt_location[:, 0] - pred_location[:, 0], gt_location[:, 2] - pred_location[:, 2])
    return np.maximum(0.0, 1.0 - distance / (tau * np.maximum(gt_location[:, 2], z0)))


def ground_centre_similarity(gt_location: np.ndarray, pred_location: np.ndarray, tau: float = 0.1,
                             z0: float = 10.0) -> np.ndarray:
    """Pairwise :func:`ground_aligned` of (N, 3) and (M, 3) locations, (N, M)."""
    gt_location = np.asarray(gt_location, dtype=np.float64).reshape(-1, 3)
    pred_location = np.asarray(pred_location, dtype=np.float64).reshape(-1, 3)
    i, j = _all_pairs(len(gt_location), len(pred_location))
    return ground_aligned(gt_location[i], pred_location[j], tau, z0).reshape(len(gt_location), len(pred_location))


@dataclass(frozen=True)
class BoxIoU2D:
    """KITTI 2D tracking's similarity: IoU of the ``bbox`` columns."""

    name: str = "iou2d"

    def aligned(self, gt: BoxColumns, pred: BoxColumns) -> np.ndarray:
        """Similarity of the aligned rows ``gt[k]``, ``pred[k]``, (K,)."""
        return iou_aligned(gt.bbox, pred.bbox)

    def __call__(self, gt: BoxColumns, pred: BoxColumns) -> np.ndarray:
        """Similarity matrix (N, M)."""
        return box_iou_2d(gt.bbox, pred.bbox)

    def describe(self) -> Dict[str, Union[str, float]]:
        return {"name": self.name, "formula": "IoU of the image-plane boxes (bbox columns)"}


@dataclass(frozen=True)
class GroundCentreSimilarity:
    """Ground-plane centre distance scaled with the ground truth's depth (see the module docstring)."""

    tau: float = 0.1  # the similarity is 0 at a distance of tau * depth
    z0: float = 10.0  # metres: depths below it are scaled as if at z0
    name: str = "ground"

    def __post_init__(self) -> None:
        if not (self.tau > 0 and np.isfinite(self.tau)) or not (self.z0 > 0 and np.isfinite(self.z0)):
            raise ValueError(f"GroundCentreSimilarity: tau and z0 must be positive, got {self.tau}, {self.z0}")

    def aligned(self, gt: BoxColumns, pred: BoxColumns) -> np.ndarray:
        """Similarity of the aligned rows ``gt[k]``, ``pred[k]``, (K,)."""
        return ground_aligned(gt.location, pred.location, self.tau, self.z0)

    def __call__(self, gt: BoxColumns, pred: BoxColumns) -> np.ndarray:
        """Similarity matrix (N, M)."""
        return ground_centre_similarity(gt.location, pred.location, self.tau, self.z0)

    def describe(self) -> Dict[str, Union[str, float]]:
        return {"name": self.name, "formula": "max(0, 1 - d_xz / (tau * max(z_gt, z0)))",
                "tau": self.tau, "z0_m": self.z0}


#: The similarities by their ``--similarity`` name.
Similarity = Union[BoxIoU2D, GroundCentreSimilarity]
SIMILARITIES = ("iou2d", "ground")


def make_similarity(name: str, tau: float = 0.1, z0: float = 10.0) -> Similarity:
    """The similarity called ``name`` ("iou2d" or "ground"; tau and z0 only apply to "ground")."""
    if name == "iou2d":
        return BoxIoU2D()
    if name == "ground":
        return GroundCentreSimilarity(tau=float(tau), z0=float(z0))
    raise ValueError(f"unknown similarity {name!r}: expected one of {', '.join(SIMILARITIES)}")
