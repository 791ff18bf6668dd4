"""The tracking frame and the move between it and the current camera frame (ego-motion compensation).

Without ego poses the tracker works in the current camera frame (KITTI rectified: x right, y down,
z forward), so everything it estimates is relative to the moving ego. With ego poses (4x4
world-from-camera transforms) it works in a fixed frame: the camera frame of the first posed frame
since the last reset (the *anchor*). The anchor, not the world frame itself, because the state's
ground plane is the frame's x-z plane and its yaw turns about its y axis: that holds for any level
camera, whatever the world's axes are (a z-up map frame, KITTI odometry's first camera). Absolute
velocities are rotated from the anchor into the world frame for output. Positions and covariances
move with the full rotation; a yaw only with the rotation's turn about y (the pitch and roll between
two frames of a car on a road are small).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class FrameTransform:
    """Tracking frame from current camera frame: p_t = rotation @ p_c + translation, yaw_t = yaw_c + yaw.

    ``world_rotation`` is world from tracking frame (rotates absolute velocities into world axes)."""

    rotation: np.ndarray  # [3, 3]
    translation: np.ndarray  # [3]
    yaw: float  # rad, the rotation's turn about the y axis
    world_rotation: np.ndarray  # [3, 3]


def check_pose(pose: np.ndarray) -> np.ndarray:
    """``pose`` as a float64 [4, 4] rigid transform; ValueError when it is not one."""
    T = np.asarray(pose, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"ego_pose must be a finite 4x4 transform, got shape {T.shape}")
    R = T[:3, :3]
    D = R @ R.T
    D.flat[::4] -= 1.0  # R R^T - I in place: np.eye and a subtraction cost as much as the product
    if np.abs(D).max() > 1e-3 or T[3, 3] != 1.0 or T[3, :3].any():
        raise ValueError("ego_pose's rotation block is not orthonormal (or its last row is not 0 0 0 1)")
    return T


def rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (R^T, -R^T t): exact and cheaper than a general inverse."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def yaw_of(rotation: np.ndarray) -> float:
    """The turn about the y axis of a rotation, measured like rotation_y: the camera's forward axis
    (0, 0, 1) goes to (sin yaw, ., cos yaw) (geometry.rotation_y_matrix)."""
    return float(np.arctan2(rotation[0, 2], rotation[2, 2]))


def tracking_from_camera(anchor: np.ndarray, ego_pose: np.ndarray,
                         anchor_inverse: Optional[np.ndarray] = None) -> FrameTransform:
    """The transform of this frame, given the anchor's pose (world from anchor) and the camera's;
    ``anchor_inverse`` (rigid_inverse(anchor)), when the caller keeps it, saves computing it per frame."""
    T = (rigid_inverse(anchor) if anchor_inverse is None else anchor_inverse) @ ego_pose
    R = T[:3, :3].copy()
    return FrameTransform(rotation=R, translation=T[:3, 3].copy(), yaw=yaw_of(R), world_rotation=anchor[:3, :3].copy())


def congruence(J: np.ndarray, covariance: np.ndarray) -> np.ndarray:
    """J C J^T for a stack of [M, d, d] covariances: two 2D products (a broadcast matmul over the stack
    costs half as much again)."""
    m, d = len(covariance), J.shape[0]
    CJt = (covariance.reshape(-1, d) @ J.T).reshape(m, d, d)
    return (J @ CJt.transpose(1, 0, 2).reshape(d, -1)).reshape(d, m, d).transpose(1, 0, 2)


def pose_jacobian(rotation: np.ndarray) -> np.ndarray:
    """The 4x4 map of (x, y, z, yaw) differentials under a frame change: the position rotates, the yaw
    only shifts by a constant."""
    J = np.eye(4)
    J[:3, :3] = rotation
    return J


def to_tracking(transform: Optional[FrameTransform], position: np.ndarray, yaw: np.ndarray,
                covariance: np.ndarray):
    """Camera-frame positions [M, 3], yaws [M] and (x, y, z, yaw) covariances [M, 4, 4] in the tracking
    frame (unchanged when ``transform`` is None: tracking in the camera frame)."""
    if transform is None:
        return position, yaw, covariance
    J = pose_jacobian(transform.rotation)
    return (position @ transform.rotation.T + transform.translation, yaw + transform.yaw,
            congruence(J, covariance))


def pose_to_camera(transform: Optional[FrameTransform], position: np.ndarray, yaw: np.ndarray):
    """Tracking-frame positions [M, 3] and yaws [M] in the current camera frame (no covariances)."""
    if transform is None:
        return position, yaw
    return (position - transform.translation) @ transform.rotation, yaw - transform.yaw


def to_camera(transform: Optional[FrameTransform], position: np.ndarray, yaw: np.ndarray,
              covariance: np.ndarray):
    """The inverse of :func:`to_tracking`."""
    if transform is None:
        return position, yaw, covariance
    position, yaw = pose_to_camera(transform, position, yaw)
    return position, yaw, congruence(pose_jacobian(transform.rotation.T), covariance)
