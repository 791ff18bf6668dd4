"""One detected 3D object: what the Detector returns, what the adapters and KITTI writer consume."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from rtm3d_core.core.geometry import Boxes3D, box_keypoints
from rtm3d_core.kitti import KittiObjects


@dataclass
class Detection:
    """A 3D box in the camera frame of the input image (KITTI conventions, see geometry.py).

    ``box2d`` is the projected 3D box clipped to the image (x1, y1, x2, y2) in the original image's
    pixels; ``keypoints`` [9, 2] are the network's keypoints handed to the solver (same pixels) with
    their ``keypoint_confidences`` [9] (0 = not used).

    ``covariance`` [4, 4] is the solver's covariance of the box centre (:attr:`center`: x, y, z in
    metres) and rotation_y (radians), in that order, or None when the energy gives none (the paper's
    energy, a failed fit); ``reprojection_rms`` the RMS pixel distance between the fitted box's
    projected keypoints and the used keypoints (see rtm3d_core.solver.uncertainty).
    """

    class_name: str
    score: float
    box2d: np.ndarray  # [4]
    location: np.ndarray  # [3] bottom-face centre, metres
    dimensions: np.ndarray  # [3] (h, w, l), metres
    rotation_y: float
    alpha: float
    keypoints: np.ndarray = field(default_factory=lambda: np.full((9, 2), np.nan))
    keypoint_confidences: np.ndarray = field(default_factory=lambda: np.zeros(9))
    solver_cost: float = float("nan")
    converged: bool = False
    covariance: Optional[np.ndarray] = None  # [4, 4] over (centre x, y, z, rotation_y)
    reprojection_rms: float = float("nan")  # pixels
    # The main-centre heatmap score the thresholds apply to; ``score`` is it times the depth
    # confidence (DecodeConfig.depth_score_scale), or the same where that is off. NaN: not recorded.
    center_score: float = float("nan")

    @property
    def center(self) -> np.ndarray:
        """Geometric centre of the box (bottom centre raised by h/2; camera y points down)."""
        c = np.asarray(self.location, dtype=np.float64).copy()
        c[1] -= float(self.dimensions[0]) / 2.0
        return c

    def corners(self) -> np.ndarray:
        """The 9 keypoints of the fitted box in the camera frame, [9, 3] (8 corners + centre)."""
        return box_keypoints(self.location, self.dimensions, self.rotation_y)[0]

    def translated(self, offset: np.ndarray) -> "Detection":
        """The same box in a frame whose origin is ``-offset`` here (a pure translation: rotation,
        covariance and the image-space fields are unchanged)."""
        return dataclasses.replace(self,
                                   location=np.asarray(self.location, np.float64) + np.asarray(offset, np.float64))


def detections_to_boxes(detections: Sequence[Detection]) -> Boxes3D:
    """Stack detections into the vectorised box type."""
    if not detections:
        return Boxes3D.empty()
    return Boxes3D(
        np.stack([d.location for d in detections]),
        np.stack([d.dimensions for d in detections]),
        np.array([d.rotation_y for d in detections]),
    )


def detections_to_kitti(detections: Sequence[Detection]):
    """KITTI prediction rows (with the 16th score field) of one frame's detections."""
    if not detections:
        return KittiObjects.empty(with_score=True)
    n = len(detections)
    return KittiObjects(
        type=np.array([d.class_name for d in detections]), truncated=np.zeros(n), occluded=np.zeros(n, np.int64),
        alpha=np.array([d.alpha for d in detections]), bbox=np.stack([d.box2d for d in detections]),
        dimensions=np.stack([d.dimensions for d in detections]), location=np.stack([d.location for d in detections]),
        rotation_y=np.array([d.rotation_y for d in detections]), score=np.array([d.score for d in detections]),
    )
