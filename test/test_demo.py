"""The README's main job end to end (synthetic drive -> bag -> replay -> KITTI score) at toy size."""
import json

import pytest
import torch

from rtm3d_core.checkpoint import save_checkpoint
from rtm3d_core.config import RTM3DConfig
from rtm3d_core.encoding import DimensionStats
from rtm3d_core.model.build import build_model
from rtm3d_ros.demo import main as demo_main


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, capsys):
    torch.manual_seed(0)
    cfg = RTM3DConfig()
    cfg.model.head_width, cfg.model.input_size = 16, (320, 96)
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, build_model(cfg.model), cfg, DimensionStats.defaults(cfg.model.class_names))
    out = tmp_path / "demo"
    assert demo_main(["--out", str(out), "--frames", "3", "--checkpoint", str(ckpt), "--quiet"]) == 0
    report = json.loads((out / "summary.json").read_text())
    assert report["frames"] == 3 and report["processed"] == 3 and report["skipped"] == 0
    assert len(list((out / "predictions").glob("*.txt"))) == 3 and len(list((out / "render").glob("*.png"))) == 3
    assert (out / "detections_bag" / "metadata.yaml").is_file()
    assert "Car moderate (R40)" in capsys.readouterr().out


def test_demo_without_model_is_one_line(tmp_path, capsys):
    assert demo_main(["--out", str(tmp_path / "d"), "--frames", "1", "--checkpoint", str(tmp_path / "no.pt"),
                      "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no.pt" in err[0]
