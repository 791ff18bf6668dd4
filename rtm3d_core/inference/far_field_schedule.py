"""Which frames of a stream get the far-field pass (not in the paper; issue 24).

The far-field pass (rtm3d_core.inference.far_field) nearly doubles the network's time on every frame
with a far candidate in view, which in street scenes is most of them. Across frames that look is
partly redundant: a far car seen zoomed one frame is where its track says the next. A
:class:`FarFieldScheduler` turns a policy into each frame's :class:`FarFieldDecision`, which the
Detector takes per call (``detect(..., context=FrameContext(far_field=decision))``):

* ``every``: AUTO on every frame (the pass runs when the first pass found a far candidate in the
  view: the Detector's rule without a schedule);
* ``every_k``: AUTO on frames ``index % k == 0``, SKIP on the others;
* ``tracks``: RUN when a track is predicted in the far-field view beyond the far-field depth (times
  ``SKIP_FRACTION``: a track, like a first-pass box, may be a little short), RUN on every k-th frame
  at least (to find far objects the first pass misses altogether), else AUTO (a new far object the
  first pass sees) -- or SKIP with ``near_pass`` off, leaving new far objects to their tracks.

Its inputs are per call: the frame index and the boxes the tracks predict for this frame
(:func:`predict_boxes` from the tracker's output: anything with a ``box`` Detection and a camera-frame
``velocity``, such as rtm3d_core.tracking.Track) with the pass's view (``Detector.far_field_view``).
What each policy costs and gives on unseen drives: ``benchmarks/temporal.py`` (figures in the README).
"""
from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass
from typing import List, Optional, Protocol, Sequence

import numpy as np

from rtm3d_core.core.config import ConfigError
from rtm3d_core.core.detection import Detection
from rtm3d_core.core.geometry import projected_box2d
from rtm3d_core.inference.far_field import FarFieldConfig, FarFieldDecision, needs_far_field

__all__ = ["POLICIES", "FarFieldSchedule", "FarFieldScheduler", "TrackLike", "predict_boxes"]

POLICIES = ("every", "every_k", "tracks")


@dataclass(frozen=True)
class FarFieldSchedule:
    """The policy (module docstring); ``every`` is its k (``every_k`` and ``tracks``)."""

    policy: str = "every"
    every: int = 2
    near_pass: bool = True  # tracks: a first-pass far candidate still triggers the pass (AUTO)

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ConfigError(f"far-field schedule must be one of {', '.join(POLICIES)}, got {self.policy!r}")
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ConfigError(f"far-field schedule's k must be an integer >= 1, got {self.every!r}")


class FarFieldScheduler:
    """Each frame's far-field decision under a :class:`FarFieldSchedule`; ``counts`` tallies them."""

    def __init__(self, schedule: Optional[FarFieldSchedule] = None, far_field: Optional[FarFieldConfig] = None) -> None:
        """``far_field``: the Detector's pass (its classes and depth decide what a far track is)."""
        self.schedule = schedule or FarFieldSchedule()
        self.far_field = far_field or FarFieldConfig()
        self.counts: Counter = Counter()

    def decide(self, frame_index: int, predicted: Sequence[Detection] = (),
               view: Optional[np.ndarray] = None) -> FarFieldDecision:
        """The decision for frame ``frame_index`` (0, 1, ... of the stream; a reset may start it
        again) given the boxes the tracks predict for it (``predict_boxes``) and the pass's ``view``
        (x1, y1, x2, y2; None: the pass is off, or no track can be placed)."""
        if isinstance(frame_index, bool) or int(frame_index) != frame_index or frame_index < 0:
            raise ValueError(f"frame_index must be an integer >= 0, got {frame_index!r}")
        decision = self._decide(int(frame_index), predicted, view)
        self.counts[decision.value] += 1
        return decision

    def _decide(self, index: int, predicted: Sequence[Detection], view: Optional[np.ndarray]) -> FarFieldDecision:
        s = self.schedule
        periodic = index % s.every == 0
        if s.policy == "every":
            return FarFieldDecision.AUTO
        if s.policy == "every_k":
            return FarFieldDecision.AUTO if periodic else FarFieldDecision.SKIP
        expected = view is not None and needs_far_field(predicted, np.asarray(view, dtype=np.float64), self.far_field)
        if expected or periodic:
            return FarFieldDecision.RUN
        return FarFieldDecision.AUTO if s.near_pass else FarFieldDecision.SKIP


class TrackLike(Protocol):
    """What ``predict_boxes`` reads of a track (rtm3d_core.tracking.Track has it)."""

    box: Detection
    velocity: np.ndarray  # [3] m/s along the current camera's axes


def predict_boxes(tracks: Sequence[TrackLike], dt: float, P: np.ndarray,
                  next_from_current: Optional[np.ndarray] = None) -> List[Detection]:
    """Where ``tracks`` (their last output) will be ``dt`` seconds later, in the next camera frame: each
    box moved by its velocity, then by ``next_from_current`` (4x4, the next camera's pose inverse
    times this one's: with a tracker fed ego poses, whose velocities are absolute), its 2D box
    projected again with ``P`` (a coasting track has none)."""
    T = None if next_from_current is None else np.asarray(next_from_current, dtype=np.float64)
    turn = 0.0 if T is None else float(np.arctan2(T[0, 2], T[0, 0]))  # R_y(a) R_y(ry) = R_y(a + ry)
    out: List[Detection] = []
    for track in tracks:
        box = track.box
        loc = np.asarray(box.location, dtype=np.float64) + float(dt) * np.asarray(track.velocity, dtype=np.float64)
        ry = float(box.rotation_y) + turn
        if T is not None:
            loc = T[:3, :3] @ loc + T[:3, 3]
        box2d = projected_box2d(P, loc[None], np.asarray(box.dimensions, dtype=np.float64)[None], ry)[0]
        out.append(dataclasses.replace(box, location=loc, rotation_y=ry, box2d=box2d))
    return out
