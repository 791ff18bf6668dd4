"""The README's main job end to end (synthetic drive -> bag -> replay -> KITTI score) at toy size."""
import json

import pytest

from rtm3d_ros.demo import main as demo_main
from conftest import make_tiny_checkpoint


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, capsys):
    ckpt = make_tiny_checkpoint(tmp_path / "m.pt")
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
