"""``sensor_msgs/CameraInfo`` <-> the 3x4 projection matrix the detector and solver use.

The detector works on the image it is *given*, so the P it needs is the one that maps camera-frame
points into the delivered (binned / ROI-cropped) image, not into the sensor's full resolution. This
follows image_geometry's ``PinholeCameraModel`` ("reduced resolution" model): the ROI offset is
removed from the principal point, then x is divided by ``binning_x`` and y by ``binning_y``
(fx, cx and Tx; fy, cy and Ty). We apply it as a left multiplication ``P' = A P`` with
``A = [[1/bx, 0, -x_off/bx], [0, 1/by, -y_off/by], [0, 0, 1]]``, which equals image_geometry's edit of
the entries for a ROS-style P (third row ``[0 0 1 0]``) and stays exact for KITTI-style Ps whose
third row has a non-zero translation. Like image_geometry it ignores the half-pixel shift of
binned pixel centres.

The images the detector gets are rectified (``image_rect``): P (not K) is the right matrix, and
distortion ``d`` is not used.
"""
from __future__ import annotations

from typing import List, NamedTuple, Optional, Tuple

import numpy as np
from sensor_msgs.msg import CameraInfo, RegionOfInterest
from std_msgs.msg import Header

from .common import copy_header

__all__ = [
    "CameraInfoError",
    "CameraInfoWarning",
    "camera_info_warnings",
    "camera_info_to_projection",
    "camera_info_size",
    "projection_to_camera_info",
]


class CameraInfoError(ValueError):
    """A CameraInfo that does not describe a usable pinhole camera.

    ``kind`` names the class of problem (``"bad_length"``, ``"non_finite"``, ``"uncalibrated"``,
    ``"bad_focal"``, ``"singular"``, ``"empty_image"``; ``"invalid"`` otherwise), so a caller can
    throttle its log per kind: a NaN P and a negative focal are different faults and each gets its
    line, while the values in the message may change from message to message.
    """

    def __init__(self, message: str, kind: str = "invalid") -> None:
        super().__init__(message)
        self.kind = kind


class CameraInfoWarning(NamedTuple):
    """A usable but implausible CameraInfo: ``kind`` for throttling, ``message`` one line."""

    kind: str
    message: str


# Plausibility limits (see camera_info_warnings). Wide on purpose: a warning must mean "this is
# almost certainly a wrong calibration", never "an unusual lens".
PRINCIPAL_POINT_MARGIN = 0.5  # (cx, cy) may lie up to half the image size outside the image
MIN_FOCAL_OVER_SIZE = 0.1  # f < 0.1 * max(w, h): a field of view over ~157 degrees
MAX_FOCAL_OVER_SIZE = 50.0  # f > 50 * max(w, h): a field of view under ~1.1 degrees
MAX_PIXEL_ASPECT = 2.0  # fx / fy beyond [1/2, 2]


def _binning(value: int) -> int:
    # CameraInfo: "binning_x = 0 and 1 are considered the same (no subsampling)".
    return max(1, int(value))


def _raw_projection(msg: CameraInfo) -> np.ndarray:
    p = np.asarray(msg.p, dtype=np.float64).reshape(-1)
    k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
    if p.size != 12 or k.size != 9:
        raise CameraInfoError(f"CameraInfo p/k have {p.size}/{k.size} values, expected 12/9", "bad_length")
    if not (np.isfinite(p).all() and np.isfinite(k).all()):
        raise CameraInfoError("CameraInfo p or k contains NaN or infinity", "non_finite")
    if np.any(p != 0.0):
        return p.reshape(3, 4).copy()
    if np.any(k != 0.0):
        # Uncalibrated-for-rectification drivers publish only K; an unrectified pinhole is [K | 0].
        return np.concatenate([k.reshape(3, 3), np.zeros((3, 1))], axis=1)
    raise CameraInfoError("CameraInfo is uncalibrated: p and k are all zero", "uncalibrated")


def camera_info_to_projection(msg: CameraInfo) -> np.ndarray:
    """The 3x4 float64 P that maps camera-optical-frame points into the *delivered* image.

    Uses ``p``; if ``p`` is all zero, falls back to ``[k | 0]``. Binning and ROI are then applied as
    image_geometry does (see the module docstring), so the result matches images of size
    :func:`camera_info_size`. Raises :class:`CameraInfoError` when both matrices are zero, any entry
    is non-finite, a focal length is not positive, or the left 3x3 block is singular.
    """
    P = _raw_projection(msg)
    bx, by = _binning(msg.binning_x), _binning(msg.binning_y)
    roi = msg.roi
    A = np.array(
        [
            [1.0 / bx, 0.0, -float(roi.x_offset) / bx],
            [0.0, 1.0 / by, -float(roi.y_offset) / by],
            [0.0, 0.0, 1.0],
        ]
    )
    P = A @ P
    if not (P[0, 0] > 0.0 and P[1, 1] > 0.0):
        raise CameraInfoError(f"CameraInfo focal lengths must be positive, got fx={P[0, 0]}, fy={P[1, 1]}",
                              "bad_focal")
    if abs(np.linalg.det(P[:, :3])) < 1e-12 * abs(P[0, 0] * P[1, 1]):
        raise CameraInfoError("CameraInfo projection has a singular left 3x3 block", "singular")
    return P


def optical_frame_offset(P: np.ndarray) -> np.ndarray:
    """[3] metres to add to a point P projects (P = K [I | t]) to have it in the image's own optical frame:
    t = K^-1 p4.

    ROS's CameraInfo P projects points of the *first* camera's frame of a stereo pair: the right camera's
    P has Tx = -fx * baseline, and a box fitted with it is in the left camera's frame, not the one its
    image's header names. Shifting by t puts it there (t = (Tx / fx, Ty / fy, 0) for ROS's P). A monocular
    camera's P has a zero fourth column: t = 0. KITTI's P2 / P3 hold the offset from the rectified
    camera 0 the labels use (P2: 6 cm, P3: -47 cm): KITTI files keep that frame, messages get the image's.
    """
    P = np.asarray(P, dtype=np.float64)
    return np.linalg.solve(P[:, :3], P[:, 3])


def camera_info_size(msg: CameraInfo) -> Tuple[int, int]:
    """(width, height) of the image this CameraInfo describes, after ROI and binning.

    An all-zero ROI means the full ``width x height``; a ROI width/height of 0 means "to the edge".
    Binned sizes are floored, as image_geometry's ``reducedResolution`` does. Raises
    :class:`CameraInfoError` when the size comes out as zero (an unset CameraInfo).
    """
    width, height = int(msg.width), int(msg.height)
    roi = msg.roi
    w = int(roi.width) if roi.width else width - int(roi.x_offset)
    h = int(roi.height) if roi.height else height - int(roi.y_offset)
    w //= _binning(msg.binning_x)
    h //= _binning(msg.binning_y)
    if w <= 0 or h <= 0:
        raise CameraInfoError(
            f"CameraInfo describes an empty image: {width}x{height}, roi offset "
            f"({roi.x_offset}, {roi.y_offset}) size {roi.width}x{roi.height}, "
            f"binning {msg.binning_x}x{msg.binning_y}",
            "empty_image",
        )
    return w, h


def camera_info_warnings(msg: CameraInfo) -> List[CameraInfoWarning]:
    """What is implausible about a CameraInfo that :func:`camera_info_to_projection` accepts.

    Checked on the calibration as published (``p``, or ``[k | 0]``) against the full
    ``width x height`` it is defined for, so ROI and binning, which move the principal point of
    the delivered image legitimately, cannot trigger it:

    * ``principal_point``: (cx, cy) more than half the image size outside the image (cx = 5000 on a
      1242-wide image; a P written for another resolution);
    * ``focal_length``: fx or fy outside [0.1, 50] x max(width, height) pixels (fields of view over
      ~157 or under ~1.1 degrees: a unit mix-up or a typo);
    * ``pixel_aspect``: fx / fy outside [1/2, 2];
    * ``third_row``: the third row of P is not ``[0 0 1 t]`` (a transposed or scaled matrix: the
      detector reads fx, fy, cx, cy from the first two rows).

    Such a CameraInfo is still used (it may be right for an unusual camera); the caller warns.
    Returns [] for an unusable CameraInfo too: that is :func:`camera_info_to_projection`'s error.
    """
    try:
        P = _raw_projection(msg)
    except CameraInfoError:
        return []
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        return []
    # Finite but absurd values (1e300) must give a warning, not a numpy overflow warning.
    with np.errstate(all="ignore"):
        return _implausible(P, width, height)


def _implausible(P: np.ndarray, width: int, height: int) -> List[CameraInfoWarning]:
    fx, fy, cx, cy = P[0, 0], P[1, 1], P[0, 2], P[1, 2]
    found: List[CameraInfoWarning] = []
    m = PRINCIPAL_POINT_MARGIN
    if not (-m * width <= cx <= (1 + m) * width and -m * height <= cy <= (1 + m) * height):
        found.append(CameraInfoWarning(
            "principal_point",
            f"CameraInfo principal point ({cx:g}, {cy:g}) lies far outside its {width}x{height} image: "
            f"is P for another resolution, or are cx/cy swapped?"))
    size = max(width, height)
    if fx > 0 and fy > 0:
        if not all(MIN_FOCAL_OVER_SIZE * size <= f <= MAX_FOCAL_OVER_SIZE * size for f in (fx, fy)):
            found.append(CameraInfoWarning(
                "focal_length",
                f"CameraInfo focal lengths fx={fx:g}, fy={fy:g} are implausible for a {width}x{height} "
                f"image (expected {MIN_FOCAL_OVER_SIZE * size:g}..{MAX_FOCAL_OVER_SIZE * size:g} pixels)"))
        if not 1.0 / MAX_PIXEL_ASPECT <= fx / fy <= MAX_PIXEL_ASPECT:
            found.append(CameraInfoWarning(
                "pixel_aspect", f"CameraInfo fx/fy = {fx / fy:.3g} (fx={fx:g}, fy={fy:g}): pixels that far "
                                "from square suggest a wrong calibration"))
    row = P[2, :3]
    if abs(row[0]) > 1e-9 or abs(row[1]) > 1e-9 or abs(row[2] - 1.0) > 1e-6:
        found.append(CameraInfoWarning(
            "third_row",
            f"CameraInfo P's third row starts [{row[0]:g} {row[1]:g} {row[2]:g}], expected [0 0 1]: "
            f"a transposed or scaled matrix?"))
    return found


def projection_to_camera_info(
    P: np.ndarray,
    width: int,
    height: int,
    header: Optional[Header] = None,
    frame_id: Optional[str] = None,
) -> CameraInfo:
    """A rectified-camera CameraInfo for a known P (e.g. KITTI's P2) to put into bags.

    ``k = P[:3, :3]``, ``p = P``, ``plumb_bob`` with zero distortion, identity ``r``, no binning or
    ROI. ``frame_id`` overrides the header's when given (the header is copied).
    """
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4) or not np.isfinite(P).all():
        raise CameraInfoError(f"projection must be a finite 3x4 matrix, got shape {P.shape}")
    msg = CameraInfo()
    msg.header = copy_header(header, frame_id)
    msg.width, msg.height = int(width), int(height)
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = P[:, :3].reshape(-1).copy()
    msg.r = np.eye(3).reshape(-1)
    msg.p = P.reshape(-1).copy()
    msg.binning_x = 0
    msg.binning_y = 0
    msg.roi = RegionOfInterest()
    return msg
