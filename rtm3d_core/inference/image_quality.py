"""Is there an image to detect in? Exposure and contrast of a frame, checked before the network runs.

A covered lens, a black frame from a failing driver, a tunnel exit or night gives a monocular network
nothing to see, and an untrained-for input gives it phantoms: the demo model found confident cars 3 m
ahead in black frames (issue 22). :func:`assess` measures, on a 160-pixel-wide grey thumbnail (about
0.1 ms), the mean brightness, the contrast (standard deviation) and the share of near-black pixels,
and names the first problem:

* **too dark**: mean brightness below ``dark_mean`` (of 255);
* **over-exposed**: mean above ``bright_mean`` (sun into the lens, a saturated sensor);
* **low contrast**: standard deviation below ``min_contrast`` (a uniform frame of any brightness,
  dense fog, a frame of one colour);
* **covered**: more than ``covered_share`` of the thumbnail near-black (< ``black_level``): a hand, a
  cap or dirt over part of the lens, a failing sensor half; the black part is where phantoms came from.

The thresholds were chosen from measurements (``benchmarks/image_quality.py``): on 2000 unseen synthetic
street frames and the three real KITTI frames none fires (their smallest mean is far above, their
smallest contrast too); every frame darkened to 10 % brightness or less, every uniform frame and every
black frame fires. Half exposure (x 0.5) is a valid frame and must not fire: the network has to cope.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

__all__ = ["ImageQuality", "QualityThresholds", "assess"]

THUMBNAIL_WIDTH = 160


@dataclass(frozen=True)
class QualityThresholds:
    """Grey levels of 0..255 (see the module docstring for each rule and how they were chosen)."""

    dark_mean: float = 20.0
    min_contrast: float = 6.0
    bright_mean: float = 245.0
    black_level: float = 12.0
    covered_share: float = 0.35


@dataclass(frozen=True)
class ImageQuality:
    mean: float  # grey level 0..255
    contrast: float  # standard deviation of the grey levels
    black_share: float  # share of thumbnail pixels below the black level
    problem: str  # "" (fine), "too dark", "low contrast", "over-exposed", "covered"
    message: str  # one line for logs and /diagnostics ("" when fine)

    @property
    def ok(self) -> bool:
        return not self.problem


def assess(image_bgr: np.ndarray, thresholds: Optional[QualityThresholds] = None) -> ImageQuality:
    """The exposure statistics of a BGR (or grey) uint8 image and its first problem."""
    t = thresholds or QualityThresholds()
    image = np.asarray(image_bgr)
    h, w = image.shape[:2]
    if w > THUMBNAIL_WIDTH:
        size = (THUMBNAIL_WIDTH, max(1, round(h * THUMBNAIL_WIDTH / w)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    grey = grey.astype(np.float32)
    mean, contrast = float(grey.mean()), float(grey.std())
    black_share = float((grey < t.black_level).mean())
    if mean < t.dark_mean:
        problem, why = "too dark", f"mean brightness {100 * mean / 255:.1f} % (< {100 * t.dark_mean / 255:.1f} %)"
    elif mean > t.bright_mean:
        problem, why = "over-exposed", f"mean brightness {100 * mean / 255:.1f} % (> {100 * t.bright_mean / 255:.1f} %)"
    elif contrast < t.min_contrast:
        problem, why = "low contrast", f"contrast {contrast:.1f} grey levels (< {t.min_contrast:g})"
    elif black_share > t.covered_share:
        problem, why = "covered", f"{100 * black_share:.0f} % of the image black (> {100 * t.covered_share:.0f} %)"
    else:
        return ImageQuality(mean, contrast, black_share, "", "")
    return ImageQuality(mean, contrast, black_share, problem, f"image {problem}: {why}")
