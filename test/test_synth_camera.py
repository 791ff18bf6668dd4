"""Synthetic cameras other than KITTI's: SyntheticCamera, rtm3d-synth's camera options."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rtm3d_core.cli.synth import main as synth_main
from rtm3d_core.core.geometry import project_keypoints
from rtm3d_core.kitti import read_calib, read_label
from conftest import tree_digest
from rtm3d_core.synth import (KITTI_IMAGE_SIZE, CameraError, SyntheticCamera, camera_center, frame_rng,
                              generate_dataset, kitti_like_calib, render_frame)

# sha256 over (relative path, bytes) of every file of generate_dataset(frames=3, seed=11) as the code
# before SyntheticCamera wrote it (commit 6cfb35f): the default rig must keep writing these bytes.
REFERENCE_DIGESTS = {
    (1242, 375): "c8286cca70d2fbaac90b3bff56f6add67b0da6d7edff8622be80e44fb9166994",
    (320, 96): "0ef6acda66285b88aefe6005bb28ebb3650530f960955b420c77cf641eea14fd",
}




@pytest.mark.parametrize("size", sorted(REFERENCE_DIGESTS))
def test_default_camera_writes_the_same_bytes_as_before(tmp_path: Path, size) -> None:
    generate_dataset(tmp_path / "default", frames=3, seed=11, image_size=size)
    assert tree_digest(tmp_path / "default") == REFERENCE_DIGESTS[size]
    # Passing KITTI's camera explicitly is the same path.
    generate_dataset(tmp_path / "explicit", frames=3, seed=11,
                     camera=SyntheticCamera.kitti(size, height_above_ground=1.65, pitch_deg=0.0))
    assert tree_digest(tmp_path / "explicit") == REFERENCE_DIGESTS[size]


def test_kitti_camera_matches_kitti_calib() -> None:
    camera = SyntheticCamera.kitti()
    calib = camera.calib()
    reference = kitti_like_calib(KITTI_IMAGE_SIZE)
    for key in ("P0", "P1", "P2", "P3"):
        np.testing.assert_array_equal(getattr(calib, key), getattr(reference, key))
    assert camera.fx == pytest.approx(721.5377)


def test_hfov_camera_and_stereo_baseline() -> None:
    camera = SyntheticCamera.from_hfov((1920, 1080), 60.0)
    assert camera.fx == pytest.approx(960.0 / math.tan(math.radians(30.0)))
    assert camera.hfov_deg == pytest.approx(60.0)
    assert (camera.cx, camera.cy) == (959.5, 539.5)
    calib = camera.calib()
    np.testing.assert_allclose(calib.P2[:, :3], camera.intrinsics())
    # The right camera keeps KITTI's offset from the left one, whatever the intrinsics.
    baseline = np.linalg.norm(camera_center(calib.P3) - camera_center(calib.P2))
    kitti = kitti_like_calib()
    assert baseline == pytest.approx(np.linalg.norm(camera_center(kitti.P3) - camera_center(kitti.P2)), abs=1e-9)
    assert 0.52 < baseline < 0.55


@pytest.mark.parametrize("kwargs, message", [
    (dict(focal=0.0), "focal length must be > 0"),
    (dict(focal=800.0, cx=-1.0), "principal point"),
    (dict(focal=800.0, cy=480.0), "principal point"),
    (dict(focal=800.0, height_above_ground=0.0), "camera height"),
    (dict(focal=800.0, pitch_deg=30.0), "pitch"),
])
def test_invalid_cameras_are_one_line_errors(kwargs, message) -> None:
    focal = kwargs.pop("focal")
    with pytest.raises(CameraError, match=message) as info:
        SyntheticCamera.from_focal((640, 480), focal, **kwargs)
    assert "\n" not in str(info.value)
    with pytest.raises(CameraError, match="field of view"):
        SyntheticCamera.from_hfov((640, 480), 180.0)


def test_wide_camera_labels_project_inside_the_image_through_its_p2() -> None:
    camera = SyntheticCamera.from_hfov((1920, 1080), 60.0)
    boxes = 0
    for k in range(4):
        frame = render_frame(frame_rng(5, k), camera=camera)
        assert frame.image_left.shape == (1080, 1920, 3)
        np.testing.assert_allclose(frame.calib.P2[:, :3], camera.intrinsics())
        objects = frame.objects
        if len(objects) == 0:
            continue
        kp = project_keypoints(frame.calib.P2, objects.location, objects.dimensions, objects.rotation_y)
        # The labelled 2D box is the projected 3D box clipped to the image (through this P2, not KITTI's).
        lo, hi = kp[..., :8, :].min(1), kp[..., :8, :].max(1)
        expected = np.concatenate([np.clip(lo, 0, [1919, 1079]), np.clip(hi, 0, [1919, 1079])], 1)
        unclipped = (lo >= 0).all(1) & (hi <= [1919, 1079]).all(1)
        np.testing.assert_allclose(objects.bbox[unclipped], expected[unclipped], atol=0.01)
        inside = (objects.bbox[:, 0] >= 0) & (objects.bbox[:, 2] <= 1919) & (objects.bbox[:, 1] >= 0) \
            & (objects.bbox[:, 3] <= 1079) & (objects.bbox[:, 2] > objects.bbox[:, 0])
        assert inside.all()
        # Every labelled centre projects into the image.
        centre = kp[:, 8]
        assert ((centre[:, 0] > -0.5 * 1920) & (centre[:, 0] < 1.5 * 1920)).all()
        boxes += len(objects)
    assert boxes >= 8


def test_camera_height_moves_the_ground() -> None:
    bottoms = []
    for height in (1.2, 2.4):
        camera = SyntheticCamera.from_focal((640, 360), 500.0, height_above_ground=height)
        y = np.concatenate([render_frame(frame_rng(3, k), camera=camera).objects.location[:, 1] for k in range(6)])
        assert len(y) >= 10
        assert np.median(y) == pytest.approx(height, abs=0.05)
        assert np.abs(y - height).max() < 0.2  # per-frame jitter of +-0.1 m plus 2 cm unevenness
        bottoms.append(np.median(y))
    assert bottoms[1] - bottoms[0] == pytest.approx(1.2, abs=0.07)


def test_pitch_tilts_the_ground_plane_in_the_camera_frame() -> None:
    pitch = 4.0
    camera = SyntheticCamera.kitti(pitch_deg=pitch)
    loc = np.concatenate([render_frame(frame_rng(8, k), camera=camera).objects.location for k in range(6)])
    assert len(loc) >= 10
    # Bottoms lie on the level ground y_level = h: y cos(p) + z sin(p) = h in the pitched camera frame.
    p = math.radians(pitch)
    level_y = loc[:, 1] * math.cos(p) + loc[:, 2] * math.sin(p)
    assert np.median(level_y) == pytest.approx(1.65, abs=0.05)
    assert np.abs(level_y - 1.65).max() < 0.2
    # ... which is not the camera-frame plane y = h: far objects are clearly higher in the image frame.
    far = loc[:, 2] > 30
    assert (loc[far, 1] < 0.5).all()


def test_cli_camera_options(tmp_path: Path, capsys) -> None:
    out = tmp_path / "wide"
    assert synth_main([str(out), "--frames", "2", "--width", "640", "--height", "480", "--hfov", "70",
                       "--camera-height", "1.3", "--pitch", "2", "--cy", "200", "--quiet"]) == 0
    assert "70.0 deg hfov" in capsys.readouterr().out
    calib = read_calib(out / "training/calib/000000.txt")
    assert calib.P2[0, 0] == pytest.approx(320.0 / math.tan(math.radians(35.0)), rel=1e-9)
    assert calib.P2[1, 2] == pytest.approx(200.0)
    assert calib.P2[0, 2] == pytest.approx(319.5)
    labels = read_label(out / "training/label_2/000000.txt")
    assert labels.location.shape[1] == 3

    for argv, words in ((["--focal", "700", "--hfov", "60"], "not allowed with"),
                        (["--focal", "-5"], "focal length must be > 0"),
                        (["--cx", "2000"], "principal point"),
                        (["--pitch", "40"], "pitch"),
                        (["--camera-height", "nan"], "finite")):
        with pytest.raises(SystemExit) as info:
            synth_main([str(tmp_path / "bad"), "--frames", "1", "--quiet", *argv])
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err
    assert not (tmp_path / "bad").exists()
