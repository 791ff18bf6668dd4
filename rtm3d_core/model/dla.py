"""DLA-34 backbone (Yu et al., "Deep Layer Aggregation") with the public checkpoint's module names.

Attribute names follow the reference implementation so the ImageNet checkpoint
``dla34-ba72cf86.pth`` (keys ``base_layer.0.weight``, ``level0.0.weight``,
``level2.tree1.conv1.weight``, ``level2.root.conv.weight``, ``level3.tree1.tree1.conv1.weight``,
``level3.project.0.weight``, ``fc.weight``, ...) loads key for key; ``fc.*`` is ignored on load.

Only the classification trunk is here. The up-path is the paper's neck (rtm3d_core.model.neck),
shared with ResNet-18: the paper describes one bilinear + 1x1 up-sampling neck for both backbones,
so CenterNet's DLA-up / IDA-up with deformable convolutions is not used at all (no deformable
convolutions anywhere: plain torch has no DCNv2, and the paper's text does not call for them).
"""
from __future__ import annotations

from typing import List, Optional

import torch
from torch import nn


class BasicBlock(nn.Module):
    """3x3-3x3 residual block whose shortcut is supplied by the enclosing Tree."""

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor, residual: Optional[torch.Tensor] = None) -> torch.Tensor:
        residual = x if residual is None else residual
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + residual)


class Root(nn.Module):
    """Aggregation node: 1x1 conv over the concatenated children (no residual in DLA-34)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1, bias=False)
        self.bn = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, *children: torch.Tensor) -> torch.Tensor:
        return self.relu(self.bn(self.conv(torch.cat(children, 1))))


class Tree(nn.Module):
    """Hierarchical deep aggregation tree of BasicBlocks.

    ``root_dim`` counts the channels that reach this tree's root: its two children plus, with
    ``level_root``, the down-sampled input, plus the earlier children handed down by the parent.
    """

    def __init__(
        self,
        levels: int,
        in_channels: int,
        out_channels: int,
        stride: int = 1,
        level_root: bool = False,
        root_dim: int = 0,
    ) -> None:
        super().__init__()
        if root_dim == 0:
            root_dim = 2 * out_channels
        if level_root:
            root_dim += in_channels
        self.levels = levels
        self.level_root = level_root
        self.tree1: nn.Module
        self.tree2: nn.Module
        if levels == 1:
            self.tree1 = BasicBlock(in_channels, out_channels, stride)
            self.tree2 = BasicBlock(out_channels, out_channels, 1)
            self.root = Root(root_dim, out_channels)
        else:
            self.tree1 = Tree(levels - 1, in_channels, out_channels, stride, root_dim=0)
            self.tree2 = Tree(levels - 1, out_channels, out_channels, root_dim=root_dim + out_channels)
        self.downsample = nn.MaxPool2d(stride, stride=stride) if stride > 1 else None
        # Built for every tree whose channels change so the checkpoint keys match, but only used
        # where the first child is a block (levels == 1); deeper trees project inside tree1 (the
        # reference code computes and discards it there).
        self.project: Optional[nn.Sequential] = None
        if in_channels != out_channels:
            self.project = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, bias=False), nn.BatchNorm2d(out_channels)
            )

    def forward(self, x: torch.Tensor, children: Optional[List[torch.Tensor]] = None) -> torch.Tensor:
        children = [] if children is None else children
        bottom = self.downsample(x) if self.downsample is not None else x
        if self.level_root:
            children.append(bottom)
        if self.levels == 1:
            residual = self.project(bottom) if self.project is not None else bottom
            x1 = self.tree1(x, residual)
            x2 = self.tree2(x1)
            return self.root(x2, x1, *children)
        x1 = self.tree1(x)
        children.append(x1)
        return self.tree2(x1, children=children)


def _conv_level(in_channels: int, channels: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, channels, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(channels),
        nn.ReLU(inplace=True),
    )


class DLA34(nn.Module):
    """DLA-34 trunk returning level2..level5: strides 4, 8, 16, 32 with 64, 128, 256, 512 ch."""

    out_channels = (64, 128, 256, 512)
    out_strides = (4, 8, 16, 32)

    def __init__(self) -> None:
        super().__init__()
        channels = (16, 32, 64, 128, 256, 512)
        self.base_layer = nn.Sequential(
            nn.Conv2d(3, channels[0], 7, padding=3, bias=False), nn.BatchNorm2d(channels[0]), nn.ReLU(inplace=True)
        )
        self.level0 = _conv_level(channels[0], channels[0])
        self.level1 = _conv_level(channels[0], channels[1], stride=2)
        self.level2 = Tree(1, channels[1], channels[2], 2, level_root=False)
        self.level3 = Tree(2, channels[2], channels[3], 2, level_root=True)
        self.level4 = Tree(2, channels[3], channels[4], 2, level_root=True)
        self.level5 = Tree(1, channels[4], channels[5], 2, level_root=True)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> List[torch.Tensor]:
        x = self.level1(self.level0(self.base_layer(x)))
        c2 = self.level2(x)
        c3 = self.level3(c2)
        c4 = self.level4(c3)
        c5 = self.level5(c4)
        return [c2, c3, c4, c5]
