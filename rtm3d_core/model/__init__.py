"""RTM3D network: backbones, neck, KFPN, heads and the builder (see rtm3d_net for the contract)."""
from .build import build_model, load_backbone_weights
from .rtm3d_net import HEATMAP_HEADS, NUM_KEYPOINTS, REGRESSION_CHANNELS, RTM3DNet

__all__ = ["build_model", "load_backbone_weights", "RTM3DNet", "HEATMAP_HEADS", "NUM_KEYPOINTS", "REGRESSION_CHANNELS"]
