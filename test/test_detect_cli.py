"""rtm3d-detect writes one KITTI prediction file per frame that rtm3d-eval reads; errors are one line."""

import pytest

from rtm3d_core.cli.detect import main as detect_main
from rtm3d_core.cli.eval import main as eval_main
from rtm3d_core.kitti import read_label
from rtm3d_core.synth.dataset import generate_dataset
from conftest import make_tiny_checkpoint


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("detect")
    generate_dataset(root / "data", frames=4, seed=2, val_fraction=0.5, image_size=(320, 96))
    make_tiny_checkpoint(root / "m.pt")
    return root


def test_detect_then_eval(setup, tmp_path, capsys):
    pred, render = tmp_path / "pred", tmp_path / "render"
    args = ["--checkpoint", str(setup / "m.pt"), "--data", str(setup / "data"), "--split", "val",
            "--out", str(pred), "--render", str(render), "--score-threshold", "0.0", "--quiet"]
    assert detect_main(args) == 0
    val = (setup / "data" / "ImageSets" / "val.txt").read_text().split()
    assert sorted(p.stem for p in pred.glob("*.txt")) == sorted(val)
    assert sorted(p.stem for p in render.glob("*.png")) == sorted(val)
    objs = read_label(pred / f"{val[0]}.txt", require_score=True)
    assert len(objs) > 0 and (objs.score >= 0).all()
    out = tmp_path / "r.json"
    assert eval_main(["--gt", str(setup / "data" / "training" / "label_2"), "--pred", str(pred),
                      "--split", str(setup / "data" / "ImageSets" / "val.txt"), "--json", str(out)]) == 0
    assert out.stat().st_size > 0


def test_detect_errors_are_one_line(setup, tmp_path, capsys):
    assert detect_main(["--checkpoint", str(tmp_path / "none.pt"), "--data", str(setup / "data"),
                        "--out", str(tmp_path / "p"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.pt" in err[0]
    assert detect_main(["--checkpoint", str(setup / "m.pt"), "--data", str(tmp_path / "nodata"),
                        "--out", str(tmp_path / "p"), "--quiet"]) == 1
    assert "nodata" in capsys.readouterr().err
