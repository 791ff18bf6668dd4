"""A second look at the far field: the centre of the image at twice the resolution (not in the paper).

Where a small object's box goes wrong is its depth, and the part of that error that comes from the
keypoints grows with distance: at 640x192 a pedestrian 30 m away is 5 output cells tall and a
tenth of a cell on its feet is 0.6 % of its distance. The paper's remedy is a 1280x384 input, four
times the cost of every frame. This runs the same network a second time on the central part of the
view only, resampled ``zoom`` times larger about the principal point (the network input's own size,
the principal point where the first pass has it): to the network that is the training camera with
every object ``zoom`` times closer, so its depth output is multiplied by ``zoom``; its keypoints
are ``zoom`` times finer in the image.

Of the classes in ``FarFieldConfig.classes``, a first-pass detection beyond ``min_depth`` whose box
lies in the zoomed view is replaced by the second pass's detection of it (same class, 2D overlap
above ``MATCH_IOU``); a second-pass detection beyond ``min_depth`` with no first-pass counterpart is
added. Everything else is the first pass's. The second pass is skipped when the first found no
object of those classes beyond ``SKIP_FRACTION`` x ``min_depth`` in the view, and it solves its
boxes on the first pass's ground estimate (rtm3d_core.solver.ground: the whole image's objects know it
best).

The defaults were chosen on two sets the model never trained on: the 600 val frames of its
training data and 300 frames of seed 4242 (moderate loose AP_BEV, with the per-image ground;
``python benchmarks/far_field.py``): Car / Pedestrian / Cyclist without the pass 67.8 / 27.4 / 47.3
and 68.8 / 29.4 / 43.1; with it (every class, beyond 25 m) 72.1 / 30.9 / 55.7 and 69.9 / 33.1 /
53.7. Beyond 30 or 35 m instead: within +-2 for pedestrians, 2-6 lower for cyclists; pedestrians and
cyclists only: the same for them, cars 1-4 lower. The second pass ran on 87 % of those frames (60 %
for pedestrians and cyclists only): the network's cost per frame nearly doubles; ``zoom`` 0 is one
pass.

Whether a frame gets the second pass may also be decided by the caller, per call
(:class:`FarFieldDecision` in ``rtm3d_core.inference.frame_context.FrameContext``): AUTO is the rule
above, RUN runs it whatever the first pass found, SKIP leaves it out. Who decides across frames:
rtm3d_core.inference.far_field_schedule.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

from rtm3d_core.core.config import ConfigError, SolverConfig
from rtm3d_core.core.detection import Detection
from rtm3d_core.solver.ground import GroundEstimate
from rtm3d_core.core.preprocess import InputTransform

__all__ = ["FarFieldConfig", "FarFieldDecision", "far_field_transform", "view_box", "needs_far_field",
           "merge_far_field", "far_field_solver", "MATCH_IOU", "SKIP_FRACTION"]

#: Two detections of one class whose 2D boxes overlap more than this are the same object.
MATCH_IOU = 0.5
#: The second pass runs when the first found a candidate beyond this share of min_depth: an object
#: the first pass puts a little too close may still be beyond min_depth.
SKIP_FRACTION = 0.8


@dataclass(frozen=True)
class FarFieldConfig:
    """The far-field pass of the Detector (module docstring); ``zoom`` <= 1 or no class: off."""

    zoom: float = 2.0
    min_depth: float = 25.0  # metres (camera z of the box)
    classes: Tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
    border: float = 4.0  # pixels of the caller's image a box must keep from the view's edges

    def __post_init__(self) -> None:
        object.__setattr__(self, "classes", tuple(str(c) for c in self.classes))
        if not (np.isfinite(self.zoom) and 0.0 <= self.zoom <= 4.0):
            raise ConfigError(f"far-field zoom must be in [0, 4] (0 or 1 = off), got {self.zoom}")
        if not (np.isfinite(self.min_depth) and self.min_depth >= 0.0):
            raise ConfigError(f"far-field min_depth must be >= 0 metres, got {self.min_depth}")

    @property
    def enabled(self) -> bool:
        return self.zoom > 1.0 and bool(self.classes)

    def describe(self) -> str:
        if not self.enabled:
            return "far-field pass off"
        return (f"far-field pass: the view's centre at {self.zoom:g}x for {', '.join(self.classes)} "
                f"beyond {self.min_depth:g} m")


class FarFieldDecision(str, Enum):
    """Whether one frame gets the far-field pass (when the pass is on at all)."""

    AUTO = "auto"  # when the first pass found a far candidate in the view (needs_far_field)
    RUN = "run"  # whatever the first pass found (a track expects a far object; a periodic look)
    SKIP = "skip"  # one pass

    @classmethod
    def parse(cls, value: Union[str, "FarFieldDecision"]) -> "FarFieldDecision":
        """ConfigError naming the choices for anything else."""
        try:
            return cls(value.value if isinstance(value, cls) else str(value).lower())
        except ValueError:
            raise ConfigError(f"far-field decision must be one of {', '.join(m.value for m in cls)}, "
                              f"got {value!r}") from None


def far_field_transform(base: InputTransform, principal_point: Sequence[float], zoom: float) -> InputTransform:
    """``base``'s network input zoomed ``zoom`` times about the principal point (cx, cy) of the
    caller's image: the same input size, the principal point on the same input pixel."""
    s1, s2 = base.scale, base.scale * zoom
    c = np.asarray(principal_point, dtype=np.float64)
    at = s1 * (c + 0.5) - 0.5 - np.asarray(base.offset, np.float64)  # its input pixel in the first pass
    offset = np.round(s2 * (c + 0.5) - 0.5 - at).astype(int)
    return InputTransform(scale=s2, original_size=tuple(base.original_size), input_size=tuple(base.input_size),
                          offset=(int(offset[0]), int(offset[1])))


def view_box(transform: InputTransform) -> np.ndarray:
    """(x1, y1, x2, y2) in the caller's image pixels that ``transform``'s input covers."""
    W, H = transform.input_size
    return transform.input_to_original(np.array([[-0.5, -0.5], [W - 0.5, H - 0.5]])).reshape(-1)


def _inside(d: Detection, box: np.ndarray, border: float) -> bool:
    b = np.asarray(d.box2d, dtype=np.float64)
    return bool(b[0] >= box[0] + border and b[1] >= box[1] + border and b[2] <= box[2] - border
                and b[3] <= box[3] - border)


def _owned(d: Detection, box: np.ndarray, cfg: FarFieldConfig, depth: float) -> bool:
    return d.class_name in cfg.classes and float(d.location[2]) >= depth and _inside(d, box, cfg.border)


def needs_far_field(near: Sequence[Detection], box: np.ndarray, cfg: FarFieldConfig) -> bool:
    """Whether the first pass found a candidate for the far-field pass in its view ``box``."""
    return cfg.enabled and any(_owned(d, box, cfg, SKIP_FRACTION * cfg.min_depth) for d in near)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    x0, y0 = np.maximum(a[:2], b[:2])
    x1, y1 = np.minimum(a[2:], b[2:])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def _best_match(d: Detection, others: Sequence[Detection], taken: frozenset = frozenset()) -> Optional[int]:
    """Index of the same-class detection overlapping ``d`` most, above MATCH_IOU, not in ``taken``
    (None: none)."""
    best, best_iou = None, MATCH_IOU
    for k, o in enumerate(others):
        if o.class_name == d.class_name and k not in taken:
            iou = _iou(np.asarray(d.box2d, float), np.asarray(o.box2d, float))
            if iou > best_iou:
                best, best_iou = k, iou
    return best


def merge_far_field(near: Sequence[Detection], far: Sequence[Detection], box: np.ndarray,
                    cfg: FarFieldConfig) -> List[Detection]:
    """The first pass's detections ``near`` with the far-field pass's ``far`` (view ``box``) merged in:
    see the module docstring. Order: the first pass's, then the added ones."""
    candidates = [f for f in far if f.class_name in cfg.classes and _inside(f, box, cfg.border)]
    used = set()
    out: List[Detection] = []
    for d in near:
        if _owned(d, box, cfg, cfg.min_depth):
            k = _best_match(d, candidates, frozenset(used))
            if k is not None:
                used.add(k)
                out.append(candidates[k])
                continue
        out.append(d)
    kept = list(out)
    for i, f in enumerate(candidates):
        if i not in used and float(f.location[2]) >= cfg.min_depth and _best_match(f, kept) is None:
            out.append(f)
    return out


def far_field_solver(solver: SolverConfig, ground: Optional[GroundEstimate]) -> SolverConfig:
    """The solver settings of the far-field pass: the first pass's ground estimate as a fixed plane
    (its spread the objects' own plus the estimate's), else the first pass's settings."""
    if ground is None or not solver.ground_from_image:
        return solver
    return replace(solver, ground_per_image=False, ground_height=ground.height,
                   ground_sigma=float(np.hypot(solver.ground_object_sigma, ground.sigma)))
