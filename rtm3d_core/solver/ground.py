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

How much it gains on the demo model (the height error against the fixed plane's, and the AP an
oracle height would give) is measured in the README's "our choices", not here: figures of one
model go stale with every retraining.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

__all__ = ["GroundEstimate", "estimate_ground", "OUTLIER_SIGMAS", "ESTIMATE_ROUNDS"]

#: An object's height further than this many sigmas from the current estimate is not used.
OUTLIER_SIGMAS = 3.0
#: Rounds of (weighted mean, outlier test); the set of objects used settles in two or three.
ESTIMATE_ROUNDS = 3


@dataclass(frozen=True)
class GroundEstimate:
    """One image's ground plane y = height (metres below the camera, the rectified frame's y)."""

    height: float
    sigma: float  # standard deviation of the estimate (the prior's with no object)
    objects: int  # objects it rests on

    def describe(self) -> str:
        return f"ground {self.height:.3f} m +- {self.sigma:.3f} from {self.objects} object(s)"


def estimate_ground(bottom_y: np.ndarray, variance: np.ndarray, prior_height: float, prior_sigma: float,
                    usable: Optional[np.ndarray] = None) -> GroundEstimate:
    """The ground height of one image from its objects' bottom heights ``bottom_y`` [N] (metres) with
    variances ``variance`` [N] (m^2, each object's own spread included) and the prior
    N(``prior_height``, ``prior_sigma``^2); ``usable`` [N] bool selects the objects that may take part
    (all finite ones by default). Never raises: a non-finite height or variance is not used."""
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
    return GroundEstimate(height=height, sigma=float(np.sqrt(1.0 / info)), objects=int(used.sum()))
