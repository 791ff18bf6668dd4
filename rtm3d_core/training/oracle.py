"""The outputs a perfect network would give for a set of training targets.

Used to test the decoder and solver end to end without a trained model (targets -> decode -> solve
must give the labelled boxes back) and to time decoding on realistic object counts.
"""
from __future__ import annotations

from typing import Dict

import numpy as np
import torch

from rtm3d_core.core.encoding import orientation_vector

_EPS = 1e-4


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, _EPS, 1 - _EPS)
    return np.log(p / (1 - p))


def oracle_outputs(targets: Dict[str, np.ndarray], per_keypoint_offsets: bool = True) -> Dict[str, torch.Tensor]:
    """Network-output dict [1, ch, H/4, W/4] (heatmaps as logits) reproducing ``targets`` exactly
    at the object cells (regressions) and everywhere (heatmaps).

    ``per_keypoint_offsets=False`` gives the paper's shared 2-channel vertex offset, where keypoints
    sharing a cell overwrite each other (the last written wins), as in training."""
    ho, wo = targets["main_center"].shape[-2:]
    mask = targets["mask"] > 0
    idx = targets["indices"][mask]
    ys, xs = np.divmod(idx, wo)
    m = int(mask.sum())

    def dense(channels: int, values: np.ndarray) -> np.ndarray:
        out = np.zeros((channels, ho, wo), np.float32)
        out[:, ys, xs] = values.reshape(m, channels).T
        return out

    alpha = targets["alpha"][mask]
    k = targets["vertex_mask"].shape[1]
    vmask = targets["vertex_mask"][mask] > 0
    vidx = targets["vertex_indices"][mask][vmask]
    vy, vx = np.divmod(vidx, wo)
    if per_keypoint_offsets:
        vo = np.zeros((2 * k, ho, wo), np.float32)
        channel = np.nonzero(vmask)[1]
        vo[2 * channel, vy, vx] = targets["vertex_offset"][mask][vmask][:, 0]
        vo[2 * channel + 1, vy, vx] = targets["vertex_offset"][mask][vmask][:, 1]
    else:
        vo = np.zeros((2, ho, wo), np.float32)
        vo[:, vy, vx] = targets["vertex_offset"][mask][vmask].T
    outputs = {
        "main_center": _logit(targets["main_center"]).astype(np.float32),
        "vertex_heatmap": _logit(targets["vertex_heatmap"]).astype(np.float32),
        "vertex_coords": dense(18, targets["vertex_coords"][mask]),
        "center_offset": dense(2, targets["center_offset"][mask]),
        "vertex_offset": vo,
        "dimensions": dense(3, targets["dimensions"][mask]),
        "orientation": dense(8, orientation_vector(alpha)),
        "depth": dense(1, targets["depth"][mask]),
    }
    return {k: torch.from_numpy(v)[None] for k, v in outputs.items()}
