"""Checkpoints: bit-identical round trip, every error case, the init command line."""
import os
import subprocess
import sys

import pytest
import torch

from rtm3d_core.cli.checkpoint import main as checkpoint_main
from rtm3d_core.deploy import checkpoint as ckpt
from rtm3d_core.deploy.checkpoint import (CheckpointError, load_checkpoint, read_checkpoint, resolve_device,
                                          save_checkpoint)
from rtm3d_core.core.config import ModelConfig, RTM3DConfig
from rtm3d_core.core.encoding import DimensionStats
from rtm3d_core.model import build_model

torch.set_num_threads(1)
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _config(**model):
    model.setdefault("head_width", 8)
    model.setdefault("input_size", (128, 64))
    cfg = RTM3DConfig(model=ModelConfig(**model))
    cfg.decode.center_threshold = 0.25
    return cfg


def _saved(tmp_path, name="model.ckpt", **model):
    cfg = _config(**model)
    torch.manual_seed(0)
    net = build_model(cfg)
    stats = DimensionStats.defaults(cfg.model.class_names)
    path = tmp_path / name
    save_checkpoint(path, net, cfg, stats)
    return path, net, cfg, stats


@pytest.mark.parametrize("backbone", ["resnet18", "dla34"])
def test_roundtrip_bit_identical(tmp_path, backbone):
    cfg = _config(backbone=backbone, use_kfpn=backbone == "resnet18")
    torch.manual_seed(0)
    net = build_model(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    x = torch.randn(1, 3, 64, 128)
    net(x)["main_center"].mean().backward()  # train mode: BN running stats move off their init
    opt.step()
    net.eval()
    stats = DimensionStats.from_labels(cfg.model.class_names, [0, 0, 1, 1],
                                       [[1.5, 1.6, 3.9], [1.6, 1.7, 4.1], [1.7, 0.6, 0.8], [1.8, 0.7, 0.9]])
    path = tmp_path / "trained.ckpt"
    save_checkpoint(path, net, cfg, stats, extra={"epoch": 3, "optimizer": opt.state_dict()})
    model, cfg2, stats2, extra = load_checkpoint(path)
    assert not model.training
    assert cfg2 == cfg and cfg2.decode.center_threshold == 0.25
    assert stats2.class_names == stats.class_names
    assert (stats2.mean == stats.mean).all() and (stats2.std == stats.std).all()
    assert extra["epoch"] == 3
    opt2 = torch.optim.Adam(model.parameters(), lr=1e-3)
    opt2.load_state_dict(extra["optimizer"])  # resumable
    with torch.no_grad():
        a, b = net(x), model(x)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # The file loads with weights_only=True (plain types only).
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == "rtm3d-checkpoint" and raw["version"] == ckpt.CHECKPOINT_VERSION
    assert raw["class_names"] == list(cfg.model.class_names)


def _assert_error(path, match, **kwargs):
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path, **kwargs)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg, msg
    assert match in msg, msg
    return msg


def test_missing_file(tmp_path):
    _assert_error(tmp_path / "nope.ckpt", "no such file")


def test_truncated_file(tmp_path):
    path, *_ = _saved(tmp_path)
    data = path.read_bytes()
    cut = tmp_path / "cut.ckpt"
    cut.write_bytes(data[: len(data) // 2])
    _assert_error(cut, "not a readable torch file")


def test_foreign_files(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("hello, I am not a checkpoint\n")
    _assert_error(text, "not a readable torch file")
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.zeros(3), tensor)
    _assert_error(tensor, "neither an RTM3D checkpoint")
    state = tmp_path / "state_dict.pth"
    torch.save(build_model(_config()).backbone.state_dict(), state)
    _assert_error(state, "neither an RTM3D checkpoint")
    # A pickle of an arbitrary object is refused by weights_only, reported in one line.
    evil = tmp_path / "object.pt"
    torch.save({"format": "rtm3d-checkpoint", "x": ValueError("boom")}, evil)
    _assert_error(evil, "not a readable torch file")


def test_newer_version(tmp_path):
    path, *_ = _saved(tmp_path)
    data = torch.load(path, weights_only=True)
    data["version"] = ckpt.CHECKPOINT_VERSION + 1
    torch.save(data, path)
    _assert_error(path, "unsupported version")


def test_state_dict_mismatching_config(tmp_path):
    path, *_ = _saved(tmp_path)
    data = torch.load(path, weights_only=True)
    data["config"]["model"]["head_width"] = 16
    torch.save(data, path)
    _assert_error(path, "shape mismatch")
    data["config"]["model"]["head_width"] = 8
    data["config"]["model"]["backbone"] = "dla34"
    torch.save(data, path)
    _assert_error(path, "missing key")
    data["config"]["model"]["backbone"] = "resnet18"
    data["config"]["model"]["bogus"] = 1
    torch.save(data, path)
    _assert_error(path, "unknown key")
    assert load_checkpoint(path, strict_config=False)[1].model.head_width == 8


def test_cuda_absent(tmp_path, monkeypatch):
    path, *_ = _saved(tmp_path)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    _assert_error(path, "CUDA is not available", device="cuda")
    _assert_error(path, "CUDA is not available", device="cuda:1")
    with pytest.raises(ValueError, match="invalid device"):
        resolve_device("gpu7")
    assert resolve_device("cpu") == torch.device("cpu")


def test_cli_init_writes_loadable_checkpoint(tmp_path, capsys):
    out = tmp_path / "init.ckpt"
    rc = checkpoint_main(["init", "--backbone", "dla34", "--head-width", "16", "--input-size", "320", "96", str(out)])
    assert rc == 0 and "wrote" in capsys.readouterr().out
    model, cfg, stats, extra = load_checkpoint(out)
    assert cfg.model.backbone == "dla34" and cfg.model.head_width == 16 and cfg.model.input_size == (320, 96)
    assert extra == {} and stats.class_names == ("Car", "Pedestrian", "Cyclist")
    assert checkpoint_main(["info", str(out)]) == 0
    assert "dla34" in capsys.readouterr().out
    # Bad values exit non-zero with one line.
    assert checkpoint_main(["init", "--backbone", "resnet18", "--input-size", "100", "96", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "input_size" in err
    assert checkpoint_main(["info", str(tmp_path / "missing.ckpt")]) == 1


def test_cli_help_and_bad_args():
    env = dict(os.environ, OMP_NUM_THREADS="1")

    def run(*a):
        return subprocess.run([sys.executable, "-m", "rtm3d_core.cli.checkpoint", *a], cwd=REPO, env=env,
                              capture_output=True, text=True)

    r = run("init", "--help")
    assert r.returncode == 0 and "--backbone" in r.stdout and "--head-width" in r.stdout
    r = run("init", "--backbone", "vgg16", "out.ckpt")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "vgg16" in r.stderr
    r = run()
    assert r.returncode == 2 and r.stderr.count("\n") == 1


def test_strip_drops_optimizer_keeps_weights(tmp_path, capsys):
    cfg = RTM3DConfig(model=ModelConfig(backbone="resnet18", head_width=8, input_size=(128, 64)))
    model = build_model(cfg)
    optimizer = torch.optim.Adam(model.parameters())
    model(torch.zeros(1, 3, 64, 128))["main_center"].sum().backward()
    optimizer.step()
    src, dst = tmp_path / "last.pt", tmp_path / "deploy.pt"
    save_checkpoint(src, model, cfg, DimensionStats.defaults(cfg.model.class_names),
                    {"epoch": 4, "history": [{"epoch": 1}], "optimizer": optimizer.state_dict()})
    assert checkpoint_main(["strip", str(src), str(dst)]) == 0
    assert "removed optimizer" in capsys.readouterr().out
    assert dst.stat().st_size < src.stat().st_size
    _, _, _, extra = load_checkpoint(dst)
    assert extra == {"epoch": 4, "history": [{"epoch": 1}]}
    a, b = read_checkpoint(src)["state_dict"], read_checkpoint(dst)["state_dict"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert checkpoint_main(["info", str(dst)]) == 0 and "5 epochs trained" in capsys.readouterr().out
    assert checkpoint_main(["strip", str(tmp_path / "missing.pt"), str(dst)]) == 1
    assert "missing.pt" in capsys.readouterr().err


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_weights_are_rejected_at_load(tmp_path, bad):
    # A diverged run's weights load and run, and find nothing without a word: refuse them.
    from rtm3d_core.inference.detector import Detector

    path, *_ = _saved(tmp_path)
    data = torch.load(path, weights_only=True)
    floating = [k for k, v in data["state_dict"].items() if v.is_floating_point()]
    name = floating[len(floating) // 2]
    data["state_dict"][name].view(-1)[1] = bad
    torch.save(data, path)
    msg = _assert_error(path, "is not finite")
    assert f"tensor state_dict.{name} (" in msg and ("1 NaN" if bad != bad else "1 inf") in msg, msg
    with pytest.raises(CheckpointError, match="is not finite"):
        Detector.from_checkpoint(path)
    assert ckpt.non_finite_tensor(build_model(_config()).state_dict()) is None


def test_non_finite_optimizer_state_is_rejected_at_load(tmp_path):
    # --resume from it would turn the first step's weights into NaN.
    cfg = _config()
    net = build_model(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net(torch.zeros(1, 3, 64, 128))["main_center"].sum().backward()
    opt.step()
    state = opt.state_dict()
    state["state"][3]["exp_avg_sq"].view(-1)[0] = float("nan")
    path = tmp_path / "last.pt"
    save_checkpoint(path, net, cfg, DimensionStats.defaults(cfg.model.class_names), {"epoch": 0, "optimizer": state})
    _assert_error(path, "tensor extra.optimizer.state.3.exp_avg_sq (1 NaN")
