"""Training targets and augmentations (small hand-made scenes, numpy only)."""
import numpy as np
import pytest

from rtm3d_core.core import geometry
from rtm3d_core.training.augment import affine, hflip, random_augment, right_view
from rtm3d_core.core.config import TargetConfig, TrainConfig
from rtm3d_core.core.encoding import (
    DimensionStats,
    decode_alpha,
    decode_depth,
    decode_dimensions,
    encode_alpha,
    input_to_output_coords,
    orientation_vector,
    output_to_input_coords,
)
from rtm3d_core.training.targets import ObjectLabels, box_area_range, build_targets, flip_targets, gaussian_sigma

W, H = 384, 128  # network input; output map 96 x 32
CLASSES = ("Car", "Pedestrian", "Cyclist")
# A KITTI-like P with a non-zero 4th column (P2 has one) and a principal point off the centre.
P = np.array([[200.0, 0.0, 180.3, 9.0], [0.0, 200.0, 60.7, 0.4], [0.0, 0.0, 1.0, 0.004]])
STATS = DimensionStats.defaults(CLASSES)
CFG = TargetConfig(area_min=100.0, area_max=20000.0)


def _labels():
    # 0: a car in view, 2D box given by hand; 1: a truncated car at the left border;
    # 2: a pedestrian; 3: a car behind the camera (must be skipped).
    return ObjectLabels(
        class_index=[0, 0, 1, 0],
        dimensions=[[1.5, 1.6, 3.9], [1.5, 1.6, 3.9], [1.75, 0.6, 0.8], [1.5, 1.6, 3.9]],
        location=[[1.0, 1.5, 15.0], [-5.5, 1.6, 6.0], [3.0, 1.6, 20.0], [0.0, 1.5, -5.0]],
        rotation_y=[0.3, -1.2, 2.5, 0.0],
        box2d=[[180.0, 50.0, 230.0, 90.0], [0.0, 40.0, 60.0, 127.0], [205.0, 55.0, 213.0, 80.0],
               [0.0, 0.0, 10.0, 10.0]],
    )


def test_output_coordinate_mapping_roundtrip_and_mirror():
    u = np.array([0.0, 1.5, 200.25, 383.0])
    np.testing.assert_allclose(output_to_input_coords(input_to_output_coords(u)), u)
    # Mirroring the input (u -> W-1-u) mirrors the output map (x -> W/4-1-x).
    np.testing.assert_allclose(input_to_output_coords(W - 1 - u), W / 4 - 1 - input_to_output_coords(u))


def test_main_center_peak_at_expected_cell():
    t = build_targets(_labels(), P, (W, H), STATS, CFG, len(CLASSES))
    assert t["main_center"].shape == (3, 32, 96) and t["vertex_heatmap"].shape == (9, 32, 96)
    # Box 0 centre (205, 70) px -> ((205 + .5)/4 - .5, (70 + .5)/4 - .5) = (50.875, 17.125) -> cell (51, 17).
    hm = t["main_center"][0]
    assert hm[17, 51] == 1.0
    assert t["indices"][0] == 17 * 96 + 51
    np.testing.assert_allclose(t["center_offset"][0], [-0.125, 0.125], atol=1e-6)
    # Pedestrian centre (209, 67.5) -> (52.125, 16.5) -> cell (52, 17) in the Pedestrian channel.
    assert t["main_center"][1][17, 52] == 1.0 and t["class_index"][2] == 1
    # Positives are exactly the object cells; the peaks are local maxima.
    assert int((t["main_center"] == 1).sum()) == 3
    assert hm[17, 52] < 1.0 and hm[17, 50] < 1.0
    # The car behind the camera got no slot.
    np.testing.assert_array_equal(t["mask"][:4], [1, 1, 1, 0])


def test_gaussian_sigma_grows_with_area_and_is_clipped():
    s = gaussian_sigma(np.array([0.0, 100.0, 10050.0, 20000.0, 1e9]), CFG)
    np.testing.assert_allclose(s, [3.0, 3.0, 11.0, 19.0, 19.0])
    lo, hi = box_area_range([np.array([[0, 0, 10, 10], [0, 0, 100, 50]]), np.array([[5, 5, 25, 10]])])
    assert (lo, hi) == (100.0, 5000.0)
    # The drawn kernel has std sigma/4 output pixels: value at 1 cell = exp(-1 / (2 (sigma/4)^2)).
    t = build_targets(_labels().subset(np.array([0])), P, (W, H), STATS, CFG, 3)
    sigma = gaussian_sigma(np.array([50.0 * 40.0]), CFG)[0] / 4.0
    np.testing.assert_allclose(t["main_center"][0][17, 52], np.exp(-1.0 / (2 * sigma**2)), rtol=1e-5)


def test_vertex_targets_and_masks_outside_map():
    labels = _labels()
    t = build_targets(labels, P, (W, H), STATS, CFG, 3)
    uv = geometry.project_keypoints(P, labels.location, labels.dimensions, labels.rotation_y)
    # The car in view: all 9 keypoints inside; vertex_coords = keypoint - main-centre cell.
    assert t["vertex_mask"][0].tolist() == [1.0] * 9
    kp = input_to_output_coords(uv[0])
    np.testing.assert_allclose(t["vertex_coords"][0].reshape(9, 2), kp - np.array([51, 17]), atol=1e-5)
    cells = np.floor(kp + 0.5).astype(int)
    for k in range(9):
        assert t["vertex_heatmap"][k][cells[k, 1], cells[k, 0]] == 1.0
        assert t["vertex_indices"][0, k] == cells[k, 1] * 96 + cells[k, 0]
    np.testing.assert_allclose(t["vertex_offset"][0], kp - cells, atol=1e-5)
    # The truncated car: keypoints left of the image are masked, their regressions zero.
    out_left = uv[1, :, 0] < -4.0
    assert out_left.any() and not out_left.all()
    assert np.all(t["vertex_mask"][1][out_left] == 0)
    assert np.all(t["vertex_mask"][1][uv[1, :, 0] > 4.0] == 1)
    assert np.all(t["vertex_coords_mask"][1].reshape(9, 2)[out_left] == 0)
    assert np.all(t["vertex_coords"][1].reshape(9, 2)[out_left] == 0)
    # Padding slots are all zero.
    assert t["vertex_mask"][3:].sum() == 0 and t["vertex_coords_mask"][3:].sum() == 0


def test_regression_targets_decode_back():
    labels = _labels()
    t = build_targets(labels, P, (W, H), STATS, CFG, 3)
    np.testing.assert_allclose(decode_dimensions(t["dimensions"][:3], t["class_index"][:3], STATS),
                               labels.dimensions[:3], atol=1e-5)
    np.testing.assert_allclose(decode_depth(t["depth"][:3]), labels.location[:3, 2], rtol=1e-6)
    alpha = geometry.rotation_y_to_alpha(labels.rotation_y[:3], labels.location[:3])
    ori = orientation_vector(t["alpha"][:3])
    np.testing.assert_allclose(geometry.wrap_angle(decode_alpha(ori) - alpha), 0.0, atol=1e-5)
    bins, _ = encode_alpha(alpha)
    np.testing.assert_array_equal(t["orientation_bin"][:3], bins)


def test_max_objects_and_empty_labels():
    cfg = TargetConfig(area_min=100.0, area_max=20000.0, max_objects=2)
    t = build_targets(_labels(), P, (W, H), STATS, cfg, 3)
    assert t["mask"].tolist() == [1.0, 1.0] and t["vertex_coords"].shape == (2, 18)
    empty = ObjectLabels(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 4)))
    t = build_targets(empty, P, (W, H), STATS, CFG, 3)
    assert t["main_center"].max() == 0 and t["mask"].sum() == 0


def test_hflip_keeps_projection_consistent():
    labels = _labels()
    image = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    fimg, flab, fP = hflip(image, labels, P)
    np.testing.assert_array_equal(fimg[:, 0], image[:, -1])
    uv = geometry.project_keypoints(P, labels.location, labels.dimensions, labels.rotation_y)
    fuv = geometry.project_keypoints(fP, flab.location, flab.dimensions, flab.rotation_y)
    perm = geometry.MIRROR_PERMUTATION
    np.testing.assert_allclose(fuv[:, perm, 0], W - 1 - uv[:, :, 0], atol=1e-6)
    np.testing.assert_allclose(fuv[:, perm, 1], uv[:, :, 1], atol=1e-6)
    # Flipping twice is the identity.
    _, back, bP = hflip(fimg, flab, fP)
    np.testing.assert_allclose(back.location, labels.location)
    np.testing.assert_allclose(geometry.wrap_angle(back.rotation_y - labels.rotation_y), 0.0, atol=1e-12)
    np.testing.assert_allclose(bP, P)


@pytest.mark.parametrize("use_box2d", [True, False])
def test_flip_consistency_of_targets(use_box2d):
    labels = _labels()
    if not use_box2d:
        labels.box2d = None  # boxes from projected 3D boxes (the right-image path)
    image = np.zeros((H, W, 3), np.uint8)
    t = build_targets(labels, P, (W, H), STATS, CFG, 3)
    _, flab, fP = hflip(image, labels, P)
    tf = build_targets(flab, fP, (W, H), STATS, CFG, 3)
    expected = flip_targets(t)
    assert tf.keys() == expected.keys()
    assert tf["mask"].sum() == 3
    for key in tf:
        if tf[key].dtype.kind == "i":
            np.testing.assert_array_equal(tf[key], expected[key], err_msg=key)
        else:
            np.testing.assert_allclose(tf[key], expected[key], atol=1e-5, err_msg=key)
    # The permutation matters: without it the vertex heatmaps would not match.
    assert not np.allclose(tf["vertex_heatmap"], t["vertex_heatmap"][:, :, ::-1], atol=1e-3)


def test_right_view_and_affine_keep_p_consistent():
    labels = _labels().subset(np.array([0, 2]))
    P3 = P.copy()
    P3[0, 3] -= 200.0 * 0.54  # 0.54 m baseline
    img = np.zeros((H, W, 3), np.uint8)
    _, rl, rP = right_view(img, labels, P3)
    np.testing.assert_allclose(rl.box2d, geometry.projected_box2d(P3, labels.location, labels.dimensions,
                                                                  labels.rotation_y, (W, H)))
    assert rl.box2d[0, 0] < geometry.projected_box2d(P, labels.location, labels.dimensions, labels.rotation_y,
                                                     (W, H))[0, 0]

    s, shift = 0.8, (20.0, -5.0)
    image = np.zeros((H, W, 3), np.uint8)
    uv = geometry.project_keypoints(P, labels.location, labels.dimensions, labels.rotation_y)
    u, v = np.round(uv[0, 8]).astype(int)
    image[v, u] = 255  # a bright pixel at the car's 3D centre
    aimg, alab, aP = affine(image, labels, P, s, shift)
    auv = geometry.project_keypoints(aP, alab.location, alab.dimensions, alab.rotation_y)
    np.testing.assert_allclose(auv, uv * s + np.array(shift), atol=1e-9)
    np.testing.assert_allclose(alab.box2d[0], labels.box2d[0] * s + np.array(shift * 2))
    # The image moved with P: the bright pixel sits (to interpolation) at the new projection.
    peak = np.unravel_index(aimg[..., 0].argmax(), aimg.shape[:2])
    assert abs(peak[1] - (u * s + shift[0])) <= 1 and abs(peak[0] - (v * s + shift[1])) <= 1


def test_random_augment_runs_and_flips_sometimes():
    labels = _labels()
    image = np.zeros((H, W, 3), np.uint8)
    cfg = TrainConfig(random_affine=True, flip=True, flip_probability=0.5)
    rng = np.random.default_rng(1)
    xs = set()
    for _ in range(20):
        img, lab, p = random_augment(image, labels, P, cfg, rng)
        assert img.shape == image.shape and len(lab) == len(labels)
        xs.add(float(np.sign(lab.location[0, 0])))
        build_targets(lab, p, (W, H), STATS, CFG, 3)
    assert xs == {-1.0, 1.0}


def _street_sample(seed=3):
    from rtm3d_core.training.data import labels_to_objects
    from rtm3d_core.synth.dataset import frame_rng, render_frame

    frame = render_frame(frame_rng(seed, 0))
    objs = labels_to_objects(frame.objects, ("Car", "Pedestrian", "Cyclist"))
    return frame.image_left, objs, frame.calib.P2


def test_photometric_corruptions_keep_geometry_and_labels():
    from rtm3d_core.training.augment import photometric

    image, labels, P = _street_sample()
    cfg = TrainConfig(photometric_probability=1.0)
    changed = 0
    for seed in range(12):
        out, out_labels, out_P = photometric(image, labels, P, cfg, np.random.default_rng(seed))
        assert out.shape == image.shape and out.dtype == np.uint8
        assert np.array_equal(out_P, P) and len(out_labels) == len(labels)
        changed += int(np.abs(out.astype(int) - image.astype(int)).mean() > 1.0)
    assert changed >= 9  # nearly every draw changes the image visibly
    same, _, _ = photometric(image, labels, P, TrainConfig(), np.random.default_rng(0))
    assert same is image  # off by default: the shipped training is unchanged


def test_blank_frames_drop_the_labels_of_what_cannot_be_seen():
    from rtm3d_core.training.augment import photometric
    from rtm3d_core.inference.image_quality import assess

    image, labels, P = _street_sample()
    assert len(labels) >= 2
    cfg = TrainConfig(blank_probability=1.0)
    kinds = set()
    for seed in range(30):
        out, out_labels, _ = photometric(image, labels, P, cfg, np.random.default_rng(seed))
        if out.mean() < 0.1 * image.mean():  # darkened or black: nothing left to detect
            assert len(out_labels) == 0
            assert not assess(out).ok  # what the node's monitor flags, training shows as empty
            kinds.add("dark")
        else:  # partly covered: the survivors' centres are in the visible part
            assert len(out_labels) <= len(labels)
            b = out_labels.box2d
            centres = np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], 1).astype(int)
            assert all(out[min(v, out.shape[0] - 1), min(u, out.shape[1] - 1)].any() for u, v in centres)
            kinds.add("covered")
    assert kinds == {"dark", "covered"}


def test_padding_bands_paint_the_pad_colour_and_drop_what_is_under_them():
    from rtm3d_core.training.augment import band, random_augment
    from rtm3d_core.core.preprocess import PAD_BGR

    image, labels, P = _street_sample()
    sides = set()
    for seed in range(20):
        out, out_labels, out_P = band(image, labels, P, np.random.default_rng(seed), PAD_BGR)
        assert out.shape == image.shape and np.array_equal(out_P, P)
        padded = (out == np.asarray(PAD_BGR, np.uint8)).all(axis=(1, 2))  # rows wholly the pad colour
        rows = np.flatnonzero(padded)
        assert len(rows) >= 0.05 * image.shape[0] - 1 and np.array_equal(rows, np.arange(rows[0], rows[-1] + 1))
        side = "bottom" if rows[-1] == image.shape[0] - 1 else "top"
        assert side == "bottom" or rows[0] == 0
        sides.add(side)
        b = out_labels.box2d
        centres = (b[:, 1] + b[:, 3]) / 2
        assert not ((centres >= rows[0]) & (centres <= rows[-1])).any()  # nobody centred under the band
        assert np.array_equal(out[~padded], image[~padded])  # the rest untouched
    assert sides == {"top", "bottom"}
    same, _, _ = random_augment(image, labels, P, TrainConfig(flip=False), np.random.default_rng(0))
    assert same is image  # off by default
