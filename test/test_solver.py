from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import least_squares

from rtm3d_core.core.config import ConfigError
from rtm3d_core.core.geometry import project_keypoints, projected_box2d, wrap_angle
from rtm3d_core.solver.solve import (
    PriorSigmas,
    SolverConfig,
    energy,
    energy_weights,
    initial_parameters,
    keypoint_weights,
    prior_sigmas,
    residuals_single,
    solve,
)


def _scene(rng, n, P, z_range=(5.0, 50.0)):
    z = rng.uniform(*z_range, n)
    loc = np.stack([rng.uniform(-0.35, 0.35, n) * z, rng.uniform(1.4, 1.8, n), z], 1)
    dims = np.stack([rng.normal(1.53, 0.13, n), rng.normal(1.62, 0.1, n), rng.normal(3.89, 0.41, n)], 1)
    ry = rng.uniform(-np.pi, np.pi, n)
    return loc, dims, ry, project_keypoints(P, loc, dims, ry)


def _center_depth(loc, dims):
    return loc[:, 2]  # rotation about y keeps the 3D centre at the bottom centre's z


@pytest.mark.parametrize("cfg", [SolverConfig(energy="paper"), SolverConfig(depth_term=False)],
                         ids=["paper", "calibrated"])
def test_noiseless_exact_priors_recovers_location(P2, cfg):
    # The depth prior is only the start here (no depth term): the keypoints must pull the box home.
    rng = np.random.default_rng(0)
    loc, dims, ry, kp = _scene(rng, 60, P2)
    conf = rng.uniform(0.2, 1.0, (60, 9))
    start = _center_depth(loc, dims) * rng.choice([0.85, 1.15], 60)  # depth prior off by 15 %
    res = solve(kp, conf, P2, dims, ry, start, config=cfg)
    assert res.converged.all()
    assert np.abs(res.location - loc).max() < 1e-5
    assert np.abs(res.dimensions - dims).max() < 1e-5
    assert np.abs(wrap_angle(res.rotation_y - ry)).max() < 1e-6
    # the start really was off: the initial location errs by metres
    p0, _ = initial_parameters(kp, conf, P2, dims, ry, start)
    assert np.abs(p0[:, 1:4] - loc).max() > 0.5


def test_without_depth_prior_uses_pixel_height(P2):
    rng = np.random.default_rng(3)
    loc, dims, ry, kp = _scene(rng, 30, P2)
    res = solve(kp, np.ones((30, 9)), P2, dims, ry, None)
    assert res.converged.all() and np.abs(res.location - loc).max() < 1e-5


@pytest.mark.parametrize("cfg", [SolverConfig(), SolverConfig(energy="paper"), SolverConfig(depth_term=False)],
                         ids=["calibrated", "paper", "calibrated-no-depth"])
def test_matches_or_beats_scipy_least_squares(P2, cfg):
    rng = np.random.default_rng(7)
    n = 120
    loc, dims, ry, kp = _scene(rng, n, P2)
    kp = kp + rng.normal(0.0, 2.0, kp.shape)
    conf = rng.uniform(0.1, 1.0, (n, 9))
    dims_p = dims + rng.normal(0.0, 0.1, dims.shape)
    ry_p = wrap_angle(ry + rng.normal(0.0, 0.1, n))
    z_p = loc[:, 2] * rng.uniform(0.85, 1.15, n)
    sig = PriorSigmas.uniform(n, keypoint=2.0, dimensions=(0.1, 0.1, 0.1), yaw=0.1, log_depth=0.15)
    res = solve(kp, conf, P2, dims_p, ry_p, z_p, config=cfg, sigmas=sig)
    p0, w = initial_parameters(kp, conf, P2, dims_p, ry_p, z_p, config=cfg, sigmas=sig)
    ours = np.concatenate([res.rotation_y[:, None], res.location, res.dimensions], 1)
    e_ours = energy(ours, kp, w, P2, dims_p, ry_p)
    assert np.allclose(e_ours, res.cost)
    for i in range(n):
        ref = least_squares(residuals_single, p0[i], args=(kp[i], w.row(i), P2, dims_p[i], ry_p[i]),
                            method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
        e_ref = energy(ref.x, kp[i], w.row(i), P2, dims_p[i], ry_p[i])[0]
        assert e_ours[i] <= e_ref * (1 + 1e-7) + 1e-10, (i, e_ours[i], e_ref)
        assert np.abs(ref.x[1:4] - res.location[i]).max() < 1e-3, i


def test_energy_definition_matches_residuals(P2):
    rng = np.random.default_rng(2)
    loc, dims, ry, kp = _scene(rng, 5, P2)
    kp += rng.normal(0, 3, kp.shape)
    w = keypoint_weights(kp, rng.uniform(0.1, 1, (5, 9)))
    params = np.concatenate([ry[:, None] + 0.2, loc + 0.3, dims * 1.1], 1)
    # The paper's energy: softmax weights, omega_d, omega_r, no depth term.
    cfg = SolverConfig(energy="paper", dimension_weight=2.0, rotation_weight=0.5)
    ew = energy_weights(w, cfg, loc[:, 2] * 1.2)
    e = energy(params, kp, ew, P2, dims, ry)
    for i in range(5):
        r = residuals_single(params[i], kp[i], ew.row(i), P2, dims[i], ry[i])
        proj = project_keypoints(P2, params[i, 1:4], params[i, 4:7], params[i, 0])[0]
        by_hand = (w[i] * ((proj - kp[i]) ** 2).sum(1)).sum() + 2.0 * ((params[i, 4:7] - dims[i]) ** 2).sum() \
            + 0.5 * wrap_angle(params[i, 0] - ry[i]) ** 2
        assert np.isclose(r @ r, by_hand) and np.isclose(e[i], by_hand)
    # The calibrated energy: each residual over its sigma, keypoints' softmax normalised to mean 1.
    sig = PriorSigmas(np.full(5, 3.0), np.tile([0.1, 0.2, 0.3], (5, 1)), np.full(5, 0.25), np.full(5, 0.1))
    z_prior = loc[:, 2] * 1.2
    ew = energy_weights(w, SolverConfig(ground_height=1.6, ground_sigma=0.05), z_prior, sig)
    e = energy(params, kp, ew, P2, dims, ry)
    for i in range(5):
        r = residuals_single(params[i], kp[i], ew.row(i), P2, dims[i], ry[i])
        proj = project_keypoints(P2, params[i, 1:4], params[i, 4:7], params[i, 0])[0]
        usable = (w[i] > 0).sum()
        by_hand = (w[i] * usable * ((proj - kp[i]) ** 2).sum(1)).sum() / 9.0 \
            + (((params[i, 4:7] - dims[i]) / [0.1, 0.2, 0.3]) ** 2).sum() \
            + (wrap_angle(params[i, 0] - ry[i]) / 0.25) ** 2 \
            + ((np.log(params[i, 3]) - np.log(z_prior[i])) / 0.1) ** 2 \
            + ((params[i, 2] - 1.6) / 0.05) ** 2
        assert np.isclose(r @ r, by_hand) and np.isclose(e[i], by_hand)


def test_calibrated_energy_resists_keypoint_noise_better_than_papers(P2):
    """With noisy keypoints and good priors, the calibrated energy (and its depth term) keeps the box
    where the priors and keypoints agree; the paper's weighting lets noise resize the box."""
    rng = np.random.default_rng(11)
    n = 400
    loc, dims, ry, kp = _scene(rng, n, P2, (15.0, 40.0))
    kp = kp + rng.normal(0.0, 4.0, kp.shape)
    conf = rng.uniform(0.3, 1.0, (n, 9))
    dims_p = dims + rng.normal(0.0, 0.05, dims.shape)
    ry_p = wrap_angle(ry + rng.normal(0.0, 0.05, n))
    z_p = loc[:, 2] * np.exp(rng.normal(0.0, 0.07, n))
    sig = PriorSigmas.uniform(n, keypoint=4.0, dimensions=(0.05, 0.05, 0.05), yaw=0.05, log_depth=0.07)
    err = {}
    for name, cfg in (("paper", SolverConfig(energy="paper")), ("calibrated", SolverConfig())):
        res = solve(kp, conf, P2, dims_p, ry_p, z_p, config=cfg, sigmas=sig)
        err[name] = np.median(np.linalg.norm(res.location - loc, axis=1))
    assert err["calibrated"] < 0.7 * err["paper"], err


def test_prior_sigmas_per_class_and_pixel_scale():
    cfg = SolverConfig(keypoint_sigma=(2.0, 3.0), dimension_sigma=(0.1, 0.1, 0.2, 0.05, 0.05, 0.1),
                       yaw_sigma=(0.1, 0.3), log_depth_sigma=(0.05, 0.08))
    sig = prior_sigmas(cfg, np.array([1, 0, 2]), pixels_per_input_pixel=2.0)
    assert sig.keypoint[:, 0].tolist() == [6.0, 4.0, 2.0 * cfg.default_keypoint_sigma]  # class 2: no entry
    assert sig.keypoint.shape == (3, 9) and not sig.by_confidence
    # with a confidence table, vertex keypoints take their bin's sigma; keypoint 8 its class's
    table = tuple(float(v) for v in np.linspace(10.0, 1.0, 10))
    conf = np.full((3, 9), 0.95)
    conf[0, 0] = 0.15
    sig = prior_sigmas(replace(cfg, keypoint_sigma_by_confidence=table), np.array([1, 0, 2]), 2.0, conf)
    assert sig.by_confidence and sig.keypoint[0, 0] == 2.0 * table[1] and sig.keypoint[0, 1] == 2.0 * table[9]
    assert sig.keypoint[0, 8] == 6.0
    assert sig.dimensions[0].tolist() == [0.05, 0.05, 0.1]
    assert sig.dimensions[2].tolist() == list(cfg.default_dimension_sigma)
    assert sig.yaw.tolist() == [0.3, 0.1, cfg.default_yaw_sigma]
    assert sig.log_depth.tolist() == [0.08, 0.05, cfg.default_log_depth_sigma]


def test_weights_softmax_over_usable_keypoints():
    kp = np.full((1, 9, 2), 50.0)
    kp[0, 1] = [-5.0, 10.0]  # outside the image
    kp[0, 2] = [np.nan, 1.0]
    conf = np.array([[0.9, 0.9, 0.9, 0.0, 0.5, 0.5, 0.5, 0.5, 0.7]])
    w = keypoint_weights(kp, conf, image_size=(100, 100))[0]
    assert w[1] == 0 and w[2] == 0 and w[3] == 0
    usable = [0, 4, 5, 6, 7, 8]
    expected = np.exp(conf[0, usable]) / np.exp(conf[0, usable]).sum()
    assert np.allclose(w[usable], expected) and np.isclose(w.sum(), 1.0)


def test_degenerate_inputs_never_raise_or_return_nonfinite(P2):
    empty = solve(np.zeros((0, 9, 2)), np.zeros((0, 9)), P2, np.zeros((0, 3)), np.zeros(0), None)
    assert len(empty) == 0 and empty.location.shape == (0, 3)
    rng = np.random.default_rng(5)
    loc, dims, ry, kp = _scene(rng, 6, P2)
    conf = np.ones((6, 9))
    conf[0, 2:] = 0.0  # only two usable keypoints
    kp[1, :] = np.nan  # nothing usable
    dims_p = dims.copy()
    dims_p[2] = np.nan  # NaN prior
    ry_p = ry.copy()
    ry_p[3] = np.nan
    z_p = loc[:, 2].copy()
    z_p[4] = -8.0  # depth prior behind the camera: falls back
    # object 5: keypoints whose back-projection sits behind the camera cannot be fitted
    behind = project_keypoints(P2, np.array([[0.0, 1.5, 15.0]]), dims[5:6], 0.0)
    kp[5] = behind
    P_behind = P2.copy()
    res = solve(kp, conf, P_behind, dims_p, ry_p, z_p, image_size=(1242, 375))
    for arr in (res.location, res.dimensions, res.rotation_y):
        assert np.isfinite(arr).all()
    assert not res.converged[0] and not res.converged[1] and not res.converged[3]
    assert res.converged[4]  # a bad depth prior only changes the start
    # unconverged objects keep their prior-based initial box
    p0, _ = initial_parameters(kp, conf, P2, dims_p, ry_p, z_p, image_size=(1242, 375))
    assert np.allclose(res.location[0], p0[0, 1:4]) and np.allclose(res.dimensions[0], dims[0])


def test_box_behind_camera_is_flagged(P2):
    # keypoints of a box in front, but a depth prior and geometry that put every start behind
    kp = project_keypoints(P2, np.array([[1.0, 1.5, 20.0]]), np.array([[1.5, 1.6, 3.9]]), 0.3)
    flipped_P = P2.copy()
    flipped_P[2, 2] = -1.0  # a camera looking backwards: back-projection lands at z < 0
    res = solve(kp, np.ones((1, 9)), flipped_P, np.array([[1.5, 1.6, 3.9]]), np.array([0.3]), np.array([20.0]))
    assert np.isfinite(res.location).all() and not res.converged[0]


def test_rejects_bad_projection():
    with pytest.raises(ValueError):
        solve(np.zeros((1, 9, 2)), np.ones((1, 9)), np.eye(3), np.ones((1, 3)), np.zeros(1))


def test_recovered_boxes_reproduce_2d_boxes(P2):
    rng = np.random.default_rng(11)
    loc, dims, ry, kp = _scene(rng, 20, P2, z_range=(8, 40))
    res = solve(kp + rng.normal(0, 1.0, kp.shape), np.ones((20, 9)), P2, dims, ry, loc[:, 2])
    a = projected_box2d(P2, loc, dims, ry)
    b = projected_box2d(P2, res.location, res.dimensions, res.rotation_y)
    assert np.abs(a - b).max() < 5.0


def test_ground_term_pins_depth_to_the_bottom_keypoints(P2):
    """Objects on a known ground plane: the ground prior turns the bottom keypoints' rows into depth,
    far better than a 12 % depth prior and noisy keypoints alone."""
    rng = np.random.default_rng(5)
    n = 300
    loc, dims, ry, kp = _scene(rng, n, P2, (15.0, 40.0))
    loc[:, 1] = 1.65 + rng.normal(0, 0.03, n)
    from rtm3d_core.core.geometry import project_keypoints
    kp = project_keypoints(P2, loc, dims, ry) + rng.normal(0.0, 1.0, (n, 9, 2))
    dims_p = dims + rng.normal(0.0, 0.1, dims.shape)
    z_p = loc[:, 2] * np.exp(rng.normal(0.0, 0.12, n))
    sig = PriorSigmas.uniform(n, keypoint=1.0, dimensions=(0.1, 0.1, 0.3), yaw=0.1, log_depth=0.12)
    err = {}
    for name, cfg in (("without", SolverConfig()), ("with", SolverConfig(ground_height=1.65, ground_sigma=0.03))):
        res = solve(kp, np.ones((n, 9)), P2, dims_p, ry, z_p, config=cfg, sigmas=sig)
        err[name] = np.median(np.abs(res.location[:, 2] - loc[:, 2]) / loc[:, 2])
    assert err["with"] < 0.6 * err["without"], err
    # the paper's energy has no ground term: the setting is ignored there
    a = solve(kp, np.ones((n, 9)), P2, dims_p, ry, z_p, config=SolverConfig(energy="paper"))
    b = solve(kp, np.ones((n, 9)), P2, dims_p, ry, z_p, config=SolverConfig(energy="paper", ground_height=1.65,
                                                                           ground_sigma=0.03))
    assert np.array_equal(a.location, b.location)


@pytest.mark.parametrize("cfg", [SolverConfig(), SolverConfig(energy="paper"),
                                 SolverConfig(ground_term=True, ground_sigma=0.05), SolverConfig(max_iterations=3)],
                         ids=["calibrated", "paper", "ground", "capped"])
def test_compiled_kernel_is_its_uncompiled_reference(P2, cfg):
    """rtm3d_core.solver.kernel compiled (the default) and run as plain Python (kernel=False): same boxes,
    iteration counts and convergence flags, on noisy, degenerate and behind-the-camera objects alike; and
    the kernel's wrap-up is rtm3d_core.solver.uncertainty's covariance and reprojection RMS."""
    pytest.importorskip("numba")
    rng = np.random.default_rng(11)
    loc, dims, ry, kp = _scene(rng, 40, P2)
    kp = kp + rng.normal(0.0, 3.0, kp.shape)
    conf = rng.uniform(0.0, 1.0, (40, 9))
    conf[0, 3:] = 0.0
    kp[1] = np.nan
    z_prior = loc[:, 2] * rng.normal(1.0, 0.1, 40)
    z_prior[2] = -5.0
    dims_prior = dims + rng.normal(0.0, 0.1, dims.shape)
    ry_prior = wrap_angle(ry + rng.normal(0.0, 0.2, 40))
    a = solve(kp, conf, P2, dims_prior, ry_prior, z_prior, image_size=(1242, 375), config=cfg, kernel=False)
    b = solve(kp, conf, P2, dims_prior, ry_prior, z_prior, image_size=(1242, 375), config=cfg, kernel=True)
    for field in ("location", "dimensions", "rotation_y", "cost", "reprojection_rms"):
        np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=1e-9, atol=1e-9, err_msg=field)
    np.testing.assert_array_equal(b.iterations, a.iterations)
    np.testing.assert_array_equal(b.converged, a.converged)
    assert a.iterations.max() > 1  # the loop really ran
    # the compiled wrap-up: the same covariance (NaN in the same places), none with the paper's energy
    if cfg.energy == "paper":
        assert a.covariance is None and b.covariance is None
        return
    np.testing.assert_array_equal(np.isnan(b.covariance), np.isnan(a.covariance))
    assert np.isfinite(a.covariance).all((1, 2)).sum() >= 30
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=1e-7, atol=1e-12)
    cov, rms = _uncertainty_of(b, kp, conf, P2, dims_prior, ry_prior, z_prior, (1242, 375), cfg)
    solved = b.iterations > 0
    np.testing.assert_allclose(b.covariance[solved], cov[solved], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(b.reprojection_rms[solved], rms[solved], rtol=1e-9)


def _uncertainty_of(res, kp, conf, P, dims_prior, ry_prior, z_prior, image_size, cfg):
    """rtm3d_core.solver.uncertainty's (centre-pose covariance, reprojection RMS) at solve's result, from the
    kernel's residuals, Jacobian and prior Hessian."""
    from rtm3d_core.solver import solve as solver_module
    from rtm3d_core.solver.kernel import reference as k
    from rtm3d_core.solver.uncertainty import center_pose_covariance, parameter_covariance, reprojection_rms

    e = solver_module._inputs(kp, conf, P, dims_prior, ry_prior, z_prior, image_size, cfg, None).problem
    params = np.concatenate([res.rotation_y[:, None], res.location, res.dimensions], 1)
    n = len(params)
    r, J, H = np.zeros((n, 18)), np.zeros((n, 18, 7)), np.zeros((n, 7, 7))
    for i in range(n):
        k._residuals(params[i], e, i, r[i], J[i], True)
        k._prior_gradient_hessian(params[i], e, i, np.zeros(7), H[i])
    return center_pose_covariance(parameter_covariance(J, H)), reprojection_rms(r, e.sqrt_w)


def test_kernel_normal_equations_are_its_energys(P2):
    """The residuals, their Jacobian and the prior terms are each written once in the kernel: the
    normal equations it builds (J^T J and J^T r with the priors' Hessian and gradient) are those of its
    whitened residuals (|r|^2 = E, what residuals_single returns) differentiated numerically."""
    from rtm3d_core.solver import solve as solver_module
    from rtm3d_core.solver.kernel import reference as k

    rng = np.random.default_rng(4)
    n = 6
    loc, dims, ry, kp = _scene(rng, n, P2)
    kp += rng.normal(0.0, 3.0, kp.shape)
    cfg = SolverConfig(ground_sigma=0.05, ground_height=1.6)
    e = solver_module._inputs(kp, rng.uniform(0.1, 1.0, (n, 9)), P2, dims, ry, loc[:, 2] * 1.1, None, cfg,
                              None).problem
    assert (e.wz > 0).all() and (e.wg > 0).all()  # every prior term takes part
    params = np.concatenate([ry[:, None] + 0.1, loc + 0.2, dims * 1.05], 1)
    cost, _ = k.start(e, params)

    def whitened(p, i):
        out = np.empty(24)
        k.whitened_residuals(p, e, i, out)
        return out

    for i in range(n):
        p = params[i]
        out = whitened(p, i)
        assert np.isclose(out @ out, cost[i], rtol=1e-12)
        Jw = np.empty((24, 7))
        for d in range(7):
            step = np.zeros(7)
            step[d] = 1e-6 * max(1.0, abs(p[d]))
            Jw[:, d] = (whitened(p + step, i) - whitened(p - step, i)) / (2 * step[d])
        r, J = np.empty(18), np.empty((18, 7))
        k._residuals(p, e, i, r, J, True)
        H, g = J.T @ J, J.T @ r  # as solver_kernel._fit forms them
        k._prior_gradient_hessian(p, e, i, g, H)
        np.testing.assert_allclose(H, Jw.T @ Jw, rtol=1e-5, atol=1e-7 * np.abs(H).max())
        np.testing.assert_allclose(g, Jw.T @ out, rtol=1e-5, atol=1e-7 * np.abs(g).max())


def test_rtm3d_solver_numpy_selects_the_reference(P2, monkeypatch):
    from rtm3d_core.solver import solve as solver_module
    from rtm3d_core.solver import kernel as solver_kernel
    monkeypatch.setenv("RTM3D_SOLVER", "numpy")
    assert not solver_module._use_kernel(None)
    assert solver_module._kernel_functions(None) is solver_kernel.reference
    monkeypatch.delenv("RTM3D_SOLVER")
    assert solver_module._use_kernel(None) == (pytest.importorskip("numba") is not None)
    assert solver_module._kernel_functions(None) is solver_kernel.compiled()


def test_ground_term_is_skipped_for_the_listed_classes():
    cfg = SolverConfig(ground_sigma=0.05, ground_height=1.65, ground_skip_classes=[1])
    assert cfg.ground_skip_classes == (1,)
    sig = prior_sigmas(cfg, np.array([0, 1, 2]))
    weights = energy_weights(np.full((3, 9), 1 / 9), cfg, np.full(3, 20.0), sig)
    assert weights.ground.tolist() == [1 / 0.05 ** 2, 0.0, 1 / 0.05 ** 2]
    assert prior_sigmas(SolverConfig(), np.array([0, 1])).ground is None  # default: every class
    with pytest.raises(ConfigError):
        SolverConfig(ground_skip_classes=(-1,))
