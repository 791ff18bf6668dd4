"""``nav_msgs/Odometry`` <-> the 4x4 pose it carries, with its stamp and frames.

An Odometry message's ``pose`` is the pose of ``child_frame_id`` (the moving body, e.g. base_link) in
``header.frame_id`` (the fixed frame, e.g. odom): the transform world_from_child, p_world = T p_child
(REP 105). The pose's covariance and the twist are not needed to compensate the ego's motion and are
not read; :func:`pose_to_odometry` writes them (the twist in the child frame, REP 105) for bags of drives.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .common import stamp_to_seconds

__all__ = ["OdometryError", "OdometryPose", "odometry_to_pose", "pose_to_odometry", "quaternion_to_matrix"]


class OdometryError(ValueError):
    """An Odometry message whose pose cannot be used (non-finite values, a zero quaternion)."""


@dataclass(frozen=True)
class OdometryPose:
    """One odometry message's pose: ``world_from_child`` [4, 4] at ``stamp_s`` (seconds of header.stamp)."""

    stamp_s: float
    world_from_child: np.ndarray
    frame_id: str  # the fixed frame (header.frame_id)
    child_frame_id: str  # the moving frame the pose is of


def quaternion_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The 3x3 rotation of a quaternion (normalised first); OdometryError for a zero or non-finite one."""
    q = np.array([x, y, z, w], dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not math.isfinite(norm) or norm < 1e-6:
        raise OdometryError(f"orientation quaternion ({x}, {y}, {z}, {w}) is zero or not finite")
    x, y, z, w = q / norm
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ])


def odometry_to_pose(msg) -> OdometryPose:
    """The pose of ``msg`` (a nav_msgs/Odometry) as a 4x4 world_from_child; OdometryError if unusable."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(q.x, q.y, q.z, q.w)
    T[:3, 3] = (p.x, p.y, p.z)
    if not np.isfinite(T).all():
        raise OdometryError(f"position ({p.x}, {p.y}, {p.z}) is not finite")
    return OdometryPose(stamp_to_seconds(msg.header.stamp), T, str(msg.header.frame_id), str(msg.child_frame_id))


def pose_to_odometry(pose: np.ndarray, linear: np.ndarray, angular: np.ndarray, header, child_frame_id: str):
    """A nav_msgs/Odometry: ``pose`` (4x4 world_from_child, child in header.frame_id) and the twist
    (``linear`` m/s, ``angular`` rad/s) in the child frame; covariances left zero."""
    from nav_msgs.msg import Odometry
    from scipy.spatial.transform import Rotation

    msg = Odometry()
    msg.header = header
    msg.child_frame_id = child_frame_id
    position = msg.pose.pose.position
    position.x, position.y, position.z = (float(v) for v in pose[:3, 3])
    orientation = msg.pose.pose.orientation
    orientation.x, orientation.y, orientation.z, orientation.w = (float(v) for v in
                                                                  Rotation.from_matrix(pose[:3, :3]).as_quat())
    twist = msg.twist.twist
    twist.linear.x, twist.linear.y, twist.linear.z = (float(v) for v in linear)
    twist.angular.x, twist.angular.y, twist.angular.z = (float(v) for v in angular)
    return msg
