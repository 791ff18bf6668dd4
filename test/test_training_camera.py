"""The training camera a checkpoint records (rtm3d_core.core.training_camera, measured by
rtm3d_core.training.dataset_camera; rtm3d-checkpoint info / set-camera)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtm3d_core.cli.checkpoint import main as checkpoint_main
from rtm3d_core.deploy.checkpoint import read_checkpoint
from rtm3d_core.core.preprocess import fit_transform
from rtm3d_core.synth import SyntheticCamera, generate_dataset
from rtm3d_core.core.training_camera import TrainingCamera, TrainingCameraError, kitti_training_camera, training_camera
from rtm3d_core.training.dataset_camera import measure_training_camera


@pytest.fixture(scope="module")
def wide_data(tmp_path_factory) -> Path:
    """A 640x360 camera at 70 degrees, 1.3 m above the road: nothing like KITTI's."""
    root = tmp_path_factory.mktemp("wide")
    generate_dataset(root, frames=6, seed=4, val_fraction=0.0,
                     camera=SyntheticCamera.from_hfov((640, 360), 70.0, cy=150.0, height_above_ground=1.3))
    return root


def test_old_checkpoints_read_as_kitti_scaled_like_preprocessing() -> None:
    camera = training_camera({"epoch": 3}, input_size=(640, 192))
    assert camera.assumed
    s = fit_transform((1242, 375), (640, 192)).scale
    assert s == pytest.approx(192 / 375)
    assert camera.fx == pytest.approx(721.5377 * s) and camera.fy == pytest.approx(721.5377 * s)
    # u_in = s (u + 0.5) - 0.5, the pixel-centre convention of cv2.resize
    assert camera.cx_range[0] == pytest.approx(s * (609.5593 + 0.5) - 0.5)
    assert camera.cy_range == (camera.cy_range[0],) * 2
    assert camera.camera_height == 1.65
    assert "assumed" in camera.describe()
    # The raw checkpoint dict works too (input size from its config).
    raw = {"state_dict": {}, "config": {"model": {"input_size": [1280, 384]}}, "extra": {}}
    assert training_camera(raw).fx == pytest.approx(721.5377)  # 1242x375 fits 1280x384 unscaled
    with pytest.raises(TrainingCameraError):
        training_camera({})


def test_measured_camera_of_other_data(wide_data: Path) -> None:
    camera = measure_training_camera(wide_data, None, (320, 192))
    s = fit_transform((640, 360), (320, 192)).scale
    assert s == 0.5
    focal = 320.0 / np.tan(np.radians(35.0))
    assert camera.fx == pytest.approx(focal * s) and camera.fy == pytest.approx(focal * s)
    assert camera.cx_range == pytest.approx((s * (319.5 + 0.5) - 0.5,) * 2)
    assert camera.cy_range == pytest.approx((s * 150.5 - 0.5,) * 2)
    assert camera.camera_height == pytest.approx(1.3, abs=0.05)
    assert camera.frames == 6 and not camera.assumed
    assert TrainingCamera.from_dict(camera.to_dict()) == camera
    assert kitti_training_camera((320, 192)).fx != pytest.approx(camera.fx)


def test_set_camera_stamps_a_checkpoint_and_info_shows_it(wide_data: Path, tmp_path: Path, capsys) -> None:
    ckpt = tmp_path / "m.pt"
    assert checkpoint_main(["init", "--backbone", "resnet18", "--head-width", "16", "--input-size", "320", "192",
                            str(ckpt)]) == 0
    capsys.readouterr()
    assert checkpoint_main(["info", str(ckpt)]) == 0
    assert "assumed KITTI" in capsys.readouterr().out
    out = tmp_path / "stamped.pt"
    assert checkpoint_main(["set-camera", str(ckpt), "--data", str(wide_data), "--split", "train",
                            "--out", str(out)]) == 0
    capsys.readouterr()
    data = read_checkpoint(out)
    camera = training_camera(data)
    assert not camera.assumed and camera.camera_height == pytest.approx(1.3, abs=0.05)
    assert read_checkpoint(ckpt)["extra"] == {}  # --out leaves the source alone
    assert checkpoint_main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "measured on 6 frames" in text and f"fx {camera.fx:.2f}" in text
    # A data root without the split: one line, non-zero.
    assert checkpoint_main(["set-camera", str(ckpt), "--data", str(tmp_path / "nowhere")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nowhere" in err


def test_malformed_record_is_a_typed_error() -> None:
    with pytest.raises(TrainingCameraError, match="malformed"):
        training_camera({"training_camera": {"fx": 1.0}})
    with pytest.raises(TrainingCameraError, match="> 0"):
        TrainingCamera((640, 192), 0.0, 1.0, (1.0, 1.0), (1.0, 1.0), 1.65)
