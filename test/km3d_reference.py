"""An independent model of the authors' released res_18 network in THEIR layout, for the tests.

Written for these tests from reading the authors' src/lib/models/networks/msra_resnet.py (their
``PoseResNet`` with ``heads`` and ``head_conv``), with nothing of rtm3d's model code: module names
and order are theirs, so ``state_dict()`` has their keys (``conv1.weight``, ``layer1.0.bn1.weight``,
``deconv_layers.0.weight``, ``hm.0.weight``, ``hm.2.bias``, ...), and ``forward`` returns their
``[{head: map}]``. ``official_file`` saves it the way their training script does. The faster decode
below is likewise a re-derivation of their ``car_pose_decode_faster`` (src/lib/models/decode.py)
and ``gen_position``'s rotation, used as the expected answer.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

# their opts.py: heads and channel counts, in the order they are set
HEADS = {"hm": 3, "wh": 2, "hps": 18, "rot": 8, "dim": 3, "prob": 1, "reg": 2, "hm_hp": 9, "hp_offset": 2}


class _Block(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU()
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
                           if stride != 1 or cin != cout else None)

    def forward(self, x):
        skip = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(y)) + skip)


class OfficialRes18(nn.Module):
    """The authors' res_18 KM3D network (their PoseResNet(BasicBlock, [2, 2, 2, 2], HEADS, 64))."""

    def __init__(self, head_conv: int = 64, num_classes: int = 3) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU()
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        widths, cin = (64, 128, 256, 512), 64
        for i, w in enumerate(widths):
            setattr(self, f"layer{i + 1}", nn.Sequential(_Block(cin, w, 1 if i == 0 else 2), _Block(w, w, 1)))
            cin = w
        deconv: List[nn.Module] = []
        for _ in range(3):
            deconv += [nn.ConvTranspose2d(cin, 256, 4, 2, 1, 0, bias=False), nn.BatchNorm2d(256), nn.ReLU()]
            cin = 256
        self.deconv_layers = nn.Sequential(*deconv)
        self.heads = dict(HEADS, hm=num_classes)
        for name in sorted(self.heads):  # their constructor walks sorted(heads)
            setattr(self, name, nn.Sequential(nn.Conv2d(256, head_conv, 3, padding=1, bias=True), nn.ReLU(),
                                              nn.Conv2d(head_conv, self.heads[name], 1, 1, 0)))

    def forward(self, x) -> List[Dict[str, torch.Tensor]]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        x = self.deconv_layers(x)
        return [{name: getattr(self, name)(x) for name in self.heads}]


def randomised(model: nn.Module, seed: int = 0) -> nn.Module:
    """Random weights AND batch-norm statistics (an untrained BN is the identity and would hide a
    swapped statistic), heatmap biases near 0 so peaks pass the thresholds, dims near a car's."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.state_dict().items():
            if not p.is_floating_point():
                continue
            if name.endswith("running_var"):
                p.copy_(torch.rand(p.shape, generator=gen) * 1.5 + 0.5)
            elif name.endswith(("running_mean", "bias")):
                p.copy_(torch.randn(p.shape, generator=gen) * 0.1)
            elif name.endswith("weight") and p.ndim == 1:  # BN scale
                p.copy_(torch.rand(p.shape, generator=gen) + 0.5)
            else:
                fan_in = p[0].numel() if p.ndim > 1 else 1
                p.copy_(torch.randn(p.shape, generator=gen) * math.sqrt(2.0 / fan_in))
        # He-initialised layers give head outputs of +-50; a trained network's are O(1) (keypoints a
        # few cells from their centre, sizes near a car's), which is what the decode is tested on.
        for name in HEADS:
            getattr(model, name)[2].weight.mul_(0.3 if name == "hps" else 0.05)
        model.hm[2].bias.fill_(0.0)
        model.dim[2].bias.copy_(torch.tensor([1.5, 1.6, 3.9]))
    return model.eval()


def official_file(path: Path, model: nn.Module, data_parallel: bool = True, optimizer: bool = False) -> Path:
    """``model`` saved as their save_model does: {'epoch', 'state_dict'[, 'optimizer']}."""
    state = model.state_dict()
    if data_parallel:
        state = {"module." + k: v for k, v in state.items()}
    payload = {"epoch": 70, "state_dict": state}
    if optimizer:
        payload["optimizer"] = torch.optim.Adam(model.parameters(), lr=1.25e-4).state_dict()
    torch.save(payload, path)
    return Path(path)


def faster_decode(out: Dict[str, torch.Tensor], K: int, inverse: np.ndarray, P: np.ndarray) -> Dict[str, np.ndarray]:
    """Their car_pose_decode_faster on one image, re-derived: 3x3 max-pool NMS of sigmoid(hm), top-K
    over classes and cells, keypoints = integer cell + hps, mapped to the image by ``inverse`` (their
    trans_output_inv, 2x3), dims raw, alpha by their bin rule with atan, rotation_y = alpha +
    atan2(u_8 - cx, fx) wrapped once, score = heatmap, quality = sigmoid(prob)."""
    heat = torch.sigmoid(out["hm"][0])
    keep = F.max_pool2d(heat[None], 3, 1, 1)[0] == heat
    heat = heat * keep
    c, h, w = heat.shape
    score, index = torch.topk(heat.reshape(-1), K)
    cls, cell = index // (h * w), index % (h * w)
    ys, xs = cell // w, cell % w

    def at(name):
        return out[name][0][:, ys, xs].T.double().numpy()

    kp = at("hps").reshape(K, 9, 2) + np.stack([xs.numpy(), ys.numpy()], -1)[:, None, :]
    kp = kp @ inverse[:, :2].T + inverse[:, 2]
    rot = at("rot")
    alpha = np.where(rot[:, 1] > rot[:, 5], np.arctan(rot[:, 2] / rot[:, 3]) - np.pi / 2,
                     np.arctan(rot[:, 6] / rot[:, 7]) + np.pi / 2)
    ry = alpha + np.arctan2(kp[:, 8, 0] - P[0, 2], P[0, 0])
    ry = np.where(ry > np.pi, ry - 2 * np.pi, np.where(ry < -np.pi, ry + 2 * np.pi, ry))
    return {"class": cls.numpy(), "score": score.double().numpy(), "keypoints": kp, "dimensions": at("dim"),
            "rotation_y": ry, "quality": 1 / (1 + np.exp(-at("prob")[:, 0]))}
