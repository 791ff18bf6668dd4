"""rtm3d-detect writes one KITTI prediction file per frame that rtm3d-eval reads; errors are one line."""

import numpy as np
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


def test_detect_onnxruntime_backend_writes_the_torch_fp32_boxes(setup, tmp_path, capsys):
    """--backend onnxruntime (on the .pt, exported in memory, and on an .onnx file) gives the
    predictions torch fp32 gives, up to float rounding; a .onnx with --backend torch is one line."""
    from rtm3d_core.cli.export import main as export_main

    onnx_file = tmp_path / "m.onnx"
    assert export_main([str(setup / "m.pt"), str(onnx_file)]) == 0
    common = ["--data", str(setup / "data"), "--split", "val", "--score-threshold", "0.0", "--quiet"]
    runs = {"torch": ["--checkpoint", str(setup / "m.pt"), "--precision", "fp32"],
            "ort_pt": ["--checkpoint", str(setup / "m.pt"), "--backend", "onnxruntime"],
            "ort_onnx": ["--checkpoint", str(onnx_file)]}
    for name, args in runs.items():
        assert detect_main(args + common + ["--out", str(tmp_path / name)]) == 0, name
    assert "onnxruntime fp32" in capsys.readouterr().out
    for frame in (setup / "data" / "ImageSets" / "val.txt").read_text().split():
        ref = read_label(tmp_path / "torch" / f"{frame}.txt", require_score=True)
        for name in ("ort_pt", "ort_onnx"):
            got = read_label(tmp_path / name / f"{frame}.txt", require_score=True)
            assert len(got) == len(ref) > 0
            # An untrained model at threshold 0: near-tied peaks (scores ~0.1, 1e-5 apart) may swap
            # places or fall either side of the top-K cut, so the leaders are matched, not the order.
            for i in np.argsort(-ref.score)[:5]:
                same = ((got.type == ref.type[i]) & (abs(got.score - ref.score[i]) < 1e-4)
                        & (abs(got.location - ref.location[i]).max(axis=1) < 0.05))  # files round to 2 decimals
                assert same.any(), (name, frame, ref.type[i], ref.score[i])
    assert detect_main(["--checkpoint", str(onnx_file), "--backend", "torch", "--out", str(tmp_path / "x")]
                       + common) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "m.onnx" in err[0] and "backend torch" in err[0]
