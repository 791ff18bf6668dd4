"""One frame's detections as stacked arrays, with the measurement noise each one brings.

The noise of a detection is its own covariance (Detection.covariance, over the box centre's x, y, z
and rotation_y; x and z are the bottom-face centre's too, and y is taken for the bottom face's,
ignoring the height's share), raised to per-axis floors. A detection without one (the paper's
energy, a failed fit) gets a default ellipse along its viewing ray whose size grows with range.
config.depth_bias_share of its variance along its viewing ray is the persistent depth bias's
(kalman.py), the rest white.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from rtm3d_core.core.detection import Detection
from rtm3d_core.tracking.config import TrackerConfig
from rtm3d_core.tracking.frames import FrameTransform, to_tracking

# Rows/columns of the (x, y, z, yaw) covariance the ground-plane filter measures: x, z, yaw.
GROUND_AXES = np.array([0, 2, 3])


@dataclass
class Measurements:
    """M detections in the tracking frame."""

    class_names: List[str]
    position: np.ndarray  # [M, 3] bottom-face centre
    yaw: np.ndarray  # [M] rotation_y
    covariance: np.ndarray  # [M, 4, 4] over (x, y, z, yaw)
    dimensions: np.ndarray  # [M, 3] (h, w, l)
    score: np.ndarray  # [M]
    box2d: np.ndarray  # [M, 4]
    ground: np.ndarray  # [M, 3] (x, z, yaw): what the ground-plane filter measures
    ground_noise: np.ndarray  # [M, 3, 3] the (x, z, yaw) block of the covariance less the depth bias's share
    ray: np.ndarray  # [M, 2] unit (x, z) direction from the camera to the detection
    bias_var: np.ndarray  # [M] the depth bias's share of the variance along it
    at_edge: np.ndarray  # [M] bool: the 2D box reaches the image's left or right edge (at_image_edge)

    def __len__(self) -> int:
        return len(self.class_names)


def default_covariances(position: np.ndarray, config: TrackerConfig) -> np.ndarray:
    """[M, 4, 4]: depth error along the viewing ray, a smaller lateral error across it, both a fraction
    of the ground-plane range (a monocular box's error is mostly its depth)."""
    x, z = position[:, 0], position[:, 2]
    r = np.maximum(np.hypot(x, z), 1.0)
    ux, uz = x / r, z / r  # unit ray direction in (x, z); across it: (uz, -ux)
    var_along = (config.default_depth_sigma_per_m * r) ** 2
    var_across = (config.default_lateral_sigma_per_m * r) ** 2
    cov = np.zeros((len(position), 4, 4))
    cov[:, 0, 0] = var_along * ux * ux + var_across * uz * uz
    cov[:, 2, 2] = var_along * uz * uz + var_across * ux * ux
    cov[:, 0, 2] = cov[:, 2, 0] = (var_along - var_across) * ux * uz
    cov[:, 1, 1] = (config.default_height_sigma_per_m * r) ** 2
    cov[:, 3, 3] = config.default_yaw_sigma ** 2
    return cov


def usable(covariance: np.ndarray) -> np.ndarray:
    """[K] whether each symmetric [4, 4] covariance is finite and positive definite (the solver reports
    NaN for an unconstrained fit)."""
    ok = np.isfinite(covariance).all(axis=(1, 2))
    if ok.all():
        try:  # the usual case, all good: one batched Cholesky says so
            np.linalg.cholesky(covariance)
            return ok
        except np.linalg.LinAlgError:
            pass
    if ok.any():
        ok[ok] = np.linalg.eigvalsh(covariance[ok])[:, 0] > 0.0
    return ok


def floored(covariance: np.ndarray, config: TrackerConfig) -> np.ndarray:
    """Each axis's standard deviation raised to its floor by scaling its row and column: D C D with a
    diagonal D >= 1 keeps the correlations and positive definiteness."""
    floor = np.array([config.position_sigma_floor] * 3 + [config.yaw_sigma_floor])
    sigma = np.sqrt(np.einsum("nii->ni", covariance))
    scale = np.maximum(1.0, floor / np.maximum(sigma, 1e-300))
    return covariance * scale[:, :, None] * scale[:, None, :]


def detection_covariances(detections: Sequence[Detection], position: np.ndarray,
                          config: TrackerConfig) -> np.ndarray:
    """[M, 4, 4] camera-frame noise of each detection: its own covariance where usable, else the
    default, then floored."""
    given = [d.covariance for d in detections]
    if all(c is not None for c in given):
        cov = np.array(given, dtype=np.float64).reshape(len(given), 4, 4)
        bad = np.zeros(len(given), bool)
    else:
        cov = np.zeros((len(given), 4, 4))
        bad = np.array([c is None for c in given])
        if not bad.all():
            cov[~bad] = np.array([c for c in given if c is not None], dtype=np.float64).reshape(-1, 4, 4)
    # Symmetrised: an inverted information matrix is symmetric only to rounding.
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    bad |= ~usable(cov)
    if bad.any():
        cov[bad] = default_covariances(position[bad], config)
    return floored(cov, config)


def at_image_edge(box2d: np.ndarray, image_size: Optional[Tuple[int, int]], margin_px: float) -> np.ndarray:
    """[M] bool: the 2D boxes [M, 4] reach within ``margin_px`` of the left or right border of an image of
    ``image_size`` (width, height); all False without a size."""
    if image_size is None:
        return np.zeros(len(box2d), bool)
    return (box2d[:, 0] <= margin_px) | (box2d[:, 2] >= image_size[0] - 1 - margin_px)


def measure(detections: Sequence[Detection], config: TrackerConfig, transform: Optional[FrameTransform],
            image_size: Optional[Tuple[int, int]] = None) -> Measurements:
    """The detections of one frame in the tracking frame; those with a non-finite box are dropped
    (one NaN would poison every gating distance of its column). ``image_size`` (width, height) of the
    image the 2D boxes are in marks the boxes cut by its left or right edge."""
    n = len(detections)
    position = np.array([d.location for d in detections], dtype=np.float64).reshape(n, 3)
    yaw = np.array([d.rotation_y for d in detections], dtype=np.float64)
    dims = np.array([d.dimensions for d in detections], dtype=np.float64).reshape(n, 3)
    finite = np.isfinite(position).all(axis=1) & np.isfinite(yaw) & np.isfinite(dims).all(axis=1)
    if not finite.all():
        return measure([d for d, ok in zip(detections, finite.tolist()) if ok], config, transform, image_size)
    cov = detection_covariances(detections, position, config)
    position, yaw, cov = to_tracking(transform, position, yaw, cov)
    ground = np.stack([position[:, 0], position[:, 2], yaw], axis=1)
    ground_noise = cov[:, GROUND_AXES[:, None], GROUND_AXES[None, :]]
    ray = rays(ground[:, :2], transform)
    # The variance along the ray in the information sense, 1 / (u^T R^-1 u): about the along-ray variance for the
    # usual ellipse along the ray, and never more than R holds in that direction (R - b u u^T stays positive
    # definite for a share < 1, where a share of u^T R u would not for an ellipse turned off the ray).
    bias_var = np.zeros(n)
    share = (np.array([config.depth_bias_share if d.class_name in config.depth_bias_classes else 0.0
                       for d in detections]) if config.depth_bias_share > 0.0 else bias_var)
    if share.any():  # the default (no share) skips this per frame
        a, b, c = ground_noise[:, 0, 0], ground_noise[:, 0, 1], ground_noise[:, 1, 1]
        along = (c * ray[:, 0] ** 2 - 2.0 * b * ray[:, 0] * ray[:, 1] + a * ray[:, 1] ** 2) / (a * c - b * b)
        bias_var = share / along
        ground_noise = ground_noise.copy()
        ground_noise[:, :2, :2] -= bias_var[:, None, None] * ray[:, :, None] * ray[:, None, :]
    box2d = np.array([d.box2d for d in detections], dtype=np.float64).reshape(n, 4)
    return Measurements(
        class_names=[d.class_name for d in detections], position=position, yaw=yaw, covariance=cov, dimensions=dims,
        score=np.array([d.score for d in detections], dtype=np.float64), box2d=box2d, ground=ground,
        ground_noise=ground_noise, ray=ray, bias_var=bias_var,
        at_edge=at_image_edge(box2d, image_size, config.edge_margin_px),
    )


def rays(xz: np.ndarray, transform: Optional[FrameTransform]) -> np.ndarray:
    """[M, 2] unit (x, z) directions from this frame's camera to points (x, z) [M, 2] of the tracking frame."""
    centre = np.zeros(2) if transform is None else transform.translation[[0, 2]]
    d = xz - centre
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
