"""The synthetic stereo rig: KITTI's by default (intrinsics and camera offsets of its 2011_09_26
drives), or any pinhole camera described by a :class:`SyntheticCamera`.

KITTI's P2/P3 are ``K [I | t]`` in the rectified camera-0 frame: the colour cameras sit a few
centimetres (P2) and about half a metre (P3) from the reference camera, which is what gives P2 its
non-zero fourth column. Keeping that layout (instead of a plain ``K [I | 0]``) means everything
downstream is exercised with the offset that real calib files carry.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from rtm3d_core.kitti import KittiCalib
# KITTI's rig lives with the KITTI formats (the Detector needs it without the renderer); the
# synthetic rig is that rig, re-exported here under the names the generator has always used.
from rtm3d_core.kitti.rig import (KITTI_CAMERA_HEIGHT, KITTI_IMAGE_SIZE, intrinsics_for_size, kitti_like_calib,  # noqa: F401 -- re-exported
                         rig_calib)

def camera_center(P: np.ndarray) -> np.ndarray:
    """Optical centre of a 3x4 projection in the rectified frame (the point P maps to zero)."""
    P = np.asarray(P, dtype=np.float64)
    return -np.linalg.solve(P[:, :3], P[:, 3])


#: Largest pitch the scenes support: KITTI labels keep boxes upright in the camera frame, an
#: approximation that is only good for a few degrees (see SyntheticCamera).
MAX_PITCH_DEG = 15.0


class CameraError(ValueError):
    """A synthetic camera that cannot be rendered; the message is one line naming the problem."""


@dataclass(frozen=True)
class SyntheticCamera:
    """The left colour camera (P2) of the synthetic rig; the right one (P3) sits at KITTI's offset
    from it (0.53 m to the right, as in KITTI), with the same intrinsics.

    ``fx, fy, cx, cy`` in pixels of a ``width`` x ``height`` image; ``height_above_ground`` in metres
    (each frame jitters it by a few centimetres, as a car's suspension does); ``pitch_deg`` > 0 tilts
    the camera down.

    How pitch enters the labels: the road, kerbs and facades are built level and rotated into the
    pitched camera frame, and each object's bottom-face centre is placed on that tilted ground. KITTI
    labels only carry a rotation about the camera's y axis, so the boxes themselves stay upright in
    the *camera* frame (rotation_y about camera y, as every label file says): they lean by ``pitch``
    relative to the road. The labels are therefore exact for what is rendered; only the contact with
    the road is approximate (a box's front and back bottom edges sit l/2 sin(pitch) above/below the
    road, 9 cm for a car at 3 degrees), which is why the pitch is limited to MAX_PITCH_DEG.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    height_above_ground: float = KITTI_CAMERA_HEIGHT
    pitch_deg: float = 0.0

    def __post_init__(self) -> None:
        w, h = self.width, self.height
        if not (isinstance(w, (int, np.integer)) and isinstance(h, (int, np.integer)) and w >= 1 and h >= 1):
            raise CameraError(f"image size must be positive integers, got {w}x{h}")
        for name in ("fx", "fy", "cx", "cy", "height_above_ground", "pitch_deg"):
            if not math.isfinite(float(getattr(self, name))):
                raise CameraError(f"camera {name} must be finite, got {getattr(self, name)}")
        if self.fx <= 0 or self.fy <= 0:
            raise CameraError(f"focal length must be > 0 pixels, got fx={self.fx:g}, fy={self.fy:g}")
        if not (0.0 <= self.cx <= w - 1 and 0.0 <= self.cy <= h - 1):
            raise CameraError(f"principal point ({self.cx:g}, {self.cy:g}) lies outside the {w}x{h} image "
                              f"(0..{w - 1}, 0..{h - 1})")
        if not 0.0 < self.height_above_ground <= 10.0:
            raise CameraError(f"camera height must be in (0, 10] m, got {self.height_above_ground:g}")
        if abs(self.pitch_deg) > MAX_PITCH_DEG:
            raise CameraError(f"pitch must be within +-{MAX_PITCH_DEG:g} degrees, got {self.pitch_deg:g}")

    @classmethod
    def kitti(cls, image_size: Tuple[int, int] = KITTI_IMAGE_SIZE, cx: Optional[float] = None,
              cy: Optional[float] = None, height_above_ground: float = KITTI_CAMERA_HEIGHT,
              pitch_deg: float = 0.0) -> "SyntheticCamera":
        """KITTI's camera scaled to ``image_size`` (see :func:`intrinsics_for_size`); the default rig."""
        k = intrinsics_for_size(image_size)
        return cls(int(image_size[0]), int(image_size[1]), float(k[0, 0]), float(k[1, 1]),
                   float(k[0, 2]) if cx is None else float(cx), float(k[1, 2]) if cy is None else float(cy),
                   float(height_above_ground), float(pitch_deg))

    @classmethod
    def from_focal(cls, image_size: Tuple[int, int], focal: float, cx: Optional[float] = None,
                   cy: Optional[float] = None, height_above_ground: float = KITTI_CAMERA_HEIGHT,
                   pitch_deg: float = 0.0) -> "SyntheticCamera":
        """A camera with square pixels of focal length ``focal`` (pixels); the principal point
        defaults to the image centre ((w - 1) / 2, (h - 1) / 2)."""
        w, h = int(image_size[0]), int(image_size[1])
        return cls(w, h, float(focal), float(focal), (w - 1) / 2.0 if cx is None else float(cx),
                   (h - 1) / 2.0 if cy is None else float(cy), float(height_above_ground), float(pitch_deg))

    @classmethod
    def from_hfov(cls, image_size: Tuple[int, int], hfov_deg: float, cx: Optional[float] = None,
                  cy: Optional[float] = None, height_above_ground: float = KITTI_CAMERA_HEIGHT,
                  pitch_deg: float = 0.0) -> "SyntheticCamera":
        """A camera whose horizontal field of view over the image width is ``hfov_deg``."""
        if not 1.0 <= hfov_deg <= 170.0:
            raise CameraError(f"horizontal field of view must be in [1, 170] degrees, got {hfov_deg:g}")
        focal = image_size[0] / 2.0 / math.tan(math.radians(hfov_deg) / 2.0)
        return cls.from_focal(image_size, focal, cx, cy, height_above_ground, pitch_deg)

    @property
    def image_size(self) -> Tuple[int, int]:
        return (self.width, self.height)

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / 2.0 / self.fx))

    @property
    def pitch(self) -> float:
        """Pitch in radians (> 0: looking down)."""
        return math.radians(self.pitch_deg)

    def intrinsics(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def calib(self) -> KittiCalib:
        """P0..P3 with KITTI's camera offsets (metres, so the stereo baseline is KITTI's whatever the
        intrinsics), R0_rect and the velodyne/IMU transforms copied from KITTI."""
        return rig_calib(self.intrinsics())

    def level_to_camera(self, points: np.ndarray) -> np.ndarray:
        """Points [..., 3] of the level frame in this camera's frame (see :func:`level_to_camera`)."""
        return level_to_camera(points, self.pitch_deg)

    def describe(self) -> str:
        return (f"{self.width}x{self.height}, fx {self.fx:.1f} fy {self.fy:.1f} px ({self.hfov_deg:.1f} deg hfov), "
                f"principal point ({self.cx:.1f}, {self.cy:.1f}), {self.height_above_ground:.2f} m above the road, "
                f"pitch {self.pitch_deg:g} deg")


def level_to_camera(points: np.ndarray, pitch_deg: float) -> np.ndarray:
    """Points [..., 3] of the level frame (x right, y down towards the road, z forward along it,
    origin at the camera) in a camera pitched down by ``pitch_deg``; the same array at zero pitch."""
    points = np.asarray(points, dtype=np.float64)
    if pitch_deg == 0.0:
        return points
    c, s = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    out = points.copy()
    # The optical axis points along level (0, sin, cos): straight ahead appears above the centre.
    out[..., 1] = c * points[..., 1] - s * points[..., 2]
    out[..., 2] = s * points[..., 1] + c * points[..., 2]
    return out
