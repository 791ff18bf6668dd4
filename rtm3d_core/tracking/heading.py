"""The heading ambiguity of monocular boxes: a box's yaw is often measured off by pi (its front and
back look alike), which a filter would read as the object spinning around.

Two rules. (1) A measurement more than pi/2 away from the track's yaw is turned by pi before the
update, so the track keeps its own heading. (2) That makes a track born with a flipped heading keep
it forever; where the velocity is absolute (ego poses given), a vehicle moving clearly against its
heading is turned around instead (it drives forwards).
"""
from __future__ import annotations

import numpy as np

from rtm3d_core.core.geometry import wrap_angle


def nearest_heading(measured_yaw: np.ndarray, track_yaw: np.ndarray) -> np.ndarray:
    """``measured_yaw`` or ``measured_yaw + pi``, whichever is within pi/2 of ``track_yaw``, wrapped."""
    flip = np.cos(measured_yaw - track_yaw) < 0.0  # more than pi/2 apart, whatever their wrapping
    return wrap_angle(measured_yaw + np.pi * flip)


def against_motion(yaw: np.ndarray, velocity: np.ndarray, velocity_cov: np.ndarray, min_speed: float) -> np.ndarray:
    """[N] whether each track moves at least ``min_speed``, surely (speed above 3 sigma along its
    direction), and against its heading.

    ``velocity`` [N, 2] (vx, vz), ``velocity_cov`` [N, 2, 2]. A box with rotation_y = yaw has its
    length axis along (cos yaw, -sin yaw) in (x, z) (rtm3d_core.core.geometry.rotation_y_matrix)."""
    speed = np.hypot(velocity[:, 0], velocity[:, 1])
    fast = speed >= min_speed
    if not fast.any():  # the common case of a slow scene: nothing can be turned
        return fast
    u = velocity / np.maximum(speed, 1e-9)[:, None]
    ux, uz = u[:, 0], u[:, 1]  # u^T C u written out: einsum's set-up costs more than the 2x2 products
    var_along = (ux * ux * velocity_cov[:, 0, 0] + uz * uz * velocity_cov[:, 1, 1]
                 + ux * uz * (velocity_cov[:, 0, 1] + velocity_cov[:, 1, 0]))
    forward = velocity[:, 0] * np.cos(yaw) - velocity[:, 1] * np.sin(yaw)
    return fast & (speed > 3.0 * np.sqrt(np.maximum(var_along, 0.0))) & (forward < 0.0)
