"""Detector: checkpoint in, any image size, boxes in the caller's pixels; errors are one line."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from rtm3d_core.deploy.checkpoint import CheckpointError
from rtm3d_core.inference.detector import Detector
from rtm3d_core.core.preprocess import PAD_BGR, fit_to_input, fit_transform
from conftest import make_tiny_checkpoint


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    return make_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


def test_fit_to_input_pads_and_shrinks_consistently(P2):
    img = np.full((375, 1242, 3), 7, np.uint8)
    out, t = fit_to_input(img, (1280, 384))
    assert out.shape == (384, 1280, 3) and t.scale == 1.0
    assert (out[:375, :1242] == 7).all() and (out[375:] == PAD_BGR).all() and (out[:, 1242:] == PAD_BGR).all()
    big = np.zeros((768, 2560, 3), np.uint8)
    big[300:302, 1000:1002] = 255  # a bright 2x2 block
    small, t2 = fit_to_input(big, (1280, 384))
    assert t2.scale == pytest.approx(0.5)
    # the block's centre (1000.5, 300.5) lands where the transform says it does
    u = t2.matrix() @ np.array([1000.5, 300.5, 1.0])
    ys, xs = np.nonzero(small[..., 0] > 0)
    assert abs(xs.mean() - u[0]) < 0.6 and abs(ys.mean() - u[1]) < 0.6
    assert np.allclose(t2.input_to_original(u[:2]), [1000.5, 300.5])
    # P follows the image: a 3D point projects to the same place before and after fitting
    X = np.array([2.0, 1.0, 15.0, 1.0])
    big_P = np.diag([2.0, 2.0, 1.0]) @ P2
    a = big_P @ X
    b = t2.projection_to_input(big_P) @ X
    assert np.allclose(t2.input_to_original(b[:2] / b[2]), a[:2] / a[2])
    with pytest.raises(ValueError):
        fit_transform((0, 10), (1280, 384))


@pytest.mark.parametrize("size", [(1224, 370), (1242, 375), (640, 480), (200, 100)])
def test_detector_any_image_size(tiny_checkpoint, P2, size):
    det = Detector.from_checkpoint(tiny_checkpoint)
    img = np.random.default_rng(0).integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
    # untrained: take the top peaks whatever their score
    dets, timing = det.detect(img, P2, decode=replace(det.config.decode, center_threshold=0.0, vertex_threshold=0.0))
    assert set(timing) == {"preprocess", "network", "decode", "far_field", "exposure_gain"}
    assert 0 < len(dets) <= det.config.decode.max_detections  # both passes' merged, still capped
    for d in dets:
        assert d.class_name in det.class_names
        assert np.isfinite(d.location).all() and np.isfinite(d.dimensions).all()
        assert 0 <= d.box2d[0] <= d.box2d[2] <= size[0] - 1 and 0 <= d.box2d[1] <= d.box2d[3] <= size[1] - 1
        assert d.keypoints.shape == (9, 2) and d.keypoint_confidences.shape == (9,)


def test_default_thresholds_give_empty_list_for_untrained_model(tiny_checkpoint, P2):
    det = Detector.from_checkpoint(tiny_checkpoint)
    assert det.score_threshold == 0.4 and det.keypoint_threshold == 0.1  # the paper's
    # focal-loss bias init: every heatmap score starts near 0.1, below the main threshold
    assert det(np.zeros((375, 1242, 3), np.uint8), P2) == []


def test_detector_errors(tiny_checkpoint, tmp_path, P2):
    with pytest.raises(CheckpointError, match="nope.pt"):
        Detector.from_checkpoint(tmp_path / "nope.pt")
    if not torch.cuda.is_available():
        with pytest.raises(CheckpointError, match="CUDA"):
            Detector.from_checkpoint(tiny_checkpoint, device="cuda")
    det = Detector.from_checkpoint(tiny_checkpoint)
    with pytest.raises(ValueError):
        det(np.zeros((10, 10), np.uint8), P2)
    with pytest.raises(ValueError):
        det(np.zeros((10, 10, 3), np.uint8), np.eye(3))


def test_warm_up_runs_one_forward_of_the_size_the_camera_gets(tiny_checkpoint, P2):
    """The node warms up on its camera's input size (the first real frame must not pay for set-up)."""
    det = Detector.from_checkpoint(tiny_checkpoint)
    shapes = []
    inner = det.runner

    def recording(x):
        shapes.append(tuple(x.shape))
        return inner(x)

    det.runner = recording
    assert det.warm_up() > 0 and shapes == [(1, 3, det.input_size[1], det.input_size[0])]
    camera = det.input_transform((1242, 375), P2).input_size
    det.warm_up((1242, 375), P2)
    assert shapes[-1] == (1, 3, camera[1], camera[0]) and len(shapes) == 2


def test_preprocess_matches_the_training_normalisation(tiny_checkpoint):
    """The Detector's one-pass OpenCV colour transform must give the input training saw
    (encoding.normalize_image of the RGB fitted image), or every model would see shifted colours."""
    from rtm3d_core.core.encoding import normalize_image

    det = Detector.from_checkpoint(tiny_checkpoint, precision="fp32")
    image = np.random.default_rng(3).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    x, _ = det.preprocess(image)
    fitted, _ = fit_to_input(image, det.input_size)
    expected = normalize_image(fitted[..., ::-1])
    np.testing.assert_allclose(x[0].numpy(), expected, atol=1e-5)


def test_camera_height_zero_restores_the_checkpoints_plane(tmp_path):
    """set_camera_height(0) means "the checkpoint's", also after another height was set."""
    from dataclasses import replace as dc_replace

    from conftest import make_tiny_checkpoint

    from rtm3d_core.deploy.checkpoint import load_checkpoint, update_solver_config

    path = make_tiny_checkpoint(tmp_path / "t.pt")
    solver = dc_replace(load_checkpoint(path)[1].solver, ground_height=1.65, ground_sigma=0.04)
    update_solver_config(path, solver, path)
    detector = Detector.from_checkpoint(path)
    detector.set_camera_height(2.1)
    assert detector.config.solver.ground_height == 2.1 and detector.config.solver.ground_sigma == 0.05
    detector.set_camera_height(-1)
    assert not detector.config.solver.ground_term
    detector.set_camera_height(0)
    s = detector.config.solver
    assert (s.ground_term, s.ground_height, s.ground_sigma) == (True, 1.65, 0.04)
