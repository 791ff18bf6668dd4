"""Keypoint Feature Pyramid Network (paper Sec. 3.1, eq. 1).

Each neck scale f (strides 16, 8, 4) predicts its own keypoint score map; the maps are resized to
the largest scale (stride 4), giving f^, and fused per pixel as

    S_score = sum_f f^ * softmax_f(f^)

i.e. a soft-max over scales, taken independently for every pixel and every keypoint channel
(the paper does not say whether the softmax is per channel; per channel lets each keypoint type
choose its own scale, and costs nothing). Score maps are logits; the fused map is a convex
combination of logits and therefore a logit too.
"""
from __future__ import annotations

from typing import List, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from .heads import Head


def kfpn_fuse(score_maps: Sequence[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
    """Fuse per-scale score maps [B, K, h_f, w_f]; the LAST one sets the output size.

    Returns (score [B, K, H, W], weights [F, B, K, H, W]) with weights summing to 1 over F.
    """
    size = score_maps[-1].shape[-2:]
    resized = torch.stack(
        [m if m.shape[-2:] == size else F.interpolate(m, size=size, mode="bilinear", align_corners=False)
         for m in score_maps]
    )
    weights = torch.softmax(resized, dim=0)
    return (resized * weights).sum(0), weights


class KFPNHead(nn.Module):
    """One keypoint heatmap head per neck scale, fused with :func:`kfpn_fuse`."""

    def __init__(self, in_channels: Sequence[int], out_channels: int, width: int) -> None:
        super().__init__()
        self.scales = nn.ModuleList(Head(c, out_channels, width, heatmap=True) for c in in_channels)

    def forward_with_weights(self, features: List[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
        return kfpn_fuse([head(f) for head, f in zip(self.scales, features)])

    def forward(self, features: List[torch.Tensor]) -> torch.Tensor:
        return self.forward_with_weights(features)[0]
