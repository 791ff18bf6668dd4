"""The authors' ResNet up-path (their released KM3D / RTM3D++ ResNet-18), written from reading
src/lib/models/networks/msra_resnet.py of Banconxuan/RTM3D (itself the "simple baseline" of Xiao et
al. that CenterNet uses).

From the stride-32 map, three transposed convolutions (4x4, stride 2, padding 1, no bias), each with
BatchNorm + ReLU, up-sample to stride 4 with 256 channels; every head reads that one map. The layers
sit in one ``nn.Sequential`` named ``deconv_layers`` (conv, BN, ReLU three times: indices 0/1, 3/4,
6/7 hold weights), so the authors' keys ``deconv_layers.N.*`` are ours under ``neck.``.
"""
from __future__ import annotations

from typing import List, Sequence

import torch
from torch import nn

DECONV_CHANNELS = (256, 256, 256)


class DeconvNeck(nn.Module):
    """Backbone maps [stride 4, 8, 16, 32] -> [stride 4 map] (``channels[-1]`` channels)."""

    def __init__(self, backbone_channels: Sequence[int], channels: Sequence[int] = DECONV_CHANNELS) -> None:
        super().__init__()
        self.channels = (int(channels[-1]),)
        layers: List[nn.Module] = []
        in_channels = int(backbone_channels[-1])
        for out_channels in channels:
            layers += [nn.ConvTranspose2d(in_channels, out_channels, 4, stride=2, padding=1, bias=False),
                       nn.BatchNorm2d(out_channels), nn.ReLU(inplace=True)]
            in_channels = out_channels
        self.deconv_layers = nn.Sequential(*layers)
        # The authors' initialisation (matters only for training from scratch): N(0, 0.001) weights.
        for m in self.deconv_layers:
            if isinstance(m, nn.ConvTranspose2d):
                nn.init.normal_(m.weight, std=0.001)

    def forward(self, features: List[torch.Tensor]) -> List[torch.Tensor]:
        return [self.deconv_layers(features[-1])]
