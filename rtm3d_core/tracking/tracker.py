"""3D multi-object tracking of monocular boxes: Kalman filters on the ground plane, gated optimal
assignment, track birth after ``min_hits`` consecutive hits and death after ``max_misses`` misses.

One :meth:`Tracker.update` per frame, with the frame's detections and stamp (and, for ego-motion
compensation, the ego pose). The order inside a frame: predict every track to the stamp, associate,
update the matched tracks (and, given the frame's image, those matched in this frame and the last one
with their box's motion between the two frames measured from the images' flow, box_flow.py), hold the
matched cars' velocities to their heading (with ego poses), delete the dead, start tentative tracks from
the unmatched detections that score at least their class's ``birth_min_score``, confirm, output.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from rtm3d_core.core.detection import Detection
from rtm3d_core.core.geometry import wrap_angle
from rtm3d_core.tracking import kalman, maneuver
from rtm3d_core.tracking.association import Association, associate
from rtm3d_core.tracking.bank import TrackBank
from rtm3d_core.tracking.config import TrackerConfig
from rtm3d_core.tracking.frames import (FrameTransform, check_pose, pose_to_camera, rigid_inverse,
                                        tracking_from_camera)
from rtm3d_core.tracking.heading import against_motion, nearest_heading
from rtm3d_core.tracking.measurement import Measurements, measure, rays
from rtm3d_core.tracking.box_flow import measure_box_flow, to_gray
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
    # Tracks updated with their box's flow / of those tried (matched now and at their key frame, class listed).
    flow_updates: int = 0
    flow_tried: int = 0


@dataclass(frozen=True)
class KeyFrame:
    """A frame some track measures its box's flow from: gray image, the detections' camera matrix, the
    camera's rotation and position in the tracking frame (tracking_from_camera), stamp."""

    image: np.ndarray
    camera_matrix: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    stamp: float
    boxes: np.ndarray  # [M, 7] the frame's detections in its camera frame (x, y, z, h, w, l, rotation_y)


def camera_boxes(meas: Measurements, transform: Optional[FrameTransform]) -> np.ndarray:
    """[M, 7] the detections' boxes in the camera frame: x, y, z (bottom-face centre), h, w, l, rotation_y."""
    position, yaw = pose_to_camera(transform, meas.position, meas.yaw)
    return np.column_stack([position, meas.dimensions, yaw])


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
    flow: np.ndarray  # bool: the class is in config.flow_classes
    birth_min_score: np.ndarray  # config.birth_min_score's, 0 for a class not listed
    follows_heading: np.ndarray  # bool: the class is in config.heading_velocity_classes


class Tracker:
    """A multi-object tracker of 3D boxes (see the module docstring and TrackerConfig)."""

    def __init__(self, config: Optional[TrackerConfig] = None) -> None:
        self.config = config if config is not None else TrackerConfig()
        # The depth-bias state only where some class has a share (kalman.py): the seventh state cost 1.1-1.2x.
        self._depth_bias = self.config.depth_bias_share > 0.0
        self._classes = ClassTable([], {}, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, bool),
                                   np.zeros(0, bool), np.zeros(0), np.zeros(0, bool))
        self._next_id = 0
        self.stats = FrameStats(0, 0, 0, float("nan"), False)
        self.reset()

    def reset(self) -> None:
        """Forget every track (ids keep counting: a new track never gets an old id)."""
        self._bank = TrackBank.empty(kalman.state_size(self._depth_bias))
        self._last_stamp: Optional[float] = None
        self._anchor: Optional[np.ndarray] = None
        self._anchor_inverse: Optional[np.ndarray] = None
        self._posed: Optional[bool] = None
        # The frames still some track's key frame (box_flow.py), by frame number.
        self._frames: Dict[int, KeyFrame] = {}
        self._frame_index = 0

    def update(self, detections: Sequence[Detection], stamp_s: float,
               ego_pose: Optional[np.ndarray] = None, image: Optional[np.ndarray] = None,
               camera_matrix: Optional[np.ndarray] = None,
               image_size: Optional[Tuple[int, int]] = None) -> List[Track]:
        """Track one frame: its detections (camera frame), its stamp in seconds and, optionally, the
        ego pose (4x4 world-from-camera transform of this frame) and the image the detections' 2D boxes
        are in (BGR or gray) with the 3x4 camera matrix that projects their 3D boxes into it, for the
        flow of the boxes of config.flow_classes between frames. Returns the confirmed tracks updated
        this frame (and the coasting ones with ``config.output_coasting``), in the camera frame.
        ``image_size`` (width, height; the image's own when it is given) marks the boxes cut by the image's
        left or right edge (TrackerConfig.edge_holds_velocity)."""
        stamp_s = float(stamp_s)
        if not math.isfinite(stamp_s):
            raise ValueError(f"stamp_s must be finite, got {stamp_s}")
        was_reset = self._reset_on_jump(stamp_s, ego_pose is not None)
        dt = 0.0 if self._last_stamp is None else stamp_s - self._last_stamp
        self._last_stamp, self._posed = stamp_s, ego_pose is not None
        transform = self._transform(ego_pose)
        if image is not None:
            image_size = (image.shape[1], image.shape[0])
        meas = measure(detections, self.config, transform, image_size)
        codes = self._codes(meas.class_names)
        self._predict(dt)
        assoc = self._associate(meas, codes, transform)
        self._correct(meas, assoc)
        matched = np.full(len(self._bank), -1, np.int64)
        matched[assoc.matches[:, 0]] = assoc.matches[:, 1]
        flow_counts = self._correct_flow(image, camera_matrix, transform, stamp_s, meas, matched)
        if transform is not None:
            self._constrain_to_heading()
            self._turn_around()
        deleted = self._prune()
        free = assoc.unmatched_detections
        seeds = free[meas.score[free] >= self._classes.birth_min_score[codes[free]]]
        born = self._spawn(meas, codes, seeds)
        if self._frames and len(born):  # this frame is the newborn tracks' first key frame
            flow = self._classes.flow[self._bank.class_index[born]]
            self._set_key_frames(born[flow], self._frame_index, transform, seeds[flow])
        self._record_trail()
        self._bank.confirmed |= self._bank.streak >= self.config.min_hits
        self.stats = FrameStats(len(assoc.matches), len(assoc.unmatched_detections), deleted, assoc.mean_cost,
                                was_reset, *flow_counts)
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
            table.flow = np.append(table.flow, name in self.config.flow_classes)
            table.birth_min_score = np.append(table.birth_min_score, self.config.birth_min_score.get(name, 0.0))
            table.follows_heading = np.append(table.follows_heading, name in self.config.heading_velocity_classes)
        codes = table.codes
        return np.array([codes[name] for name in names], dtype=np.int64)

    def _predict(self, dt: float) -> None:
        """Every track ``dt`` seconds on; a frame older in each."""
        b = self._bank
        b.state, b.cov = kalman.predict(b.state, b.cov, dt, b.velocity_walk * np.sqrt(b.noise_scale),
                                        b.yaw_rate_walk, b.bias_var, self.config.depth_bias_time_s)
        b.height_var = kalman.predict_height(b.height_var, dt, self.config.height_walk_sigma)
        b.age = b.age + 1
        b.updated = np.zeros(len(b), bool)

    def _associate(self, meas: Measurements, codes: np.ndarray, transform: Optional[FrameTransform]) -> Association:
        """Confirmed tracks first, then a second chance for those left without a detection, then the
        tentative tracks (association.py), each track's detection expected along its own ray."""
        b, cfg = self._bank, self.config
        rounds = [(b.confirmed, cfg.gate_mahalanobis_sq), (b.confirmed, cfg.recapture_gate_mahalanobis_sq),
                  (~b.confirmed, cfg.gate_mahalanobis_sq)]
        if self._depth_bias:
            xz, cov = kalman.predicted_position(b.state, b.cov, rays(b.state[:, [kalman.X, kalman.Z]], transform))
        else:  # no bias anywhere: the position itself (X, Z are the state's first two), no copies
            xz, cov = b.state[:, :2], b.cov[:, :2, :2]
        return associate(xz, cov, b.class_index, meas.ground[:, :2], meas.ground_noise[:, :2, :2], codes, rounds)

    def _correct(self, meas: Measurements, assoc: Association) -> None:
        """Update the matched tracks with their detections; count a miss for the others."""
        b, cfg = self._bank, self.config
        order = np.argsort(assoc.matches[:, 0])
        t, d = assoc.matches[order, 0], assoc.matches[order, 1]
        if len(t) == len(b):
            t = slice(None)  # every track matched (the usual case): whole arrays, in order
        z, noise, ray = meas.ground[d], meas.ground_noise[d], meas.ray[d]
        state, cov = b.state[t], b.cov[t]
        z[:, 2] = nearest_heading(z[:, 2], state[:, kalman.YAW])
        xz, xz_cov = (kalman.predicted_position(state, cov, ray) if self._depth_bias
                      else (state[:, :2], cov[:, :2, :2]))
        innovation = maneuver.whitened(z[:, :2] - xz, xz_cov + noise[:, :2, :2])
        # A confirmed track keeps its velocity through boxes cut by the image's edge (config.edge_holds_velocity);
        # a new one still learns from them (a car entering the view at its edge would else have none).
        hold = meas.at_edge[d] & b.confirmed[t] if cfg.edge_holds_velocity and meas.at_edge.any() else None
        scale, mean = maneuver.adapt(b.noise_scale[t], b.innovation_mean[t], innovation, cfg.maneuver_memory,
                                     cfg.maneuver_threshold, cfg.max_noise_scale)
        if hold is not None:  # a cut box's drift is no manoeuvre
            scale[hold], mean[hold] = b.noise_scale[t][hold], b.innovation_mean[t][hold]
        b.noise_scale[t], b.innovation_mean[t] = scale, mean
        b.state[t], b.cov[t] = kalman.update(state, cov, z, noise, ray if self._depth_bias else None, hold)
        b.bias_var[t] = meas.bias_var[d]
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

    def _correct_flow(self, image: Optional[np.ndarray], camera_matrix: Optional[np.ndarray],
                      transform: Optional[FrameTransform], stamp_s: float, meas: Measurements,
                      matched: np.ndarray) -> Tuple[int, int]:
        """Update each track of a listed class matched in this frame with its box's motion since its key
        frame, measured from the images' flow (box_flow.py), once config.flow_baseline_frames have passed;
        this frame becomes the key frame of the tracks so measured and of those matched without one.
        ``matched`` [N]: each track's detection this frame (-1 none). Returns (updated, tried)."""
        cfg, b = self.config, self._bank
        if image is None or not cfg.flow_classes:
            self._frames.clear()
            b.key_frame[:] = -1
            return 0, 0
        if camera_matrix is None:
            raise ValueError("Tracker.update: an image needs its camera_matrix (the 3x4 P of its detections)")
        gray = to_gray(image)
        P = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 4)
        if self._frames:
            last = self._frames[max(self._frames)]
            if last.image.shape != gray.shape or not np.allclose(last.camera_matrix, P):
                self._frames.clear()  # another camera: no key frame fits
                b.key_frame[:] = -1
        self._frame_index += 1
        now = self._frame_index
        rotation = np.eye(3) if transform is None else transform.rotation
        translation = np.zeros(3) if transform is None else transform.translation
        self._frames[now] = KeyFrame(gray, P, rotation, translation, stamp_s, camera_boxes(meas, transform))
        listed = self._classes.flow[b.class_index]
        since = now - b.key_frame
        b.key_frame[(b.key_frame >= 0) & (since > cfg.flow_baseline_frames + cfg.flow_max_gap_frames)] = -1
        due = np.flatnonzero(b.updated & listed & (b.key_frame >= 0) & (since >= cfg.flow_baseline_frames))
        updated = self._measure_flow(due, self._frames[now]) if len(due) else 0
        # This frame is the new key frame of the tracks just measured and of those matched without one.
        restart = np.flatnonzero(b.updated & listed & ((b.key_frame < 0) | (since >= cfg.flow_baseline_frames)))
        self._set_key_frames(restart, now, transform, matched[restart])
        referenced = set(b.key_frame.tolist())
        for index in [i for i in self._frames if i != now and i not in referenced]:
            del self._frames[index]
        return updated, len(due)

    def _set_key_frames(self, rows: np.ndarray, frame: int, transform: Optional[FrameTransform],
                        detections: np.ndarray) -> None:
        """Frame ``frame`` becomes the key frame of the tracks at ``rows``: their 2D boxes, their filtered 3D
        boxes in its camera frame and which of its detections [rows] is theirs (not an occluder)."""
        b = self._bank
        if len(rows) == 0:
            return
        position = np.stack([b.state[rows, kalman.X], b.height[rows], b.state[rows, kalman.Z]], axis=1)
        position, yaw = pose_to_camera(transform, position, b.state[rows, kalman.YAW])
        b.key_frame[rows] = frame
        b.key_box[rows] = b.box2d[rows]
        b.key_box3d[rows] = np.column_stack([position, b.dimensions[rows], yaw])
        b.key_detection[rows] = detections

    def _measure_flow(self, rows: np.ndarray, now: KeyFrame) -> int:
        """Measure the box motion of the tracks at ``rows`` since their key frames and update them with the
        measurements inside the gate; how many."""
        cfg, b = self.config, self._bank
        keys = [self._frames[int(k)] for k in b.key_frame[rows]]
        measured = []
        for key, i in zip(keys, rows):
            box = b.key_box3d[i]
            others = np.delete(key.boxes, b.key_detection[i], axis=0) if b.key_detection[i] >= 0 else key.boxes
            try:
                measured.append(measure_box_flow(key.image, now.image, now.camera_matrix, b.key_box[i], b.box2d[i],
                                                 box[:3], box[3:6], float(box[6]), now.rotation.T @ key.rotation,
                                                 others, cfg.flow))
            except (cv2.error, np.linalg.LinAlgError, ValueError):
                # One car's flow is a refinement: a degenerate patch must not cost the frame its tracks.
                measured.append(None)
        found = [j for j, m in enumerate(measured) if m is not None]
        if not found:
            return 0
        rows, keys = rows[found], [keys[j] for j in found]
        # The box moved by t = R_now^T (v dt + t_key - t_now) in this camera's axes (the filter's constant
        # velocity): linear in the velocity. Only its depth component is used: across the ray the detections
        # already know the motion well, and the flow's lateral part made the tuning drives' velocities worse
        # (its errors are those of the object's own turning and of the silhouette).
        t = np.array([measured[j].translation[2] for j in found])
        variance = cfg.flow_sigma_scale ** 2 * np.array([measured[j].covariance[2, 2] for j in found])
        dt = now.stamp - np.array([k.stamp for k in keys])
        ego = np.array([now.rotation[:, 2] @ (k.translation - now.translation) for k in keys])
        h = np.zeros((len(rows), b.state.shape[1]))
        h[:, kalman.VX] = dt * now.rotation[0, 2]  # row 2 of R_now^T, ground-plane components (vy = 0)
        h[:, kalman.VZ] = dt * now.rotation[2, 2]
        state, cov = b.state[rows], b.cov[rows]
        innovation = t - ego - np.einsum("kj,kj->k", h, state)
        b.state[rows], b.cov[rows], ok = kalman.gated_update_scalar(state, cov, h, innovation, variance,
                                                                    cfg.flow_gate_sq)
        return int(ok.sum())

    def _constrain_to_heading(self) -> None:
        """A vehicle drives where it points: the matched tracks of config.heading_velocity_classes are
        updated with the pseudo-measurement 0 = v . n(yaw) of sigma heading_velocity_sigma, n = (sin yaw,
        cos yaw) the normal to the heading (cos yaw, -sin yaw) on the ground plane, linearised at the state
        (an extended Kalman update of the velocity and the yaw). The depth noise of a monocular box moves
        its track sideways to its heading as much as along it; this takes the sideways part out (and
        corrects the yaw of a moving track from its velocity's direction). Either heading of the pi
        ambiguity gives the same normal. Absolute velocities only (ego poses): an ego-relative velocity
        does not follow the object's heading. Gated: a track whose velocity is far off its heading (a
        wrong yaw, a skid) is left to its detections."""
        cfg, b = self.config, self._bank
        if not cfg.heading_velocity_classes or len(b) == 0:
            return
        rows = np.flatnonzero(b.updated & self._classes.follows_heading[b.class_index])
        if len(rows) == 0:
            return
        state, cov = b.state[rows], b.cov[rows]
        yaw, vx, vz = state[:, kalman.YAW], state[:, kalman.VX], state[:, kalman.VZ]
        s, c = np.sin(yaw), np.cos(yaw)
        h = np.zeros((len(rows), state.shape[1]))
        h[:, kalman.VX], h[:, kalman.VZ], h[:, kalman.YAW] = s, c, vx * c - vz * s
        innovation = -(vx * s + vz * c)
        variance = np.full(len(rows), cfg.heading_velocity_sigma ** 2)
        b.state[rows], b.cov[rows], _ = kalman.gated_update_scalar(state, cov, h, innovation, variance,
                                                                   cfg.heading_velocity_gate_sq)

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

    def _spawn(self, meas: Measurements, codes: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Start a tentative track from each detection at ``index``; their rows in the bank."""
        if len(index) == 0:
            return np.zeros(0, np.int64)
        c, table, k = codes[index], self._classes, len(index)
        state, cov = kalman.initial(meas.ground[index], meas.ground_noise[index], table.speed_sigma[c],
                                    table.yaw_rate_sigma[c], meas.ray[index], meas.bias_var[index],
                                    kalman.state_size(self._depth_bias))
        ones, zeros = np.ones(k, np.int64), np.zeros(k, np.int64)
        born = TrackBank(
            ids=np.arange(self._next_id, self._next_id + k, dtype=np.int64), class_index=c, state=state, cov=cov,
            height=meas.position[index, 1], height_var=meas.covariance[index, 1, 1],
            dimensions=meas.dimensions[index], box2d=meas.box2d[index], velocity_walk=table.velocity_walk[c],
            yaw_rate_walk=table.yaw_rate_walk[c], bias_var=meas.bias_var[index], noise_scale=np.ones(k),
            innovation_mean=np.zeros((k, 2)),
            hits=ones, streak=ones.copy(), misses=zeros, age=zeros.copy(), confirmed=np.zeros(k, bool),
            updated=np.ones(k, bool), score=meas.score[index],
            trail=np.zeros((k, self.config.trail_length, 3)), trail_count=zeros.copy(),
            key_frame=np.full(k, -1, np.int64), key_box=np.zeros((k, 4)), key_box3d=np.zeros((k, 7)),
            key_detection=np.full(k, -1, np.int64))
        self._next_id += k
        self._bank = self._bank.extend(born)
        return np.arange(len(self._bank) - k, len(self._bank))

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
