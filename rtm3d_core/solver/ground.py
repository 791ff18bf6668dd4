"""Each image's ground height, estimated from the image's own objects (not in the paper).

The solver's ground term (rtm3d_core.solver.solve) ties an object's depth to its bottom keypoints' image
rows through the camera's height above the road: a plane y = ground_height in the camera frame.
That height is not one number. A car's suspension, its load and the road's camber move it by a few
centimetres from frame to frame (KITTI's rig and ``rtm3d-synth`` alike), and the error is relative:
4 cm of 1.65 m is 2.4 % of every distance, 0.7 m at 30 m, more than a pedestrian's footprint allows
for a loose BEV overlap. All objects of one image share the offset, so it is estimated per image:

1. every object is solved *without* the ground term (keypoints, dimension, yaw and depth priors);
   each gives the height y_i of its bottom face, whose spread around the image's ground is measured
   per class on validation data (``SolverConfig.ground_free_sigma``, 4-5 cm on the demo model at
   any distance: a box fitted to its size is off in depth by a share of its distance, and its
   bottom's height by that share of the camera height);
2. those heights and the calibrated prior N(ground_height, ground_image_sigma^2) are combined into a
   precision-weighted mean; an object further than ``OUTLIER_SIGMAS`` sigmas from the estimate (a
   wrong depth, an object on a kerb or a trailer) is left out and the mean taken again;
3. every object is solved again with the ground term at the estimated height, its spread the
   objects' own plus the estimate's uncertainty.

An image without a usable object gets the prior (the fixed plane, as without this step). Both
spreads are measured from validation labels by rtm3d_core.training.calibrate; a checkpoint without them
keeps the fixed plane. The estimate costs a second solve of each image's objects.

The prior is the calibrated one, or a :class:`GroundPrior` the caller hands the Detector for the frame
(rtm3d_core.solver.ground_filter.GroundFilter: the estimates of the frames before, filtered). The
estimate also keeps what its objects alone say about the plane (``GroundEstimate.information`` and
``evidence``), as a tilted plane y = h - pitch * z when their depths are given: that is what such a
filter fuses, so that the prior is not counted twice.

How much it gains on the demo model (the height error against the fixed plane's, and the AP an
oracle height would give) is measured in the README's "our choices", not here: figures of one
model go stale with every retraining.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np

__all__ = ["GroundEstimate", "GroundPrior", "estimate_ground", "OUTLIER_SIGMAS", "ESTIMATE_ROUNDS"]

#: An object's height further than this many sigmas from the current estimate is not used.
OUTLIER_SIGMAS = 3.0
#: Rounds of (weighted mean, outlier test); the set of objects used settles in two or three.
ESTIMATE_ROUNDS = 3


@dataclass(frozen=True)
class GroundPrior:
    """The ground plane a frame's solve starts from: y = ``height`` metres below the camera with
    standard deviation ``sigma`` (the per-image estimate's prior, or the fixed plane without one)."""

    height: float
    sigma: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.height) and math.isfinite(self.sigma) and self.sigma > 0.0):
            raise ValueError(f"a ground prior needs a finite height and a sigma > 0, got {self.height!r} "
                             f"+- {self.sigma!r}")


@dataclass(frozen=True)
class GroundEstimate:
    """One image's ground plane y = height (metres below the camera, the rectified frame's y).

    ``information`` (hh, hp, pp) and ``evidence`` (h, p): what the objects alone (the prior left out)
    say about the tilted plane y = h - pitch * z (pitch in radians, > 0: the camera pitched down
    against the road), sum of w [1, -z] [1, -z]^T and sum of w y [1, -z] over the objects used, w the
    inverse of each one's variance; zero without an object, and the pitch terms zero when their
    depths were not given."""

    height: float
    sigma: float  # standard deviation of the estimate (the prior's with no object)
    objects: int  # objects it rests on
    information: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    evidence: Tuple[float, float] = (0.0, 0.0)
    candidates: int = 0  # usable objects before the outlier test (0: not recorded)

    @property
    def depth(self) -> float:
        """The objects' weighted mean depth (m; NaN without objects or depths): where ``height`` holds."""
        hh, hp, _ = self.information
        return -hp / hh if hh > 0 and hp != 0.0 else float("nan")

    def describe(self) -> str:
        return f"ground {self.height:.3f} m +- {self.sigma:.3f} from {self.objects} object(s)"


def estimate_ground(bottom_y: np.ndarray, variance: np.ndarray, prior_height: float, prior_sigma: float,
                    usable: Optional[np.ndarray] = None, depth: Optional[np.ndarray] = None) -> GroundEstimate:
    """The ground height of one image from its objects' bottom heights ``bottom_y`` [N] (metres) with
    variances ``variance`` [N] (m^2, each object's own spread included) and the prior
    N(``prior_height``, ``prior_sigma``^2); ``usable`` [N] bool selects the objects that may take part
    (all finite ones by default); ``depth`` [N] (their camera z, m) only goes into the estimate's
    ``information``, for a filter over frames. Never raises: a non-finite height or variance is not used."""
    y = np.asarray(bottom_y, dtype=np.float64).reshape(-1)
    var = np.asarray(variance, dtype=np.float64).reshape(-1)
    ok = np.isfinite(y) & np.isfinite(var) & (var > 0)
    if usable is not None:
        ok &= np.asarray(usable, dtype=bool).reshape(-1)
    prior_info = 1.0 / prior_sigma ** 2
    height, info, used = float(prior_height), prior_info, np.zeros_like(ok)
    for _ in range(ESTIMATE_ROUNDS):
        # The test compares an object with the estimate it is part of: its residual's variance is
        # its own plus the estimate's.
        used = ok & (np.abs(y - height) <= OUTLIER_SIGMAS * np.sqrt(np.where(ok, var, 1.0) + 1.0 / info))
        w = np.where(used, 1.0 / np.where(used, var, 1.0), 0.0)
        info = prior_info + float(w.sum())
        height = (prior_height * prior_info + float((w * np.where(used, y, 0.0)).sum())) / info
    return GroundEstimate(height=height, sigma=float(np.sqrt(1.0 / info)), objects=int(used.sum()),
                          **_evidence(np.where(used, y, 0.0), w, depth), candidates=int(ok.sum()))


def _evidence(y: np.ndarray, w: np.ndarray, depth: Optional[np.ndarray]) -> dict:
    """The objects' information on (h, pitch) of y = h - pitch * z: see GroundEstimate."""
    z = np.zeros_like(y) if depth is None else np.asarray(depth, dtype=np.float64).reshape(-1)
    z = np.where((w > 0) & np.isfinite(z), z, 0.0)
    return {"information": (float(w.sum()), float(-(w * z).sum()), float((w * z * z).sum())),
            "evidence": (float((w * y).sum()), float(-(w * y * z).sum()))}
