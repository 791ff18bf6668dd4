"""What the tracker outputs per track: the filtered box in the current camera frame, its velocity and
the track's bookkeeping."""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np

from rtm3d_core.core.detection import Detection
from rtm3d_core.core.geometry import wrap_angle
from rtm3d_core.tracking import kalman
from rtm3d_core.tracking.bank import TrackBank
from rtm3d_core.tracking.frames import FrameTransform, congruence, to_camera


@dataclass
class Track:
    """One confirmed track in the current camera frame (KITTI conventions, rtm3d_core.core.geometry).

    ``box`` is the filtered box: location (bottom-face centre), dimensions, rotation_y, score and
    covariance [4, 4] over (x, y, z, rotation_y) from the filter state, in Detection.covariance's order
    (its y variance is the bottom face's: the box height's share is left out, and the height has no
    cross terms: it is filtered apart); its box2d is the last matched detection's, NaN while coasting. ``velocity`` [3]
    (vx, vy, vz) in m/s along the current camera's axes: the absolute velocity when the tracker has ego
    poses, else the velocity relative to the ego; the filter has no vertical velocity, so vy is 0 up to
    the camera's tilt against the tracking frame. ``velocity_covariance`` [2, 2] over (vx, vz) in the
    same axes. ``velocity_world`` [3]: the absolute velocity in the world frame of the ego poses (None
    without them). ``trail`` [K, 3]: the track's last K <= config.trail_length filtered bottom-face centres
    in the current camera frame, oldest first, ending with this frame's (None with trail_length 0); like
    the velocity, a path over ground with ego poses, else relative to the moving camera.
    """

    id: int
    class_name: str
    box: Detection
    velocity: np.ndarray
    velocity_covariance: np.ndarray
    velocity_world: Optional[np.ndarray]
    yaw_rate: float  # rad/s about the y axis (the same in every frame that shares it)
    age: int  # frames since birth
    hits: int  # frames matched in all
    misses: int  # consecutive frames unmatched up to this one
    score: float  # smoothed detection score times the fraction of frames matched
    coasting: bool  # not matched this frame: the box is the prediction
    yaw_rate_variance: float = float("nan")  # rad^2/s^2, of yaw_rate
    trail: Optional[np.ndarray] = None


# Where the ground-plane filter's (x, z, yaw) go in a (x, y, z, yaw) covariance.
_POSE_AXES = np.array([0, 2, 3])


def state_covariances(bank: TrackBank) -> np.ndarray:
    """[N, 4, 4] over (x, y, z, yaw) in the tracking frame from the two filters (no cross terms between
    the height and the ground plane: they are filtered apart)."""
    cov = np.zeros((len(bank), 4, 4))
    cov[:, _POSE_AXES[:, None], _POSE_AXES[None, :]] = bank.cov[:, kalman.MEASURED[:, None], kalman.MEASURED[None, :]]
    cov[:, 1, 1] = bank.height_var
    return cov


def velocities(bank: TrackBank, transform: Optional[FrameTransform]):
    """(velocity [N, 3], its (vx, vz) covariance [N, 2, 2]) along the camera axes, and the world
    velocity [N, 3] or None."""
    v = np.zeros((len(bank), 3))
    v[:, 0], v[:, 2] = bank.state[:, kalman.VX], bank.state[:, kalman.VZ]
    vcov = bank.cov[:, kalman.VX:kalman.VZ + 1, kalman.VX:kalman.VZ + 1].copy()
    if transform is None:
        return v, vcov, None
    Rt = transform.rotation.T
    R2 = Rt[[0, 2]][:, [0, 2]]  # (vx, vz) -> camera (vx, vz): vy is 0 in the tracking frame
    return v @ Rt.T, congruence(R2, vcov), v @ transform.world_rotation.T


def trails(bank: TrackBank, transform: Optional[FrameTransform]) -> List[Optional[np.ndarray]]:
    """Each track's filled trail rows [K, 3] in the current camera frame (None each without trails)."""
    n, length = len(bank), bank.trail.shape[1]
    if length == 0:
        return [None] * n
    if transform is None:
        points = bank.trail.copy()  # handed out: the caller's to modify, not the tracker's state
    else:  # p_c = R^T (p_t - t), as rows: (p_t - t) @ R; one 2D product is the fastest
        points = ((bank.trail.reshape(-1, 3) - transform.translation) @ transform.rotation).reshape(bank.trail.shape)
    if (bank.trail_count == length).all():  # every trail full (the steady state): whole rows, no slicing
        return list(points)
    return [points[i, s:] for i, s in enumerate((length - bank.trail_count).tolist())]


@functools.lru_cache(maxsize=8)
def _axis_scale(variance_scale: float) -> np.ndarray:
    """[4, 4] elementwise factor on an (x, y, z, yaw) covariance: D C D with D = sqrt(variance_scale) on x
    and z, 1 on y and yaw (cached: only ever read)."""
    d = np.array([np.sqrt(variance_scale), 1.0, np.sqrt(variance_scale), 1.0])
    return d[:, None] * d[None, :]


def build_tracks(bank: TrackBank, class_names: Sequence[str], transform: Optional[FrameTransform],
                 position_variance_scale: float = 1.0, velocity_variance_scale: float = 1.0) -> List[Track]:
    """The output of the tracks in ``bank`` (all of them), in the current camera frame. Every array
    handed out is a row of an array made here, so a caller may modify it without touching the tracker.

    The reported covariances are the filter's with the x and z variances of the box times
    ``position_variance_scale`` (their rows and columns times its square root: the correlations stay) and
    the velocity's times ``velocity_variance_scale`` (TrackerConfig.reported_position_variance_scale)."""
    n = len(bank)
    if n == 0:
        return []
    position = np.stack([bank.state[:, kalman.X], bank.height, bank.state[:, kalman.Z]], axis=1)
    position, yaw, cov = to_camera(transform, position, bank.state[:, kalman.YAW], state_covariances(bank))
    if position_variance_scale != 1.0:
        cov *= _axis_scale(position_variance_scale)
    yaw = wrap_angle(yaw)
    alpha = wrap_angle(yaw - np.arctan2(position[:, 0], position[:, 2]))  # geometry.rotation_y_to_alpha
    v, vcov, v_world = velocities(bank, transform)
    if velocity_variance_scale != 1.0:
        vcov *= velocity_variance_scale
    score = bank.score * bank.hits / (bank.age + 1.0)
    box2d = bank.box2d.copy()
    box2d[~bank.updated] = np.nan
    rows = zip(bank.ids.tolist(), [class_names[c] for c in bank.class_index.tolist()], score.tolist(), yaw.tolist(),
               alpha.tolist(), bank.state[:, kalman.YAW_RATE].tolist(), bank.age.tolist(), bank.hits.tolist(),
               bank.misses.tolist(), bank.updated.tolist(), list(box2d), list(position), list(bank.dimensions.copy()),
               list(cov), list(np.full((n, 9, 2), np.nan)), list(np.zeros((n, 9))), list(v), list(vcov),
               [None] * n if v_world is None else list(v_world),
               bank.cov[:, kalman.YAW_RATE, kalman.YAW_RATE].tolist(), trails(bank, transform))
    return [Track(id=track_id, class_name=name, box=Detection(
                class_name=name, score=s, box2d=b2d, location=loc, dimensions=dims, rotation_y=ry, alpha=a,
                keypoints=kp, keypoint_confidences=kc, covariance=c), velocity=vel, velocity_covariance=vc,
                velocity_world=vw, yaw_rate=yaw_rate, age=age, hits=hits, misses=misses, score=s, coasting=not updated,
                yaw_rate_variance=yaw_rate_var, trail=trail)
            for (track_id, name, s, ry, a, yaw_rate, age, hits, misses, updated, b2d, loc, dims, c, kp, kc, vel, vc, vw,
                 yaw_rate_var, trail) in rows]
