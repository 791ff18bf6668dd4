"""3D multi-object tracking of monocular boxes: Kalman filters on the ground plane, gated optimal
assignment, track birth after ``min_hits`` consecutive hits and death after ``max_misses`` misses.

One :meth:`Tracker.update` per frame, with the frame's detections and stamp (and, for ego-motion
compensation, the ego pose). The order inside a frame: predict every track to the stamp, associate,
update the matched tracks, delete the dead, start tentative tracks from the unmatched detections,
confirm, output.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np

from rtm3d_core.core.detection import Detection
from rtm3d_core.core.geometry import wrap_angle
from rtm3d_core.tracking import kalman, maneuver
from rtm3d_core.tracking.association import Association, associate
from rtm3d_core.tracking.bank import TrackBank
from rtm3d_core.tracking.config import TrackerConfig
from rtm3d_core.tracking.frames import FrameTransform, check_pose, rigid_inverse, tracking_from_camera
from rtm3d_core.tracking.heading import against_motion, nearest_heading
from rtm3d_core.tracking.measurement import Measurements, measure
from rtm3d_core.tracking.track import Track, build_tracks


@dataclass
class FrameStats:
    """What the last :meth:`Tracker.update` did."""

    matched: int
    born: int
    deleted: int
    # Mean squared Mahalanobis distance of the matched pairs (association.Association.mean_cost).
    mean_association_cost: float
    reset: bool  # the tracks were reset before this frame (time jump, pose given or not)


@dataclass
class ClassTable:
    """Class names seen so far and their motion noise, by integer code (gating compares codes)."""

    names: List[str]
    codes: Dict[str, int]
    velocity_walk: np.ndarray
    yaw_rate_walk: np.ndarray
    speed_sigma: np.ndarray
    yaw_rate_sigma: np.ndarray
    turns_around: np.ndarray  # bool: the class is in config.heading_from_motion_classes


class Tracker:
    """A multi-object tracker of 3D boxes (see the module docstring and TrackerConfig)."""

    def __init__(self, config: Optional[TrackerConfig] = None) -> None:
        self.config = config if config is not None else TrackerConfig()
        self._classes = ClassTable([], {}, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, bool))
        self._next_id = 0
        self.stats = FrameStats(0, 0, 0, float("nan"), False)
        self.reset()

    def reset(self) -> None:
        """Forget every track (ids keep counting: a new track never gets an old id)."""
        self._bank = TrackBank.empty()
        self._last_stamp: Optional[float] = None
        self._anchor: Optional[np.ndarray] = None
        self._anchor_inverse: Optional[np.ndarray] = None
        self._posed: Optional[bool] = None

    def update(self, detections: Sequence[Detection], stamp_s: float,
               ego_pose: Optional[np.ndarray] = None) -> List[Track]:
        """Track one frame: its detections (camera frame), its stamp in seconds and, optionally, the
        ego pose (4x4 world-from-camera transform of this frame). Returns the confirmed tracks updated
        this frame (and the coasting ones with ``config.output_coasting``), in the camera frame."""
        stamp_s = float(stamp_s)
        if not math.isfinite(stamp_s):
            raise ValueError(f"stamp_s must be finite, got {stamp_s}")
        was_reset = self._reset_on_jump(stamp_s, ego_pose is not None)
        dt = 0.0 if self._last_stamp is None else stamp_s - self._last_stamp
        self._last_stamp, self._posed = stamp_s, ego_pose is not None
        transform = self._transform(ego_pose)
        meas = measure(detections, self.config, transform)
        codes = self._codes(meas.class_names)
        self._predict(dt)
        assoc = self._associate(meas, codes)
        self._correct(meas, assoc)
        if transform is not None:
            self._turn_around()
        deleted = self._prune()
        self._spawn(meas, codes, assoc.unmatched_detections)
        self._record_trail()
        self._bank.confirmed |= self._bank.streak >= self.config.min_hits
        self.stats = FrameStats(len(assoc.matches), len(assoc.unmatched_detections), deleted, assoc.mean_cost,
                                was_reset)
        return self._output(transform)

    def _reset_on_jump(self, stamp_s: float, posed: bool) -> bool:
        """Reset when time runs backwards or skips more than time_jump_reset_s, or when poses start or
        stop coming (the tracks' frame would change under them)."""
        last = self._last_stamp
        if last is None:
            return False
        if stamp_s < last or stamp_s - last > self.config.time_jump_reset_s or posed != self._posed:
            self.reset()
            return True
        return False

    def _transform(self, ego_pose: Optional[np.ndarray]) -> Optional[FrameTransform]:
        """This frame's tracking-from-camera transform; None: tracking in the camera frame."""
        if ego_pose is None:
            return None
        pose = check_pose(ego_pose)
        if self._anchor is None:
            self._anchor, self._anchor_inverse = pose, rigid_inverse(pose)
        return tracking_from_camera(self._anchor, pose, self._anchor_inverse)

    def _codes(self, names: Sequence[str]) -> np.ndarray:
        """Integer class codes of ``names``, adding unseen classes to the table."""
        table = self._classes
        for name in set(names) - table.codes.keys():
            motion = self.config.motion_of(name)
            table.codes[name] = len(table.names)
            table.names.append(name)
            table.velocity_walk = np.append(table.velocity_walk, motion.velocity_walk)
            table.yaw_rate_walk = np.append(table.yaw_rate_walk, motion.yaw_rate_walk)
            table.speed_sigma = np.append(table.speed_sigma, motion.initial_speed_sigma)
            table.yaw_rate_sigma = np.append(table.yaw_rate_sigma, motion.initial_yaw_rate_sigma)
            table.turns_around = np.append(table.turns_around, name in self.config.heading_from_motion_classes)
        codes = table.codes
        return np.array([codes[name] for name in names], dtype=np.int64)

    def _predict(self, dt: float) -> None:
        """Every track ``dt`` seconds on; a frame older in each."""
        b = self._bank
        b.state, b.cov = kalman.predict(b.state, b.cov, dt, b.velocity_walk * np.sqrt(b.noise_scale),
                                        b.yaw_rate_walk)
        b.height_var = kalman.predict_height(b.height_var, dt, self.config.height_walk_sigma)
        b.age = b.age + 1
        b.updated = np.zeros(len(b), bool)

    def _associate(self, meas: Measurements, codes: np.ndarray) -> Association:
        """Confirmed tracks first, then a second chance for those left without a detection, then the
        tentative tracks (association.py)."""
        b, cfg = self._bank, self.config
        rounds = [(b.confirmed, cfg.gate_mahalanobis_sq), (b.confirmed, cfg.recapture_gate_mahalanobis_sq),
                  (~b.confirmed, cfg.gate_mahalanobis_sq)]
        return associate(b.state[:, :2], b.cov[:, :2, :2], b.class_index, meas.ground[:, :2],
                         meas.ground_noise[:, :2, :2], codes, rounds)

    def _correct(self, meas: Measurements, assoc: Association) -> None:
        """Update the matched tracks with their detections; count a miss for the others."""
        b, cfg = self._bank, self.config
        order = np.argsort(assoc.matches[:, 0])
        t, d = assoc.matches[order, 0], assoc.matches[order, 1]
        if len(t) == len(b):
            t = slice(None)  # every track matched (the usual case): whole arrays, in order
        z, noise = meas.ground[d], meas.ground_noise[d]
        state, cov = b.state[t], b.cov[t]
        z[:, 2] = nearest_heading(z[:, 2], state[:, kalman.YAW])
        innovation = maneuver.whitened(z[:, :2] - state[:, :2], cov[:, :2, :2] + noise[:, :2, :2])
        b.noise_scale[t], b.innovation_mean[t] = maneuver.adapt(
            b.noise_scale[t], b.innovation_mean[t], innovation, cfg.maneuver_memory, cfg.maneuver_threshold,
            cfg.max_noise_scale)
        b.state[t], b.cov[t] = kalman.update(state, cov, z, noise)
        b.height[t], b.height_var[t] = kalman.update_height(b.height[t], b.height_var[t], meas.position[d, 1],
                                                            meas.covariance[d, 1, 1])
        weight = np.maximum(1.0 / (b.hits[t] + 1.0), 1.0 / max(cfg.dimension_window, 1))
        b.dimensions[t] += weight[:, None] * (meas.dimensions[d] - b.dimensions[t])
        b.box2d[t] = meas.box2d[d]
        b.score[t] += cfg.score_smoothing * (meas.score[d] - b.score[t])
        b.hits[t] += 1
        b.streak[t] += 1
        b.misses[t] = 0
        b.updated[t] = True
        missed = assoc.unmatched_tracks
        b.misses[missed] += 1
        b.streak[missed] = 0

    def _turn_around(self) -> None:
        """Turn the heading of vehicles clearly moving backwards (heading.py, rule 2)."""
        cfg, b = self.config, self._bank
        if cfg.heading_from_motion_min_speed is None or len(b) == 0:
            return
        vehicle = self._classes.turns_around[b.class_index]  # a table lookup: np.isin costs 50 us a frame
        if not vehicle.any():
            return
        flip = vehicle & against_motion(b.state[:, kalman.YAW], b.state[:, kalman.VX:kalman.VZ + 1],
                                        b.cov[:, kalman.VX:kalman.VZ + 1, kalman.VX:kalman.VZ + 1],
                                        cfg.heading_from_motion_min_speed)
        b.state[flip, kalman.YAW] = wrap_angle(b.state[flip, kalman.YAW] + np.pi)

    def _prune(self) -> int:
        """Delete tentative tracks that missed and confirmed ones past max_misses; how many."""
        b = self._bank
        keep = np.where(b.confirmed, b.misses <= self.config.misses_allowed(), b.misses == 0)
        if keep.all():
            return 0
        self._bank = b.select(keep)
        return int((~keep).sum())

    def _spawn(self, meas: Measurements, codes: np.ndarray, index: np.ndarray) -> None:
        """Start a tentative track from each detection at ``index``."""
        if len(index) == 0:
            return
        c, table, k = codes[index], self._classes, len(index)
        state, cov = kalman.initial(meas.ground[index], meas.ground_noise[index], table.speed_sigma[c],
                                    table.yaw_rate_sigma[c])
        ones, zeros = np.ones(k, np.int64), np.zeros(k, np.int64)
        born = TrackBank(
            ids=np.arange(self._next_id, self._next_id + k, dtype=np.int64), class_index=c, state=state, cov=cov,
            height=meas.position[index, 1], height_var=meas.covariance[index, 1, 1],
            dimensions=meas.dimensions[index], box2d=meas.box2d[index], velocity_walk=table.velocity_walk[c],
            yaw_rate_walk=table.yaw_rate_walk[c], noise_scale=np.ones(k), innovation_mean=np.zeros((k, 2)),
            hits=ones, streak=ones.copy(), misses=zeros, age=zeros.copy(), confirmed=np.zeros(k, bool),
            updated=np.ones(k, bool), score=meas.score[index],
            trail=np.zeros((k, self.config.trail_length, 3)), trail_count=zeros.copy())
        self._next_id += k
        self._bank = self._bank.extend(born)

    def _record_trail(self) -> None:
        """Append every track's filtered bottom-face centre (tracking frame) to its trail (config.trail_length)."""
        b = self._bank
        if self.config.trail_length == 0 or len(b) == 0:
            return
        b.trail[:, :-1] = b.trail[:, 1:]  # numpy copies overlapping slices as if through a buffer
        b.trail[:, -1, 0], b.trail[:, -1, 1], b.trail[:, -1, 2] = b.state[:, kalman.X], b.height, b.state[:, kalman.Z]
        np.minimum(b.trail_count + 1, self.config.trail_length, out=b.trail_count)

    def _output(self, transform: Optional[FrameTransform]) -> List[Track]:
        """The confirmed tracks to report this frame."""
        b = self._bank
        shown = b.confirmed & (b.updated | self.config.output_coasting)
        cfg = self.config
        return build_tracks(b if shown.all() else b.select(shown), self._classes.names, transform,
                            cfg.reported_position_variance_scale, cfg.reported_velocity_variance_scale)
