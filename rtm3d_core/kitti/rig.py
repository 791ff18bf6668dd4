"""KITTI's stereo rig: the intrinsics and camera offsets of its 2011_09_26 drives, scaled to any image size.

KITTI's P2/P3 are ``K [I | t]`` in the rectified camera-0 frame: the colour cameras sit a few
centimetres (P2) and about half a metre (P3) from the reference camera, which is what gives P2 its
non-zero fourth column. The Detector's default training camera and the synthetic generator both use
it; it is here, with the KITTI formats, so that the inference path needs no renderer.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np

from .calib import KittiCalib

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



#: KITTI's camera height above the road (metres); every synthetic frame jitters it a little.
KITTI_CAMERA_HEIGHT = 1.65
