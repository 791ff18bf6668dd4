"""The per-image ground estimate: the combination rule, the spreads calibration measures, and what it
does for the solver when the camera is not at the height the model was calibrated for."""
from dataclasses import replace

import numpy as np
import pytest

from rtm3d_core.training.calibrate import ground_spreads
from rtm3d_core.core.config import ConfigError, SolverConfig
from rtm3d_core.inference.decode import DecodedObjects, solve_decoded
from rtm3d_core.core.geometry import project_keypoints
from rtm3d_core.solver.ground import estimate_ground
from rtm3d_core.kitti import read_label
from rtm3d_core.core.preprocess import InputTransform
from rtm3d_core.synth.dataset import generate_dataset

P = np.array([[721.5, 0.0, 609.6, 44.9], [0.0, 721.5, 172.9, 0.2], [0.0, 0.0, 1.0, 0.003]])
SIZE = (1242, 375)


def test_no_usable_object_gives_the_prior():
    g = estimate_ground(np.array([np.nan, 1.7]), np.array([0.01, np.inf]), 1.65, 0.04)
    assert (g.height, g.sigma, g.objects) == (1.65, pytest.approx(0.04), 0)
    g = estimate_ground(np.zeros(0), np.zeros(0), 1.65, 0.04)
    assert g.height == 1.65 and g.objects == 0


def test_the_estimate_is_the_precision_weighted_mean_with_the_prior():
    y, var = np.array([1.70, 1.74]), np.array([0.02, 0.04]) ** 2
    g = estimate_ground(y, var, 1.65, 0.04)
    info = 1 / 0.04 ** 2 + (1 / var).sum()
    assert g.height == pytest.approx((1.65 / 0.04 ** 2 + (y / var).sum()) / info)
    assert g.sigma == pytest.approx(info ** -0.5) and g.objects == 2
    # a far-off object (a box on a trailer, a wrong depth) is left out; ``usable`` leaves one out too
    g2 = estimate_ground(np.r_[y, 2.6], np.r_[var, 0.03 ** 2], 1.65, 0.04)
    assert g2.objects == 2 and g2.height == pytest.approx(g.height)
    g3 = estimate_ground(y, var, 1.65, 0.04, usable=np.array([True, False]))
    assert g3.objects == 1 and g3.height < g.height


def test_many_objects_find_the_height_whatever_the_prior_says():
    rng = np.random.default_rng(3)
    y = 1.78 + rng.normal(0, 0.05, 40)
    g = estimate_ground(y, np.full(40, 0.05 ** 2), 1.65, 0.04)
    assert abs(g.height - 1.78) < 0.03 and g.sigma < 0.01


def test_ground_spreads_split_between_and_within_images():
    rng = np.random.default_rng(0)
    images = [1.65 + rng.normal(0, 0.04) + rng.normal(0, 0.02, rng.integers(1, 9)) for _ in range(600)]
    between, within = ground_spreads(images)
    assert between == pytest.approx(0.04, rel=0.12) and within == pytest.approx(0.02, rel=0.1)
    assert ground_spreads(images[:5]) == (0.0, 0.0)  # too few images: the estimate stays off


def test_the_synthetic_rig_moves_its_camera_from_frame_to_frame(tmp_path):
    """rtm3d-synth jitters the camera height per frame (4 cm) and the ground under each object (2 cm):
    what the labels say and what calibration measures."""
    generate_dataset(tmp_path, frames=60, seed=5, val_fraction=0.0, image_size=(640, 192))
    images = [read_label(p).location[:, 1] for p in sorted((tmp_path / "training" / "label_2").glob("*.txt"))]
    between, within = ground_spreads(images)
    assert 0.025 < between < 0.06 and 0.013 < within < 0.028


def test_config_rejects_negative_spreads_and_says_when_the_estimate_runs():
    with pytest.raises(ConfigError, match="ground_image_sigma"):
        SolverConfig(ground_image_sigma=-0.1)
    with pytest.raises(ConfigError, match="ground_free_sigma"):
        SolverConfig(ground_free_sigma=(0.05, 0.0))
    on = SolverConfig(ground_height=1.65, ground_sigma=0.044, ground_image_sigma=0.04, ground_object_sigma=0.02,
                      ground_free_sigma=(0.05,) * 3)
    assert on.ground_from_image
    assert not replace(on, ground_free_sigma=()).ground_from_image
    assert not replace(on, ground_per_image=False).ground_from_image
    assert not replace(on, ground_image_sigma=0.0).ground_from_image  # an older calibration
    assert not replace(on, energy="paper").ground_from_image
    assert not replace(on, max_iterations=0).ground_from_image  # priors only


def _scene(rng, camera_height, n=8):
    """n objects standing on a road camera_height below the camera, with noisy 'network' outputs:
    keypoints 0.7 px, dimensions 5 %, depth 4 %."""
    cls = rng.integers(0, 3, n)
    dims = np.array([[1.5, 1.6, 3.9], [1.75, 0.6, 0.8], [1.7, 0.6, 1.8]])[cls]
    z = rng.uniform(8, 45, n)
    x = rng.uniform(-0.35, 0.35, n) * z
    loc = np.stack([x, camera_height + rng.normal(0, 0.02, n), z], 1)
    ry = rng.uniform(-np.pi, np.pi, n)
    kp = project_keypoints(P, loc, dims, ry) + rng.normal(0, 0.7, (n, 9, 2))
    objects = DecodedObjects(cls, np.full(n, 0.9), np.zeros((n, 2)), kp, np.full((n, 9), 0.9), np.zeros((n, 9), bool),
                             dims * np.exp(rng.normal(0, 0.05, (n, 3))), ry + rng.normal(0, 0.05, n),
                             z * np.exp(rng.normal(0, 0.04, n)))
    return objects, loc


def test_a_camera_higher_than_calibrated_is_found_and_fixes_the_depths():
    config = SolverConfig(ground_height=1.65, ground_sigma=0.045, ground_image_sigma=0.04, ground_object_sigma=0.02,
                          ground_free_sigma=(0.05,) * 3, keypoint_sigma=(0.7,) * 3,
                          dimension_sigma=(0.08, 0.05, 0.15) * 3, yaw_sigma=(0.05,) * 3,
                          log_depth_sigma=(0.04,) * 3, covariance_scale=(1.5,) * 3)
    transform = InputTransform(1.0, SIZE, SIZE)
    rng = np.random.default_rng(11)
    errors = {"image": [], "fixed": []}
    heights, used = [], []
    for _ in range(20):
        objects, loc = _scene(rng, camera_height=1.72)
        per_image = solve_decoded(objects, P, transform, config)
        fixed = solve_decoded(objects, P, transform, replace(config, ground_per_image=False))
        assert fixed.ground is None
        heights.append(per_image.ground.height)
        used.append(per_image.ground.objects)
        errors["image"].append(np.abs(per_image.location[:, 2] / loc[:, 2] - 1))
        errors["fixed"].append(np.abs(fixed.location[:, 2] / loc[:, 2] - 1))
    # 7 cm above the calibrated plane: the fixed plane puts every object ~4 % too close
    assert abs(np.mean(heights) - 1.72) < 0.02 and np.mean(used) > 7, (np.mean(heights), used)
    image, fixed = (np.median(np.concatenate(v)) for v in (errors["image"], errors["fixed"]))
    assert image < 0.6 * fixed, (image, fixed)
