"""The paper's 3D box estimate (§3.2): keypoint reprojection + dimension and rotation priors.

For each object i the energy is

    E_i = sum_j w_ij |pi(P, X_j(ry, T, D)) - kp_ij|^2 + sum_d w_d,d (D_d - D_prior,d)^2
          + w_r wrap(ry - ry_prior)^2 + w_z (log T_z - log z_prior)^2 + w_g (T_y - y_ground)^2

in one of two settings (``SolverConfig.energy``):

* ``"paper"`` - the paper's energy as written: w_ij = softmax(confidences) over the object's usable
  keypoints (Sigma = diag(softmax(V(kp), M(kp)))), w_d = omega_d = 1, w_r = omega_r = 1, no depth
  term (w_z = 0). Pixels, metres and radians are summed with weights that sum to 1 for the
  keypoints: at a few pixels of keypoint noise the size prior is worth less than the keypoints, so
  the solver resizes boxes to fit noise and the depth follows the scale.
* ``"calibrated"`` (default) - the same terms as a Gaussian negative log-likelihood: every residual
  divided by its standard deviation, measured on validation data (rtm3d_core.training.calibrate) and passed
  per object as :class:`PriorSigmas`. Keypoint j's information is the paper's softmax normalised to
  mean 1 over the usable keypoints, divided by sigma_kp^2 (so Sigma stays the paper's relative
  covariance, in pixels^2); w_d = 1 / sigma_D^2 per class and dimension; w_r = 1 / sigma_yaw^2; and the
  network's depth enters as a prior on log depth, w_z = 1 / sigma_logz^2 (``depth_term``); and, not in
  the paper, objects stand on the ground plane y = y_ground measured from the labels, w_g =
  1 / sigma_ground^2 (``ground_term``), which ties depth to the bottom keypoints' image rows.

The paper parametrises the pose on SE(3) and solves with g2o;
in the driving scene the rotation is yaw only, so we optimise the 7 parameters (ry, T, D) directly:
the same minimum, with a smaller Jacobian. The residual of the rotation prior is then the wrapped yaw
difference, which is the se(3) log of R^-1 R(prior) restricted to yaw.

The solve is Levenberg-Marquardt with analytic Jacobians. The energy (residuals, Jacobian, prior terms)
and the iterations are written once, for one object at a time, in rtm3d_core.solver.kernel: compiled
with numba by default, run as plain Python as the reference (``solve(kernel=False)`` or the environment
variable RTM3D_SOLVER=numpy). This module prepares all objects of a frame at once in numpy (keypoint
weights, priors, initial boxes) and gives the objects it cannot solve their initial box.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Optional, Sequence, Tuple

import numpy as np

from rtm3d_core.solver import kernel as solver_kernel
from rtm3d_core.core.config import SolverConfig
from rtm3d_core.core.geometry import KEYPOINT_UNIT, backproject, wrap_angle
from rtm3d_core.solver.ground import GroundEstimate
from rtm3d_core.solver.kernel import MIN_DEPTH as _MIN_DEPTH
from rtm3d_core.solver.kernel import MIN_DIMENSION as _MIN_DIMENSION
from rtm3d_core.solver.kernel import NUM_PARAMS
from rtm3d_core.solver.uncertainty import CENTER_POSE_FROM_PARAMS, MAX_VARIANCE_INFLATION

MIN_USABLE_KEYPOINTS = 3
_FALLBACK_DIMENSIONS = np.array([1.53, 1.62, 3.89])  # the paper's KITTI Car means (h, w, l)
_FALLBACK_DEPTH = 20.0


@dataclass
class PriorSigmas:
    """Per-object standard deviations of the calibrated energy; every array has N rows.

    keypoint: pixels of the image P projects into, per object [N] or per keypoint [N, 9]; dimensions:
    metres (h, w, l); yaw: radians; log_depth: of log camera-z (0.1 is about a 10 % depth error).
    ``by_confidence`` says the keypoint sigmas already follow each keypoint's confidence, so the
    energy does not shape them with the paper's softmax as well.
    """

    keypoint: np.ndarray  # [N, 9]
    dimensions: np.ndarray  # [N, 3]
    yaw: np.ndarray  # [N]
    log_depth: np.ndarray  # [N]
    by_confidence: bool = False
    ground: Optional[np.ndarray] = None  # [N] bool: the ground term applies (None: to every object)

    @classmethod
    def uniform(cls, n: int, keypoint: float, dimensions: Sequence[float], yaw: float,
                log_depth: float) -> "PriorSigmas":
        """The same sigmas for N objects."""
        return cls(np.full(n, float(keypoint)), np.tile(np.asarray(dimensions, dtype=np.float64), (n, 1)),
                   np.full(n, float(yaw)), np.full(n, float(log_depth)))

    @classmethod
    def defaults(cls, n: int, config: SolverConfig) -> "PriorSigmas":
        """The uncalibrated sigmas of SolverConfig for N objects."""
        return cls.uniform(n, config.default_keypoint_sigma, config.default_dimension_sigma,
                           config.default_yaw_sigma, config.default_log_depth_sigma)

    def __post_init__(self) -> None:
        kp = np.asarray(self.keypoint, dtype=np.float64)
        n = kp.shape[0] if kp.ndim else 1
        self.keypoint = np.broadcast_to(kp.reshape(n, -1 if kp.size else 1), (n, 9)).copy()
        self.dimensions = np.asarray(self.dimensions, dtype=np.float64).reshape(n, 3)
        self.yaw = np.asarray(self.yaw, dtype=np.float64).reshape(n)
        self.log_depth = np.asarray(self.log_depth, dtype=np.float64).reshape(n)
        if self.ground is not None:
            self.ground = np.asarray(self.ground, dtype=bool).reshape(n)


def prior_sigmas(config: SolverConfig, class_index: np.ndarray, pixels_per_input_pixel: float = 1.0,
                 confidence: Optional[np.ndarray] = None) -> PriorSigmas:
    """The calibrated sigmas of objects of classes ``class_index`` [N] (SolverConfig's per-class
    values, or its defaults where a value is missing); the keypoint sigma, stored in network-input
    pixels, is converted to the caller's pixels (``pixels_per_input_pixel`` = 1 / resize scale). With
    ``confidence`` [N, 9] and a calibrated ``keypoint_sigma_by_confidence``, keypoints 0-7 take the
    sigma of their confidence bin."""
    cls = np.asarray(class_index, dtype=np.int64).reshape(-1)

    def per_class(values, default, width=1):
        table = np.asarray(values, dtype=np.float64).reshape(-1, width) if len(values) else np.zeros((0, width))
        out = np.tile(np.asarray(default, dtype=np.float64).reshape(1, width), (len(cls), 1))
        ok = cls < len(table)
        out[ok] = table[cls[ok]]
        return out if width > 1 else out[:, 0]

    keypoint = np.repeat(per_class(config.keypoint_sigma, config.default_keypoint_sigma)[:, None], 9, 1)
    by_confidence = bool(config.keypoint_sigma_by_confidence) and confidence is not None
    if by_confidence:
        table = np.asarray(config.keypoint_sigma_by_confidence, dtype=np.float64)
        conf = np.nan_to_num(np.asarray(confidence, dtype=np.float64).reshape(len(cls), 9)[:, :8], nan=0.0)
        keypoint[:, :8] = table[np.clip((conf * len(table)).astype(np.int64), 0, len(table) - 1)]
    return PriorSigmas(
        keypoint * pixels_per_input_pixel,
        per_class(config.dimension_sigma, config.default_dimension_sigma, 3),
        per_class(config.yaw_sigma, config.default_yaw_sigma),
        per_class(config.log_depth_sigma, config.default_log_depth_sigma),
        by_confidence=by_confidence,
        ground=~np.isin(cls, config.ground_skip_classes) if config.ground_skip_classes else None,
    )


@dataclass
class EnergyWeights:
    """The weights of each term of E_i (see the module docstring); N rows each."""

    keypoint: np.ndarray  # [N, 9], 0 for unusable keypoints
    dimensions: np.ndarray  # [N, 3]
    yaw: np.ndarray  # [N]
    depth: np.ndarray  # [N], 0 = no depth term
    log_depth_prior: np.ndarray  # [N] (0 where there is no depth prior)
    ground: np.ndarray  # [N], 0 = no ground term
    ground_height: np.ndarray  # [N] y of the ground plane (bottom-face centre's prior)

    def row(self, i: int) -> "EnergyWeights":
        return self.select(slice(i, i + 1))

    def select(self, idx) -> "EnergyWeights":
        return EnergyWeights(self.keypoint[idx], self.dimensions[idx], self.yaw[idx], self.depth[idx],
                             self.log_depth_prior[idx], self.ground[idx], self.ground_height[idx])


def energy_weights(
    softmax: np.ndarray, config: SolverConfig, depth_prior: Optional[np.ndarray] = None,
    sigmas: Optional[PriorSigmas] = None,
) -> EnergyWeights:
    """The weights of E_i from the keypoints' softmax weights [N, 9] (``keypoint_weights``)."""
    n = softmax.shape[0]
    log_z = np.zeros(n)
    has_depth = np.zeros(n, dtype=bool)
    if depth_prior is not None:
        z = np.asarray(depth_prior, dtype=np.float64).reshape(n)
        has_depth = np.isfinite(z) & (z > _MIN_DEPTH)
        log_z = np.log(np.where(has_depth, z, 1.0))
    no_ground = (np.zeros(n), np.zeros(n))
    if config.energy == "paper":
        return EnergyWeights(softmax, np.full((n, 3), config.dimension_weight), np.full(n, config.rotation_weight),
                             np.zeros(n), log_z, *no_ground)
    if config.energy != "calibrated":
        raise ValueError(f"SolverConfig.energy must be 'calibrated' or 'paper', got {config.energy!r}")
    sig = sigmas if sigmas is not None else PriorSigmas.defaults(n, config)
    if sig.by_confidence:  # the sigmas already follow the confidences: no softmax on top
        shape = (softmax > 0).astype(np.float64)
    else:
        shape = softmax * (softmax > 0).sum(1, keepdims=True)
    kp_w = shape / np.maximum(sig.keypoint, 1e-6) ** 2
    wz = np.where(has_depth, 1.0 / np.maximum(sig.log_depth, 1e-6) ** 2, 0.0) if config.depth_term else np.zeros(n)
    ground = no_ground
    if config.ground_term and config.ground_sigma > 0:
        on = np.ones(n) if sig.ground is None else sig.ground.astype(np.float64)
        ground = (on / config.ground_sigma ** 2, np.full(n, config.ground_height))
    return EnergyWeights(kp_w, 1.0 / np.maximum(sig.dimensions, 1e-6) ** 2, 1.0 / np.maximum(sig.yaw, 1e-6) ** 2,
                         wz, log_z, *ground)


@dataclass
class SolveResult:
    """Per-object solution; every array has N rows. dimensions are (h, w, l)."""

    location: np.ndarray  # [N, 3] bottom-face centre
    dimensions: np.ndarray  # [N, 3]
    rotation_y: np.ndarray  # [N]
    cost: np.ndarray  # [N] final energy E_i
    iterations: np.ndarray  # [N] LM iterations used
    converged: np.ndarray  # [N] bool
    weights: np.ndarray  # [N, 9] softmax keypoint weights (the paper's Sigma; 0 = unusable)
    # [N, 4, 4] covariance of the box *centre's* (x, y, z) and yaw (rtm3d_core.solver.uncertainty); None with
    # the paper's energy, NaN rows for objects that kept their initial box.
    covariance: Optional[np.ndarray] = None
    reprojection_rms: Optional[np.ndarray] = None  # [N] pixels over the used keypoints, NaN if none
    # The image's ground plane the ground term used when it was estimated from these objects
    # (rtm3d_core.solver.ground, set by decode.solve_decoded); None for the fixed plane or no ground term.
    ground: Optional[GroundEstimate] = None

    def __len__(self) -> int:
        return len(self.rotation_y)


def keypoint_weights(
    keypoints: np.ndarray, confidences: np.ndarray, image_size: Optional[Tuple[float, float]] = None
) -> np.ndarray:
    """Softmax of the confidences over each object's usable keypoints; 0 for unusable ones.

    Unusable: confidence <= 0 or not finite, a coordinate not finite, or (with image_size = (w, h))
    outside the image - the paper sends only in-image keypoints to the solver.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    conf = np.asarray(confidences, dtype=np.float64)
    usable = np.isfinite(conf) & (conf > 0) & np.isfinite(kp).all(-1)
    if image_size is not None:
        w, h = image_size
        with np.errstate(invalid="ignore"):
            usable &= (kp[..., 0] >= 0) & (kp[..., 0] <= w - 1) & (kp[..., 1] >= 0) & (kp[..., 1] <= h - 1)
    c = np.where(usable, conf, -np.inf)
    cmax = np.max(np.where(usable, conf, 0.0), axis=-1, keepdims=True)
    e = np.where(usable, np.exp(c - cmax), 0.0)
    total = e.sum(-1, keepdims=True)
    return np.divide(e, total, out=np.zeros_like(e), where=total > 0)


def _initial_parameters(
    kp: np.ndarray,
    weights: np.ndarray,
    P: np.ndarray,
    dims_prior: np.ndarray,
    yaw_prior: np.ndarray,
    depth_prior: Optional[np.ndarray],
) -> np.ndarray:
    """Start from the network's priors: D, ry and T back-projected from keypoint 8 at the prior depth.

    keypoint 8 (the projected 3D centre) is used when usable, else the weighted mean of the usable
    keypoints. Without a depth prior the depth comes from the keypoints' pixel height and the
    prior height: z = f_y h / (v_bottom - v_top), averaged over usable vertical edges.
    """
    n = kp.shape[0]
    usable = weights > 0
    kp0 = np.where(usable[..., None], kp, 0.0)
    mean_kp = kp0.sum(1) / np.maximum(usable.sum(1, keepdims=True), 1)
    anchor = np.where(usable[:, 8:9], kp0[:, 8], mean_kp)
    if depth_prior is not None:
        depth = np.asarray(depth_prior, dtype=np.float64).reshape(n)
    else:
        edge_ok = usable[:, :4] & usable[:, 4:8]
        pix_h = kp0[:, :4, 1] - kp0[:, 4:8, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            z_edges = P[1, 1] * dims_prior[:, 0:1] / pix_h
        ok = edge_ok & np.isfinite(z_edges) & (z_edges > _MIN_DEPTH)
        depth = np.where(ok.any(1), np.where(ok, z_edges, 0.0).sum(1) / np.maximum(ok.sum(1), 1),
                         _FALLBACK_DEPTH)
    depth = np.where(np.isfinite(depth) & (depth > _MIN_DEPTH), depth, _FALLBACK_DEPTH)
    # The anchor is the 3D centre; the box location is its bottom-face centre, h/2 lower (y down).
    center = backproject(P, anchor, depth)
    params = np.empty((n, NUM_PARAMS))
    params[:, 0] = yaw_prior
    params[:, 1:4] = center
    params[:, 2] += dims_prior[:, 0] / 2.0
    params[:, 4:7] = dims_prior
    return params


def _sanitise_priors(n: int, dims_prior, yaw_prior, depth_prior):
    dims = np.asarray(dims_prior, dtype=np.float64).reshape(n, 3).copy()
    bad = ~(np.isfinite(dims) & (dims > _MIN_DIMENSION))
    dims[bad] = np.broadcast_to(_FALLBACK_DIMENSIONS, (n, 3))[bad]
    yaw = np.asarray(yaw_prior, dtype=np.float64).reshape(n).copy()
    yaw_ok = np.isfinite(yaw)
    yaw[~yaw_ok] = 0.0
    depth = None
    if depth_prior is not None:
        depth = np.asarray(depth_prior, dtype=np.float64).reshape(n)
    return dims, wrap_angle(yaw), depth, yaw_ok


def _use_kernel(kernel: Optional[bool]) -> bool:
    """Whether the solver's functions run compiled (solver_kernel.compiled()) rather than as their
    reference, the same functions uncompiled: compiled unless asked not to (``kernel=False``, or with
    ``kernel=None`` the environment variable RTM3D_SOLVER=numpy, named when the reference was a numpy
    loop) or numba is missing (then ``kernel=True`` raises ImportError). ``energy`` and
    ``residuals_single`` use ``kernel=None``."""
    if kernel is False or (kernel is None and os.environ.get("RTM3D_SOLVER", "").lower() == "numpy"):
        return False
    try:
        import numba  # noqa: F401 -- imported only to see whether numba is installed
    except ImportError:
        if kernel:
            raise
        return False
    return True


def _kernel_functions(kernel: Optional[bool]) -> SimpleNamespace:
    """solver_kernel's functions, compiled or (the reference) as plain Python: see _use_kernel."""
    return solver_kernel.compiled() if _use_kernel(kernel) else solver_kernel.reference


def warm_up_solver() -> None:
    """Compile or load the compiled kernel now (a no-op on the reference path)."""
    if _use_kernel(None):
        solver_kernel.warm_up()


def _problem(kp: np.ndarray, sqrt_w: np.ndarray, P: np.ndarray, dims_prior, yaw_prior,
             weights: EnergyWeights) -> solver_kernel.Problem:
    """The kernel's view of the energies of N objects: keypoints kp [N, 9, 2] (0 where unusable), the
    square roots of their weights sqrt_w [N, 9], the projection P, the priors and the terms' weights."""
    n = sqrt_w.shape[0]

    def f64(a, *shape):
        return np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(shape))

    return solver_kernel.Problem(
        kp=f64(kp, n, 9, 2), sqrt_w=f64(sqrt_w, n, 9), P=f64(P, 3, 4), unit=f64(KEYPOINT_UNIT, 9, 3),
        dims=f64(dims_prior, n, 3), yaw=f64(yaw_prior, n), wd=f64(weights.dimensions, n, 3), wr=f64(weights.yaw, n),
        wz=f64(weights.depth, n), log_z=f64(weights.log_depth_prior, n), wg=f64(weights.ground, n),
        yg=f64(weights.ground_height, n))


@dataclass
class _Inputs:
    """What ``solve`` works on, from its arguments."""

    problem: solver_kernel.Problem
    weights: np.ndarray  # [N, 9] softmax keypoint weights (0 = unusable)
    dims: np.ndarray  # [N, 3] dimension priors, sanitised
    yaw: np.ndarray  # [N] yaw priors, sanitised (0 where not finite)
    depth: Optional[np.ndarray]  # [N] depth priors or None
    yaw_ok: np.ndarray  # [N] the yaw prior was finite


def _inputs(keypoints, confidences, P, dims_prior, yaw_prior, depth_prior, image_size, cfg: SolverConfig,
            sigmas: Optional[PriorSigmas]) -> _Inputs:
    """``solve``'s arguments checked, sanitised and turned into the kernel's Problem."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4) or not np.isfinite(P).all():
        raise ValueError(f"P must be a finite 3x4 projection matrix, got shape {P.shape}")
    kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 9, 2)
    n = kp.shape[0]
    conf = np.asarray(confidences, dtype=np.float64).reshape(n, 9)
    dims, yaw, depth, yaw_ok = _sanitise_priors(n, dims_prior, yaw_prior, depth_prior)
    weights = keypoint_weights(kp, conf, image_size)
    kp_clean = np.where(weights[..., None] > 0, kp, 0.0)
    ew = energy_weights(weights, cfg, depth, sigmas)
    return _Inputs(_problem(kp_clean, np.sqrt(ew.keypoint), P, dims, yaw, ew), weights, dims, yaw, depth, yaw_ok)


def _fall_back(params: np.ndarray, initial: np.ndarray, solvable: np.ndarray, dims_prior: np.ndarray,
               yaw_prior: np.ndarray) -> np.ndarray:
    """Wraps the solution's yaws and gives the objects that were not solvable or whose solution is not
    finite their initial box; returns which objects those are ("bad", [N])."""
    params[:, 0] = wrap_angle(params[:, 0])
    bad = ~solvable | ~np.isfinite(params).all(1)
    params[bad] = initial[bad]
    # The initial box of a degenerate object may itself be unusable (behind the camera, NaN anchor):
    # fall back to a box straight ahead at the fallback depth so nothing non-finite leaves here.
    nonfinite = ~np.isfinite(params).all(1)
    if nonfinite.any():
        params[nonfinite, 0] = yaw_prior[nonfinite]
        params[nonfinite, 1:4] = [0.0, 0.0, _FALLBACK_DEPTH]
        params[nonfinite, 2] += dims_prior[nonfinite, 0] / 2.0
        params[nonfinite, 4:7] = dims_prior[nonfinite]
    return bad


def solve(
    keypoints: np.ndarray,
    confidences: np.ndarray,
    P: np.ndarray,
    dims_prior: np.ndarray,
    yaw_prior: np.ndarray,
    depth_prior: Optional[np.ndarray] = None,
    image_size: Optional[Tuple[float, float]] = None,
    config: Optional[SolverConfig] = None,
    sigmas: Optional[PriorSigmas] = None,
    kernel: Optional[bool] = None,
    covariance: bool = True,
) -> SolveResult:
    """Fit rotation_y, location and dimensions of N objects to their 9 keypoints at once.

    keypoints [N, 9, 2] in pixels, confidences [N, 9], P the full 3x4 projection, dims_prior [N, 3]
    (h, w, l), yaw_prior [N] (rotation_y), depth_prior [N] or None (camera z of the 3D centre),
    image_size (w, h) or None, sigmas the calibrated energy's standard deviations (None: the
    uncalibrated ``PriorSigmas.defaults``; ignored by the paper's energy). Never raises on degenerate
    objects and never returns a non-finite box: an object with fewer than 3 usable keypoints,
    non-finite input or a start behind the camera keeps its prior-based initial box with
    ``converged = False``. ``covariance`` False: no covariance (``SolveResult.covariance`` None), for
    callers that only want the boxes (the ground-free solve of the per-image ground estimate).
    ``kernel``: the compiled kernel (True), its uncompiled reference (False) or see ``_use_kernel`` (None).
    """
    cfg = config or SolverConfig()
    x = _inputs(keypoints, confidences, P, dims_prior, yaw_prior, depth_prior, image_size, cfg, sigmas)
    k, e = _kernel_functions(kernel), x.problem
    params = _initial_parameters(e.kp, x.weights, e.P, x.dims, x.yaw, x.depth)
    initial = params.copy()
    cost, invalid = k.start(e, params)
    solvable = (x.weights > 0).sum(1) >= MIN_USABLE_KEYPOINTS
    solvable &= ~invalid & np.isfinite(cost) & np.isfinite(params).all(1) & x.yaw_ok
    lam = np.full(len(params), cfg.initial_damping)
    iterations, converged = k.iterate(e, params, solvable, lam, cost, cfg.max_iterations, cfg.tolerance)
    bad = _fall_back(params, initial, solvable, x.dims, x.yaw)
    converged[bad] = False
    # Fit quality at the final parameters, once (not per iteration): see rtm3d_core.solver.uncertainty. No
    # covariance with the paper's energy: its weights are not inverse variances.
    with_covariance = cfg.energy == "calibrated" and covariance
    rms, cov = k.wrap_up(e, params, with_covariance, MAX_VARIANCE_INFLATION, CENTER_POSE_FROM_PARAMS)
    rms[bad] = np.nan
    cov[bad] = np.nan
    return SolveResult(
        location=params[:, 1:4].copy(),
        dimensions=params[:, 4:7].copy(),
        rotation_y=params[:, 0].copy(),
        cost=np.where(np.isfinite(cost) & ~bad, cost, np.inf),
        iterations=iterations,
        converged=converged,
        weights=x.weights,
        covariance=cov if with_covariance else None,
        reprojection_rms=rms,
    )


def _weighted_problem(keypoints, weights: EnergyWeights, P, dims_prior, yaw_prior) -> solver_kernel.Problem:
    kw = weights.keypoint
    kp = np.where(kw[..., None] > 0, np.asarray(keypoints, dtype=np.float64).reshape(-1, 9, 2), 0.0)
    return _problem(kp, np.sqrt(kw), P, dims_prior, yaw_prior, weights)


def energy(
    params: np.ndarray,
    keypoints: np.ndarray,
    weights: EnergyWeights,
    P: np.ndarray,
    dims_prior: np.ndarray,
    yaw_prior: np.ndarray,
) -> np.ndarray:
    """E_i for parameter rows (ry, Tx, Ty, Tz, h, w, l), inf where a weighted keypoint is behind the
    camera: for tests and for comparing solvers."""
    params = np.ascontiguousarray(np.asarray(params, dtype=np.float64).reshape(-1, NUM_PARAMS))
    problem = _weighted_problem(keypoints, weights, P, dims_prior, yaw_prior)
    cost, invalid = _kernel_functions(None).start(problem, params)
    return np.where(invalid, np.inf, cost)


def residuals_single(
    theta: np.ndarray, keypoints: np.ndarray, weights: EnergyWeights, P: np.ndarray,
    dims_prior: np.ndarray, yaw_prior: float,
) -> np.ndarray:
    """All 24 residuals of one object (``weights`` = EnergyWeights.row(i)): 18 keypoint, 3 dimension,
    yaw, log-depth and ground residuals, each times the square root of its weight, |r|^2 = E: a
    reference for scipy.optimize.least_squares."""
    problem = _weighted_problem(keypoints, weights, P, dims_prior, yaw_prior)
    r = np.empty(solver_kernel.NUM_RESIDUALS + solver_kernel.NUM_PRIOR_TERMS)
    _kernel_functions(None).whitened_residuals(np.ascontiguousarray(theta, dtype=np.float64), problem, 0, r)
    return r


def initial_parameters(
    keypoints: np.ndarray, confidences: np.ndarray, P: np.ndarray, dims_prior: np.ndarray,
    yaw_prior: np.ndarray, depth_prior: Optional[np.ndarray] = None,
    image_size: Optional[Tuple[float, float]] = None, config: Optional[SolverConfig] = None,
    sigmas: Optional[PriorSigmas] = None,
) -> Tuple[np.ndarray, EnergyWeights]:
    """(initial parameter rows [N, 7], the energy's weights) exactly as ``solve`` starts."""
    kp = np.asarray(keypoints, dtype=np.float64).reshape(-1, 9, 2)
    n = kp.shape[0]
    dims_p, yaw_p, depth_p, _ = _sanitise_priors(n, dims_prior, yaw_prior, depth_prior)
    w = keypoint_weights(kp, confidences, image_size)
    params = _initial_parameters(np.where(w[..., None] > 0, kp, 0.0), w, np.asarray(P, float), dims_p, yaw_p, depth_p)
    return params, energy_weights(w, config or SolverConfig(), depth_p, sigmas)
