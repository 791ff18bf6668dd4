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
* :func:`band` - rows above or below a random row painted the model's padding colour, as the input of a
  camera whose principal point is on another row looks after focal normalisation (issue 22: cy = 300 on
  a KITTI-focal camera leaves a third of the input padding); objects whose centre is under the band
  dropped, objects cut by it kept (their keypoints are still where the geometry says).
* :func:`photometric` - exposure, contrast, noise, blur, JPEG and fog (not in the paper; issue 22:
  half exposure cost the demo model 80 % of its Car AP_BEV), and frames with nothing to see (dark,
  black, partly covered) with the labels of what cannot be seen dropped: geometry and P unchanged.
"""
from __future__ import annotations

from typing import Optional, Tuple

import cv2
import numpy as np

from rtm3d_core.core import geometry
from rtm3d_core.core.config import TrainConfig
from rtm3d_core.training.targets import ObjectLabels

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
    out = ObjectLabels(labels.class_index.copy(), labels.dimensions.copy(), labels.location.copy(),
                       labels.rotation_y.copy(), box2d)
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
    warped = cv2.warpAffine(image, A[:2], (ow, oh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=0)
    box2d = None
    if labels.box2d is not None:
        box2d = labels.box2d * scale + np.array([shift[0], shift[1], shift[0], shift[1]])
        box2d[:, [0, 2]] = np.clip(box2d[:, [0, 2]], 0.0, ow - 1.0)
        box2d[:, [1, 3]] = np.clip(box2d[:, [1, 3]], 0.0, oh - 1.0)
    out = ObjectLabels(labels.class_index.copy(), labels.dimensions.copy(), labels.location.copy(),
                       labels.rotation_y.copy(), box2d)
    return warped, out, A @ np.asarray(P, dtype=np.float64)


def _keep(labels: ObjectLabels, keep: np.ndarray) -> ObjectLabels:
    return ObjectLabels(labels.class_index[keep], labels.dimensions[keep], labels.location[keep],
                        labels.rotation_y[keep], None if labels.box2d is None else labels.box2d[keep])


def _visible_centres(labels: ObjectLabels, P: np.ndarray) -> np.ndarray:
    """[N, 2] pixel positions that stand for each object: its 2D box centre, or the projected 3D centre."""
    if labels.box2d is not None:
        b = labels.box2d
        return np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], 1)
    centre = labels.location - np.stack([np.zeros(len(labels)), labels.dimensions[:, 0] / 2, np.zeros(len(labels))], 1)
    return geometry.project_points(P, centre)[0]


def photometric(image: np.ndarray, labels: ObjectLabels, P: np.ndarray, config: TrainConfig,
                rng: np.random.Generator) -> Sample:
    """TrainConfig's photometric corruption (one, with photometric_probability) and blank frame (with
    blank_probability); P and the 3D labels of what stays visible are unchanged."""
    img = image
    if config.photometric_probability > 0 and rng.random() < config.photometric_probability:
        kind = int(rng.integers(6))
        f = img.astype(np.float32)
        if kind == 0:  # exposure
            f = f * float(rng.uniform(0.3, 1.7))
        elif kind == 1:  # contrast about the mean colour
            mean = f.reshape(-1, 3).mean(0)
            f = (f - mean) * float(rng.uniform(0.4, 1.2)) + mean
        elif kind == 2:  # sensor noise
            f = f + rng.normal(0.0, float(rng.uniform(2, 20)), f.shape).astype(np.float32)
        elif kind == 3:  # motion blur or defocus
            k = int(rng.integers(2, 6)) * 2 + 1
            kernel = np.zeros((k, k), np.float32)
            if rng.random() < 0.5:
                kernel[k // 2] = 1.0
            else:
                cv2.circle(kernel, (k // 2, k // 2), k // 2, 1.0, -1)
            f = cv2.filter2D(f, -1, kernel / kernel.sum())
        elif kind == 4:  # JPEG
            ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(15, 60))])
            f = cv2.imdecode(data, cv2.IMREAD_COLOR).astype(np.float32)
        else:  # fog, thicker towards the top (the far field)
            a = float(rng.uniform(0.2, 0.6)) * np.linspace(1.0, 0.4, f.shape[0], dtype=np.float32)[:, None, None]
            f = f * (1 - a) + float(rng.uniform(170, 230)) * a
        img = np.clip(f, 0, 255).astype(np.uint8)
    if config.blank_probability > 0 and rng.random() < config.blank_probability:
        kind = int(rng.integers(3))
        if kind < 2:  # darkened to at most 8 % (a tunnel, night, a failing driver) or black: nothing visible
            img = (img.astype(np.float32) * (float(rng.uniform(0.0, 0.08)) if kind == 0 else 0.0)).astype(np.uint8)
            labels = _keep(labels, np.zeros(len(labels), bool))
        else:  # a part covered (a hand, a cap, dirt): the objects under it are not visible
            h, w = img.shape[:2]
            img = img.copy()
            if rng.random() < 0.5:
                y0 = int(rng.uniform(0.3, 0.7) * h)
                img[y0:] = 0

                def covered(c):
                    return c[:, 1] >= y0
            else:
                x0 = int(rng.uniform(0.3, 0.7) * w)
                img[:, :x0] = 0

                def covered(c):
                    return c[:, 0] < x0
            labels = _keep(labels, ~covered(_visible_centres(labels, P)))
    return img, labels, P


def band(image: np.ndarray, labels: ObjectLabels, P: np.ndarray, rng: np.random.Generator,
         pad: Tuple[int, int, int]) -> Sample:
    """One padding band: below a row in 55-95 % of the height (a principal point below the training
    row: the bottom of the normalised input is padding) or, as often, above a row in 5-35 % (one above
    it: padding on top). P and the 3D labels are unchanged; objects centred in the band are dropped."""
    h = image.shape[0]
    img = image.copy()
    if rng.random() < 0.5:
        y0 = int(rng.uniform(0.55, 0.95) * h)
        img[y0:] = pad
        hidden = _visible_centres(labels, P)[:, 1] >= y0
    else:
        y1 = int(rng.uniform(0.05, 0.35) * h)
        img[:y1] = pad
        hidden = _visible_centres(labels, P)[:, 1] < y1
    return img, _keep(labels, ~hidden), P


def random_augment(
    image: np.ndarray,
    labels: ObjectLabels,
    P: np.ndarray,
    config: TrainConfig,
    rng: np.random.Generator,
    right: Optional[Tuple[np.ndarray, np.ndarray]] = None,
    pad: Tuple[int, int, int] = (0, 0, 0),
) -> Sample:
    """The training-time augmentation of TrainConfig: right view (if ``right`` = (image_3, P3)
    is given), then random affine, then flip, then the padding band (``pad``: the model's padding
    colour, BGR), then the photometric ones."""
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
    if config.band_probability > 0 and rng.random() < config.band_probability:
        image, labels, P = band(image, labels, P, rng, pad)
    if config.photometric_probability > 0 or config.blank_probability > 0:
        image, labels, P = photometric(image, labels, P, config, rng)
    return image, labels, P
