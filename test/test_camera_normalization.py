"""Focal-length normalisation: another camera's image becomes a virtual camera with the training focal
length, P and keypoints stay exact, and the training camera's own images are processed as before."""
import numpy as np
import pytest

from conftest import make_tiny_checkpoint
from rtm3d_core.core.camera_normalization import CameraNormalization, camera_mismatch
from rtm3d_core.inference.detector import Detector
import cv2

from rtm3d_core.core.preprocess import (apply_transform, fit_to_input, fit_transform, normalized_transform, shrink_by,
                                  shrink_to)
from rtm3d_core.synth.camera import kitti_like_calib
from rtm3d_core.core.training_camera import kitti_training_camera

INPUT = (640, 192)
KITTI = kitti_training_camera(INPUT)


def pinhole(w, h, f, cx=None, cy=None, fy=None):
    cx = (w - 1) / 2 if cx is None else cx
    cy = (h - 1) / 2 if cy is None else cy
    return np.array([[f, 0.0, cx, 0.0], [0.0, f if fy is None else fy, cy, 0.0], [0.0, 0.0, 1.0, 0.0]])


def normalise(size, P, max_input=(1280, 384)):
    return normalized_transform(size, P[0, 0], (P[0, 2], P[1, 2]), KITTI.fx, INPUT, max_input)


def test_default_training_camera_is_kittis_fitted_into_the_input():
    assert KITTI.assumed
    assert KITTI.fx == pytest.approx(721.5377 * fit_transform((1242, 375), INPUT).scale)


def test_the_training_camera_gets_exactly_the_fit_transform():
    P = kitti_like_calib().P2
    assert normalise((1242, 375), P) == fit_transform((1242, 375), INPUT)
    image = np.random.default_rng(0).integers(0, 256, (375, 1242, 3), dtype=np.uint8)
    t = normalise((1242, 375), P)
    np.testing.assert_array_equal(apply_transform(image, t), fit_to_input(image, INPUT)[0])


@pytest.mark.parametrize("size, hfov", [((1920, 1080), 60.0), ((1280, 720), 90.0), ((640, 480), 70.0),
                                        ((320, 240), 120.0)])
def test_other_cameras_become_the_training_focal_length(size, hfov):
    w, h = size
    f = (w / 2) / np.tan(np.radians(hfov) / 2)
    P = pinhole(w, h, f)
    t = normalise(size, P)
    P_in = t.projection_to_input(P)
    assert P_in[0, 0] == pytest.approx(KITTI.fx) and P_in[1, 1] == pytest.approx(KITTI.fx)
    W, H = t.input_size
    assert W % 32 == 0 and H % 32 == 0 and W <= 1280 and H <= 384
    # keypoints in input pixels map back to the caller's pixels exactly
    uv = np.array([[0.0, 0.0], [w - 1.0, h - 1.0], [w / 3, h / 5]])
    in_px = (t.matrix() @ np.c_[uv, np.ones(3)].T).T[:, :2]
    np.testing.assert_allclose(t.input_to_original(in_px), uv, atol=1e-9)
    rw, rh = t.resampled_size()
    if rh > H:  # cropped: the principal point stays in the middle of the input
        assert P_in[1, 2] == pytest.approx(H / 2, abs=1.0)
    else:
        assert t.offset[1] == 0


def test_apply_transform_puts_each_pixel_where_the_matrix_says():
    w, h = 1280, 720
    P = pinhole(w, h, 640.0)
    t = normalise((w, h), P)
    assert t.offset[1] > 0  # 90 degree camera: 416 rows after resampling, cropped to 384
    image = np.zeros((h, w, 3), np.uint8)
    u, v = 900, 500
    image[v - 6: v + 7, u - 6: u + 7] = 255  # a white square, large enough to survive the resampling
    out = apply_transform(image, t)
    assert out.shape == (t.input_size[1], t.input_size[0], 3)
    ys, xs = np.nonzero(out[..., 0] > 200)
    expected = t.matrix() @ np.array([u, v, 1.0])
    assert abs(xs.mean() - expected[0]) < 0.75 and abs(ys.mean() - expected[1]) < 0.75


@pytest.mark.parametrize("image_size, input_size, at", [
    ((640, 192), (640, 192), (0, 0)), ((600, 150), (640, 192), (0, 0)), ((429, 242), (448, 224), (3, 10)),
    ((700, 300), (640, 192), (5, 0)), ((100, 50), (64, 32), (70, 40))])
def test_pasting_onto_the_padding_colour(image_size, input_size, at):
    """The image at ``at`` on a canvas of the padding colour, cropped to it (one OpenCV border call)."""
    from rtm3d_core.core.preprocess import PAD_BGR, _paste

    rng = np.random.default_rng(5)
    image = rng.integers(0, 256, (image_size[1], image_size[0] + 7, 3), dtype=np.uint8)[:, 7:]  # not contiguous
    W, H = input_size
    expected = np.empty((H, W, 3), np.uint8)
    expected[:] = PAD_BGR
    x0, y0 = at
    h, w = max(0, min(image_size[1], H - y0)), max(0, min(image_size[0], W - x0))
    expected[y0: y0 + h, x0: x0 + w] = image[:h, :w]
    np.testing.assert_array_equal(_paste(image, input_size, at), expected)


@pytest.mark.parametrize("scale", [0.515, 0.224, 0.5, 0.6021, 0.9])
def test_shrinking_matches_inter_area_and_maps_pixels_like_cv2(scale):
    rng = np.random.default_rng(3)
    # A smooth random image (what cameras see) plus a horizontal ramp to check the pixel mapping.
    noise = cv2.GaussianBlur(rng.uniform(0, 255, (375, 1242, 3)).astype(np.float32), (0, 0), 3)
    image = np.clip(noise, 0, 255).astype(np.uint8)
    reference = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    fast = shrink_by(image, scale)
    assert fast.shape == reference.shape
    assert np.abs(fast.astype(float) - reference).mean() < 0.5
    ramp = np.tile(np.arange(1242, dtype=np.float32)[None, :, None] * 0.2, (40, 1, 3))
    out = shrink_by(ramp, scale)[5, 2:-2, 0]
    j = np.arange(2, len(out) + 2)
    np.testing.assert_allclose(out, ((j + 0.5) / scale - 0.5) * 0.2, atol=1e-3)
    size = (round(1242 * scale), round(375 * scale) - 1)  # dsize mapping, unequal ratios as in fitting
    reference = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    assert np.abs(shrink_to(image, size).astype(float) - reference).mean() < 0.5


def test_camera_mismatch_warns_only_for_what_the_mode_does_not_correct():
    P = pinhole(1280, 720, 640.0)
    assert camera_mismatch(P, (1280, 720), KITTI, CameraNormalization.FOCAL, INPUT) == []
    off = camera_mismatch(P, (1280, 720), KITTI, CameraNormalization.OFF, INPUT)
    assert any("focal length" in m for m in off) and any("principal point" in m for m in off)
    stretched = pinhole(1280, 720, 640.0, fy=700.0)
    assert any("aspect" in m for m in camera_mismatch(stretched, (1280, 720), KITTI, CameraNormalization.FOCAL, INPUT))
    assert camera_mismatch(kitti_like_calib().P2, (1242, 375), KITTI, CameraNormalization.OFF, INPUT) == []


def test_bad_settings_are_typed_errors():
    with pytest.raises(ValueError, match="camera_normalization"):
        CameraNormalization.parse("fisheye")
    with pytest.raises(ValueError, match="focal"):
        normalized_transform((640, 480), 0.0, (320, 240), KITTI.fx, INPUT, (1280, 384))
    with pytest.raises(ValueError, match="transform is for"):
        apply_transform(np.zeros((10, 10, 3), np.uint8), fit_transform((20, 20), INPUT))


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    return make_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt")


def test_detector_input_follows_the_camera_and_boxes_come_back_in_its_pixels(tiny_checkpoint):
    from rtm3d_core.core.config import DecodeConfig

    on = Detector.from_checkpoint(tiny_checkpoint, precision="fp32")
    off = Detector.from_checkpoint(tiny_checkpoint, precision="fp32", camera_normalization="off")
    assert on.camera_normalization is CameraNormalization.FOCAL
    P = pinhole(1920, 1080, 1663.0)
    image = np.random.default_rng(1).integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    x_on, t_on = on.preprocess(image, P)
    x_off, t_off = off.preprocess(image, P)
    assert tuple(x_off.shape[-2:][::-1]) == tuple(on.input_size)
    assert tuple(x_on.shape[-2:][::-1]) == t_on.input_size != tuple(on.input_size)
    dets, _ = on.detect(image, P, decode=DecodeConfig(center_threshold=0.0, vertex_threshold=0.0, max_detections=5))
    assert len(dets) > 0
    for d in dets:  # keypoints in the caller's 1920x1080 pixels, not the network's
        assert np.isfinite(d.keypoints).all() and d.keypoints[:, 0].max() > on.input_size[0] / 4
    assert on.warm_up((1920, 1080), P) > 0


def test_frame_processor_warns_about_a_camera_the_model_was_not_trained_for(tiny_checkpoint):
    from msg_adapters import projection_to_camera_info
    from rtm3d_ros.frame_processor import FrameProcessor

    P = pinhole(1280, 720, 640.0)
    off = FrameProcessor(Detector.from_checkpoint(tiny_checkpoint, precision="fp32", camera_normalization="off"))
    check = off.check_camera_info(projection_to_camera_info(P, 1280, 720))
    assert check.accepted and [w.kind for w in check.warnings] == ["training_camera", "training_camera"]
    assert "training camera" in off.stats.snapshot().camera_info_warning
    on = FrameProcessor(Detector.from_checkpoint(tiny_checkpoint, precision="fp32"))
    assert on.check_camera_info(projection_to_camera_info(P, 1280, 720)).warnings == ()


def test_detector_normalises_to_the_recorded_training_camera(tiny_checkpoint):
    from dataclasses import replace as dc_replace

    base = Detector.from_checkpoint(tiny_checkpoint, precision="fp32")
    doubled = dc_replace(base.training_camera, fx=2 * base.training_camera.fx, fy=2 * base.training_camera.fy,
                         assumed=False)
    det = Detector(base.model, base.config, base.dim_stats, precision="fp32", training_camera=doubled)
    P = pinhole(1280, 720, 640.0)
    assert det.input_transform((1280, 720), P).scale == pytest.approx(2 * base.input_transform((1280, 720), P).scale)


@pytest.mark.parametrize("size, f, cy", [((1280, 720), 640.0, 359.5), ((640, 480), 457.0, 239.5),
                                         ((1920, 1080), 1663.0, 100.0)])
def test_the_principal_point_lands_on_the_training_row(size, f, cy):
    """Cropped at the top (tall views) or padded there (a principal point high in the image), so the
    horizon is on the row it had in training, and exactly the training input's rows (cut or padded at
    the bottom); pixels still land where the matrix says."""
    w, h = size
    P = pinhole(w, h, f, cy=cy)
    row = KITTI.cy_range[0]
    t = normalized_transform(size, f, (P[0, 2], P[1, 2]), KITTI.fx, INPUT, (1280, 384), training_principal_row=row)
    P_in = t.projection_to_input(P)
    assert P_in[1, 2] == pytest.approx(row, abs=0.5) and P_in[0, 0] == pytest.approx(KITTI.fx)
    assert t.input_size[1] == INPUT[1]
    full = normalized_transform(size, f, (P[0, 2], P[1, 2]), KITTI.fx, INPUT, (1280, 384), training_principal_row=row,
                                full_height=True)  # every row kept, up to the cap
    assert full.offset == t.offset and full.input_size[0] == t.input_size[0]
    assert full.input_size[1] % 32 == 0 and full.input_size[1] <= 384
    assert full.input_size[1] >= min(384, -(-(full.resampled_size()[1] - full.offset[1]) // 32) * 32)
    image = np.zeros((h, w, 3), np.uint8)
    u, v = int(w * 0.6), int(min(h - 10, cy + 60 / t.scale))  # 60 rows below the horizon in the input
    image[v - 8: v + 9, u - 8: u + 9] = 255
    out = apply_transform(image, t)
    ys, xs = np.nonzero(out[..., 0] > 200)
    expected = t.matrix() @ np.array([u, v, 1.0])
    assert abs(xs.mean() - expected[0]) < 0.75 and abs(ys.mean() - expected[1]) < 0.75
    if cy * t.scale < row:  # padded on top: the first rows are the padding colour
        np.testing.assert_array_equal(out[0, 0],
                                      np.array(fit_to_input(np.zeros((4, 4, 3), np.uint8), (32, 32))[0][-1, -1]))


@pytest.mark.parametrize("cy", [300.0, 50.0])
def test_the_training_focal_with_another_principal_row_is_still_normalised(cy):
    """KITTI's focal length, the principal point on another row: moved to the training row (today's
    main returned the plain fit, and the demo model's depths were off by 10 %)."""
    P = kitti_like_calib().P2.copy()
    P[1, 2] = cy
    row = float(np.mean(KITTI.cy_range))
    t = normalized_transform((1242, 375), P[0, 0], (P[0, 2], cy), KITTI.fx, INPUT, (1280, 384),
                             training_principal_row=row, training_principal_rows=KITTI.cy_range)
    P_in = t.projection_to_input(P)
    assert P_in[1, 2] == pytest.approx(row, abs=0.5) and P_in[0, 0] == pytest.approx(KITTI.fx, rel=1e-6)
    assert t.input_size == INPUT
    # the training camera itself still gets exactly the fit
    P0 = kitti_like_calib().P2
    assert normalized_transform((1242, 375), P0[0, 0], (P0[0, 2], P0[1, 2]), KITTI.fx, INPUT, (1280, 384),
                                training_principal_row=row, training_principal_rows=KITTI.cy_range) \
        == fit_transform((1242, 375), INPUT)


def test_an_implausible_focal_length_is_refused_and_a_long_one_bounded_in_memory():
    """fx = 40 px on a 4000x3000 image would need it enlarged 9x (18x for 743 px): refused with the
    reason; a long-but-possible enlargement is warped straight into the input (today's main resized
    the whole image first: 3.5 GB at fx = 40, 49 GB asked at fx = 10)."""
    from rtm3d_core.core.preprocess import CameraScaleError

    with pytest.raises(CameraScaleError, match="implausible camera"):
        normalized_transform((4000, 3000), 10.0, (2000, 1500), 743.6, (1280, 384), (1280, 384),
                             training_principal_row=177.0)
    t = normalized_transform((4000, 3000), 100.0, (2000, 1500), 743.6, (1280, 384), (1280, 384),
                             training_principal_row=177.0)
    assert t.resampled_size()[0] * t.resampled_size()[1] > 100 * 1280 * 384  # 29740 x 22305 whole
    image = np.random.default_rng(0).integers(0, 256, (3000, 4000, 3), dtype=np.uint8)
    import tracemalloc

    tracemalloc.start()
    out = apply_transform(image, t)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert out.shape == (384, 1280, 3) and peak < 50e6
    # the warp puts pixels where the matrix says, as the resize did
    u, v = 2000, 1520
    expected = t.matrix() @ np.array([u, v, 1.0])
    marked = np.zeros_like(image)
    marked[v - 2: v + 3, u - 2: u + 3] = 255
    ys, xs = np.nonzero(apply_transform(marked, t)[..., 0] > 128)
    assert abs(xs.mean() - expected[0]) < 1.0 and abs(ys.mean() - expected[1]) < 1.0
