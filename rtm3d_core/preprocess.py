"""Fitting a camera image of any size into the network input, with P kept consistent.

KITTI's own images differ in size (1224x370, 1238x374, 1242x375, ...) and other cameras differ more.
The paper pads KITTI images to 1280x384; we pad on the right and bottom, and first shrink an image
that does not fit (never enlarge: the network learned KITTI's pixel scale). Padding uses the
ImageNet mean colour, which normalises to 0. Training and inference share this one function.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

import cv2
import numpy as np

from .encoding import IMAGE_MEAN


@dataclass(frozen=True)
class InputTransform:
    """Original image -> network input: u_in = scale * (u + 0.5) - 0.5 (cv2.resize's pixel-centre
    convention), then padding on the right and bottom up to the input size."""

    scale: float
    original_size: Tuple[int, int]  # (w, h) of the caller's image
    input_size: Tuple[int, int]  # (W, H) of the network input

    def matrix(self) -> np.ndarray:
        s = self.scale
        return np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0.0, 0.0, 1.0]])

    def projection_to_input(self, P: np.ndarray) -> np.ndarray:
        return self.matrix() @ np.asarray(P, dtype=np.float64)

    def input_to_original(self, uv: np.ndarray) -> np.ndarray:
        return (np.asarray(uv, dtype=np.float64) + 0.5) / self.scale - 0.5


PAD_RGB = tuple(int(round(255 * m)) for m in IMAGE_MEAN)
PAD_BGR = PAD_RGB[::-1]


def fit_transform(image_size: Tuple[int, int], input_size: Tuple[int, int]) -> InputTransform:
    """The transform that fits an image of ``image_size`` (w, h) into ``input_size`` (W, H)."""
    w, h = image_size
    if w <= 0 or h <= 0:
        raise ValueError(f"image size must be positive, got {w}x{h}")
    scale = min(1.0, input_size[0] / w, input_size[1] / h)
    return InputTransform(scale=scale, original_size=(int(w), int(h)), input_size=tuple(input_size))


def fit_to_input(image_bgr: np.ndarray, input_size: Tuple[int, int]) -> Tuple[np.ndarray, InputTransform]:
    """(input image uint8 [H, W, 3] BGR, transform): shrunk if needed, padded right/bottom."""
    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
        raise ValueError(f"expected a uint8 HxWx3 BGR image, got {image_bgr.dtype} {image_bgr.shape}")
    h, w = image_bgr.shape[:2]
    t = fit_transform((w, h), input_size)
    if t.scale != 1.0:
        nw, nh = min(input_size[0], round(w * t.scale)), min(input_size[1], round(h * t.scale))
        image_bgr = cv2.resize(image_bgr, (nw, nh), interpolation=cv2.INTER_AREA)
    out = np.empty((input_size[1], input_size[0], 3), np.uint8)
    out[:] = PAD_BGR
    out[: image_bgr.shape[0], : image_bgr.shape[1]] = image_bgr
    return out, t
