"""The Kalman filters of the tracks, run for all tracks at once (row i of every array is track i).

Ground-plane filter, state (x, z, vx, vz, yaw, yaw_rate) in the tracking frame: constant velocity and
constant yaw rate, driven by continuous white noise on the acceleration and on the angular
acceleration. It measures (x, z, yaw). The yaw lives in the same state as the position because a
monocular box's yaw error is correlated with its position error (the solver's covariance has those
cross terms), and they are kept.

The depth bias: a monocular box's depth error persists from frame to frame (the shipped model's cars:
lag-1 autocorrelation 0.4-0.6 at every range), which a filter assuming white detection noise reads as
motion. So the state also holds b, the detections' present error along their viewing ray (metres), a
first-order Gauss-Markov process (b' = a b + w, a = exp(-dt / tau)) whose stationary variance is a
share of each detection's depth variance; a detection measures (x, z) + b u, u its unit ray direction
on the ground plane, with the rest of its depth variance as white noise. Its share 0 (the state's
variance 0): the white-noise filter. With no class given a share (the default), the state stops at the
yaw rate (GROUND_SIZE, six): every function here takes its size from the arrays it is given, and a
six-state filter costs what it did before the bias existed.

Height filter: the bottom-face height y as a scalar random walk, apart from the ground plane (a
track's height says nothing of its motion on the road).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from rtm3d_core.core.geometry import wrap_angle

STATE_SIZE = 7
X, Z, VX, VZ, YAW, YAW_RATE, BIAS = range(STATE_SIZE)
GROUND_SIZE = 6  # the state without the depth bias


def state_size(depth_bias: bool) -> int:
    """The state's length with or without the depth-bias state."""
    return STATE_SIZE if depth_bias else GROUND_SIZE
# State indices of the measured quantities (x, z, yaw), in measurement order.
MEASURED = np.array([X, Z, YAW])
# The rates: what a measurement with ``hold_rates`` leaves alone.
RATES = np.array([VX, VZ, YAW_RATE])


def transition(dt: float, bias_decay: float = 1.0, size: int = STATE_SIZE) -> np.ndarray:
    """F [size, size]: position += velocity dt, yaw += yaw_rate dt, depth bias (if any) *= bias_decay."""
    F = np.eye(size)
    F[X, VX] = F[Z, VZ] = F[YAW, YAW_RATE] = dt
    if size > BIAS:
        F[BIAS, BIAS] = bias_decay
    return F


def unit_process_noise(dt: float, size: int = STATE_SIZE):
    """(Q of the ground plane, Q of the yaw) [size, size] for a unit walk: [[dt^3 / 3, dt^2 / 2],
    [dt^2 / 2, dt]] over each (value, rate) pair, the discretised continuous white noise on the rate's
    derivative. Continuous, not per-step, noise: stamps are not evenly spaced, and two steps of dt / 2
    must add up to one of dt."""
    ground, yaw = np.zeros((size, size)), np.zeros((size, size))
    for value, rate, q in ((X, VX, ground), (Z, VZ, ground), (YAW, YAW_RATE, yaw)):
        q[value, value] = dt ** 3 / 3.0
        q[value, rate] = q[rate, value] = dt ** 2 / 2.0
        q[rate, rate] = dt
    return ground, yaw


def process_noise(dt: float, velocity_walk: np.ndarray, yaw_rate_walk: np.ndarray,
                  bias_var: np.ndarray, bias_decay: float, size: int = STATE_SIZE) -> np.ndarray:
    """Q [N, size, size] for the walks [N] of the velocity (m/s per sqrt(s)) and the yaw rate (rad/s per
    sqrt(s)): the change of each over one second; and for the depth biases of stationary variances
    bias_var [N]: (1 - a^2) of it, which keeps their variance where it is."""
    ground, yaw = unit_process_noise(dt, size)
    Q = (np.square(velocity_walk)[:, None, None] * ground
         + np.square(yaw_rate_walk)[:, None, None] * yaw)
    if size > BIAS:
        Q[:, BIAS, BIAS] = (1.0 - bias_decay ** 2) * bias_var
    return Q


def decay(dt: float, bias_time_s: float) -> float:
    """a = exp(-dt / tau) of the depth bias over ``dt`` seconds."""
    return float(np.exp(-abs(dt) / bias_time_s))


def predict(state: np.ndarray, cov: np.ndarray, dt: float, velocity_walk: np.ndarray,
            yaw_rate_walk: np.ndarray, bias_var: np.ndarray, bias_time_s: float):
    """States [N, S] and covariances [N, S, S] ``dt`` seconds later (S: 7 with the depth bias, 6 without)."""
    if len(state) == 0 or dt == 0.0:
        return state, cov
    size = state.shape[1]
    a = decay(dt, bias_time_s)
    F = transition(dt, a, size)
    state = state @ F.T
    state[:, YAW] = wrap_angle(state[:, YAW])
    return state, F @ cov @ F.T + process_noise(dt, velocity_walk, yaw_rate_walk, bias_var, a, size)


def measurement_matrix(ray: np.ndarray, size: int = STATE_SIZE) -> np.ndarray:
    """H [K, 3, size] of the measurements (x, z, yaw) of detections whose unit ground-plane ray directions
    are ``ray`` [K, 2]: position plus the depth bias along the ray (if the state has it), and the yaw."""
    H = np.zeros((len(ray), 3, size))
    H[:, 0, X] = H[:, 1, Z] = H[:, 2, YAW] = 1.0
    if size > BIAS:
        H[:, 0, BIAS], H[:, 1, BIAS] = ray[:, 0], ray[:, 1]
    return H


def predicted_position(state: np.ndarray, cov: np.ndarray, ray: np.ndarray):
    """(x, z) [N, 2] a detection along ``ray`` [N, 2] is expected at, and its covariance [N, 2, 2]."""
    xz = state[:, [X, Z]] + state[:, BIAS, None] * ray
    # H P H^T with H = [I | u] over (x, z, b), written out: P_pp + u P_bp + P_pb u^T + P_bb u u^T.
    pb = cov[:, [X, Z], BIAS]  # [N, 2]
    cross = pb[:, :, None] * ray[:, None, :]
    return xz, (cov[:, [X, Z]][:, :, [X, Z]] + cross + cross.transpose(0, 2, 1)
                + cov[:, BIAS, BIAS, None, None] * ray[:, :, None] * ray[:, None, :])


def initial(measured: np.ndarray, noise: np.ndarray, speed_sigma: np.ndarray, yaw_rate_sigma: np.ndarray,
            ray: np.ndarray, bias_var: np.ndarray, size: int = STATE_SIZE):
    """States and covariances of tracks born from measurements (x, z, yaw) [M, 3] with white noise
    [M, 3, 3] along rays [M, 2] whose depth bias has variance bias_var [M]: at rest, with the given
    uncertainty of the velocity and yaw rate, the bias 0 (its mean) and the position knowing it only as
    the measurement does (p = measured - b u: its covariance the white noise plus the bias's along u). ``size``
GROUND_SIZE: no bias state (ray and bias_var unused)."""
    m = len(measured)
    state = np.zeros((m, size))
    state[:, MEASURED] = measured
    cov = np.zeros((m, size, size))
    cov[:, MEASURED[:, None], MEASURED[None, :]] = noise
    if size > BIAS:
        uu = ray[:, :, None] * ray[:, None, :]
        cov[:, :2, :2] += bias_var[:, None, None] * uu
        cov[:, BIAS, :2] = cov[:, :2, BIAS] = -bias_var[:, None] * ray
        cov[:, BIAS, BIAS] = bias_var
    cov[:, VX, VX] = cov[:, VZ, VZ] = np.square(speed_sigma)
    cov[:, YAW_RATE, YAW_RATE] = np.square(yaw_rate_sigma)
    return state, cov


def update(state: np.ndarray, cov: np.ndarray, measured: np.ndarray, noise: np.ndarray,
           ray: Optional[np.ndarray] = None, hold_rates: Optional[np.ndarray] = None):
    """Posterior states and covariances given measurements (x, z, yaw) [K, 3] with white noise [K, 3, 3]
    along unit ground-plane rays [K, 2] (measurement_matrix; None: no depth-bias term, H selects; a
    six-state filter has no bias and takes None).

    The yaw innovation is wrapped (the measurements' yaw must already be on the track's side of the
    heading ambiguity, rtm3d_core.tracking.heading). The covariance is P - K H P, symmetrised: the
    measurement noise has a floor (config.py), so S is well conditioned and the cheaper form is as
    good as Joseph's here.

    ``hold_rates`` [K] bool: those measurements update the position, yaw (and bias) but not the velocity and
    yaw rate (their gain rows zeroed, a Schmidt "consider" update; its covariance in Joseph's form, which
    holds for any gain)."""
    if len(state) == 0:
        return state, cov
    # H (measurement_matrix) is a selection plus the ray in the bias column: P H^T and H P H^T written out,
    # which costs a third of the batched products.
    PHt = cov[:, :, MEASURED]  # [K, S, 3]
    if ray is not None:
        PHt[:, :, :2] += cov[:, :, BIAS, None] * ray[:, None, :]
    HP = PHt.transpose(0, 2, 1)  # [K, 3, S]
    S = HP[:, :, MEASURED] + noise
    if ray is not None:
        S[:, :, :2] += HP[:, :, BIAS, None] * ray[:, None, :]
    K = np.linalg.solve(S, HP).transpose(0, 2, 1)  # P H^T S^-1 (S symmetric)
    innovation = measured - state[:, MEASURED]
    if ray is not None:
        innovation[:, :2] -= state[:, BIAS, None] * ray
    innovation[:, 2] = wrap_angle(innovation[:, 2])
    held = np.flatnonzero(hold_rates) if hold_rates is not None else np.zeros(0, np.int64)
    if len(held):
        K = K.copy()
        K[np.ix_(held, RATES)] = 0.0
    new_state = state + (K @ innovation[:, :, None])[:, :, 0]
    new_state[:, YAW] = wrap_angle(new_state[:, YAW])
    new_cov = cov - K @ HP
    if len(held):
        H = measurement_matrix(ray[held] if ray is not None else np.zeros((len(held), 2)), state.shape[1])
        A = np.eye(state.shape[1]) - K[held] @ H
        new_cov[held] = A @ cov[held] @ A.transpose(0, 2, 1) + K[held] @ noise[held] @ K[held].transpose(0, 2, 1)
    return new_state, 0.5 * (new_cov + new_cov.transpose(0, 2, 1))


def predict_height(variance: np.ndarray, dt: float, walk_sigma: float) -> np.ndarray:
    """The height filter's variance ``dt`` seconds later (its mean does not move)."""
    return variance + walk_sigma ** 2 * abs(dt)


def update_height(height: np.ndarray, variance: np.ndarray, measured: np.ndarray, noise: np.ndarray):
    """Scalar Kalman update of the bottom-face heights [K] by measurements [K] of variance [K]."""
    gain = variance / (variance + noise)
    return height + gain * (measured - height), (1.0 - gain) * variance


def gated_update_scalar(state: np.ndarray, cov: np.ndarray, h: np.ndarray, innovation: np.ndarray,
                        variance: np.ndarray, gate_sq: float):
    """(states [K, S], covariances, accepted [K] bool) after one linear measurement each: Jacobian rows
    h [K, S], innovations [K] (a yaw's already wrapped), noise variances [K]; a measurement whose squared
    innovation exceeds ``gate_sq`` times its variance S = h P h^T + r leaves its row as it was. The scalar
    case written out (K = P h^T / S): no batched solve or matrix products."""
    Ph = np.einsum("kij,kj->ki", cov, h)  # P h^T [K, S]
    S = np.einsum("ki,ki->k", h, Ph) + variance
    ok = innovation ** 2 <= gate_sq * S
    if not ok.any():
        return state, cov, ok
    state, cov = state.copy(), cov.copy()
    gain = Ph[ok] / S[ok, None]
    state[ok] += gain * innovation[ok, None]
    state[ok, YAW] = wrap_angle(state[ok, YAW])
    updated = cov[ok] - gain[:, :, None] * Ph[ok, None, :]
    cov[ok] = 0.5 * (updated + updated.transpose(0, 2, 1))
    return state, cov, ok
