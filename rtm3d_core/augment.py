"""Training augmentations that keep image, labels and P consistent.

Every function takes and returns (image [H, W, 3], ObjectLabels, P [3, 4]) for the same camera:
projecting the returned labels with the returned P lands on the returned image.

* :func:`hflip` - horizontal mirror (paper Sec. 4.1). Image column u -> W - 1 - u, scene x -> -x,
  rotation_y -> pi - rotation_y; P' = geometry.mirror_projection(P, W). The mirror turns a box's
  left corners into right ones, so keypoint k of the mirrored box is keypoint
  geometry.MIRROR_PERMUTATION[k] of the flipped labels; build_targets handles that implicitly by
  recomputing keypoints from the flipped labels.
* :func:`right_view` - the paper's right-image augmentation: the same labels with P3 on image_3;
  the 2D boxes come from the projected 3D boxes since KITTI labels only the left image.
* :func:`affine` - isotropic scale + shift (not in the paper): u' = s u + tx, v' = s v + ty, so
  P' = A P stays a pinhole projection and the 3D labels are unchanged.
"""
from __future__ import annotations

from typing import Optional, Tuple

import cv2
import numpy as np

from rtm3d_core import geometry
from rtm3d_core.config import TrainConfig
from rtm3d_core.targets import ObjectLabels

Sample = Tuple[np.ndarray, ObjectLabels, np.ndarray]


def hflip(image: np.ndarray, labels: ObjectLabels, P: np.ndarray) -> Sample:
    """Mirror image, labels and P horizontally."""
    w = image.shape[1]
    location = labels.location.copy()
    location[:, 0] = -location[:, 0]
    box2d = None
    if labels.box2d is not None:
        box2d = labels.box2d.copy()
        box2d[:, 0] = (w - 1) - labels.box2d[:, 2]
        box2d[:, 2] = (w - 1) - labels.box2d[:, 0]
    flipped = ObjectLabels(
        labels.class_index.copy(), labels.dimensions.copy(), location,
        geometry.wrap_angle(np.pi - labels.rotation_y), box2d,
    )
    return np.ascontiguousarray(image[:, ::-1]), flipped, geometry.mirror_projection(P, w)


def right_view(image_right: np.ndarray, labels: ObjectLabels, P_right: np.ndarray) -> Sample:
    """The sample of the right camera: same 3D labels, 2D boxes from projecting with P_right."""
    h, w = image_right.shape[:2]
    box2d = geometry.projected_box2d(P_right, labels.location, labels.dimensions, labels.rotation_y, (w, h))
    out = ObjectLabels(labels.class_index.copy(), labels.dimensions.copy(), labels.location.copy(), labels.rotation_y.copy(), box2d)
    return image_right, out, np.asarray(P_right, dtype=np.float64).copy()


def affine_matrix(scale: float, shift: Tuple[float, float]) -> np.ndarray:
    """3x3 pixel transform u' = scale * u + tx, v' = scale * v + ty."""
    return np.array([[scale, 0.0, shift[0]], [0.0, scale, shift[1]], [0.0, 0.0, 1.0]])


def affine(
    image: np.ndarray,
    labels: ObjectLabels,
    P: np.ndarray,
    scale: float,
    shift: Tuple[float, float],
    output_size: Optional[Tuple[int, int]] = None,
) -> Sample:
    """Scale about the origin and shift (pixels) the image into ``output_size`` (W, H; default
    the input size); P' = A P. 2D boxes are transformed and clipped to the output image (a box
    left empty is dropped later by build_targets)."""
    h, w = image.shape[:2]
    ow, oh = output_size if output_size is not None else (w, h)
    A = affine_matrix(scale, shift)
    # cv2 uses the same pixel-centre convention as P (pixel i at coordinate i).
    warped = cv2.warpAffine(image, A[:2], (ow, oh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    box2d = None
    if labels.box2d is not None:
        box2d = labels.box2d * scale + np.array([shift[0], shift[1], shift[0], shift[1]])
        box2d[:, [0, 2]] = np.clip(box2d[:, [0, 2]], 0.0, ow - 1.0)
        box2d[:, [1, 3]] = np.clip(box2d[:, [1, 3]], 0.0, oh - 1.0)
    out = ObjectLabels(labels.class_index.copy(), labels.dimensions.copy(), labels.location.copy(), labels.rotation_y.copy(), box2d)
    return warped, out, A @ np.asarray(P, dtype=np.float64)


def random_augment(
    image: np.ndarray,
    labels: ObjectLabels,
    P: np.ndarray,
    config: TrainConfig,
    rng: np.random.Generator,
    right: Optional[Tuple[np.ndarray, np.ndarray]] = None,
) -> Sample:
    """The training-time augmentation of TrainConfig: right view (if ``right`` = (image_3, P3)
    is given), then random affine, then flip."""
    if right is not None and config.right_image and rng.random() < config.right_image_probability:
        image, labels, P = right_view(right[0], labels, right[1])
    if config.random_affine:
        h, w = image.shape[:2]
        s = float(rng.uniform(1.0 - config.scale_range, 1.0 + config.scale_range))
        # Shift so that the scaled image stays roughly centred, plus a random offset.
        tx = (1.0 - s) * (w - 1) / 2.0 + float(rng.uniform(-1, 1)) * config.shift_range * w
        ty = (1.0 - s) * (h - 1) / 2.0 + float(rng.uniform(-1, 1)) * config.shift_range * h
        image, labels, P = affine(image, labels, P, s, (tx, ty))
    if config.flip and rng.random() < config.flip_probability:
        image, labels, P = hflip(image, labels, P)
    return image, labels, P
