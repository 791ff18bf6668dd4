"""The RTM3D keypoint detection network: backbone -> up-sampling neck -> (KFPN) heads.

Output contract (the decoder and the losses rely on it)
-------------------------------------------------------
``RTM3DNet(images)`` takes ``images`` [B, 3, H, W] float32, RGB, normalised with
``rtm3d_core.core.encoding.normalize_image`` (ImageNet mean/std), H and W multiples of 32, and
returns a dict name -> tensor [B, ch, H/4, W/4] (channels first, output stride 4). Only enabled
heads are present (``ModelConfig.enabled_heads()``):

================  ===  ===========================================================================
name              ch   meaning
================  ===  ===========================================================================
main_center       C    main-centre (2D box centre) heatmap per class, RAW LOGITS
vertex_heatmap    9    heatmap of the 9 projected keypoints (0-3 bottom, 4-7 top, 8 3D centre),
                       RAW LOGITS. Apply ``torch.sigmoid(x).clamp(1e-4, 1 - 1e-4)`` for scores.
vertex_coords     18   at a main-centre cell (x, y): keypoint k is at (x + [2k], y + [2k+1]) in
                       continuous output-map coordinates (dx, dy per keypoint, k = 0..8)
center_offset     2    (dx, dy) sub-pixel offset of the main centre from its cell, in [-0.5, 0.5)
vertex_offset     18   (dx, dy) sub-pixel offset of keypoint k from a peak cell of vertex-heatmap channel
                       k: channels [2k, 2k+1] (``ModelConfig.vertex_offset_per_keypoint``; the paper's
                       head has 2 channels shared by all keypoints)
dimensions        3    encoded (h, w, l): ``encoding.decode_dimensions`` (standardised residual)
orientation       8    multi-bin observation angle alpha: ``encoding.decode_alpha`` (channels last)
depth             1    log of camera-z of the 3D centre: ``encoding.decode_depth``
================  ===  ===========================================================================

With ``ModelConfig.head_layout == "km3d"`` (the authors' released networks, rtm3d_core.deploy.km3d) the
heads are theirs under these names (main_center, vertex_heatmap, vertex_coords, center_offset,
vertex_offset with 2 shared channels, dimensions in metres, orientation in their decoding, box_size
and box_score), every head reads the neck's one stride-4 map, and output-map coordinates are theirs
(u_in = 4 u_out); rtm3d_core.deploy.km3d describes each.

Output-map coordinates convert to input pixels with ``encoding.output_to_input_coords``
(u = 4 (u_out + 0.5) - 0.5); a cell index j is the coordinate of that cell's centre.
"""
from __future__ import annotations

from typing import Dict, List, Tuple

import torch
from torch import nn

from rtm3d_core.core.config import ModelConfig
from rtm3d_core.core.encoding import ORIENTATION_CHANNELS, OUTPUT_STRIDE

from .deconv_neck import DeconvNeck
from .dla import DLA34
from .resnet import ResNet18
from .heads import Head
from .kfpn import KFPNHead
from .neck import UpsampleNeck

NUM_KEYPOINTS = 9
REGRESSION_CHANNELS = {
    "vertex_coords": 2 * NUM_KEYPOINTS,
    "center_offset": 2,
    "vertex_offset": 2,
    "dimensions": 3,
    "orientation": ORIENTATION_CHANNELS,
    "depth": 1,
}
HEATMAP_HEADS = ("main_center", "vertex_heatmap")
# The km3d layout's heads that ours do not have: the 2D box (w, h) in output cells, and the logit of
# the 3D IoU the authors' geometric module would reach (rtm3d_core.deploy.km3d).
KM3D_EXTRA_CHANNELS = {"box_size": 2, "box_score": 1}


def build_backbone(name: str) -> nn.Module:
    if name == "resnet18":
        return ResNet18()
    if name == "dla34":
        return DLA34()
    raise ValueError(f"unknown backbone {name!r} (expected resnet18 or dla34)")


def head_channels(config: ModelConfig) -> Dict[str, int]:
    """Head name -> output channels of the network ``config`` describes, in ``enabled_heads`` order."""
    out: Dict[str, int] = {}
    for name in config.enabled_heads():
        if name == "main_center":
            out[name] = config.num_classes
        elif name == "vertex_heatmap":
            out[name] = NUM_KEYPOINTS
        elif name == "vertex_offset" and config.vertex_offset_per_keypoint:
            out[name] = 2 * NUM_KEYPOINTS
        else:
            out[name] = KM3D_EXTRA_CHANNELS.get(name) or REGRESSION_CHANNELS[name]
    return out


def build_neck(name: str, backbone_channels) -> nn.Module:
    """The up-sampling path ``name`` (config.NECKS); every neck returns its maps coarse to fine."""
    if name == "upsample":
        return UpsampleNeck(backbone_channels)
    if name == "deconv":
        return DeconvNeck(backbone_channels)
    if name == "dla_up":
        from .dla_up import DLAUpNeck

        return DLAUpNeck(backbone_channels)
    raise ValueError(f"unknown neck {name!r} (expected upsample, deconv or dla_up)")


class RTM3DNet(nn.Module):
    """See the module docstring for the output contract."""

    stride = OUTPUT_STRIDE

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = build_backbone(config.backbone)
        self.neck = build_neck(config.neck, self.backbone.out_channels)
        neck_channels = self.neck.channels  # coarse to fine, the last at stride 4
        width = config.head_width
        self.head_names: Tuple[str, ...] = config.enabled_heads()
        heads: Dict[str, nn.Module] = {}
        for name, channels in head_channels(config).items():
            if name in HEATMAP_HEADS:
                if config.use_kfpn:
                    heads[name] = KFPNHead(neck_channels, channels, width)
                else:
                    heads[name] = Head(neck_channels[-1], channels, width, heatmap=True)
            else:
                heads[name] = Head(neck_channels[-1], channels, width)
        self.heads = nn.ModuleDict(heads)

    def _check_input(self, images: torch.Tensor) -> None:
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"RTM3DNet expects images [B, 3, H, W], got {tuple(images.shape)}")
        h, w = images.shape[-2:]
        if h % 32 or w % 32:
            raise ValueError(f"RTM3DNet input height and width must be multiples of 32, got {h}x{w}")

    def _features(self, images: torch.Tensor) -> List[torch.Tensor]:
        self._check_input(images)
        return self.neck(self.backbone(images))

    def forward(self, images: torch.Tensor) -> Dict[str, torch.Tensor]:
        return self.forward_with_kfpn_weights(images)[0]

    def forward_with_kfpn_weights(
        self, images: torch.Tensor
    ) -> Tuple[Dict[str, torch.Tensor], Dict[str, torch.Tensor]]:
        """Like forward, plus the KFPN scale weights [F, B, K, H/4, W/4] of each heatmap head
        (empty without KFPN)."""
        feats = self._features(images)
        out: Dict[str, torch.Tensor] = {}
        weights: Dict[str, torch.Tensor] = {}
        for name, head in self.heads.items():
            if isinstance(head, KFPNHead):
                out[name], weights[name] = head.forward_with_weights(feats)
            else:
                out[name] = head(feats[-1])
        return out, weights
