"""The official DLA-34 up-path (DLA-up + IDA-up with deformable convolutions) of RTM3D's code.

The paper describes a bilinear + 1x1 neck (rtm3d_core.model.neck), but the authors' released
DLA-34 model (``DLASeg`` in their ``pose_dla_dcn.py``, inherited from CenterNet) uses iterative
deep aggregation with DCNv2 instead. This module rebuilds that structure, read from their code and
written anew, so that their trained weights can be loaded: the module and parameter names are
theirs, and ``DLAUpNeck``'s state_dict keys equal their ``dla_up.*`` and ``ida_up.*`` keys.
The deformable convolution is the plain-torch rtm3d_core.model.dcn, not their compiled DCNv2.

Configuration is theirs for down_ratio 4 and last_level 5: ``dla_up`` aggregates the backbone's
levels 2..5 (strides 4, 8, 16, 32) from the coarsest up, then ``ida_up`` fuses its first three
outputs into the stride-4, 64-channel map that all heads read. The transposed-convolution
up-sampling needs every map to be exactly twice its coarser neighbour, i.e. an input whose
sides are multiples of 32.
"""
from __future__ import annotations

import math
from typing import List, Sequence

import torch
from torch import nn

from .dcn import ModulatedDeformConv2d

# The authors' BatchNorm momentum (also torch's default); kept explicit because it is theirs.
BN_MOMENTUM = 0.1


def bilinear_up_kernel(size: int) -> torch.Tensor:
    """[size, size] kernel with which a transposed conv of stride ceil(size/2) interpolates bilinearly."""
    f = math.ceil(size / 2)
    centre = (2 * f - 1 - f % 2) / (2.0 * f)
    ramp = 1 - (torch.arange(size, dtype=torch.float64) / f - centre).abs()
    return (ramp[:, None] * ramp[None, :]).float()


def fill_bilinear_(up: nn.ConvTranspose2d) -> None:
    """Every (depthwise) channel of ``up`` becomes the bilinear kernel, as the authors initialise."""
    kh, kw = up.weight.shape[2:]
    if kh != kw:
        raise ValueError(f"bilinear up-sampling kernel must be square, got {kh}x{kw}")
    with torch.no_grad():
        up.weight.copy_(bilinear_up_kernel(kh).expand_as(up.weight))


class DeformConv(nn.Module):
    """3x3 DCNv2 (``conv``) followed by BatchNorm + ReLU (``actf``)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        # Registration order as the authors' (actf first) so even the state_dict order matches.
        self.actf = nn.Sequential(nn.BatchNorm2d(out_channels, momentum=BN_MOMENTUM), nn.ReLU(inplace=True))
        self.conv = ModulatedDeformConv2d(in_channels, out_channels, 3, stride=1, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.actf(self.conv(x))


class IDAUp(nn.Module):
    """Iterative deep aggregation: ``layers[i]`` for i in (start, end) is projected to
    ``out_channels`` (``proj_k``), up-sampled by ``up_factors[k]`` (``up_k``) to the resolution of
    ``layers[i - 1]``, added to it and refined (``node_k``), with k = i - start.
    """

    def __init__(self, out_channels: int, channels: Sequence[int], up_factors: Sequence[int]) -> None:
        super().__init__()
        for k in range(1, len(channels)):
            f = int(up_factors[k])
            # Depthwise, fixed-bilinear-initialised but trainable, as the authors'.
            up = nn.ConvTranspose2d(out_channels, out_channels, f * 2, stride=f, padding=f // 2,
                                    output_padding=0, groups=out_channels, bias=False)
            fill_bilinear_(up)
            setattr(self, f"proj_{k}", DeformConv(int(channels[k]), out_channels))
            setattr(self, f"up_{k}", up)
            setattr(self, f"node_{k}", DeformConv(out_channels, out_channels))

    def forward(self, layers: List[torch.Tensor], start: int, end: int) -> List[torch.Tensor]:
        """A new list: ``layers`` with entries start+1 .. end-1 replaced by the aggregated maps."""
        # The authors overwrite the caller's list; a copy leaves the caller's features intact.
        out = list(layers)
        for i in range(start + 1, end):
            k = i - start
            x = getattr(self, f"up_{k}")(getattr(self, f"proj_{k}")(out[i]))
            out[i] = getattr(self, f"node_{k}")(x + out[i - 1])
        return out


class DLAUp(nn.Module):
    """Deep layer aggregation up-path over maps of ``channels`` at relative ``scales``.

    ``ida_i`` merges the i+2 coarsest maps into the resolution of the (i+2)-th coarsest, so after
    each stage the aggregated maps below it all share that resolution and channel count (which is
    why the later stages' up-sampling factors and input channels are rewritten below).
    """

    def __init__(self, channels: Sequence[int], scales: Sequence[int]) -> None:
        super().__init__()
        channels = [int(c) for c in channels]
        in_channels = list(channels)
        scales = [int(s) for s in scales]
        for i in range(len(channels) - 1):
            j = len(channels) - i - 2  # the finest level this stage reaches
            setattr(self, f"ida_{i}", IDAUp(channels[j], in_channels[j:], [s // scales[j] for s in scales[j:]]))
            scales[j + 1:] = [scales[j]] * (len(scales) - j - 1)
            in_channels[j + 1:] = [channels[j]] * (len(in_channels) - j - 1)
        self.num_stages = len(channels) - 1

    def forward(self, layers: List[torch.Tensor]) -> List[torch.Tensor]:
        """Maps fine to coarse -> aggregated maps fine to coarse (the coarsest passes unchanged)."""
        layers = list(layers)
        n = len(layers)
        out = [layers[-1]]
        for i in range(self.num_stages):
            layers = getattr(self, f"ida_{i}")(layers, n - i - 2, n)
            out.insert(0, layers[-1])
        return out


class DLAUpNeck(nn.Module):
    """Backbone maps [stride 4, 8, 16, 32] -> [stride-4 map with backbone_channels[0] channels].

    Children ``dla_up`` and ``ida_up`` only, named as in the authors' DLASeg, so its state_dict
    keys are their ``dla_up.*`` / ``ida_up.*`` keys.
    """

    def __init__(self, backbone_channels: Sequence[int] = (64, 128, 256, 512)) -> None:
        super().__init__()
        channels = [int(c) for c in backbone_channels]
        if len(channels) < 2:
            raise ValueError(f"DLAUpNeck needs at least two backbone levels, got {channels}")
        self.num_levels = len(channels)
        self.dla_up = DLAUp(channels, [2 ** i for i in range(len(channels))])
        # last_level 5 is exclusive: ida_up fuses all but the coarsest of dla_up's outputs.
        self.ida_up = IDAUp(channels[0], channels[:-1], [2 ** i for i in range(len(channels) - 1)])
        self.channels = (channels[0],)

    def forward(self, features: List[torch.Tensor]) -> List[torch.Tensor]:
        if len(features) != self.num_levels:
            raise ValueError(f"DLAUpNeck expects {self.num_levels} backbone maps, got {len(features)}")
        x = self.dla_up(features)
        y = self.ida_up(x[:-1], 0, self.num_levels - 1)
        return [y[-1]]
