"""The paper's up-sampling neck (Sec. 3.1, 'Backbone').

From the stride-32 bottleneck, three stages each up-sample x2 bilinearly, concatenate the
backbone map of the new resolution and fuse with 1x1 convolutions, giving 256, 128 and 64
channels at strides 16, 8 and 4.

The paper's sentence allows several orders; this one reads it as: the low-level map gets "one 1x1
convolutional layer for channel dimension reduction" (``lateral``) and the up-sampling's "1x1
convolutional layer" (``fuse``) runs after the concatenation, so every stage has exactly the
paper's two 1x1 convs. All convs are followed by BatchNorm + ReLU (not stated in the paper; it
keeps the neck trainable from scratch at the paper's learning rate).
"""
from __future__ import annotations

from typing import List, Sequence

import torch
import torch.nn.functional as F
from torch import nn

NECK_CHANNELS = (256, 128, 64)


def conv1x1_bn_relu(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 1, bias=False), nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True)
    )


class UpStage(nn.Module):
    """x2 bilinear up-sampling of ``x`` fused with the (reduced) backbone map ``skip``."""

    def __init__(self, in_channels: int, skip_channels: int, out_channels: int) -> None:
        super().__init__()
        self.lateral = conv1x1_bn_relu(skip_channels, out_channels)
        self.fuse = conv1x1_bn_relu(in_channels + out_channels, out_channels)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        # Up-sample to the skip's exact size (x2 for inputs that are multiples of 32).
        up = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.fuse(torch.cat([up, self.lateral(skip)], 1))


class UpsampleNeck(nn.Module):
    """Backbone maps [stride 4, 8, 16, 32] -> neck maps [stride 16, 8, 4] (256, 128, 64 ch)."""

    def __init__(self, backbone_channels: Sequence[int], channels: Sequence[int] = NECK_CHANNELS) -> None:
        super().__init__()
        c4, c8, c16, c32 = backbone_channels
        self.channels = tuple(channels)
        self.up1 = UpStage(c32, c16, channels[0])
        self.up2 = UpStage(channels[0], c8, channels[1])
        self.up3 = UpStage(channels[1], c4, channels[2])

    def forward(self, features: List[torch.Tensor]) -> List[torch.Tensor]:
        f4, f8, f16, f32 = features
        p16 = self.up1(f32, f16)
        p8 = self.up2(p16, f8)
        p4 = self.up3(p8, f4)
        return [p16, p8, p4]
