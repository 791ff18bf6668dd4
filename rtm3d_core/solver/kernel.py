"""The solver's energy and its Levenberg-Marquardt iterations, defined once, one object at a time.

Everything about E_i (see rtm3d_core.solver.solve's module docstring) is here and nowhere else: the keypoint
residuals and their Jacobian (``_residuals``), the prior terms (``_prior_term``: dimensions, yaw, log
depth, ground height; their cost, gradient and Gauss-Newton Hessian follow from it), the LM iterations
with their damping, acceptance and stopping rules (``iterate``), the energy of the initial boxes
(``start``) and the fit quality at the solution (``wrap_up``). ``rtm3d_core.solver.solve.solve`` does the
set-up (priors, weights, initial boxes, which objects are solvable) and the fallback boxes in numpy for
all objects at once, and hands the kernel a :class:`Problem`.

The functions below are plain Python and run as they are: that is the reference path, which needs no
numba (``solve(kernel=False)``, or with ``kernel=None`` the environment variable ``RTM3D_SOLVER=numpy``;
see ``solver._use_kernel``). It loops over objects, keypoints and parameters in the interpreter, so it is
slow: about 0.5 ms per object and iteration. :func:`compiled` returns the very same functions compiled
with numba: the default path, a few microseconds per object and iteration. ``test_solver.py`` checks that
both give the same boxes, iteration counts, covariances and fit quality.

Compiled on first use, or by :func:`warm_up` (about 30 s on the 2-core development machine, then cached
on disk next to this file when that is writable, else in numba's user cache, and loaded in about 2 s).
"""
from __future__ import annotations

import functools
import math
import types
from typing import NamedTuple

import numpy as np

from rtm3d_core.core.geometry import KEYPOINT_UNIT

MIN_DEPTH = 0.1  # homogeneous depth below which a keypoint counts as behind the camera; floor of T_z's log
MIN_DIMENSION = 0.05  # metres; boxes may not collapse
NUM_PARAMS = 7  # ry, Tx, Ty, Tz, h, w, l
NUM_RESIDUALS = 18  # u and v of the 9 keypoints
NUM_PRIOR_TERMS = 6  # h, w, l, yaw, log depth, ground height


class Problem(NamedTuple):
    """The energies E_i of N objects, as the kernel reads them (rtm3d_core.solver.solve builds it): C-ordered
    float64 arrays, N rows each except ``P`` and ``unit``."""

    kp: np.ndarray  # [N, 9, 2] keypoints in pixels, 0 where unusable
    sqrt_w: np.ndarray  # [N, 9] square roots of the keypoints' weights, 0 = unusable
    P: np.ndarray  # [3, 4] projection
    unit: np.ndarray  # [9, 3] keypoints of the unit box (geometry.KEYPOINT_UNIT): x (l), y (h), z (w)
    dims: np.ndarray  # [N, 3] dimension priors (h, w, l)
    yaw: np.ndarray  # [N] yaw priors
    wd: np.ndarray  # [N, 3] weights of the dimension priors
    wr: np.ndarray  # [N] weight of the yaw prior
    wz: np.ndarray  # [N] weight of the log-depth prior, 0 = no depth term
    log_z: np.ndarray  # [N] log of the depth prior
    wg: np.ndarray  # [N] weight of the ground term, 0 = no ground term
    yg: np.ndarray  # [N] y of the ground plane


_KERNEL = {}  # name: numba's ``inline`` option, of each function compiled() compiles


def _kernel(function, inline="never"):
    """Marks a function of the energy or the iterations: compiled() compiles it."""
    _KERNEL[function.__name__] = inline
    return function


def _kernel_inlined(function):
    """As _kernel, and numba inlines the function into its callers before compiling them: left to
    LLVM, these calls cost up to 10 % of ``iterate``'s and ``wrap_up``'s time (measured on 100 objects)."""
    return _kernel(function, inline="always")


@_kernel
def _residuals(p, e, i, r, J, with_jacobian):
    """Keypoint residuals r[18] = sqrt(w) (pi(P, X_k) - kp_k) of object i at parameters p[7] and, with
    ``with_jacobian``, their Jacobian J[18, 7]; returns True when a weighted keypoint is behind the camera
    (its residual is then computed as if at depth 1, and the point is not accepted as a step)."""
    ry, tx, ty, tz, h, w, length = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    c, s = math.cos(ry), math.sin(ry)
    kp, sw, P, U = e.kp[i], e.sqrt_w[i], e.P, e.unit
    invalid = False
    for k in range(9):
        ox = U[k, 0] * length
        oz = U[k, 2] * w
        X0 = c * ox + s * oz + tx
        X1 = U[k, 1] * h + ty
        X2 = c * oz - s * ox + tz
        q0 = P[0, 0] * X0 + P[0, 1] * X1 + P[0, 2] * X2 + P[0, 3]
        q1 = P[1, 0] * X0 + P[1, 1] * X1 + P[1, 2] * X2 + P[1, 3]
        z = P[2, 0] * X0 + P[2, 1] * X1 + P[2, 2] * X2 + P[2, 3]
        behind = not (z > MIN_DEPTH)
        zs = 1.0 if behind else z
        if behind and sw[k] > 0:
            invalid = True
        u, v = q0 / zs, q1 / zs
        r[2 * k] = (u - kp[k, 0]) * sw[k]
        r[2 * k + 1] = (v - kp[k, 1]) * sw[k]
        if with_jacobian:
            # d(pixel)/dX = (P_row(u or v) - pixel * P_row(depth)) / depth, with sqrt(w) folded in; the
            # chain rule through X(ry, T, D) then needs only its x/y/z components.
            f = sw[k] / zs
            for a in range(2):
                pix = u if a == 0 else v
                gx = (P[a, 0] - pix * P[2, 0]) * f
                gy = (P[a, 1] - pix * P[2, 1]) * f
                gz = (P[a, 2] - pix * P[2, 2]) * f
                row = 2 * k + a
                J[row, 0] = gx * (c * oz - s * ox) - gz * (c * ox + s * oz)
                J[row, 1] = gx
                J[row, 2] = gy
                J[row, 3] = gz
                J[row, 4] = gy * U[k, 1]
                J[row, 5] = (gx * s + gz * c) * U[k, 2]
                J[row, 6] = (gx * c - gz * s) * U[k, 0]
    return invalid


@_kernel
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@_kernel
def _prior_term(p, e, i, t):
    """Prior term t (< NUM_PRIOR_TERMS) of object i at parameters p, as (k, w, d, s): the term adds
    w d^2 to the energy, and its residual d depends on p[k] alone, with dd / dp[k] = 1 / s."""
    if t < 3:  # the dimensions h, w, l
        return 4 + t, e.wd[i, t], p[4 + t] - e.dims[i, t], 1.0
    if t == 3:  # yaw: the wrapped difference, the se(3) log of R^-1 R(prior) restricted to yaw
        return 0, e.wr[i], _wrap(p[0] - e.yaw[i]), 1.0
    if t == 4:  # log depth
        tz = max(p[3], MIN_DEPTH)
        return 3, e.wz[i], math.log(tz) - e.log_z[i], tz
    return 2, e.wg[i], p[2] - e.yg[i], 1.0  # the bottom-face centre's y against the ground plane's


@_kernel
def _prior_cost(p, e, i):
    cost = 0.0
    for t in range(NUM_PRIOR_TERMS):
        _, w, d, _ = _prior_term(p, e, i, t)
        cost += w * d * d
    return cost


@_kernel
def _prior_gradient_hessian(p, e, i, g, H):
    """Adds the prior terms' gradient and Gauss-Newton Hessian (halved, as J^T r and J^T J) to g[7] and
    H[7, 7]."""
    for t in range(NUM_PRIOR_TERMS):
        k, w, d, s = _prior_term(p, e, i, t)
        g[k] += w * d / s
        H[k, k] += w / (s * s)


@_kernel_inlined
def _cost(p, e, i, r, J, with_jacobian):
    """(E_i at p, whether a weighted keypoint is behind the camera); fills r (and J) as _residuals."""
    invalid = _residuals(p, e, i, r, J, with_jacobian)
    cost = 0.0
    for k in range(NUM_RESIDUALS):
        cost += r[k] * r[k]
    return cost + _prior_cost(p, e, i), invalid


@_kernel
def whitened_residuals(p, e, i, out):
    """The 18 keypoint and 6 prior residuals of object i at p into out[24], each times the square root
    of its weight, so that |out|^2 = E_i; returns whether a weighted keypoint is behind the camera."""
    J = np.empty((NUM_RESIDUALS, NUM_PARAMS))
    invalid = _residuals(p, e, i, out[:NUM_RESIDUALS], J, False)
    for t in range(NUM_PRIOR_TERMS):
        _, w, d, _ = _prior_term(p, e, i, t)
        out[NUM_RESIDUALS + t] = math.sqrt(w) * d
    return invalid


@_kernel
def start(e, params):
    """(E [N], invalid [N]) of the parameter rows params [N, 7]; invalid: a weighted keypoint is behind
    the camera."""
    n = params.shape[0]
    cost = np.empty(n)
    invalid = np.zeros(n, np.bool_)
    r = np.empty(NUM_RESIDUALS)
    J = np.empty((NUM_RESIDUALS, NUM_PARAMS))
    for i in range(n):
        cost[i], invalid[i] = _cost(params[i], e, i, r, J, False)
    return cost, invalid


class _Work(NamedTuple):
    """One object's state (r, J at p) and the trial point's, reused from object to object."""

    r: np.ndarray
    J: np.ndarray
    trial: np.ndarray
    r_trial: np.ndarray
    J_trial: np.ndarray


@_kernel
def iterate(e, params, active, lam, cost, max_iterations, tolerance):
    """Run the LM iterations of every ``active`` object in place on ``params`` [N, 7], ``lam`` [N] (the
    damping) and ``cost`` [N] (E at params, as ``start`` gives it); returns (iterations [N], converged
    [N])."""
    n = params.shape[0]
    iterations = np.zeros(n, np.int64)
    converged = np.zeros(n, np.bool_)
    work = _Work(np.empty(NUM_RESIDUALS), np.empty((NUM_RESIDUALS, NUM_PARAMS)), np.empty(NUM_PARAMS),
                 np.empty(NUM_RESIDUALS), np.empty((NUM_RESIDUALS, NUM_PARAMS)))
    for i in range(n):
        if active[i]:
            iterations[i], converged[i] = _fit(e, i, params[i], lam, cost, max_iterations, tolerance, work)
    return iterations, converged


@_kernel_inlined
def _fit(e, i, p, lam, cost, max_iterations, tolerance, work):
    """The LM iterations of object i from p: p, lam[i] (the damping) and cost[i] follow the accepted
    steps (work: the residuals and Jacobian at p and at the trial point); returns (iterations, converged)."""
    r, J, trial, r_t, J_t = work
    _residuals(p, e, i, r, J, True)
    iterations = 0
    for _ in range(max_iterations):
        # Gauss-Newton's normal equations with Marquardt's damping: each parameter's relative to its own
        # curvature (metres vs radians).
        H = J.T @ J
        g = J.T @ r
        _prior_gradient_hessian(p, e, i, g, H)
        A = H.copy()
        for d in range(NUM_PARAMS):
            A[d, d] += lam[i] * max(H[d, d], 1e-9)
        if not (np.isfinite(A).all() and np.isfinite(g).all()):
            return iterations, False  # not from a finite start; compiled, np.linalg.solve would raise
        step = -np.linalg.solve(A, g)
        # Gauss-Newton's predicted decrease: when even that is negligible we are at the minimum.
        predicted = 0.0
        for d in range(NUM_PARAMS):
            predicted -= step[d] * g[d]
        at_minimum = predicted <= tolerance * (1.0 + cost[i])
        _trial_point(p, step, trial)
        cost_t, invalid_t = _cost(trial, e, i, r_t, J_t, True)
        cost_a = cost[i]
        accept = (not invalid_t) and cost_t <= cost_a  # NaN compares False
        iterations += 1
        small_step = _small_step(p, step)
        if accept:
            p[:] = trial
            r[:] = r_t
            J[:, :] = J_t
            cost[i] = cost_t
            lam[i] = max(lam[i] * 0.1, 1e-12)
        else:
            lam[i] = lam[i] * 10.0
        small_decrease = accept and (cost_a - cost_t <= tolerance * (1.0 + cost_t))
        if small_decrease or small_step or at_minimum:
            return iterations, True
        if lam[i] > 1e10:
            return iterations, False
    # At the iteration cap: converged when the gradient is negligible.
    return iterations, _gradient_negligible(p, e, i, r, J, cost[i])


@_kernel
def _trial_point(p, step, trial):
    """trial = p + step, the dimensions no smaller than MIN_DIMENSION."""
    for d in range(NUM_PARAMS):
        trial[d] = p[d] + step[d]
    for d in range(4, 7):
        trial[d] = max(trial[d], MIN_DIMENSION)


@_kernel
def _small_step(p, step):
    pmax = 0.0
    smax = 0.0
    for d in range(NUM_PARAMS):
        pmax = max(pmax, abs(p[d]))
        smax = max(smax, abs(step[d]))
    return smax <= 1e-10 * (1.0 + pmax)


@_kernel
def _gradient_negligible(p, e, i, r, J, cost):
    g = J.T @ r
    _prior_gradient_hessian(p, e, i, g, np.zeros((NUM_PARAMS, NUM_PARAMS)))
    gmax = 0.0
    for d in range(NUM_PARAMS):
        gmax = max(gmax, abs(g[d]))
    return gmax <= 1e-6 * (1.0 + cost)


@_kernel
def wrap_up(e, params, with_covariance, max_inflation, pose_rows):
    """(reprojection RMS [N] in pixels, centre-pose covariance [N, 4, 4]) at the parameter rows params:
    rtm3d_core.solver.uncertainty's ``reprojection_rms``, ``parameter_covariance`` and ``center_pose_covariance``
    for one object at a time (``pose_rows`` is its CENTER_POSE_FROM_PARAMS, ``max_inflation`` its
    MAX_VARIANCE_INFLATION). The covariance is NaN where it is not requested, singular or nearly
    unconstrained."""
    n = params.shape[0]
    rms = np.full(n, np.nan)
    cov = np.full((n, 4, 4), np.nan)
    r = np.empty(NUM_RESIDUALS)
    J = np.empty((NUM_RESIDUALS, NUM_PARAMS))
    for i in range(n):
        _residuals(params[i], e, i, r, J, with_covariance)
        rms[i] = _reprojection_rms(e.sqrt_w[i], r)
        if with_covariance:
            _center_pose_covariance(params[i], e, i, J, max_inflation, pose_rows, cov[i])
    return rms, cov


@_kernel_inlined
def _reprojection_rms(sw, r):
    """RMS pixel distance over the used keypoints (sqrt weight sw > 0) of residuals r; NaN if none."""
    used = 0
    squared = 0.0
    for k in range(9):
        if sw[k] > 0:
            used += 1
            ex = r[2 * k] / sw[k]
            ey = r[2 * k + 1] / sw[k]
            squared += ex * ex + ey * ey
    return math.sqrt(squared / used) if used else math.nan


@_kernel_inlined
def _center_pose_covariance(p, e, i, J, max_inflation, pose_rows, out):
    """out[4, 4] = pose_rows (J^T J + H_prior)^-1 pose_rows^T at p, left as it is (NaN) where the
    information matrix is not finite, not positive on its diagonal, or a parameter's variance inflation
    (scaled to a unit diagonal) exceeds max_inflation."""
    H = J.T @ J
    _prior_gradient_hessian(p, e, i, np.zeros(NUM_PARAMS), H)
    if not np.isfinite(H).all():
        return
    for d in range(NUM_PARAMS):
        if not H[d, d] > 0:
            return
    scale = np.empty(NUM_PARAMS)
    for d in range(NUM_PARAMS):
        scale[d] = 1.0 / math.sqrt(H[d, d])
    # Scaled to a unit diagonal, with a ridge that only keeps inv from raising on an exactly singular row.
    Hn = np.empty((NUM_PARAMS, NUM_PARAMS))
    for a in range(NUM_PARAMS):
        for b in range(NUM_PARAMS):
            Hn[a, b] = H[a, b] * scale[a] * scale[b] + (1e-12 if a == b else 0.0)
    inv = np.linalg.inv(Hn)
    for d in range(NUM_PARAMS):
        if not inv[d, d] <= max_inflation:  # NaN compares False
            return
    for a in range(NUM_PARAMS):
        for b in range(NUM_PARAMS):
            inv[a, b] *= scale[a] * scale[b]
    out[:, :] = pose_rows @ inv @ pose_rows.T


# The reference: the functions above as they are.
reference = types.SimpleNamespace(**{name: globals()[name] for name in _KERNEL})


@functools.cache
def compiled() -> types.SimpleNamespace:
    """The functions above compiled with numba (imported here: the reference path does without): each
    function's own code, compiled with the compiled versions of the others as its globals, so that they
    call one another compiled."""
    from numba import njit

    scope = dict(globals())
    for name, inline in _KERNEL.items():
        f = scope[name]
        scope[name] = njit(cache=True, nogil=True, inline=inline)(
            types.FunctionType(f.__code__, scope, name, f.__defaults__, f.__closure__))
    return types.SimpleNamespace(**{name: scope[name] for name in _KERNEL})


def warm_up() -> None:
    """Compile (or load from the cache) now, not on the first frame, with the argument types
    rtm3d_core.solver.solve.solve passes."""
    from rtm3d_core.solver.uncertainty import CENTER_POSE_FROM_PARAMS, MAX_VARIANCE_INFLATION

    k = compiled()
    n = 1
    e = Problem(kp=np.zeros((n, 9, 2)), sqrt_w=np.ones((n, 9)), P=np.eye(3, 4),
                unit=np.ascontiguousarray(KEYPOINT_UNIT, dtype=np.float64), dims=np.array([[1.5, 1.6, 3.9]]),
                yaw=np.zeros(n), wd=np.ones((n, 3)), wr=np.ones(n), wz=np.ones(n), log_z=np.zeros(n), wg=np.zeros(n),
                yg=np.zeros(n))
    params = np.array([[0.0, 0.0, 1.6, 20.0, 1.5, 1.6, 3.9]])
    cost, _ = k.start(e, params)
    k.iterate(e, params, np.ones(n, np.bool_), np.ones(n), cost, 1, 1e-6)
    k.wrap_up(e, params, True, MAX_VARIANCE_INFLATION, CENTER_POSE_FROM_PARAMS)
