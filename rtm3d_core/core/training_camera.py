"""The camera a model was trained for, as its checkpoint records it.

A monocular network learns depth from apparent size at the training focal length, and the ground
plane from the training camera's height: both are properties of the training data that inference on
another camera needs to know. ``rtm3d-train`` measures them from the training split
(rtm3d_core.training.dataset_camera) and stores them in the checkpoint's ``extra["training_camera"]``
(``rtm3d-checkpoint set-camera`` stamps an existing checkpoint). All pixel values are in
*network-input* pixels: each frame's P2 is mapped by the same
:func:`~rtm3d_core.core.preprocess.fit_transform` that preprocessing applies (shrink to fit, pad
right/bottom), so they compare directly with a camera seen through the same transform.

Checkpoints written before the record existed are read as KITTI's camera (fx = fy = 721.5377 and
KITTI's principal point on a 1242x375 image, fitted to the checkpoint's input size; 1.65 m above the
road) with ``assumed = True``.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping, Optional, Sequence, Tuple

from rtm3d_core.core.preprocess import fit_transform
from rtm3d_core.kitti.rig import KITTI_CAMERA_HEIGHT, KITTI_IMAGE_SIZE, kitti_like_calib

#: Key of the record in a checkpoint's ``extra``.
EXTRA_KEY = "training_camera"


class TrainingCameraError(ValueError):
    """A training-camera record or data set that cannot be used; one line naming the problem."""


@dataclass(frozen=True)
class TrainingCamera:
    """Intrinsics (network-input pixels) and height above the road of the training camera(s)."""

    input_size: Tuple[int, int]  # (W, H) of the network input
    fx: float  # median over the training frames
    fy: float
    cx_range: Tuple[float, float]  # (min, max) over the training frames
    cy_range: Tuple[float, float]
    camera_height: float  # metres: median bottom-face y of the labelled objects (camera frame)
    frames: int = 0  # frames it was measured on (0 when assumed)
    source: str = ""  # where it was measured, or why it is assumed
    assumed: bool = False  # True: not recorded in the checkpoint, KITTI's camera assumed

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, *self.cx_range, *self.cy_range, self.camera_height)
        if not all(math.isfinite(float(v)) for v in values):
            raise TrainingCameraError(f"training camera has non-finite values: {values}")
        if self.fx <= 0 or self.fy <= 0:
            raise TrainingCameraError(f"training camera focal lengths must be > 0, got fx={self.fx}, fy={self.fy}")

    def to_dict(self) -> dict:
        """Plain python types only (what torch.load(weights_only=True) reads back)."""
        out = asdict(self)
        out["input_size"] = [int(v) for v in self.input_size]
        out["cx_range"], out["cy_range"] = list(self.cx_range), list(self.cy_range)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainingCamera":
        try:
            return cls(input_size=(int(data["input_size"][0]), int(data["input_size"][1])),
                       fx=float(data["fx"]), fy=float(data["fy"]),
                       cx_range=(float(data["cx_range"][0]), float(data["cx_range"][1])),
                       cy_range=(float(data["cy_range"][0]), float(data["cy_range"][1])),
                       camera_height=float(data["camera_height"]), frames=int(data.get("frames", 0)),
                       source=str(data.get("source", "")), assumed=bool(data.get("assumed", False)))
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise TrainingCameraError(f"malformed training camera record: {type(exc).__name__}: {exc}") from None

    def describe(self) -> str:
        """One line for ``checkpoint info`` and logs."""
        cx, cy = self.cx_range
        def rng(lo: float, hi: float) -> str:
            return f"{lo:.1f}" if abs(hi - lo) < 0.05 else f"{lo:.1f}..{hi:.1f}"
        what = (f"assumed KITTI's: {self.source}" if self.assumed else
                f"measured on {self.frames} frames of {self.source}" if self.frames else self.source)
        return (f"training camera ({what}): fx {self.fx:.2f} fy {self.fy:.2f} px at input "
                f"{self.input_size[0]}x{self.input_size[1]}, cx {rng(*self.cx_range)} cy {rng(*self.cy_range)} px, "
                f"{self.camera_height:.2f} m above the road")


def kitti_training_camera(input_size: Sequence[int], reason: str = "not recorded in the checkpoint") -> TrainingCamera:
    """KITTI's camera (2011_09_26 P2 on a 1242x375 image) fitted to ``input_size`` as preprocessing
    fits it, 1.65 m above the road; ``assumed = True``."""
    size = (int(input_size[0]), int(input_size[1]))
    # The synthetic rig's P2 at KITTI's size is KITTI's own (2011_09_26).
    P = fit_transform(KITTI_IMAGE_SIZE, size).projection_to_input(kitti_like_calib(KITTI_IMAGE_SIZE).P2)
    return TrainingCamera(size, float(P[0, 0]), float(P[1, 1]), (float(P[0, 2]),) * 2, (float(P[1, 2]),) * 2,
                          KITTI_CAMERA_HEIGHT, 0, reason, assumed=True)


def training_camera(source: Mapping[str, Any], input_size: Optional[Sequence[int]] = None) -> TrainingCamera:
    """The training camera of a checkpoint: ``source`` is the raw checkpoint dict (read_checkpoint)
    or its ``extra`` (load_checkpoint's 4th value, then pass ``input_size``, the config's
    model.input_size). Without a record: KITTI's, assumed (see :func:`kitti_training_camera`)."""
    extra = source.get("extra") if "state_dict" in source else source
    record = (extra or {}).get(EXTRA_KEY)
    if record is not None:
        return TrainingCamera.from_dict(record)
    if input_size is None:
        model = (source.get("config") or {}).get("model") or {}
        input_size = model.get("input_size")
    if input_size is None:
        raise TrainingCameraError("no training camera record and no input size to assume KITTI's camera at")
    return kitti_training_camera(input_size)
