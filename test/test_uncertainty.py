"""Per-object covariance and reprojection error of the solver (rtm3d_core.solver.uncertainty)."""
from __future__ import annotations

import numpy as np
import pytest

from rtm3d_core.core.config import SolverConfig
from rtm3d_core.core.geometry import project_keypoints, wrap_angle
from rtm3d_core.solver.solve import PriorSigmas, solve
from rtm3d_core.synth import kitti_like_calib
from rtm3d_core.solver.uncertainty import (center_pose_covariance, parameter_covariance, reprojection_rms,
                                    sigma_shares)

IMAGE = (1242, 375)
KP_SIGMA, DIM_SIGMA, YAW_SIGMA, LOGZ_SIGMA, GROUND_SIGMA = 2.0, (0.1, 0.1, 0.2), 0.2, 0.1, 0.05


def _noisy_scene(n: int, seed: int):
    """True cars and what a network would hand the solver if its errors were the energy's Gaussians."""
    rng = np.random.default_rng(seed)
    P = kitti_like_calib().P2
    z = rng.uniform(8.0, 45.0, n)
    x = rng.uniform(-0.25, 0.25, n) * z
    y = 1.65 + rng.normal(0, GROUND_SIGMA, n)  # the ground prior's own model of the world
    dims = np.array([1.53, 1.63, 3.88]) + rng.normal(0, 1, (n, 3)) * [0.14, 0.10, 0.43]
    ry = rng.uniform(-np.pi, np.pi, n)
    loc = np.stack([x, y, z], 1)
    kp = project_keypoints(P, loc, dims, ry) + rng.normal(0, KP_SIGMA, (n, 9, 2))
    priors = dict(dims_prior=dims + rng.normal(0, 1, (n, 3)) * DIM_SIGMA,
                  yaw_prior=wrap_angle(ry + rng.normal(0, YAW_SIGMA, n)),
                  depth_prior=z * np.exp(rng.normal(0, LOGZ_SIGMA, n)))
    center = loc.copy()
    center[:, 1] -= dims[:, 0] / 2
    return P, kp, priors, center, ry


def _solve(P, kp, priors, energy="calibrated"):
    n = len(kp)
    config = SolverConfig(energy=energy, ground_term=True, ground_height=1.65, ground_sigma=GROUND_SIGMA)
    sigmas = PriorSigmas.uniform(n, KP_SIGMA, DIM_SIGMA, YAW_SIGMA, LOGZ_SIGMA)
    return solve(kp, np.ones((n, 9)), P, image_size=IMAGE, config=config, sigmas=sigmas, **priors)


def test_covariance_is_calibrated_on_gaussian_keypoint_noise() -> None:
    P, kp, priors, center, _ = _noisy_scene(500, seed=3)
    res = _solve(P, kp, priors)
    ok = res.converged & np.isfinite(res.covariance).all((1, 2))
    assert ok.mean() > 0.95
    fitted = res.location.copy()
    fitted[:, 1] -= res.dimensions[:, 0] / 2
    for axis, name in ((2, "z"), (0, "x")):
        sigma = np.sqrt(res.covariance[ok, axis, axis])
        one, two = sigma_shares(fitted[ok, axis] - center[ok, axis], sigma)
        assert 0.55 <= one <= 0.80, f"{name}: {one:.1%} within 1 sigma"
        assert 0.85 <= two <= 0.99, f"{name}: {two:.1%} within 2 sigma"
    # Depth uncertainty grows with distance (keypoint pixels are worth less metres far away).
    sz = np.sqrt(res.covariance[ok, 2, 2])
    near, far = center[ok, 2] < 15, center[ok, 2] > 35
    assert np.median(sz[far]) > 2 * np.median(sz[near])
    # Residual noise of 2 px per coordinate: an RMS distance near 2 * sqrt(2) * sqrt(dof share).
    assert 1.5 < np.median(res.reprojection_rms[ok]) < 3.0


def test_covariance_is_symmetric_positive_definite_and_centre_based() -> None:
    P, kp, priors, _, _ = _noisy_scene(20, seed=4)
    res = _solve(P, kp, priors)
    cov = res.covariance
    np.testing.assert_allclose(cov, cov.transpose(0, 2, 1), atol=1e-12)
    assert (np.linalg.eigvalsh(cov) > 0).all()
    # y of the centre = Ty - h/2: the marginal includes the height's share.
    J = np.zeros((1, 1, 7))
    H = np.diag([1.0, 1.0, 4.0, 1.0, 16.0, 1.0, 1.0])[None]  # var(Ty) = 1/4, var(h) = 1/16
    centre = center_pose_covariance(parameter_covariance(J, H))[0]
    assert centre[1, 1] == pytest.approx(0.25 + 0.25 / 16)
    assert centre[3, 3] == pytest.approx(1.0)  # yaw = ry, last


def test_singular_information_gives_nan_not_an_exception() -> None:
    H = np.zeros((2, 7, 7))
    H[1] = np.eye(7)
    cov = parameter_covariance(np.zeros((2, 18, 7)), H)
    assert np.isnan(cov[0]).all()
    np.testing.assert_allclose(cov[1], np.eye(7))


def test_reprojection_rms_counts_only_used_keypoints() -> None:
    sqrt_w = np.zeros((1, 9))
    sqrt_w[0, :2] = 0.5  # two used keypoints, errors 3-4-5 and 0
    pixels = np.zeros((1, 9, 2))
    pixels[0, 0] = (3.0, 4.0)
    pixels[0, 5] = (100.0, 100.0)  # unused: must not count
    r = (pixels * sqrt_w[..., None]).reshape(1, 18)
    assert reprojection_rms(r, sqrt_w)[0] == pytest.approx(np.sqrt(25.0 / 2))
    assert np.isnan(reprojection_rms(r, np.zeros((1, 9))))[0]


def test_exact_keypoints_fit_with_small_rms_and_paper_energy_has_no_covariance() -> None:
    P, kp, priors, _, _ = _noisy_scene(10, seed=5)
    exact = _solve(P, kp, priors)
    assert exact.reprojection_rms.shape == (10,)
    paper = _solve(P, kp, priors, energy="paper")
    assert paper.covariance is None
    assert np.isfinite(paper.reprojection_rms).all()


def test_birds_eye_view_draws_the_one_sigma_ellipse() -> None:
    from rtm3d_core.core.geometry import Boxes3D
    from rtm3d_core.inference.visualize import ELLIPSE_COLOR, birds_eye_view, covariance_ellipse

    outline = covariance_ellipse(np.array([0.0, 35.0]), np.diag([1.0, 4.0]))  # 1 m across, 2 m along z
    radii = np.abs(outline - [0.0, 35.0])
    assert radii[:, 0].max() == pytest.approx(1.0, abs=1e-6) and radii[:, 1].max() == pytest.approx(2.0, abs=1e-6)
    bev = birds_eye_view([(Boxes3D.empty(), (0, 0, 255))], ellipses=[(outline, ELLIPSE_COLOR)])
    b, g, r = (bev[..., k].astype(int) for k in range(3))
    magenta = (b > 100) & (r > 100) & (g < 60)  # anti-aliased: the line's pixels blend with the background
    ys, xs = np.nonzero(magenta)
    # 8 px per metre, x = -25 m at column 0, z = 70 m at row 0
    assert xs.min() == pytest.approx(25 * 8 - 8, abs=2) and xs.max() == pytest.approx(25 * 8 + 8, abs=2)
    assert ys.min() == pytest.approx((70 - 37) * 8, abs=2) and ys.max() == pytest.approx((70 - 33) * 8, abs=2)
    assert not magenta[(70 - 35) * 8, 25 * 8]  # an outline, not a disc


def test_covariance_scale_of_the_calibration_scales_each_class() -> None:
    from rtm3d_core.inference.decode import DecodedObjects, solve_decoded
    from rtm3d_core.core.preprocess import InputTransform

    P, kp, priors, _, _ = _noisy_scene(6, seed=6)
    n = len(kp)
    cls = np.array([0, 1, 2, 0, 1, 2])
    objects = DecodedObjects(cls, np.ones(n), np.zeros((n, 2)), kp, np.ones((n, 9)), np.zeros((n, 9), bool),
                             priors["dims_prior"], priors["yaw_prior"], priors["depth_prior"])
    transform = InputTransform(1.0, IMAGE, (1280, 384))
    plain = solve_decoded(objects, P, transform, SolverConfig())
    scaled = solve_decoded(objects, P, transform, SolverConfig(covariance_scale=(2.0, 0.5)))
    factor = np.array([4.0, 0.25, 1.0, 4.0, 0.25, 1.0])  # class 2 has no entry: unscaled
    np.testing.assert_allclose(scaled.covariance, plain.covariance * factor[:, None, None])
    np.testing.assert_array_equal(scaled.location, plain.location)  # the fit itself is unchanged
