"""Network: head shapes, KFPN weights, backbone checkpoint key compatibility (CPU, small inputs)."""
import logging

import pytest
import torch

from rtm3d_core.core.config import ConfigError, ModelConfig, RTM3DConfig
from rtm3d_core.model import build_model, load_backbone_weights
from rtm3d_core.model.dla import DLA34
from rtm3d_core.model.heads import HEATMAP_BIAS
from rtm3d_core.model.kfpn import kfpn_fuse
from rtm3d_core.model.resnet import ResNet18

torch.set_num_threads(1)

H, W = 96, 320
EXPECTED = {
    "main_center": 3,
    "vertex_heatmap": 9,
    "vertex_coords": 18,
    "center_offset": 2,
    "vertex_offset": 18,  # per keypoint (ModelConfig.vertex_offset_per_keypoint)
    "dimensions": 3,
    "orientation": 8,
    "depth": 1,
}


@pytest.mark.parametrize("backbone", ["resnet18", "dla34"])
@pytest.mark.parametrize("use_kfpn", [True, False])
def test_head_shapes(backbone, use_kfpn):
    model = build_model(ModelConfig(backbone=backbone, head_width=16, use_kfpn=use_kfpn)).eval()
    with torch.no_grad():
        out = model(torch.randn(2, 3, H, W))
    assert set(out) == set(EXPECTED)
    for name, ch in EXPECTED.items():
        assert tuple(out[name].shape) == (2, ch, H // 4, W // 4), name
        assert torch.isfinite(out[name]).all()


def test_optional_heads_switch_off_and_class_count():
    cfg = ModelConfig(head_width=8, class_names=("Car",), center_offset=False, vertex_offset=False,
                      dimensions=False, orientation=False, depth=False)
    model = build_model(cfg).eval()
    with torch.no_grad():
        out = model(torch.randn(1, 3, 64, 128))
    assert set(out) == {"main_center", "vertex_heatmap", "vertex_coords"}
    assert out["main_center"].shape[1] == 1


def test_kfpn_weights_sum_to_one_per_pixel():
    model = build_model(ModelConfig(head_width=16)).eval()
    with torch.no_grad():
        out, weights = model.forward_with_kfpn_weights(torch.randn(1, 3, H, W))
    assert set(weights) == {"main_center", "vertex_heatmap"}
    for name, w in weights.items():
        assert tuple(w.shape) == (3, 1, EXPECTED[name], H // 4, W // 4)
        assert (w >= 0).all()
        torch.testing.assert_close(w.sum(0), torch.ones_like(w[0]))
    # Eq. 1: the fused score is the weighted sum of the resized per-scale maps; it lies between
    # their min and max and equals the softmax-weighted mean.
    maps = [torch.randn(1, 2, 6, 10), torch.randn(1, 2, 12, 20), torch.randn(1, 2, 24, 40)]
    score, w = kfpn_fuse(maps)
    resized = torch.stack([torch.nn.functional.interpolate(m, size=(24, 40), mode="bilinear", align_corners=False)
                           for m in maps])
    torch.testing.assert_close(score, (resized * torch.softmax(resized, 0)).sum(0))
    assert (score <= resized.max(0).values + 1e-6).all() and (score >= resized.min(0).values - 1e-6).all()


def test_heatmap_bias_initialised_for_focal_loss():
    model = build_model(ModelConfig(head_width=8))
    biases = ([m.out.bias for m in model.heads["main_center"].scales]
              + [model.heads["vertex_heatmap"].scales[0].out.bias])
    for b in biases:
        torch.testing.assert_close(b, torch.full_like(b, HEATMAP_BIAS))
    assert abs(HEATMAP_BIAS + 2.19) < 0.01
    assert torch.all(model.heads["depth"].out.bias == 0)


def test_rejects_bad_input_and_config():
    model = build_model(ModelConfig(head_width=8)).eval()
    with pytest.raises(ValueError, match="multiples of 32"):
        model(torch.randn(1, 3, 100, 320))
    with pytest.raises(ConfigError, match="backbone"):
        ModelConfig(backbone="vgg16")
    with pytest.raises(ConfigError, match="input_size"):
        ModelConfig(input_size=(1242, 375))


# Well-known keys of torchvision's resnet18 ImageNet state_dict, with their shapes.
TORCHVISION_RESNET18_SAMPLE = {
    "conv1.weight": (64, 3, 7, 7),
    "bn1.running_mean": (64,),
    "layer1.0.conv1.weight": (64, 64, 3, 3),
    "layer1.1.bn2.bias": (64,),
    "layer2.0.downsample.0.weight": (128, 64, 1, 1),
    "layer2.0.downsample.1.running_var": (128,),
    "layer3.0.conv1.weight": (256, 128, 3, 3),
    "layer3.1.conv2.weight": (256, 256, 3, 3),
    "layer4.0.downsample.0.weight": (512, 256, 1, 1),
    "layer4.1.bn2.running_var": (512,),
}
# Keys of the public DLA-34 ImageNet checkpoint (dla34-ba72cf86.pth), with their shapes.
DLA34_SAMPLE = {
    "base_layer.0.weight": (16, 3, 7, 7),
    "base_layer.1.running_mean": (16,),
    "level0.0.weight": (16, 16, 3, 3),
    "level1.0.weight": (32, 16, 3, 3),
    "level2.tree1.conv1.weight": (64, 32, 3, 3),
    "level2.tree2.conv2.weight": (64, 64, 3, 3),
    "level2.root.conv.weight": (64, 128, 1, 1),
    "level2.project.0.weight": (64, 32, 1, 1),
    "level3.tree1.tree1.conv1.weight": (128, 64, 3, 3),
    "level3.tree1.root.conv.weight": (128, 256, 1, 1),
    "level3.tree1.project.1.running_var": (128,),
    "level3.tree2.root.conv.weight": (128, 448, 1, 1),
    "level3.project.0.weight": (128, 64, 1, 1),
    "level4.tree2.root.conv.weight": (256, 896, 1, 1),
    "level5.tree1.conv1.weight": (512, 256, 3, 3),
    "level5.root.conv.weight": (512, 1280, 1, 1),
    "level5.root.bn.weight": (512,),
}


def _shapes(module):
    return {k: tuple(v.shape) for k, v in module.state_dict().items()}


def test_resnet18_keys_match_torchvision():
    shapes = _shapes(ResNet18())
    for key, shape in TORCHVISION_RESNET18_SAMPLE.items():
        assert shapes.get(key) == shape, key
    # torchvision's resnet18 has 122 state_dict entries: 20 convs, 20 BNs x 5, fc weight + bias.
    assert len(shapes) == 120 and not any(k.startswith("fc.") for k in shapes)
    assert sum(p.numel() for p in ResNet18().parameters()) + 512 * 1000 + 1000 == 11_689_512


def test_dla34_keys_match_public_checkpoint():
    shapes = _shapes(DLA34())
    for key, shape in DLA34_SAMPLE.items():
        assert shapes.get(key) == shape, key
    assert not any(k.startswith("fc.") for k in shapes)
    assert "level4.project.0.weight" in shapes and "level2.tree1.project.0.weight" not in shapes


def _imagenet_style_file(backbone, path, drop=()):
    """A classification checkpoint like the public ones: no num_batches_tracked, plus fc.*."""
    torch.manual_seed(1)
    net = backbone()
    for p in net.parameters():
        p.data.normal_()
    state = {k: v for k, v in net.state_dict().items() if not k.endswith("num_batches_tracked") and k not in drop}
    state["fc.weight"] = torch.zeros(1000, 512) if backbone is ResNet18 else torch.zeros(1000, 512, 1, 1)
    state["fc.bias"] = torch.zeros(1000)
    torch.save(state, path)
    return state


@pytest.mark.parametrize("backbone,name", [(ResNet18, "resnet18"), (DLA34, "dla34")])
def test_backbone_weights_roundtrip(tmp_path, caplog, backbone, name):
    path = tmp_path / f"{name}.pth"
    state = _imagenet_style_file(backbone, path)
    with caplog.at_level(logging.INFO, logger="rtm3d_core.model.build"):
        model = build_model(ModelConfig(backbone=name, head_width=8), backbone_weights=path)
    own = model.backbone.state_dict()
    for key, value in state.items():
        if not key.startswith("fc."):
            assert torch.equal(own[key], value), key
    records = [r for r in caplog.records if r.name == "rtm3d_core.model.build"]
    assert len(records) == 1 and records[0].levelno == logging.INFO, [r.getMessage() for r in records]
    assert "all keys matched" in records[0].getMessage()


def test_backbone_weights_report_missing_and_wrong_file(tmp_path, caplog):
    path = tmp_path / "partial.pth"
    _imagenet_style_file(ResNet18, path, drop=("layer4.1.bn2.running_var",))
    with caplog.at_level(logging.INFO, logger="rtm3d_core.model.build"):
        missing, unexpected = load_backbone_weights(ResNet18(), path)
    assert missing == ["layer4.1.bn2.running_var"] and unexpected == []
    warn = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warn) == 1 and "layer4.1.bn2.running_var" in warn[0].getMessage() and "\n" not in warn[0].getMessage()
    with pytest.raises(ValueError, match="no tensor matches"):
        load_backbone_weights(DLA34(), path)
    bad = tmp_path / "bad.pth"
    bad.write_text("not a checkpoint")
    with pytest.raises(ValueError, match="cannot read"):
        load_backbone_weights(ResNet18(), bad)


def test_config_roundtrip_and_unknown_keys(caplog):
    cfg = RTM3DConfig()
    cfg.model.head_width = 32
    cfg.decode.center_threshold = 0.3
    d = cfg.to_dict()
    assert d["model"]["input_size"] == [1280, 384] and d["train"]["lr_steps"] == [150, 180]
    assert RTM3DConfig.from_dict(d) == cfg
    assert RTM3DConfig.from_dict({"model": {"backbone": "dla34"}}).model.head_width == 64  # defaults fill in
    d["decode"]["future_option"] = 1
    with pytest.raises(ConfigError, match=r"config\.decode: unknown key\(s\) 'future_option'"):
        RTM3DConfig.from_dict(d)
    with caplog.at_level(logging.WARNING):
        assert RTM3DConfig.from_dict(d, strict=False) == cfg
    assert "future_option" in caplog.text
    with pytest.raises(ConfigError, match="config.model"):
        RTM3DConfig.from_dict({"model": {"backbone": "vgg"}})
    defaults = RTM3DConfig()
    # Paper weights, except the depth weight (1.0; the paper's 0.1, see LossConfig.depth).
    assert (defaults.loss.orientation, defaults.loss.depth, defaults.loss.center_offset) == (0.5, 1.0, 0.5)
    assert (defaults.target.sigma_min, defaults.target.sigma_max) == (3.0, 19.0)
    assert (defaults.decode.center_threshold, defaults.decode.vertex_threshold,
            defaults.decode.top_k) == (0.4, 0.1, 100)
    assert defaults.train.learning_rate == 2e-4 and defaults.model.input_size == (1280, 384)
