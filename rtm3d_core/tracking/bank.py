"""The live tracks of a tracker as one set of stacked arrays (row i of every field is track i), so the
filters, the gating and the bookkeeping run once per frame for all tracks instead of once per track."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtm3d_core.tracking import kalman


@dataclass
class TrackBank:
    """N tracks in the tracking frame."""

    ids: np.ndarray  # [N] int64, never reused in a tracker's life
    class_index: np.ndarray  # [N] int64, into the tracker's class-name table
    state: np.ndarray  # [N, S] ground-plane filter, S 7 with the depth bias and 6 without (kalman.py)
    cov: np.ndarray  # [N, S, S]
    height: np.ndarray  # [N] bottom-face y
    height_var: np.ndarray  # [N]
    dimensions: np.ndarray  # [N, 3] (h, w, l), running mean
    box2d: np.ndarray  # [N, 4] of the last matched detection
    velocity_walk: np.ndarray  # [N] the class's motion noise, copied at birth
    yaw_rate_walk: np.ndarray  # [N]
    bias_var: np.ndarray  # [N] stationary variance of the depth bias: its last detection's (kalman.py)
    noise_scale: np.ndarray  # [N] >= 1, multiplies the ground-plane process noise (maneuvers, config.py)
    innovation_mean: np.ndarray  # [N, 2] averaged whitened ground-plane innovation (maneuver.py)
    hits: np.ndarray  # [N] int64, matched frames in all
    streak: np.ndarray  # [N] int64, consecutive matched frames up to the last one
    misses: np.ndarray  # [N] int64, consecutive missed frames up to now
    age: np.ndarray  # [N] int64, frames since birth (0 in the birth frame)
    confirmed: np.ndarray  # [N] bool: reached min_hits consecutive hits once
    updated: np.ndarray  # [N] bool: matched (or born) this frame
    score: np.ndarray  # [N] smoothed score of the matched detections
    # [N, L, 3] the last L (config.trail_length) filtered bottom-face centres (x, height, z) in the tracking
    # frame, oldest first; the last trail_count [N] rows of each are filled.
    trail: np.ndarray
    trail_count: np.ndarray
    # The frame number (the tracker's) of the track's key frame for the box flow (box_flow.py), -1 none, and
    # its 2D box and filtered 3D box (x, y, z bottom-face centre, h, w, l, rotation_y) in that frame's camera.
    key_frame: np.ndarray  # [N] int64
    key_box: np.ndarray  # [N, 4]
    key_box3d: np.ndarray  # [N, 7]
    key_detection: np.ndarray  # [N] int64: the track's own detection in that frame (not an occluder), -1 none

    @classmethod
    def empty(cls, state_size: int = kalman.STATE_SIZE) -> "TrackBank":
        """No tracks, their filters of ``state_size`` (every field its own array: the tracker updates
        fields in place)."""
        def ints():
            return np.zeros(0, np.int64)

        def floats(*shape):
            return np.zeros((0, *shape))

        return cls(ids=ints(), class_index=ints(), state=floats(state_size),
                   cov=floats(state_size, state_size), height=floats(), height_var=floats(),
                   dimensions=floats(3), box2d=floats(4), velocity_walk=floats(), yaw_rate_walk=floats(),
                   bias_var=floats(), noise_scale=floats(), innovation_mean=floats(2),
                   hits=ints(), streak=ints(), misses=ints(), age=ints(), confirmed=np.zeros(0, bool),
                   updated=np.zeros(0, bool), score=floats(), trail=floats(0, 3), trail_count=ints(),
                   key_frame=ints(), key_box=floats(4), key_box3d=floats(7),
                   key_detection=ints())

    def __len__(self) -> int:
        return len(self.ids)

    def select(self, index: np.ndarray) -> "TrackBank":
        """The tracks at ``index`` (a boolean mask or integer indices)."""
        return TrackBank(**{name: value[index] for name, value in vars(self).items()})

    def extend(self, other: "TrackBank") -> "TrackBank":
        """These tracks followed by ``other``'s."""
        if len(other) == 0:
            return self
        if len(self) == 0:
            return other
        return TrackBank(**{name: np.concatenate([value, getattr(other, name)]) for name, value in vars(self).items()})
