"""Exposure normalisation: a frame whose brightness or contrast lies outside what the network was
trained on is mapped back to the training images' typical brightness and contrast before it runs.

Not in the paper. Real cameras change exposure all the time (a tunnel, low sun, an auto-exposure
that lags) and fog lowers contrast; a network trained on well-exposed frames loses most objects on a
frame at half exposure (issue 22: Car loose AP_BEV of the demo model 73.0 clean, 15 at brightness x0.5).
Such changes are close to a global affine map of the pixel values, so the inverse map restores the
frame: ``(image - m) * (s_ref / s) + m_ref`` with (m, s) the frame's luma mean and standard deviation
and (m_ref, s_ref) the training images' medians. Only frames darker (mean below the training images'
1st percentile) or flatter (spread below their 1st percentile) than training, or brighter than their
99th percentile with less than their median spread (a veil: fog), each with a 5 % margin, are
mapped; every other frame is left exactly as it is, so normal frames give the same boxes as without
it. The gain is capped at :data:`MAX_GAIN`; frames with nothing to see are the image-quality
monitor's (rtm3d_core.inference.image_quality), which runs before this.

The reference statistics are measured on the training images (``measure_reference``) and stored in
the checkpoint (``extra["image_statistics"]``: rtm3d-train records them; ``rtm3d-checkpoint
set-image-stats`` adds them to an older file). Without them nothing is changed.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Dict, Iterable, Optional, Tuple

import cv2
import numpy as np

EXTRA_KEY = "image_statistics"
MAX_GAIN = 4.0
MARGIN = 0.05  # the gate is the training range widened by this share of its median


@dataclass(frozen=True)
class ExposureReference:
    """Luma statistics of the training images (0-255): medians and the range a normal frame keeps."""

    mean: float
    std: float
    mean_low: float
    mean_high: float
    std_low: float
    frames: int = 0

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_extra(cls, extra: Dict[str, Any]) -> Optional["ExposureReference"]:
        raw = extra.get(EXTRA_KEY)
        return cls(**raw) if isinstance(raw, dict) else None

    def describe(self) -> str:
        return (f"exposure normalisation of frames darker than luma mean {self.mean_low:.0f} or flatter than "
                f"spread {self.std_low:.0f} (to {self.mean:.0f} / {self.std:.0f}; {self.frames} training frames)")


def luma_statistics(image_bgr: np.ndarray) -> Tuple[float, float]:
    """(mean, standard deviation) of the image's luma, from every 4th pixel of every 4th row (~0.1 ms)."""
    small = np.ascontiguousarray(image_bgr[::4, ::4])
    luma = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY) if small.ndim == 3 else small
    mean, std = cv2.meanStdDev(luma)
    return float(mean[0, 0]), float(std[0, 0])


def measure_reference(images: Iterable[np.ndarray]) -> ExposureReference:
    """The reference of a set of training images (BGR uint8)."""
    stats = np.array([luma_statistics(image) for image in images], np.float64)
    if len(stats) == 0:
        raise ValueError("no images to measure the exposure reference on")
    means, stds = stats[:, 0], stats[:, 1]
    return ExposureReference(float(np.median(means)), float(np.median(stds)), float(np.percentile(means, 1)),
                             float(np.percentile(means, 99)), float(np.percentile(stds, 1)), len(stats))


def normalize_exposure(image_bgr: np.ndarray, reference: Optional[ExposureReference]) -> Tuple[np.ndarray, float]:
    """(the image, as is or mapped to the reference, the gain applied: 1.0 when unchanged)."""
    if reference is None:
        return image_bgr, 1.0
    mean, std = luma_statistics(image_bgr)
    slack_mean, slack_std = MARGIN * reference.mean, MARGIN * reference.std
    # Darker or flatter than training: mapped. Brighter: only when also less contrasted than the typical
    # training frame (fog, haze: a veil over the scene). A bright frame with its full contrast is as
    # often a view with more sky in it (a principal point low in the image) as a longer exposure, and
    # mapping those down cost boxes (benchmarks/corruptions.py: brightness x1.5 96 % of clean unmapped,
    # 89 % mapped; benchmarks/principal_point.py, row 300: 45.6 unmapped, 40.3 mapped).
    dark_or_flat = mean < reference.mean_low - slack_mean or std < reference.std_low - slack_std
    veiled = mean > reference.mean_high + slack_mean and std < reference.std
    if not (dark_or_flat or veiled) or std <= 0:
        return image_bgr, 1.0
    gain = min(reference.std / std, MAX_GAIN)
    # One pass of OpenCV: out = image * gain + (m_ref - m * gain), rounded and saturated to 0..255.
    mapped = cv2.addWeighted(image_bgr, gain, image_bgr, 0.0, reference.mean - mean * gain)
    return mapped, gain
