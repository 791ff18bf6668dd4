"""Prediction heads: 3x3 conv (head_width) + ReLU + 1x1 conv, CenterNet style."""
from __future__ import annotations

import math

import torch
from torch import nn

# Bias of heatmap logits so that sigmoid(bias) = 0.1 at the start: the focal loss then starts
# near its equilibrium for the (overwhelmingly) negative pixels (CenterNet / RetinaNet prior).
HEATMAP_BIAS = -math.log((1.0 - 0.1) / 0.1)  # -2.19


class Head(nn.Module):
    """One head; ``heatmap=True`` initialises the output bias for the focal loss."""

    def __init__(self, in_channels: int, out_channels: int, width: int, heatmap: bool = False) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, width, 3, padding=1, bias=True)
        self.relu = nn.ReLU(inplace=True)
        self.out = nn.Conv2d(width, out_channels, 1, bias=True)
        # PyTorch's default conv weight init (as CenterNet); only the output bias is set: the
        # focal-loss prior for heatmaps, zero for regressions.
        nn.init.constant_(self.out.bias, HEATMAP_BIAS if heatmap else 0.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        hidden = self.relu(self.conv(x))
        if torch.is_autocast_enabled(hidden.device.type):
            # The output layer in fp32 under autocast: a bf16 output carries 8 significant bits, so
            # log depth near 3.5 (33 m) would come out in steps of 0.016 (1.6 % of the depth) and
            # heatmap logits in steps of 0.03; the layer is a small share of the head's work.
            with torch.autocast(hidden.device.type, enabled=False):
                return self.out(hidden.float())
        return self.out(hidden)
