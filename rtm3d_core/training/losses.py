"""RTM3D multi-task loss (paper Sec. 3.1, 'Training').

L = w_main L_kp^C + w_kpver L_kp^9 + w_ver L_ver + w_dim L_D + w_ori L_ori + w_Z L_Z
    + w_off^m L_off^m + w_off^v L_off^v

with the CenterNet focal loss on both heatmaps, L1 on vertex coordinates and both offsets, L2 on
the encoded dimensions and on log depth, and the multi-bin orientation loss. Every regression loss
is the mean over the supervised (masked-in) scalars, CenterNet's normalisation; the focal loss is
normalised by the number of positive pixels. A head absent from the outputs (disabled in
ModelConfig) contributes nothing. Targets are the batched dict of rtm3d_core.training.targets.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from rtm3d_core.core.config import LossConfig
from rtm3d_core.core.encoding import NUM_BINS

PROB_EPS = 1e-4  # the heatmap contract's sigmoid clamp


def heatmap_probabilities(logits: torch.Tensor) -> torch.Tensor:
    """Scores from heatmap logits, clamped as the output contract says."""
    return torch.sigmoid(logits).clamp(PROB_EPS, 1.0 - PROB_EPS)


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CenterNet's penalty-reduced pixel-wise focal loss, normalised by the positive count.

    Positives are the pixels where ``target`` is exactly 1 (the drawn Gaussian peaks).
    """
    p = heatmap_probabilities(logits)
    pos = target.eq(1).to(p.dtype)
    neg = 1.0 - pos
    pos_loss = (torch.log(p) * (1 - p).pow(alpha) * pos).sum()
    neg_loss = (torch.log(1 - p) * p.pow(alpha) * (1 - target).pow(beta) * neg).sum()
    num_pos = pos.sum()
    return -(pos_loss + neg_loss) / num_pos.clamp(min=1.0)


def gather_at(feature: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Values of ``feature`` [B, C, H, W] at flat cell indices ``index`` [B, M] -> [B, M, C]."""
    b, c, h, w = feature.shape
    flat = feature.reshape(b, c, h * w)
    idx = index.long().unsqueeze(1).expand(b, c, index.shape[1])
    return flat.gather(2, idx).transpose(1, 2)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mask = mask.to(values.dtype)
    return (values * mask).sum() / mask.sum().clamp(min=1.0)


def masked_l1(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean |pred - target| over the entries where ``mask`` (broadcastable) is 1."""
    mask = mask.expand_as(pred) if mask.shape != pred.shape else mask
    return _masked_mean((pred - target).abs(), mask)


def masked_l2(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mask = mask.expand_as(pred) if mask.shape != pred.shape else mask
    return _masked_mean((pred - target) ** 2, mask)


def multibin_loss(pred: torch.Tensor, bins: torch.Tensor, residual: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Multi-bin orientation loss. pred [B, M, 8], bins [B, M, 2] {0,1}, residual [B, M, 2], mask [B, M].

    Per bin: cross-entropy of the 2 classification logits over all objects, plus L1 between the
    predicted (sin, cos) and those of the residual for the objects whose angle lies in the bin.
    """
    total = pred.new_zeros(())
    valid = mask > 0
    for b in range(NUM_BINS):
        logits = pred[..., 4 * b : 4 * b + 2][valid]
        if logits.numel():
            total = total + F.cross_entropy(logits, bins[..., b][valid].long())
        in_bin = valid & (bins[..., b] > 0)
        sc = pred[..., 4 * b + 2 : 4 * b + 4][in_bin]
        if sc.numel():
            r = residual[..., b][in_bin]
            total = total + (sc - torch.stack([torch.sin(r), torch.cos(r)], -1)).abs().mean()
    return total


class RTM3DLoss(nn.Module):
    """forward(outputs, targets) -> (total loss tensor, {part: float} incl. 'total').

    Parts are the unweighted losses; 'total' is the weighted sum (LossConfig).
    """

    def __init__(self, config: Optional[LossConfig] = None) -> None:
        super().__init__()
        self.config = config if config is not None else LossConfig()

    def forward(self, outputs: Dict[str, torch.Tensor],
                targets: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Dict[str, float]]:
        cfg = self.config
        parts: Dict[str, torch.Tensor] = {}
        mask = targets["mask"].float()
        if "main_center" in outputs:
            parts["main_center"] = focal_loss(outputs["main_center"], targets["main_center"], cfg.focal_alpha,
                                              cfg.focal_beta)
        if "vertex_heatmap" in outputs:
            parts["vertex_heatmap"] = focal_loss(outputs["vertex_heatmap"], targets["vertex_heatmap"], cfg.focal_alpha,
                                                 cfg.focal_beta)
        idx = targets["indices"]
        if "vertex_coords" in outputs:
            parts["vertex_coords"] = masked_l1(
                gather_at(outputs["vertex_coords"], idx), targets["vertex_coords"],
                targets["vertex_coords_mask"] * mask[..., None]
            )
        if "center_offset" in outputs:
            parts["center_offset"] = masked_l1(gather_at(outputs["center_offset"], idx), targets["center_offset"],
                                               mask[..., None])
        if "vertex_offset" in outputs:
            vidx = targets["vertex_indices"]
            b, m, k = vidx.shape
            offsets = outputs["vertex_offset"]
            pred = gather_at(offsets, vidx.reshape(b, m * k)).reshape(b, m, k, -1)
            if offsets.shape[1] == 2 * k:  # per-keypoint maps: keypoint j reads channels 2j, 2j+1
                pred = pred.reshape(b, m, k, k, 2).diagonal(dim1=2, dim2=3).permute(0, 1, 3, 2)
            vmask = (targets["vertex_mask"] * mask[..., None])[..., None]
            parts["vertex_offset"] = masked_l1(pred, targets["vertex_offset"], vmask)
        if "dimensions" in outputs:
            parts["dimensions"] = masked_l2(gather_at(outputs["dimensions"], idx), targets["dimensions"],
                                            mask[..., None])
        if "orientation" in outputs:
            parts["orientation"] = multibin_loss(
                gather_at(outputs["orientation"], idx), targets["orientation_bin"], targets["orientation_residual"],
                mask
            )
        if "depth" in outputs:
            parts["depth"] = masked_l2(gather_at(outputs["depth"], idx)[..., 0], targets["depth"], mask)
        if not parts:
            raise ValueError("RTM3DLoss: outputs hold none of the known heads")
        total = sum(getattr(cfg, name) * value for name, value in parts.items())
        logged = {name: float(value.detach()) for name, value in parts.items()}
        logged["total"] = float(total.detach())
        return total, logged
