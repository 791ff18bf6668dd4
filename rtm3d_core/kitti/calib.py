"""KITTI object ``calib`` files: ``KEY: v1 v2 ...`` lines with the camera/LiDAR matrices.

Only the seven keys of the object benchmark are given names; any further keys
(some converted datasets add them) are kept in :attr:`KittiCalib.extra` rather
than rejected, and the raw-dataset spellings ``R_rect``, ``Tr_velo_cam`` and
``Tr_imu_velo`` are accepted as aliases so one reader serves both layouts.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from .errors import KittiFormatError, PathLike, read_text_file

#: Canonical key -> matrix shape.
CALIB_SHAPES: Dict[str, Tuple[int, int]] = {
    "P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4),
    "R0_rect": (3, 3), "Tr_velo_to_cam": (3, 4), "Tr_imu_to_velo": (3, 4),
}
#: Alternative spellings (raw KITTI / older tools) -> canonical key.
CALIB_ALIASES: Dict[str, str] = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam", "Tr_imu_velo": "Tr_imu_to_velo"}
#: Keys that may be absent (some exports omit the IMU); the rest are required.
OPTIONAL_KEYS = frozenset({"Tr_imu_to_velo"})


@dataclass(frozen=True, eq=False)
class KittiCalib:
    """Calibration of one frame. ``P2`` projects rectified camera-0 coordinates into image_2."""

    P0: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    P3: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray
    Tr_imu_to_velo: Optional[np.ndarray] = None
    extra: Dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key, shape in CALIB_SHAPES.items():
            value = getattr(self, key)
            if value is None:
                if key in OPTIONAL_KEYS:
                    continue
                raise ValueError(f"KittiCalib.{key} is required")
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"KittiCalib.{key} has shape {arr.shape}, expected {shape}")
            object.__setattr__(self, key, arr)


def read_calib(path: PathLike) -> KittiCalib:
    """Read a calib file; raise :class:`KittiFormatError` naming file, line and key if bad
    (wrong count, not a number, NaN or infinite in one of the named matrices)."""
    path = Path(path)
    text = read_text_file(path, "calib")
    found: Dict[str, np.ndarray] = {}
    extra: Dict[str, np.ndarray] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or not key:
            raise KittiFormatError(path, "expected 'KEY: values...'", lineno)
        try:
            values = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            raise KittiFormatError(path, f"{key}: values are not all numbers", lineno) from None
        canonical = CALIB_ALIASES.get(key, key)
        if canonical in CALIB_SHAPES:
            shape = CALIB_SHAPES[canonical]
            if values.size != shape[0] * shape[1]:
                raise KittiFormatError(
                    path, f"{key}: expected {shape[0] * shape[1]} values, got {values.size}", lineno)
            # float() accepts "nan" and "inf"; a camera matrix holding one would only fail far
            # downstream (projection, CameraInfo) with a message about something else.
            bad = np.flatnonzero(~np.isfinite(values))
            if bad.size:
                raise KittiFormatError(
                    path, f"{key}: value {bad[0] + 1} of {values.size} is not finite ({values[bad[0]]})", lineno)
            if canonical in found:
                raise KittiFormatError(path, f"{key}: given twice", lineno)
            found[canonical] = values.reshape(shape)
        else:
            extra[key] = values
    missing = [k for k in CALIB_SHAPES if k not in found and k not in OPTIONAL_KEYS]
    if missing:
        raise KittiFormatError(path, f"missing key(s): {', '.join(missing)}")
    return KittiCalib(**found, extra=extra)


def write_calib(path: PathLike, calib: KittiCalib) -> None:
    """Write in KITTI's own layout (``%.12e`` values, canonical key names, extras last)."""
    lines: List[str] = []
    for key in CALIB_SHAPES:
        value = getattr(calib, key)
        if value is None:
            continue
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(value).reshape(-1)))
    for key, value in calib.extra.items():
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(value).reshape(-1)))
    Path(path).write_text("\n".join(lines) + "\n")
