"""The ground plane filtered over frames (not in the paper; issue 24).

Each image's ground estimate (rtm3d_core.solver.ground) rests on that image's objects alone: a frame
with one car gets a 4-5 cm guess, a frame with none the calibrated prior. Consecutive frames see the
same road from a camera that moved by centimetres, so their estimates can be combined: this is a
Kalman filter of the plane y = h - pitch * z in the current camera frame (h the camera's height above
the road, metres; pitch in radians, > 0 the camera pitched down against the road):

* **predict** (:meth:`GroundFilter.predict`, before the frame's detection): the state random-walks
  by ``height_drift`` and ``pitch_drift`` per square root of a second (suspension, load); with an ego
  pose (4x4 world_from_camera, the tracker's ``ego_pose``) the plane is first moved into the new
  camera frame (the pose's height and pitch change between the frames) and drifts by the smaller
  ``posed_*`` amounts. A stamp that goes back or jumps more than ``max_gap`` seconds resets the
  filter to the calibrated prior.
  The result is the frame's :class:`GroundPrior`: the plane's height at ``depth`` (the last
  objects' mean depth, ``reference_depth`` before any), which the Detector takes per call
  (``detect(..., context=FrameContext(ground=prior))``) as the prior of the image's own estimate.
* **update** (:meth:`GroundFilter.update`, with the Detector's ``last_ground``): the objects' own
  evidence (``GroundEstimate.information``, the prior left out, so nothing counts twice), each object
  weighted by its class's measured spread times ``measurement_scale``. A frame without objects (or
  without an estimate) leaves the state as predicted; a frame with one object moves it little. A
  frame whose objects (``lockout_objects`` or more) were all left out as outliers against the
  filter's prior says the prior is what is wrong (an ego pose that drifted, a kerb): the filter
  restarts from the calibrated prior instead of never hearing from the objects again.

The defaults were chosen on drives of seed 9300 (``benchmarks/temporal.py --seed 9300``) and
measured on seed 9100; the figures are in the README, not here (they go stale with the model).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from rtm3d_core.solver.ground import GroundEstimate, GroundPrior

__all__ = ["GroundFilter", "GroundFilterConfig"]


@dataclass(frozen=True)
class GroundFilterConfig:
    """The filter's noise model and reset rule (module docstring). The drifts are how far the plane
    may move per square root of a second: without an ego pose that is the whole suspension (a
    camera's pitch swings by tenths of a degree at 1-2 Hz, its height by centimetres), with one only
    what the pose does not explain (its own errors, the road's grade changing)."""

    height_drift: float = 0.1  # m / sqrt(s), without a pose
    pitch_drift: float = 0.015  # rad / sqrt(s), without a pose
    posed_height_drift: float = 0.03  # m / sqrt(s), the plane moved with an ego pose
    posed_pitch_drift: float = 0.0005  # rad / sqrt(s), the plane moved with an ego pose
    pitch_sigma: float = 0.004  # rad: the pitch's spread at a reset (the rig's mounting, the suspension)
    # The objects' variance times this: one car seen by one network errs alike in consecutive frames,
    # so ten frames of it are not ten times the evidence.
    measurement_scale: float = 10.0
    max_gap: float = 1.0  # seconds: a longer gap between stamps (or one back) resets the filter
    reference_depth: float = 20.0  # m: where the plane's height is given before any object was seen
    lockout_objects: int = 2  # this many objects all rejected against the prior restart the filter

    def __post_init__(self) -> None:
        for name in ("height_drift", "pitch_drift", "posed_height_drift", "posed_pitch_drift"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ValueError(f"GroundFilterConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("pitch_sigma", "measurement_scale", "max_gap", "reference_depth"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0.0):
                raise ValueError(f"GroundFilterConfig.{name} must be > 0, got {getattr(self, name)!r}")
        n = self.lockout_objects
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"GroundFilterConfig.lockout_objects must be an integer >= 1, got {n!r}")

    def drift(self, posed: bool, dt: float) -> np.ndarray:
        """The process noise of ``dt`` seconds, with or without an ego pose."""
        h, p = (self.posed_height_drift, self.posed_pitch_drift) if posed else (self.height_drift, self.pitch_drift)
        return np.diag([h ** 2 * dt, p ** 2 * dt])


class GroundFilter:
    """The ground plane of a stream of frames from one camera: ``predict`` before each frame's
    detection, ``update`` with its estimate after (module docstring). Not thread-safe: one stream."""

    def __init__(self, prior: GroundPrior, config: Optional[GroundFilterConfig] = None) -> None:
        """``prior``: the calibrated plane (``Detector.ground_prior()``; a solver without a ground term
        has none, and nothing to filter), where a reset starts."""
        if not isinstance(prior, GroundPrior):
            raise TypeError(f"GroundFilter needs the calibrated GroundPrior, got {type(prior).__name__} "
                            f"(a detector without a ground term has nothing to filter)")
        self.config = config or GroundFilterConfig()
        self.prior = prior
        self.resets = 0  # resets after the first frame (time jumps)
        self.restarts = 0  # restarts because every object disagreed with the filter
        self.reset()

    def reset(self) -> None:
        """Back to the calibrated prior; the next ``predict`` starts the stream again."""
        self._restart()
        self.depth = self.config.reference_depth
        self._stamp: Optional[float] = None
        self._pose: Optional[np.ndarray] = None

    def _restart(self) -> None:
        self.state = np.array([self.prior.height, 0.0])
        self.covariance = np.diag([self.prior.sigma ** 2, self.config.pitch_sigma ** 2])

    @property
    def height(self) -> float:
        """The camera's height above the plane (m)."""
        return float(self.state[0])

    @property
    def pitch(self) -> float:
        """The camera's pitch against the plane (rad, > 0 down)."""
        return float(self.state[1])

    def plane_at(self, depth: float) -> GroundPrior:
        """The plane's height (and its sigma) ``depth`` metres ahead of the camera."""
        H = np.array([1.0, -float(depth)])
        return GroundPrior(float(H @ self.state), float(math.sqrt(max(H @ self.covariance @ H, 1e-12))))

    def predict(self, stamp_s: float, ego_pose: Optional[np.ndarray] = None) -> GroundPrior:
        """The plane for the frame at ``stamp_s`` (seconds), optionally with the frame's ego pose
        (4x4 world_from_camera; the first frame's or one after a reset only anchors the next):
        the prior to hand the Detector. ValueError on a non-finite stamp or a pose that is not 4x4."""
        stamp_s = float(stamp_s)
        if not math.isfinite(stamp_s):
            raise ValueError(f"stamp must be finite, got {stamp_s!r}")
        pose = None if ego_pose is None else np.asarray(ego_pose, dtype=np.float64)
        if pose is not None and (pose.shape != (4, 4) or not np.isfinite(pose).all()):
            raise ValueError(f"ego_pose must be a finite 4x4 world_from_camera, got shape {pose.shape}")
        if self._stamp is not None:
            dt = stamp_s - self._stamp
            if dt < 0.0 or dt > self.config.max_gap:
                self.reset()
                self.resets += 1
            else:
                posed = pose is not None and self._pose is not None
                if posed:
                    self._move(np.linalg.solve(self._pose, pose))
                self.covariance = self.covariance + self.config.drift(posed, dt)
        self._stamp, self._pose = stamp_s, pose
        return self.plane_at(self.depth)

    def _move(self, previous_from_current: np.ndarray) -> None:
        """The plane into the current camera frame: n . X = h in the previous frame, n = (0, cos p, sin p)."""
        h, p = self.state
        R, t = previous_from_current[:3, :3], previous_from_current[:3, 3]
        n = np.array([0.0, math.cos(p), math.sin(p)])
        n_now = R.T @ n
        pitch = math.atan2(n_now[2], n_now[1])
        height = (h - float(n @ t)) / max(float(np.hypot(n_now[1], n_now[2])), 1e-9)
        # d height / d pitch: the camera moved along the previous frame's z, which the pitch tilts
        F = np.array([[1.0, -(math.cos(p) * t[2] - math.sin(p) * t[1])], [0.0, 1.0]])
        self.state = np.array([height, pitch])
        self.covariance = F @ self.covariance @ F.T

    def update(self, estimate: Optional[GroundEstimate]) -> GroundPrior:
        """Fuse a frame's estimate (the Detector's ``last_ground`` after ``predict``; None or one
        without objects leaves the state as predicted, one whose objects were all outliers restarts
        it). Returns the plane at the objects' depth."""
        if estimate is not None and estimate.objects == 0 and estimate.candidates >= self.config.lockout_objects:
            self._restart()
            self.restarts += 1
            return self.plane_at(self.depth)
        hh, hp, pp = estimate.information if estimate is not None else (0.0, 0.0, 0.0)
        if not (estimate is not None and estimate.objects > 0 and hh > 0 and all(
                map(math.isfinite, (hh, hp, pp, *estimate.evidence)))):
            return self.plane_at(self.depth)
        scale = self.config.measurement_scale
        info = np.array([[hh, hp], [hp, pp]]) / scale
        info[1, 1] = max(info[1, 1], info[0, 1] ** 2 / info[0, 0])  # rounding: never indefinite
        evidence = np.asarray(estimate.evidence, dtype=np.float64) / scale
        prior_info = np.linalg.inv(self.covariance)
        self.covariance = np.linalg.inv(prior_info + info)
        self.covariance = 0.5 * (self.covariance + self.covariance.T)
        self.state = self.covariance @ (prior_info @ self.state + evidence)
        if hp != 0.0:
            self.depth = -hp / hh
        return self.plane_at(self.depth)
