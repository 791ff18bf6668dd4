"""Fitting a camera image of any size into the network input, with P kept consistent.

Two ways (``InputTransform`` records either, so keypoints map back exactly):

* **fit** (``fit_transform``/``fit_to_input``; training, and inference with camera normalisation
  off): KITTI's own images differ in size (1224x370, 1238x374, 1242x375, ...). The paper pads KITTI
  images to 1280x384; we pad on the right and bottom to the configured input size, and first shrink
  an image that does not fit (never enlarge: the network learned KITTI's pixel scale).
* **focal normalisation** (``normalized_transform``; inference default): a monocular network learns
  depth from apparent size at its training focal length, so another camera's image is resampled by
  s = f_train / f_camera, which makes it a virtual camera with the training focal length, and shifted
  vertically so its principal point lies on the training camera's principal-point row; the input
  size then follows from the camera (the rest of the image rounded up to multiples of 32, padded on
  the right and bottom, centre-cropped horizontally and cut at the bottom where it exceeds
  ``max_input_size``). An image of the training camera gets exactly the fit transform.

A model of the authors' KM3D release (``ModelConfig.input_convention == "km3d"``) was trained on their
own fit instead, **centred** (``centered_transform``): scaled by W / max(w, h) with the image centre
on the input centre, sub-pixel offsets and a black border, as their pre-processing's affine warp
makes it; ``native_transform`` picks the model's fit, which focal normalisation then starts from.

Padding uses the ImageNet mean colour, which normalises to 0 (KM3D: black, their warp's border).
Training and inference share this module.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import cv2
import numpy as np

from rtm3d_core.core.encoding import IMAGE_MEAN


@dataclass(frozen=True)
class InputTransform:
    """Original image -> network input: u_in = scale * (u + 0.5) - 0.5 - offset (cv2.resize's
    pixel-centre convention, then a crop of ``offset`` pixels on the left/top), then padding on the
    right and bottom up to the input size."""

    scale: float
    original_size: Tuple[int, int]  # (w, h) of the caller's image
    input_size: Tuple[int, int]  # (W, H) of the network input
    # (x, y) pixels of the resampled image cropped away on the left/top (negative: padding there).
    # Whole pixels but for the centred fit of the authors' models (warped, see apply_transform).
    offset: Tuple[float, float] = (0, 0)

    @property
    def whole_pixel(self) -> bool:
        """Whether the offset is whole pixels (a resize and a crop make it; else an affine warp)."""
        return all(float(v).is_integer() for v in self.offset)

    def matrix(self) -> np.ndarray:
        s = self.scale
        ox, oy = self.offset
        return np.array([[s, 0.0, 0.5 * s - 0.5 - ox], [0.0, s, 0.5 * s - 0.5 - oy], [0.0, 0.0, 1.0]])

    def projection_to_input(self, P: np.ndarray) -> np.ndarray:
        return self.matrix() @ np.asarray(P, dtype=np.float64)

    def input_to_original(self, uv: np.ndarray) -> np.ndarray:
        return (np.asarray(uv, dtype=np.float64) + np.asarray(self.offset, np.float64) + 0.5) / self.scale - 0.5

    def resampled_size(self) -> Tuple[int, int]:
        """(w, h) of the whole image after resampling by ``scale``, before cropping and padding."""
        w, h = self.original_size
        return max(1, round(w * self.scale)), max(1, round(h * self.scale))


PAD_RGB = tuple(int(round(255 * m)) for m in IMAGE_MEAN)
PAD_BGR = PAD_RGB[::-1]
#: The authors' pre-processing warps with OpenCV's default border: black.
PAD_KM3D = (0, 0, 0)


def fit_transform(image_size: Tuple[int, int], input_size: Tuple[int, int]) -> InputTransform:
    """The transform that fits an image of ``image_size`` (w, h) into ``input_size`` (W, H)."""
    w, h = image_size
    if w <= 0 or h <= 0:
        raise ValueError(f"image size must be positive, got {w}x{h}")
    scale = min(1.0, input_size[0] / w, input_size[1] / h)
    return InputTransform(scale=scale, original_size=(int(w), int(h)), input_size=tuple(input_size))


def centered_transform(image_size: Tuple[int, int], input_size: Tuple[int, int]) -> InputTransform:
    """The authors' fit (their detector's ``fix_res`` pre-processing, src/lib/detectors/base_detector.py
    with get_affine_transform of src/lib/utils/image.py): scale s = W / max(w, h), the image centre
    (w / 2, h / 2) on the input centre (W / 2, H / 2), i.e. u_in = s (u - w / 2) + W / 2, whatever is
    outside cut and the rest filled black. As an InputTransform (u_in = s (u + 0.5) - 0.5 - offset):
    offset = s (w + 1) / 2 - 0.5 - W / 2, and likewise for y (sub-pixel: applied by a warp)."""
    w, h = image_size
    if w <= 0 or h <= 0:
        raise ValueError(f"image size must be positive, got {w}x{h}")
    W, H = int(input_size[0]), int(input_size[1])
    s = W / max(w, h)
    return InputTransform(scale=s, original_size=(int(w), int(h)), input_size=(W, H),
                          offset=(s * (w + 1) / 2 - 0.5 - W / 2, s * (h + 1) / 2 - 0.5 - H / 2))


def native_transform(image_size: Tuple[int, int], input_size: Tuple[int, int],
                     convention: str = "rtm3d") -> InputTransform:
    """The fit a model of ``convention`` (ModelConfig.input_convention) was trained with."""
    if convention == "km3d":
        return centered_transform(image_size, input_size)
    return fit_transform(image_size, input_size)


def pad_colour(convention: str = "rtm3d") -> Tuple[int, int, int]:
    """BGR padding of a model of ``convention``: what its training inputs had around the image."""
    return PAD_KM3D if convention == "km3d" else PAD_BGR


#: The most focal normalisation enlarges an image: a camera needing more (fx below a tenth of the
#: training focal length, e.g. fx = 40 px for a 743 px model) is not a plausible rectified camera, and
#: its frames are refused (CameraScaleError) instead of resampled.
MAX_UPSCALE = 10.0
#: The principal point's row may differ from the training rows by this many input pixels before an
#: image of the training focal length is resampled anyway (to move its principal point).
PRINCIPAL_ROW_TOLERANCE = 2.0
#: An enlargement whose whole result would exceed this many times the input's pixels is warped straight
#: into the input instead (memory: only what is kept is made).
_MAX_RESAMPLED_AREA = 4


class CameraScaleError(ValueError):
    """A camera whose focal length is too far from the training one to be normalised."""


def normalized_transform(image_size: Tuple[int, int], focal: float, principal_point: Tuple[float, float],
                         training_focal: float, training_input_size: Tuple[int, int],
                         max_input_size: Tuple[int, int], stride: int = 32,
                         tolerance: float = 0.005, fixed_size: Optional[Tuple[int, int]] = None,
                         training_principal_row: Optional[float] = None, full_height: bool = False,
                         convention: str = "rtm3d",
                         training_principal_rows: Optional[Tuple[float, float]] = None) -> InputTransform:
    """The focal-length-normalising transform (module docstring) for a camera of ``focal`` (pixels of
    the caller's image, P[0, 0]) and ``principal_point`` (cx, cy) whose images are ``image_size``.

    ``training_focal`` is the network-input focal length the model was trained with. When the image's
    own fit transform (``native_transform`` of ``convention``) already gives that focal length within
    ``tolerance`` (relative; the training camera itself) and puts the principal point on a training row
    (``training_principal_rows``, the range the training frames had, default the one row; within
    PRINCIPAL_ROW_TOLERANCE), that fit transform is returned unchanged, so the training camera's images are
    processed exactly as with normalisation off. ``fixed_size``: a network that only takes one input
    size (a fixed-shape ONNX export) gets exactly that size, the resampled image cropped or padded.

    ``training_principal_row``: the network-input row of the training camera's principal point. The
    resampled image is then shifted vertically (cropped at the top, or padded there) so that its
    principal point lands on that row: a CNN trained on one rig also reads depth from how far below
    the horizon an object's image is, counted from the top of the input (zero padding tells it where
    that is), so the horizon must stay where it was in training. Measured on the demo model with a
    640x480 camera at 70 degrees: Car depth biased by -7 % with the principal point left where the
    resampling puts it, unbiased with it on the training row. Without it, the principal point is
    centred where the image is cropped.

    With a training row the input is also exactly as tall as the training input, so the rows below
    the principal point end where they ended in training (the bottom edge is a cue too): the rows of
    a taller view below that are cut, as the training camera would not have seen them. Measured on
    the demo model (150 frames a camera): Car loose AP_BEV on 1920x1080 at 60 degrees 52.2 -> 54.5,
    1280x720 at 90 degrees 69.1 -> 72.1, 640x480 at 70 degrees 79.8 -> 84.5, against keeping every
    row (``full_height``, up to ``max_input_size``).
    """
    w, h = image_size
    _check_camera(image_size, focal, training_focal)
    fit = native_transform(image_size, training_input_size, convention)
    scale = _normalizing_scale(focal, training_focal)
    if _fit_is_normalized(fit, focal, principal_point[1], training_focal, tolerance, training_principal_row,
                          training_principal_rows):
        return fit
    rw, rh = max(1, round(w * scale)), max(1, round(h * scale))
    cx, cy = ((c + 0.5) * scale - 0.5 for c in principal_point)
    # Vertical: the principal point on the training row (rows above it cropped, or padding added on
    # top), the input then as tall as the rest of the image needs.
    oy = 0 if training_principal_row is None else int(round(cy - training_principal_row))
    W, H = _normalized_input_size((rw, rh), oy, stride, max_input_size, fixed_size, training_input_size,
                                  training_principal_row, full_height)
    # Horizontal (and vertical without a training row): where the resampled image is larger than the
    # input, keep the part centred on the optical axis; elsewhere pad on the right/bottom.
    ox = int(np.clip(round(cx - W / 2), 0, rw - W)) if rw > W else 0
    if training_principal_row is None:
        oy = int(np.clip(round(cy - H / 2), 0, rh - H)) if rh > H else 0
    return InputTransform(scale=scale, original_size=(int(w), int(h)), input_size=(W, H), offset=(ox, oy))


def _check_camera(image_size: Tuple[int, int], focal: float, training_focal: float) -> None:
    """Refuse an empty image and focal lengths that are not positive numbers."""
    w, h = image_size
    if w <= 0 or h <= 0:
        raise ValueError(f"image size must be positive, got {w}x{h}")
    if not (np.isfinite(focal) and focal > 0 and np.isfinite(training_focal) and training_focal > 0):
        raise ValueError(f"focal lengths must be positive, got camera {focal}, training {training_focal}")


def _normalizing_scale(focal: float, training_focal: float) -> float:
    """The resampling factor that gives a camera of ``focal`` the training focal length (MAX_UPSCALE at most)."""
    scale = training_focal / focal
    if scale > MAX_UPSCALE:
        raise CameraScaleError(f"focal length {focal:.1f} px would need the image enlarged {scale:.1f}x to the "
                               f"model's {training_focal:.1f} px (at most {MAX_UPSCALE:g}x): implausible camera P")
    return scale


def _fit_is_normalized(fit: InputTransform, focal: float, principal_y: float, training_focal: float,
                       tolerance: float, training_principal_row: Optional[float],
                       training_principal_rows: Optional[Tuple[float, float]]) -> bool:
    """Whether the fit transform already is the normalised one: the training focal length within
    ``tolerance``, and (with a training row) the principal point on one of the training rows."""
    if not abs(fit.scale * focal / training_focal - 1.0) <= tolerance:
        return False
    if training_principal_row is None:
        return True
    low, high = training_principal_rows or (training_principal_row, training_principal_row)
    row = fit.scale * (principal_y + 0.5) - 0.5 - fit.offset[1]
    # Otherwise the training focal length but the principal point elsewhere: it is moved to the training row.
    return low - PRINCIPAL_ROW_TOLERANCE <= row <= high + PRINCIPAL_ROW_TOLERANCE


def _normalized_input_size(resampled: Tuple[int, int], oy: int, stride: int, max_input_size: Tuple[int, int],
                           fixed_size: Optional[Tuple[int, int]], training_input_size: Tuple[int, int],
                           training_principal_row: Optional[float], full_height: bool) -> Tuple[int, int]:
    """(W, H) of the normalised input: ``fixed_size`` if given; else the resampled image (``resampled``
    (w, h), cropped ``oy`` rows at the top) rounded up to multiples of ``stride``, at most
    ``max_input_size``, and with a training row (unless ``full_height``) the training input's height."""
    rw, rh = resampled
    mw, mh = (int(v) // stride * stride for v in max_input_size)
    if fixed_size is not None:
        return int(fixed_size[0]), int(fixed_size[1])
    W = min(-(-rw // stride) * stride, mw)
    if training_principal_row is not None and not full_height:
        H = min(int(training_input_size[1]), mh)
    else:
        H = max(stride, min(-(-(rh - oy) // stride) * stride, mh))
    return W, H


def apply_transform(image_bgr: np.ndarray, t: InputTransform, pad: Tuple[int, int, int] = PAD_BGR) -> np.ndarray:
    """The network-input image uint8 [H, W, 3] BGR of ``t`` (resample, crop, pad with ``pad``, BGR).

    A transform with a sub-pixel offset (the authors' centred fit) is one bilinear affine warp, as
    their pre-processing makes it (cv2.warpAffine, ``pad`` outside)."""
    _check_image(image_bgr)
    h, w = image_bgr.shape[:2]
    if (w, h) != tuple(t.original_size):
        raise ValueError(f"image is {w}x{h} but the transform is for {t.original_size[0]}x{t.original_size[1]}")
    if not t.whole_pixel:
        return _warp(image_bgr, t, pad)
    if t.scale > 1.0:
        rw, rh = t.resampled_size()
        if rw * rh > _MAX_RESAMPLED_AREA * t.input_size[0] * t.input_size[1]:
            # Enlarging the whole image to crop a small part of it (a long focal length, a huge image)
            # would allocate gigabytes (4000x3000 at 18x: 3.5 GB); the warp makes only the input.
            return _warp(image_bgr, t, pad)
    if t == fit_transform((w, h), t.input_size):
        return _fit_image(image_bgr, t, pad)  # bit for bit what training saw
    ox, oy = int(t.offset[0]), int(t.offset[1])
    return _paste(_resample(image_bgr, t), t.input_size, (max(-ox, 0), max(-oy, 0)), pad)


def _warp(image_bgr: np.ndarray, t: InputTransform, pad: Tuple[int, int, int]) -> np.ndarray:
    """The input of ``t`` made by one bilinear warp: only the input's pixels are allocated."""
    return cv2.warpAffine(image_bgr, t.matrix()[:2], tuple(int(v) for v in t.input_size), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=tuple(int(v) for v in pad))


def _resample(image_bgr: np.ndarray, t: InputTransform) -> np.ndarray:
    if t.scale == 1.0:
        out = image_bgr
    else:
        # fx/fy (not dsize) so OpenCV maps pixels with exactly ``scale``, as matrix() says.
        out = (shrink_by(image_bgr, t.scale) if t.scale < 1.0
               else cv2.resize(image_bgr, None, fx=t.scale, fy=t.scale, interpolation=cv2.INTER_LINEAR))
    ox, oy = int(t.offset[0]), int(t.offset[1])  # negative: that many padding pixels before the image
    W, H = t.input_size
    return out[max(oy, 0): max(oy, 0) + H, max(ox, 0): max(ox, 0) + W]


def _paste(image_bgr: np.ndarray, input_size: Tuple[int, int], at: Tuple[int, int] = (0, 0),
           pad: Tuple[int, int, int] = PAD_BGR) -> np.ndarray:
    """``image_bgr`` on a ``pad``-coloured canvas of ``input_size``, its top-left corner at ``at``."""
    W, H = input_size
    x0, y0 = at
    h, w = min(image_bgr.shape[0], H - y0), min(image_bgr.shape[1], W - x0)
    if h <= 0 or w <= 0:
        out = np.empty((H, W, 3), np.uint8)
        out[:] = pad
        return out
    # One OpenCV pass (0.05 ms at 640x192; numpy's broadcast fill of the canvas alone took 0.4 ms).
    return cv2.copyMakeBorder(np.ascontiguousarray(image_bgr[:h, :w]), y0, H - y0 - h, x0, W - x0 - w,
                              cv2.BORDER_CONSTANT, value=tuple(int(v) for v in pad))


def _check_image(image_bgr: np.ndarray) -> None:
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
        raise ValueError(f"expected a uint8 HxWx3 BGR image, got {image_bgr.dtype} {image_bgr.shape}")


def fit_to_input(image_bgr: np.ndarray, input_size: Tuple[int, int]) -> Tuple[np.ndarray, InputTransform]:
    """(input image uint8 [H, W, 3] BGR, transform): shrunk if needed, padded right/bottom."""
    _check_image(image_bgr)
    h, w = image_bgr.shape[:2]
    t = fit_transform((w, h), input_size)
    return _fit_image(image_bgr, t), t


def _fit_image(image_bgr: np.ndarray, t: InputTransform, pad: Tuple[int, int, int] = PAD_BGR) -> np.ndarray:
    """The image of a fit transform: shrunk to the size training used, padded right/bottom."""
    if t.scale != 1.0:
        h, w = image_bgr.shape[:2]
        nw, nh = min(t.input_size[0], round(w * t.scale)), min(t.input_size[1], round(h * t.scale))
        image_bgr = shrink_to(image_bgr, (nw, nh))
    return _paste(image_bgr, t.input_size, (0, 0), pad)


# Shrinking. A monocular network needs an anti-aliased shrink (bilinear cost 2.3 points of Car AP_BEV,
# measured in issue 9), but OpenCV's INTER_AREA is slow for a non-integer ratio (2.0 ms for
# 1242x375 -> 640x192 here) and fast for an integer one. So: a bilinear *enlargement* (no aliasing) to
# k times the target, k = ceil(ratio), then INTER_AREA's integer k x k box average. The pixel mapping
# composes exactly ((u + 0.5) * k r - 0.5, then (u + 0.5) / k - 0.5) and the result is within 0.1-0.3
# grey levels of INTER_AREA's (mean |difference| on the synthetic frames) at 0.85 ms.

def _box_factor(ratio: float) -> int:
    return max(1, int(np.ceil(ratio - 1e-9)))


def shrink_to(image_bgr: np.ndarray, size: Tuple[int, int]) -> np.ndarray:
    """``image_bgr`` shrunk to ``size`` (w, h) with INTER_AREA's result and cv2.resize's dsize mapping."""
    h, w = image_bgr.shape[:2]
    nw, nh = size
    k = _box_factor(max(w / nw, h / nh))
    if (k * nw, k * nh) != (w, h):
        image_bgr = cv2.resize(image_bgr, (k * nw, k * nh), interpolation=cv2.INTER_LINEAR)
    return image_bgr if k == 1 else cv2.resize(image_bgr, (nw, nh), interpolation=cv2.INTER_AREA)


def shrink_by(image_bgr: np.ndarray, scale: float) -> np.ndarray:
    """``image_bgr`` shrunk by ``scale`` < 1 with cv2.resize's fx/fy mapping (u -> scale (u + 0.5) - 0.5)
    and INTER_AREA's result; the size is round(w * scale) x round(h * scale) as cv2.resize's."""
    h, w = image_bgr.shape[:2]
    nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
    k = _box_factor(1.0 / scale)
    big = image_bgr if k * scale == 1.0 else cv2.resize(image_bgr, None, fx=k * scale, fy=k * scale,
                                                        interpolation=cv2.INTER_LINEAR)
    # The enlargement is round(w k scale) wide, which can miss k * nw by a pixel or two: the box
    # average needs exactly k * nw, so trim or repeat the last column/row (the mapping starts at 0).
    bh, bw = big.shape[:2]
    if (bw, bh) != (k * nw, k * nh):
        big = big[: k * nh, : k * nw]
        big = cv2.copyMakeBorder(big, 0, k * nh - big.shape[0], 0, k * nw - big.shape[1], cv2.BORDER_REPLICATE)
    return cv2.resize(big, (nw, nh), interpolation=cv2.INTER_AREA)
