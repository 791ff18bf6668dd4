"""Building the network from the config, optionally from ImageNet backbone weights."""
from __future__ import annotations

import logging
import os
from typing import Dict, List, Optional, Tuple, Union

import torch
from torch import nn

from rtm3d_core.core.config import ModelConfig, RTM3DConfig

from .rtm3d_net import RTM3DNet

logger = logging.getLogger(__name__)

PathLike = Union[str, "os.PathLike[str]"]
# Keys of a classification checkpoint that the detector does not use: dropped without a word.
_CLASSIFIER_PREFIXES = ("fc.",)


def build_model(config: Union[RTM3DConfig, ModelConfig], backbone_weights: Optional[PathLike] = None) -> RTM3DNet:
    """The RTM3D network of ``config`` (an RTM3DConfig or its ModelConfig).

    ``backbone_weights``: a torchvision ``resnet18`` or the DLA ``dla34`` ImageNet checkpoint
    (a state_dict, or a dict holding one under 'state_dict'/'model'); see load_backbone_weights.
    """
    model_config = config.model if isinstance(config, RTM3DConfig) else config
    model = RTM3DNet(model_config)
    if backbone_weights is not None:
        load_backbone_weights(model.backbone, backbone_weights)
    return model


def _extract_state_dict(obj: object, path: str) -> Dict[str, torch.Tensor]:
    if isinstance(obj, dict):
        for key in ("state_dict", "model"):
            if key in obj and isinstance(obj[key], dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ValueError(f"{path}: not a state_dict of tensors")
    prefix = "module."  # saved from DataParallel
    return {(k[len(prefix):] if k.startswith(prefix) else k): v for k, v in obj.items()}


def load_backbone_weights(backbone: nn.Module, path: PathLike) -> Tuple[List[str], List[str]]:
    """Copy matching tensors of the checkpoint at ``path`` into ``backbone``.

    Returns (missing, unexpected) key lists, shape mismatches counted as both, after quietly
    ignoring classifier keys (``fc.*``) and ``num_batches_tracked`` buffers (absent from
    checkpoints older than PyTorch 0.4.1, e.g. the ImageNet ones). Logs one line: info when
    everything matched, a warning otherwise. Raises ValueError when the file is unreadable or
    nothing at all matches (the wrong backbone's file).
    """
    path = os.fspath(path)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 -- unpickling errors have many types; report one line
        raise ValueError(f"cannot read backbone weights {path}: "
                         f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    source = _extract_state_dict(obj, path)
    source = {k: v for k, v in source.items() if not k.startswith(_CLASSIFIER_PREFIXES)}
    own = backbone.state_dict()

    def skip(k: str) -> bool:
        return k.endswith("num_batches_tracked")

    matched = {k: v for k, v in source.items() if k in own and own[k].shape == v.shape}
    mismatched = sorted(k for k in source if k in own and own[k].shape != source[k].shape)
    missing = sorted(k for k in own if k not in matched and not skip(k))
    unexpected = sorted(k for k in source if k not in own and not skip(k)) + mismatched
    if not [k for k in matched if not skip(k)]:
        raise ValueError(f"{path}: no tensor matches the {type(backbone).__name__} backbone "
                         "(wrong backbone's weights?)")
    backbone.load_state_dict(matched, strict=False)

    def _short(keys: List[str]) -> str:
        return ", ".join(keys[:5]) + (f", ... (+{len(keys) - 5})" if len(keys) > 5 else "")

    line = f"backbone weights {path}: loaded {len(matched)} tensors into {type(backbone).__name__}"
    if missing or unexpected:
        detail = []
        if missing:
            detail.append(f"{len(missing)} missing ({_short(missing)})")
        if unexpected:
            shapes = f", {len(mismatched)} with other shapes" if mismatched else ""
            detail.append(f"{len(unexpected)} unexpected{shapes} ({_short(unexpected)})")
        logger.warning("%s; %s", line, "; ".join(detail))
    else:
        logger.info("%s; all keys matched", line)
    return missing, unexpected
