"""The state of one image stream behind each frame's :class:`FrameContext` (issue 24, items 4 and 5).

The Detector is a function of its inputs; what one frame may learn from the frames before it lives
here, kept by whoever owns the stream (the node's FrameProcessor, rtm3d-replay through it):

* the ground plane filtered over frames (rtm3d_core.solver.ground_filter.GroundFilter, setting
  ``ground_filter``): predicted to this frame's stamp (moved with the ego pose when there is one),
  handed to the Detector as the prior of the image's own estimate, updated with that estimate after;
* the far-field schedule (rtm3d_core.inference.far_field_schedule, setting ``far_field_schedule``):
  each frame's decision from the frame index and where the tracks of the last frame will be now.

Call :meth:`StreamContext.before` with the frame's stamp, camera and pose, pass its result to
``Detector.detect(..., context=)``, then :meth:`StreamContext.after` with the frame's tracks. A stamp
going back or jumping more than ``max_gap_s`` restarts both (as the tracker does).
"""
from __future__ import annotations

from typing import Any, Optional, Sequence, Tuple

import numpy as np

from rtm3d_core.inference.far_field import FarFieldDecision
from rtm3d_core.inference.far_field_schedule import FarFieldSchedule, FarFieldScheduler, predict_boxes
from rtm3d_core.inference.frame_context import FrameContext
from rtm3d_core.solver.ground_filter import GroundFilter

__all__ = ["StreamContext"]


class StreamContext:
    """Ground filter and far-field scheduler of one stream; ``needed`` is False when both are off."""

    def __init__(self, detector: Any, ground_filter: bool = False, schedule: Optional[FarFieldSchedule] = None,
                 max_gap_s: float = 1.0) -> None:
        """``detector``: a rtm3d_core.inference.detector.Detector (its ground_prior, far_field,
        far_field_view and last_ground); ``schedule`` None or ``every``: no scheduler (the pass runs
        whenever the first pass finds a far candidate, the Detector's own rule)."""
        self.detector = detector
        self.max_gap_s = float(max_gap_s)
        prior = detector.ground_prior() if ground_filter else None
        self.ground = GroundFilter(prior) if prior is not None else None
        self.scheduler = (FarFieldScheduler(schedule, detector.far_field)
                          if schedule is not None and schedule.policy != "every" else None)
        self._restart()

    @property
    def needed(self) -> bool:
        return self.ground is not None or self.scheduler is not None

    def _restart(self) -> None:
        self._index = 0
        self._last: Optional[Tuple[float, Optional[np.ndarray]]] = None  # (stamp, pose) of the last frame
        self._tracks: Sequence[Any] = ()

    def before(self, stamp_s: float, P: np.ndarray, image_size: Tuple[int, int],
               ego_pose: Optional[np.ndarray] = None) -> FrameContext:
        """This frame's context: the filtered ground's prior and the far-field decision."""
        stamp_s = float(stamp_s)
        if self._last is not None and not 0.0 <= stamp_s - self._last[0] <= self.max_gap_s:
            self._restart()  # a looped bag or a gap: the last frames say nothing of this one
        prior = self.ground.predict(stamp_s, ego_pose) if self.ground is not None else None
        decision = FarFieldDecision.AUTO
        if self.scheduler is not None:
            dt, motion = 0.0, None
            if self._last is not None:
                dt = stamp_s - self._last[0]
                previous = self._last[1]
                if ego_pose is not None and previous is not None:  # next_from_current: this camera from the last
                    motion = np.linalg.solve(np.asarray(ego_pose, dtype=np.float64), previous)
            predicted = predict_boxes(self._tracks, dt, P, motion) if self._tracks else []
            decision = self.scheduler.decide(self._index, predicted, self.detector.far_field_view(image_size, P))
        self._last = (stamp_s, None if ego_pose is None else np.asarray(ego_pose, dtype=np.float64))
        return FrameContext(prior, decision)

    def after(self, tracks: Sequence[Any] = ()) -> None:
        """After the frame's detection: the ground filter takes the image's estimate, the scheduler
        keeps the frame's tracks (rtm3d_core.tracking.Track: box and camera-frame velocity)."""
        if self.ground is not None:
            self.ground.update(self.detector.last_ground)
        self._tracks = tuple(tracks)
        self._index += 1
