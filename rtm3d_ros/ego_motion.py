"""The camera's pose at an image's stamp from odometry: what the tracker needs to compensate ego motion.

The tracker (rtm3d_core.tracking) takes the ego pose of each frame as world_from_camera, camera = the
image's optical frame. Odometry (nav_msgs/Odometry, msg_adapters.odometry_to_pose) gives
world_from_child at its own stamps, child = the body it is of. :class:`EgoMotion` keeps the last
``buffer_s`` seconds of them and answers :meth:`EgoMotion.pose_at`:

* **Frames.** When ``child_frame_id`` is the image's ``frame_id``, the odometry is the camera's own
  pose. Otherwise the camera's pose is world_from_child @ child_from_camera, the latter from the
  ``camera_mount`` [x, y, z, roll, pitch, yaw] of the optical frame in the child frame (m, rad; roll,
  pitch, yaw about the fixed x, y, z axes, as URDF and ``tf2_echo`` write them). A parameter, not a TF
  lookup: the pip ROS install this package is tested on has no tf2_ros. The default is REP 103's
  camera at the child's origin looking forward: optical z forward, x right, y down against the
  child's x forward, y left, z up (roll -pi/2, yaw -pi/2).
* **Time.** Between two odometry messages: interpolated (position linearly, rotation along the
  shortest arc). Outside them: extrapolated from the two nearest at constant velocity (linear and
  angular), never held: at 15 m/s a held pose is 1.5 m off after 0.1 s, an extrapolated one only by
  what the velocity changed. Within ``max_extrapolation_s`` (0.2 s) of the nearest message the pose
  is good ("ok"); up to ``max_gap_s`` (1 s, the tracker's time-jump limit) it is still given but
  "stale" (the node warns, throttled): the tracker resets when poses start or stop coming, so a short
  odometry drop-out should not cost every track. Beyond ``max_gap_s`` there is no pose ("none"): the
  tracker runs relative to the camera (one reset), and again over ground when odometry is back.
* **Resets.** A message from another fixed or child frame, or one older than the buffer (a bag
  looped), empties the buffer and counts an epoch (:attr:`EgoMotion.epoch`): poses of different
  epochs do not belong to one world, so the caller restarts its tracks.
"""
from __future__ import annotations

import bisect
import threading
from collections import deque
from dataclasses import dataclass
from typing import Deque, List, Optional, Sequence, Tuple

import numpy as np
from scipy.spatial.transform import Rotation

from msg_adapters.odometry import OdometryPose
from rtm3d_core.inference.settings import default as settings_default

__all__ = ["DEFAULT_CAMERA_MOUNT", "EgoMotion", "EgoPose", "EgoStatus", "describe_ego", "interpolate_pose",
           "mount_transform"]

#: REP 103's forward-looking camera at the child frame's origin: [x, y, z, roll, pitch, yaw] of its optical
#: frame (the camera_mount parameter's default).
DEFAULT_CAMERA_MOUNT: Tuple[float, ...] = tuple(settings_default("camera_mount"))


class EgoStatus:
    """What :meth:`EgoMotion.pose_at` made of the buffer (the strings /diagnostics shows)."""

    OK = "ok"  # interpolated, or extrapolated within max_extrapolation_s
    STALE = "stale"  # extrapolated further, up to max_gap_s
    NONE = "none"  # no odometry within max_gap_s of the stamp (or none at all)


@dataclass(frozen=True)
class EgoPose:
    """The camera's pose at one stamp: ``pose`` [4, 4] world_from_camera, None when there is none."""

    pose: Optional[np.ndarray]
    status: str  # EgoStatus
    gap_s: Optional[float]  # stamp minus the nearest odometry stamp (s; > 0: the odometry is older); None: none


def mount_transform(mount: Sequence[float]) -> np.ndarray:
    """child_from_camera [4, 4] of a mount [x, y, z, roll, pitch, yaw] (R = Rz(yaw) Ry(pitch) Rx(roll));
    ValueError unless six finite numbers."""
    values = np.asarray(list(mount), dtype=np.float64)
    if values.shape != (6,) or not np.isfinite(values).all():
        raise ValueError(f"camera_mount must be six finite numbers [x, y, z, roll, pitch, yaw], got {list(mount)}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", values[3:]).as_matrix()  # extrinsic x, y, z = Rz Ry Rx
    T[:3, 3] = values[:3]
    return T


def interpolate_pose(t0: float, T0: np.ndarray, t1: float, T1: np.ndarray, t: float) -> np.ndarray:
    """The pose at ``t`` on the constant-velocity motion through (t0, T0) and (t1, T1), t0 != t1:
    between them an interpolation, outside them an extrapolation (translation in the fixed frame,
    rotation about the step's axis)."""
    u = (t - t0) / (t1 - t0)
    step = Rotation.from_matrix(T0[:3, :3].T @ T1[:3, :3]).as_rotvec()
    out = np.eye(4)
    out[:3, :3] = T0[:3, :3] @ Rotation.from_rotvec(u * step).as_matrix()
    out[:3, 3] = T0[:3, 3] + u * (T1[:3, 3] - T0[:3, 3])
    return out


class EgoMotion:
    """A short buffer of odometry poses and the camera's pose at any stamp (see the module docstring).
    Thread-safe: messages come from the executor, queries from the worker thread."""

    def __init__(self, camera_mount: Sequence[float] = DEFAULT_CAMERA_MOUNT, buffer_s: float = 2.0,
                 max_extrapolation_s: float = 0.2, max_gap_s: float = 1.0) -> None:
        if not 0.0 < max_extrapolation_s <= max_gap_s or buffer_s <= 0.0:
            raise ValueError("need 0 < max_extrapolation_s <= max_gap_s and buffer_s > 0")
        self.child_from_camera = mount_transform(camera_mount)
        self.buffer_s, self.max_extrapolation_s, self.max_gap_s = float(buffer_s), float(max_extrapolation_s), \
            float(max_gap_s)
        self._lock = threading.Lock()
        self._stamps: List[float] = []
        self._poses: Deque[np.ndarray] = deque()
        self._frames: Optional[Tuple[str, str]] = None  # (frame_id, child_frame_id) of the buffered poses
        self.epoch = 0  # counts the times the buffer was emptied (another frame, time backwards)
        self.received = 0

    @property
    def frames(self) -> Optional[Tuple[str, str]]:
        """(fixed frame, child frame) of the buffered odometry; None before the first message."""
        return self._frames

    @property
    def newest_stamp(self) -> Optional[float]:
        with self._lock:
            return self._stamps[-1] if self._stamps else None

    def add(self, odom: OdometryPose) -> None:
        """Buffer one odometry pose (messages may come slightly out of order)."""
        with self._lock:
            self.received += 1
            frames = (odom.frame_id, odom.child_frame_id)
            if self._stamps and (frames != self._frames or odom.stamp_s < self._stamps[-1] - self.buffer_s):
                self._stamps, self._poses = [], deque()
                self.epoch += 1
            self._frames = frames
            i = bisect.bisect_right(self._stamps, odom.stamp_s)
            if i > 0 and self._stamps[i - 1] == odom.stamp_s:  # a repeated stamp: the newer message
                self._poses[i - 1] = odom.world_from_child
                return
            self._stamps.insert(i, odom.stamp_s)
            self._poses.insert(i, odom.world_from_child)
            while self._stamps[-1] - self._stamps[0] > self.buffer_s:
                self._stamps.pop(0)
                self._poses.popleft()

    def pose_at(self, stamp_s: float, camera_frame: str) -> EgoPose:
        """world_from_camera at ``stamp_s`` for an image in ``camera_frame`` (see the module docstring)."""
        with self._lock:
            stamps, poses, frames = list(self._stamps), list(self._poses), self._frames
        if not stamps:
            return EgoPose(None, EgoStatus.NONE, None)
        i = bisect.bisect_left(stamps, stamp_s)
        nearest = min((j for j in (i - 1, i) if 0 <= j < len(stamps)), key=lambda j: abs(stamps[j] - stamp_s))
        gap = stamp_s - stamps[nearest]
        if abs(gap) > self.max_gap_s:
            return EgoPose(None, EgoStatus.NONE, gap)
        if len(stamps) == 1:
            world_from_child = poses[0].copy()  # nothing to extrapolate with: the one pose, within the limits
        else:
            a = min(max(i - 1, 0), len(stamps) - 2)  # the bracketing pair, or the two nearest at an end
            world_from_child = interpolate_pose(stamps[a], poses[a], stamps[a + 1], poses[a + 1], stamp_s)
        status = EgoStatus.OK if abs(gap) <= self.max_extrapolation_s else EgoStatus.STALE
        own = frames is not None and frames[1] == camera_frame
        pose = world_from_child if own else world_from_child @ self.child_from_camera
        return EgoPose(pose, status, gap)


def describe_ego(ego: EgoPose, has_odometry: bool, odom_topic: str) -> Tuple[str, str]:
    """(the /diagnostics value "ego motion", a problem to warn of or "") for one frame's :class:`EgoPose`;
    ``has_odometry``: any odometry message came; ``odom_topic``: where it is expected ("" = nowhere)."""
    if not has_odometry:
        if not odom_topic:
            return "off (odom_topic empty): velocities relative to the camera", ""
        text = f"waiting for odometry on {odom_topic}: velocities relative to the camera"
        return text, text
    if ego.status == EgoStatus.OK:
        return f"in use: velocities over ground (nearest odometry {ego.gap_s:+.3f} s from the image)", ""
    if ego.status == EgoStatus.STALE:
        text = (f"odometry {ego.gap_s:+.2f} s from the image stamp: the ego pose is extrapolated (beyond 1 s "
                f"the tracks restart relative to the camera)")
        return "in use, extrapolated: " + text, text
    where = f" on {odom_topic}" if odom_topic else ""
    gap = "" if ego.gap_s is None else f" (nearest {ego.gap_s:+.1f} s)"
    text = f"no odometry{where} within 1 s of the image stamp{gap}: velocities relative to the camera"
    return text, text
