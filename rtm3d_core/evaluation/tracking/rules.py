"""KITTI tracking's rules for what counts: the evaluated classes, their distractors, and which ground
truth and which predictions are left out of the score (as TrackEval's Kitti2DBox applies them).

Per evaluated class and frame:

1. Ground truth of the class and of its *distractor* classes is taken (Car: Van; Pedestrian: Person,
   KITTI tracking's sitting person, also spelt Person_sitting), and the predictions of the class.
   Types are compared case-blind; rows with a negative track id other than DontCare are skipped.
2. Predictions are matched one-to-one to that ground truth (Hungarian, similarity >= 0.5). A prediction
   matched to a ground truth that is *ignored* -- a distractor, occluded more than ``max_occlusion``
   (3 = unknown), truncated more than ``max_truncation`` (levels 1 and 2), or, with a depth limit,
   farther than ``max_depth`` -- is dropped: neither a true nor a false positive.
3. A prediction matched to nothing is dropped when its 2D box is at most ``min_height`` pixels tall,
   when more than ``dontcare_ioa`` of its 2D box lies inside one DontCare region, or, with a depth
   limit, when it is farther than ``max_depth``.
4. The ignored ground truth is then removed; what remains is scored.

Cyclist is not among TrackEval's KITTI classes (KITTI's own tracking benchmark scores Car and
Pedestrian); here it follows the same rules with no distractor class, like Cyclist in KITTI's object
benchmark. The 2D filters (height, DontCare) apply under either similarity: they are conventions of
how KITTI was labelled, which are image-plane ones.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

#: The classes scored by default, in report order.
TRACKING_CLASSES: Tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
#: Per evaluated class, the ground-truth types whose matches are neither right nor wrong.
DISTRACTORS: Dict[str, Tuple[str, ...]] = {
    "Car": ("Van",),
    "Pedestrian": ("Person", "Person_sitting"),
    "Cyclist": (),
}


@dataclass(frozen=True)
class KittiTrackingRules:
    """The thresholds of :mod:`rtm3d_core.evaluation.tracking.rules` (KITTI / TrackEval values)."""

    max_occlusion: int = 2  # occlusion levels above it are ignored (3 = unknown)
    max_truncation: int = 0  # truncation levels above it are ignored (KITTI tracking: 0, 1, 2)
    min_height: float = 25.0  # pixels: unmatched predictions no taller are dropped
    dontcare_ioa: float = 0.5  # share of an unmatched prediction inside a DontCare region that drops it
    match_threshold: float = 0.5  # similarity needed for the matching of step 2
    max_depth: Optional[float] = None  # metres; None: no depth limit
    distractors: Dict[str, Tuple[str, ...]] = field(default_factory=lambda: dict(DISTRACTORS))

    def __post_init__(self) -> None:
        if self.max_depth is not None and not self.max_depth > 0:
            raise ValueError(f"max_depth must be positive (metres), got {self.max_depth}")

    def distractors_of(self, class_name: str) -> Tuple[str, ...]:
        """The distractor types of an evaluated class (none for a class not in the table)."""
        for name, types in self.distractors.items():
            if name.lower() == class_name.lower():
                return types
        return ()
