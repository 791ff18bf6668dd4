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

from ..kitti import KittiCalib

#: Size of KITTI's images (w, h); the calibration is scaled to any other size.
KITTI_IMAGE_SIZE: Tuple[int, int] = (1242, 375)
_FOCAL = 721.5377
_CX, _CY = 609.5593, 172.854
# Fourth columns of KITTI's P0..P3 (2011_09_26); translations are recovered as t = K^-1 p4.
_P4 = {
    "P0": (0.0, 0.0, 0.0),
    "P1": (-387.5744, 0.0, 0.0),
    "P2": (44.85728, 0.2163791, 0.002745884),
    "P3": (-339.5242, 2.199936, 0.002729905),
}
_R0_RECT = np.array(
    [9.999239e-01, 9.837760e-03, -7.445048e-03, -9.869795e-03, 9.999421e-01, -4.278459e-03,
     7.402527e-03, 4.351614e-03, 9.999631e-01]
).reshape(3, 3)
_TR_VELO_TO_CAM = np.array(
    [7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03, 1.480249e-02, 7.280733e-04,
     -9.998902e-01, -7.631618e-02, 9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01]
).reshape(3, 4)
_TR_IMU_TO_VELO = np.array(
    [9.999976e-01, 7.553071e-04, -2.035826e-03, -8.086759e-01, -7.854027e-04, 9.998898e-01,
     -1.482298e-02, 3.195559e-01, 2.024406e-03, 1.482454e-02, 9.998881e-01, -7.997231e-01]
).reshape(3, 4)


def _kitti_intrinsics() -> np.ndarray:
    return np.array([[_FOCAL, 0.0, _CX], [0.0, _FOCAL, _CY], [0.0, 0.0, 1.0]])


def intrinsics_for_size(image_size: Tuple[int, int]) -> np.ndarray:
    """K for an image of (w, h): focal length and cx scale with the width (same horizontal field of
    view as KITTI); cy keeps its relative position so the horizon stays where KITTI has it."""
    w, h = image_size
    s = w / KITTI_IMAGE_SIZE[0]
    cy = _CY * h / KITTI_IMAGE_SIZE[1]
    return np.array([[_FOCAL * s, 0.0, _CX * s], [0.0, _FOCAL * s, cy], [0.0, 0.0, 1.0]])


def kitti_like_calib(image_size: Tuple[int, int] = KITTI_IMAGE_SIZE) -> KittiCalib:
    """The rig's calibration for ``image_size``; at KITTI's size P0..P3 equal KITTI's own values."""
    return rig_calib(intrinsics_for_size(image_size))


def rig_calib(k: np.ndarray) -> KittiCalib:
    """The rig's P0..P3 = k [I | t] with KITTI's camera offsets t (metres), and KITTI's other matrices."""
    k_ref = _kitti_intrinsics()
    projections = {}
    for key, p4 in _P4.items():
        t = np.linalg.solve(k_ref, np.asarray(p4))  # camera offset in metres, independent of size
        projections[key] = k @ np.hstack([np.eye(3), t[:, None]])
    return KittiCalib(
        **projections, R0_rect=_R0_RECT.copy(), Tr_velo_to_cam=_TR_VELO_TO_CAM.copy(),
        Tr_imu_to_velo=_TR_IMU_TO_VELO.copy(),
    )


def camera_center(P: np.ndarray) -> np.ndarray:
    """Optical centre of a 3x4 projection in the rectified frame (the point P maps to zero)."""
    P = np.asarray(P, dtype=np.float64)
    return -np.linalg.solve(P[:, :3], P[:, 3])


#: KITTI's camera height above the road (metres); every synthetic frame jitters it a little.
KITTI_CAMERA_HEIGHT = 1.65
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
