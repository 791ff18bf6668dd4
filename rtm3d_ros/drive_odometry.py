"""A drive's ego poses (``training/poses/SSSS.txt``) as ``nav_msgs/Odometry`` for rtm3d-make-bag.

The message itself is msg_adapters.pose_to_odometry's.

The poses file (rtm3d_core.synth.sequences) holds per frame the 3x4 world_from_camera of the rectified
camera-0 frame (the labels' frame), world = that frame at frame 0. The images of the bag are image_02's,
whose optical frame sits ``t = K^-1 p4`` (msg_adapters.optical_frame_offset of P2, ~6 cm) from camera 0,
and the node's boxes are in that optical frame. So the odometry is the optical frame's own pose, with
``odom`` = the optical frame at frame 0: pose' = C^-1 pose C with C = [I | -t] (camera0_from_optical):
the rotation is the file's, the translation the file's plus (I - R) t. A consumer then uses the
message as world_from_camera for boxes in the image's frame and composes nothing.

Twist, as nav_msgs/Odometry and REP 105 define it: in ``child_frame_id`` (the moving optical frame),
from finite differences of the poses at the messages' stamps -- central differences inside the drive,
one-sided at its ends, zero for a single frame: linear = R_k^T (p_{k+1} - p_{k-1}) / (t_{k+1} - t_{k-1}),
angular = the rotation vectors of R_{k-1}^T R_k and R_k^T R_{k+1} (the same in frame k as in their
own: a rotation leaves its axis alone) over the same time. Driving forward is +z (optical frame).

Covariances are left zero: the poses are the simulator's ground truth, not an estimate.
"""
from __future__ import annotations

from pathlib import Path
from typing import Tuple, Union

import numpy as np
from scipy.spatial.transform import Rotation

from rtm3d_core.kitti import KittiFormatError

__all__ = ["ODOM_FRAME_ID", "body_twists", "optical_frame_poses", "read_poses"]

#: header.frame_id of the odometry: the fixed frame (REP 105's name for a drifting continuous one).
ODOM_FRAME_ID = "odom"


def read_poses(path: Union[str, Path]) -> np.ndarray:
    """[N, 4, 4] world_from_camera per line of a KITTI-odometry style poses file (12 numbers a line);
    KittiFormatError naming the file and line for a bad one."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise KittiFormatError(path, f"cannot read poses file: {err.strerror or err}") from None
    poses = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values = np.array([float(v) for v in line.split()], dtype=np.float64)
        except ValueError:
            raise KittiFormatError(path, "pose line: values are not all numbers", lineno) from None
        if values.size != 12 or not np.isfinite(values).all():
            raise KittiFormatError(path, f"pose line: expected 12 finite values, got {values.size}", lineno)
        pose = np.eye(4)
        pose[:3] = values.reshape(3, 4)
        # A rotation, as a world_from_camera must be (the file's %.9e rounding is far inside this).
        if not np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-5):
            raise KittiFormatError(path, "pose line: the 3x3 part is not a rotation", lineno)
        poses.append(pose)
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def optical_frame_poses(poses: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """The poses [N, 4, 4] of the frame ``offset`` (camera -> optical, metres) from camera 0: C^-1 T C."""
    out = np.array(poses, dtype=np.float64, copy=True)
    t = np.asarray(offset, dtype=np.float64).reshape(3)
    out[:, :3, 3] += t - out[:, :3, :3] @ t
    return out


def body_twists(poses: np.ndarray, stamps_s: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(linear [N, 3] m/s, angular [N, 3] rad/s) of each pose in its own frame (see the module docstring)."""
    poses = np.asarray(poses, dtype=np.float64)
    t = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
    n = len(poses)
    linear, angular = np.zeros((n, 3)), np.zeros((n, 3))
    if n < 2:
        return linear, angular
    if np.any(np.diff(t) <= 0):
        raise ValueError("pose stamps must increase")
    R, p = poses[:, :3, :3], poses[:, :3, 3]
    # Rotation vector of each step k -> k+1 (in frame k, equally in frame k+1).
    steps = Rotation.from_matrix(np.einsum("kji,kjl->kil", R[:-1], R[1:])).as_rotvec()
    for k in range(n):
        lo, hi = max(k - 1, 0), min(k + 1, n - 1)
        dt = t[hi] - t[lo]
        linear[k] = R[k].T @ (p[hi] - p[lo]) / dt
        angular[k] = steps[lo:hi].sum(axis=0) / dt
    return linear, angular
