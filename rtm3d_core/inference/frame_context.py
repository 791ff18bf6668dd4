"""What a caller knows about a frame before the Detector sees it: the per-call inputs of ``Detector.detect``.

    context = FrameContext(ground=ground_filter.predict(stamp, pose), far_field=scheduler.decide(...))
    detections, timing = detector.detect(image_bgr, P, decode=..., context=context)

Both come from state kept across frames by the caller (rtm3d_core.solver.ground_filter.GroundFilter,
rtm3d_core.inference.far_field_schedule.FarFieldScheduler), so the Detector itself stays a function of
its inputs: the same frame with the same context gives the same boxes, whoever calls it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from rtm3d_core.inference.far_field import FarFieldDecision
from rtm3d_core.solver.ground import GroundPrior

__all__ = ["FrameContext"]


@dataclass(frozen=True)
class FrameContext:
    """``ground``: the ground plane's prior for this frame (None: the detector's configured one, the
    checkpoint's or ``camera_height``); with the per-image estimate it is that estimate's prior, with
    the fixed plane the plane itself; ignored when the solver has no ground term. ``far_field``:
    whether the far-field pass runs (AUTO: when the first pass found a far candidate, as without a
    context; ignored when the pass is off)."""

    ground: Optional[GroundPrior] = None
    far_field: FarFieldDecision = FarFieldDecision.AUTO

    def __post_init__(self) -> None:
        if self.ground is not None and not isinstance(self.ground, GroundPrior):
            raise TypeError(f"FrameContext.ground must be a GroundPrior or None, got {type(self.ground).__name__}")
        object.__setattr__(self, "far_field", FarFieldDecision.parse(self.far_field))
