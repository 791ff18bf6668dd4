"""How far a camera is from the one a model was trained for.

A monocular network learns depth from apparent size at its training focal length: run on a camera
with another focal length (in network-input pixels), every distance it predicts is scaled by the
ratio. ``CameraNormalization`` is the Detector's setting that undoes this by resampling each image
to the training focal length (``preprocess.normalized_transform``); ``camera_mismatch`` says, for a
camera and the mode in use, what is still different from the training camera
(``rtm3d_core.core.training_camera``: recorded by rtm3d-train, KITTI's when a checkpoint has no record),
so the node can warn.
"""
from __future__ import annotations

import enum
from typing import List, Tuple

import numpy as np

from rtm3d_core.core.preprocess import native_transform
from rtm3d_core.core.training_camera import TrainingCamera

__all__ = ["CameraNormalization", "camera_mismatch", "FOCAL_TOLERANCE", "ASPECT_TOLERANCE",
           "PRINCIPAL_POINT_TOLERANCE", "MODES_HELP"]

#: A focal length this far (relative) from the training one scales distances by as much: 2 % is about
#: the demo model's median depth error, so more is worth a warning.
FOCAL_TOLERANCE = 0.02
#: fy / fx: normalisation resamples both axes by the x focal length.
ASPECT_TOLERANCE = 0.01
#: Principal point outside the training range by more than this share of the input size.
PRINCIPAL_POINT_TOLERANCE = 0.05


class CameraNormalization(str, enum.Enum):
    # Resample every image to the training focal length, with the training camera's rows: its
    # principal point on the training row and as many rows above and below it as in training (the
    # width follows the camera). The default: the network sees the layout it was trained on.
    FOCAL = "focal"
    # The same resampling, keeping every row of the image (up to max_input_size): the near field
    # below the training camera's bottom row stays in view, at some accuracy (README, "Other cameras").
    FOCAL_FULL = "focal_full"
    OFF = "off"  # fit the image into the configured input size, as in training

    @classmethod
    def names(cls) -> Tuple[str, ...]:
        return tuple(m.value for m in cls)

    @classmethod
    def parse(cls, value: "str | CameraNormalization") -> "CameraNormalization":
        try:
            return cls(value)
        except ValueError:
            raise ValueError(f"camera_normalization must be one of {', '.join(cls.names())}, got {value!r}") from None

    @property
    def resamples(self) -> bool:
        """Whether images are resampled to the training focal length."""
        return self is not CameraNormalization.OFF


#: One line per mode, for --help texts and the node's parameter description.
MODES_HELP = ("focal (default): resample each image to the training focal length, its principal point on the "
              "training camera's row and its rows cut to the training camera's, so another camera gets the "
              "right distances (the width follows the camera, up to max_input_size); focal_full: the same but "
              "every row kept (the near field stays in view, slightly less accurate); off: fit the image "
              "into the model's input size as in training (distances scale with the focal-length ratio)")


def camera_mismatch(P: np.ndarray, image_size: Tuple[int, int], camera: TrainingCamera,
                    mode: CameraNormalization, input_size: Tuple[int, int], convention: str = "rtm3d") -> List[str]:
    """What about this camera (3x4 P of images of ``image_size``) differs from the training camera by
    more than the tolerances above, given the normalisation mode and the model's input convention
    (ModelConfig.input_convention); [] when nothing does."""
    P = np.asarray(P, dtype=np.float64)
    fx, fy = P[0, 0], P[1, 1]
    problems: List[str] = []
    aspect, trained = (fy / fx if fx else float("inf")), camera.fy / camera.fx
    if abs(aspect / trained - 1.0) > ASPECT_TOLERANCE:
        problems.append(f"pixel aspect fy/fx = {aspect:.3f}, the model was trained at {trained:.3f}: "
                        f"vertical distances are off by {100 * (aspect / trained - 1):+.1f} %")
    if mode.resamples:
        return problems
    P_in = native_transform(image_size, input_size, convention).projection_to_input(P)
    f_in = P_in[0, 0]
    if abs(f_in / camera.fx - 1.0) > FOCAL_TOLERANCE:
        problems.append(f"focal length {f_in:.1f} px at the network input, the model was trained at "
                        f"{camera.fx:.1f} px: distances will be off by about {100 * (camera.fx / f_in - 1):+.0f} % "
                        f"(camera_normalization 'focal' corrects this)")
    pp = P_in[:2, 2] / P_in[2, 2]
    slack = PRINCIPAL_POINT_TOLERANCE * np.asarray(input_size, np.float64)
    (x0, x1), (y0, y1) = camera.cx_range, camera.cy_range
    low, high = np.array([x0, y0]) - slack, np.array([x1, y1]) + slack
    if ((pp < low) | (pp > high)).any():
        problems.append(f"principal point ({pp[0]:.0f}, {pp[1]:.0f}) px at the network input is outside the "
                        f"training range ({x0:.0f}-{x1:.0f}, {y0:.0f}-{y1:.0f}) +- 5 %")
    return problems
