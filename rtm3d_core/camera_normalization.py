"""Which camera a model was trained for, and how far another camera is from it.

A monocular network learns depth from apparent size at its training focal length: run on a camera
with another focal length (in network-input pixels), every distance it predicts is scaled by the
ratio. ``CameraNormalization`` is the Detector's setting that undoes this by resampling each image
to the training focal length (``preprocess.normalized_transform``); ``camera_mismatch`` says, for a
camera and the mode in use, what is still different from the training camera, so the node can warn.

The training camera is read from the checkpoint (``extra["training_camera"]``, written by
rtm3d-train); checkpoints without one were trained on KITTI's (or our KITTI-like synthetic) camera:
f = 721.5377 px at 1242x375, principal point (609.6, 172.9), fitted into the network input.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, List, Mapping, Optional, Tuple

import numpy as np

from .preprocess import fit_transform

__all__ = ["CameraNormalization", "TrainingCameraView", "training_camera_view", "camera_mismatch",
           "FOCAL_TOLERANCE", "ASPECT_TOLERANCE", "PRINCIPAL_POINT_TOLERANCE"]

KITTI_FOCAL = 721.5377
KITTI_IMAGE_SIZE = (1242, 375)
KITTI_PRINCIPAL_POINT = (609.5593, 172.854)

#: A focal length this far (relative) from the training one scales distances by as much: 2 % is about
#: the demo model's median depth error, so more is worth a warning.
FOCAL_TOLERANCE = 0.02
#: fy / fx: normalisation resamples both axes by the x focal length.
ASPECT_TOLERANCE = 0.01
#: Principal point outside the training range by more than this share of the input size.
PRINCIPAL_POINT_TOLERANCE = 0.05


class CameraNormalization(str, enum.Enum):
    FOCAL = "focal"  # resample every image to the training focal length (default)
    OFF = "off"  # fit the image into the configured input size, as in training

    @classmethod
    def parse(cls, value: "str | CameraNormalization") -> "CameraNormalization":
        try:
            return cls(value)
        except ValueError:
            raise ValueError(f"camera_normalization must be 'focal' or 'off', got {value!r}") from None


@dataclass(frozen=True)
class TrainingCameraView:
    """The training camera as the Detector needs it, in network-input pixels."""

    focal: float  # fx of the network input
    aspect: float  # fy / fx
    principal_min: Tuple[float, float]  # (cx, cy) range over the training images, network-input pixels
    principal_max: Tuple[float, float]
    assumed: bool  # True: the checkpoint has no record; KITTI's camera is assumed

    def describe(self) -> str:
        source = "assumed KITTI" if self.assumed else "recorded"
        return f"training camera ({source}): f = {self.focal:.1f} px at the network input"


def training_camera_view(extra: Optional[Mapping[str, Any]], input_size: Tuple[int, int]) -> TrainingCameraView:
    """The training camera from a checkpoint's ``extra`` (see the module docstring for the default)."""
    record = (extra or {}).get("training_camera") if isinstance(extra, Mapping) else None
    if isinstance(record, Mapping):
        try:
            fx, fy = float(record["fx"]), float(record["fy"])
            pmin = tuple(float(v) for v in record.get("principal_min", record.get("cx_cy_min")))
            pmax = tuple(float(v) for v in record.get("principal_max", record.get("cx_cy_max")))
            if fx > 0 and fy > 0 and len(pmin) == 2 and len(pmax) == 2:
                return TrainingCameraView(fx, fy / fx, pmin, pmax, assumed=False)  # type: ignore[arg-type]
        except (KeyError, TypeError, ValueError):
            pass
    t = fit_transform(KITTI_IMAGE_SIZE, input_size)
    pp = tuple(t.scale * (c + 0.5) - 0.5 for c in KITTI_PRINCIPAL_POINT)
    return TrainingCameraView(KITTI_FOCAL * t.scale, 1.0, pp, pp, assumed=True)  # type: ignore[arg-type]


def camera_mismatch(P: np.ndarray, image_size: Tuple[int, int], camera: TrainingCameraView,
                    mode: CameraNormalization, input_size: Tuple[int, int]) -> List[str]:
    """What about this camera (3x4 P of images of ``image_size``) differs from the training camera by
    more than the tolerances above, given the normalisation mode; [] when nothing does."""
    P = np.asarray(P, dtype=np.float64)
    fx, fy, cx, cy = P[0, 0], P[1, 1], P[0, 2], P[1, 2]
    problems: List[str] = []
    aspect = fy / fx if fx else float("inf")
    if abs(aspect / camera.aspect - 1.0) > ASPECT_TOLERANCE:
        problems.append(f"pixel aspect fy/fx = {aspect:.3f}, the model was trained at {camera.aspect:.3f}: "
                        f"vertical distances are off by {100 * (aspect / camera.aspect - 1):+.1f} %")
    if mode is CameraNormalization.FOCAL:
        return problems
    t = fit_transform(image_size, input_size)
    f_in = fx * t.scale
    if abs(f_in / camera.focal - 1.0) > FOCAL_TOLERANCE:
        problems.append(f"focal length {f_in:.1f} px at the network input, the model was trained at "
                        f"{camera.focal:.1f} px: distances will be off by about {100 * (camera.focal / f_in - 1):+.0f} % "
                        f"(camera_normalization 'focal' corrects this)")
    pp = np.array([t.scale * (cx + 0.5) - 0.5, t.scale * (cy + 0.5) - 0.5])
    slack = PRINCIPAL_POINT_TOLERANCE * np.asarray(input_size, np.float64)
    low, high = np.asarray(camera.principal_min) - slack, np.asarray(camera.principal_max) + slack
    if ((pp < low) | (pp > high)).any():
        problems.append(f"principal point ({pp[0]:.0f}, {pp[1]:.0f}) px at the network input is outside the "
                        f"training range ({camera.principal_min[0]:.0f}-{camera.principal_max[0]:.0f}, "
                        f"{camera.principal_min[1]:.0f}-{camera.principal_max[1]:.0f}) +- 5 %")
    return problems
