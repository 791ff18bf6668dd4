"""The solver's Levenberg-Marquardt iterations compiled with numba: one object at a time, no Python
between the arithmetic.

``rtm3d_core.solver.solve`` does the set-up (priors, weights, initial boxes, which objects are
solvable) and the wrap-up (fallback boxes, covariance, fit quality) in numpy for all objects at once;
the iterations in between are what cost: in numpy each one is ~60 array operations on a handful of
numbers, ~0.1-0.2 ms whatever the number of objects, and a frame iterates as long as its slowest
object. This kernel runs exactly the same iterations (same residuals, Jacobian, prior terms, damping,
acceptance and stopping rules as the numpy loop in ``solver._iterate_numpy``, which stays as the
reference and the fallback; ``test_solver.py`` checks they agree) in about 10 us per object and
iteration.

Compiled on first use (about 2 s, cached on disk next to this file when that is writable, else
numba's user cache). ``SolverConfig.backend`` / ``RTM3D_SOLVER=numpy`` selects the numpy loop.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .geometry import KEYPOINT_UNIT

_UNIT = np.ascontiguousarray(KEYPOINT_UNIT)


@njit(cache=True, fastmath=False, nogil=True)
def _residuals(p, kp, sw, P, U, min_depth, r, J, with_jacobian):
    """Keypoint residuals r[18] and Jacobian J[18, 7] of one object at parameters p[7]; returns True
    when a weighted keypoint is behind the camera (as solver._residuals_and_jacobian)."""
    ry, tx, ty, tz, h, w, length = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    c, s = math.cos(ry), math.sin(ry)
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
        behind = not (z > min_depth)
        zs = 1.0 if behind else z
        if behind and sw[k] > 0:
            invalid = True
        u, v = q0 / zs, q1 / zs
        r[2 * k] = (u - kp[k, 0]) * sw[k]
        r[2 * k + 1] = (v - kp[k, 1]) * sw[k]
        if with_jacobian:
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


@njit(cache=True, nogil=True)
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True, nogil=True)
def _prior_cost(p, dims, yaw, wd, wr, wz, log_z, wg, yg, min_depth):
    tz = max(p[3], min_depth)
    e = 0.0
    for d in range(3):
        dd = p[4 + d] - dims[d]
        e += wd[d] * dd * dd
    dr = _wrap(p[0] - yaw)
    dz = math.log(tz) - log_z
    dy = p[2] - yg
    return e + wr * dr * dr + wz * dz * dz + wg * dy * dy


@njit(cache=True, nogil=True)
def _prior_gradient_hessian(p, dims, yaw, wd, wr, wz, log_z, wg, yg, min_depth, g, H):
    """Adds the prior terms' gradient and Gauss-Newton Hessian to g[7] and H[7, 7]."""
    tz = max(p[3], min_depth)
    g[0] += wr * _wrap(p[0] - yaw)
    g[2] += wg * (p[2] - yg)
    g[3] += wz * (math.log(tz) - log_z) / tz
    for d in range(3):
        g[4 + d] += wd[d] * (p[4 + d] - dims[d])
        H[4 + d, 4 + d] += wd[d]
    H[0, 0] += wr
    H[2, 2] += wg
    H[3, 3] += wz / (tz * tz)


@njit(cache=True, nogil=True)
def iterate(params, kp, sqrt_w, P, dims, yaw, wd, wr, wz, log_z, wg, yg, active, lam, cost,
            max_iterations, tolerance, min_depth, min_dimension, U):
    """Run the LM iterations of every ``active`` object in place on ``params`` [N, 7], ``lam`` [N],
    ``cost`` [N]; returns (iterations [N], converged [N])."""
    n = params.shape[0]
    iterations = np.zeros(n, np.int64)
    converged = np.zeros(n, np.bool_)
    r = np.empty(18)
    J = np.empty((18, 7))
    r_t = np.empty(18)
    J_t = np.empty((18, 7))
    trial = np.empty(7)
    for i in range(n):
        if not active[i]:
            continue
        p = params[i].copy()
        _residuals(p, kp[i], sqrt_w[i], P, U, min_depth, r, J, True)
        still = True
        for _ in range(max_iterations):
            H = J.T @ J
            g = J.T @ r
            _prior_gradient_hessian(p, dims[i], yaw[i], wd[i], wr[i], wz[i], log_z[i], wg[i], yg[i], min_depth, g, H)
            A = H.copy()
            for d in range(7):
                A[d, d] += lam[i] * max(H[d, d], 1e-9)
            if not (np.isfinite(A).all() and np.isfinite(g).all()):
                still = False  # cannot happen from a finite start; numpy would carry NaN, numba raises
                break
            step = -np.linalg.solve(A, g)
            predicted = 0.0
            for d in range(7):
                predicted -= step[d] * g[d]
            at_minimum = predicted <= tolerance * (1.0 + cost[i])
            for d in range(7):
                trial[d] = p[d] + step[d]
            for d in range(4, 7):
                trial[d] = max(trial[d], min_dimension)
            inv_t = _residuals(trial, kp[i], sqrt_w[i], P, U, min_depth, r_t, J_t, True)
            cost_t = 0.0
            for k in range(18):
                cost_t += r_t[k] * r_t[k]
            cost_t += _prior_cost(trial, dims[i], yaw[i], wd[i], wr[i], wz[i], log_z[i], wg[i], yg[i], min_depth)
            cost_a = cost[i]
            accept = (not inv_t) and cost_t <= cost_a  # NaN compares False
            iterations[i] += 1
            pmax = 0.0
            smax = 0.0
            for d in range(7):
                pmax = max(pmax, abs(p[d]))
                smax = max(smax, abs(step[d]))
            if accept:
                p[:] = trial
                r[:] = r_t
                J[:, :] = J_t
                cost[i] = cost_t
                lam[i] = max(lam[i] * 0.1, 1e-12)
            else:
                lam[i] = lam[i] * 10.0
            small_step = smax <= 1e-10 * (1.0 + pmax)
            small_dec = accept and (cost_a - cost_t <= tolerance * (1.0 + cost_t))
            if small_dec or small_step or at_minimum:
                converged[i] = True
                still = False
                break
            if lam[i] > 1e10:
                still = False
                break
        if still:
            # At the iteration cap: converged when the gradient is negligible.
            g = J.T @ r
            H = np.zeros((7, 7))
            _prior_gradient_hessian(p, dims[i], yaw[i], wd[i], wr[i], wz[i], log_z[i], wg[i], yg[i], min_depth, g, H)
            gmax = 0.0
            for d in range(7):
                gmax = max(gmax, abs(g[d]))
            converged[i] = gmax <= 1e-6 * (1.0 + cost[i])
        params[i] = p
    return iterations, converged


def warm_up() -> None:
    """Compile (or load from the cache) now, not on the first frame."""
    n = 1
    params = np.array([[0.0, 0.0, 1.6, 20.0, 1.5, 1.6, 3.9]])
    iterate(params, np.zeros((n, 9, 2)), np.ones((n, 9)), np.eye(3, 4), np.array([[1.5, 1.6, 3.9]]), np.zeros(n),
            np.ones((n, 3)), np.ones(n), np.ones(n), np.zeros(n), np.zeros(n), np.zeros(n), np.ones(n, np.bool_),
            np.ones(n), np.zeros(n), 1, 1e-6, 0.1, 0.05, _UNIT)
    start(params, np.zeros((n, 9, 2)), np.ones((n, 9)), np.eye(3, 4), np.array([[1.5, 1.6, 3.9]]), np.zeros(n),
          np.ones((n, 3)), np.ones(n), np.ones(n), np.zeros(n), np.zeros(n), np.zeros(n), 0.1, _UNIT)
    wrap_up(params, np.zeros((n, 9, 2)), np.ones((n, 9)), np.eye(3, 4), np.ones((n, 3)), np.ones(n), np.ones(n),
            np.zeros(n), 0.1, _UNIT, 1e10, np.eye(4, 7), True)


@njit(cache=True, nogil=True)
def start(params, kp, sqrt_w, P, dims, yaw, wd, wr, wz, log_z, wg, yg, min_depth, U):
    """(cost [N], invalid [N]) of the initial boxes: as solver.solve's numpy set-up computes them from
    ``solver._residuals_and_jacobian`` and the prior terms, without the Jacobian nobody reads."""
    n = params.shape[0]
    cost = np.empty(n)
    invalid = np.zeros(n, np.bool_)
    r = np.empty(18)
    J = np.empty((18, 7))
    for i in range(n):
        invalid[i] = _residuals(params[i], kp[i], sqrt_w[i], P, U, min_depth, r, J, False)
        e = 0.0
        for k in range(18):
            e += r[k] * r[k]
        cost[i] = e + _prior_cost(params[i], dims[i], yaw[i], wd[i], wr[i], wz[i], log_z[i], wg[i], yg[i], min_depth)
    return cost, invalid


@njit(cache=True, nogil=True)
def wrap_up(params, kp, sqrt_w, P, wd, wr, wz, wg, min_depth, U, max_inflation, pose_rows, with_covariance):
    """(reprojection RMS [N] in pixels, centre-pose covariance [N, 4, 4]) at the final parameters:
    rtm3d_core.uncertainty's ``reprojection_rms``, ``parameter_covariance`` and
    ``center_pose_covariance`` (the reference, used by the numpy path; ``pose_rows`` is its
    CENTER_POSE_FROM_PARAMS) for one object at a time. The covariance is NaN where it is not
    requested, singular or nearly unconstrained."""
    n = params.shape[0]
    rms = np.full(n, np.nan)
    cov = np.full((n, 4, 4), np.nan)
    r = np.empty(18)
    J = np.empty((18, 7))
    eye = np.eye(7)
    for i in range(n):
        _residuals(params[i], kp[i], sqrt_w[i], P, U, min_depth, r, J, with_covariance)
        used = 0
        squared = 0.0
        for k in range(9):
            if sqrt_w[i, k] > 0:
                used += 1
                ex = r[2 * k] / sqrt_w[i, k]
                ey = r[2 * k + 1] / sqrt_w[i, k]
                squared += ex * ex + ey * ey
        if used:
            rms[i] = math.sqrt(squared / used)
        if not with_covariance:
            continue
        H = J.T @ J
        tz = max(params[i, 3], min_depth)
        H[0, 0] += wr[i]
        H[2, 2] += wg[i]
        H[3, 3] += wz[i] / (tz * tz)
        for d in range(3):
            H[4 + d, 4 + d] += wd[i, d]
        if not np.isfinite(H).all():
            continue
        ok = True
        for d in range(7):
            ok = ok and H[d, d] > 0
        if not ok:
            continue
        scale = np.empty(7)
        for d in range(7):
            scale[d] = 1.0 / math.sqrt(H[d, d])
        Hn = np.empty((7, 7))
        for a in range(7):
            for b in range(7):
                Hn[a, b] = H[a, b] * scale[a] * scale[b]
        inv = np.linalg.inv(Hn + 1e-12 * eye)
        for d in range(7):
            ok = ok and inv[d, d] <= max_inflation  # NaN compares False
        if not ok:
            continue
        for a in range(7):
            for b in range(7):
                inv[a, b] *= scale[a] * scale[b]
        cov[i] = pose_rows @ inv @ pose_rows.T
    return rms, cov
