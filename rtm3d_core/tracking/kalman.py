"""The Kalman filters of the tracks, run for all tracks at once (row i of every array is track i).

Ground-plane filter, state (x, z, vx, vz, yaw, yaw_rate) in the tracking frame: constant velocity and
constant yaw rate, driven by continuous white noise on the acceleration and on the angular
acceleration. It measures (x, z, yaw). The yaw lives in the same state as the position because a
monocular box's yaw error is correlated with its position error (the solver's covariance has those
cross terms), and they are kept.

Height filter: the bottom-face height y as a scalar random walk, apart from the ground plane (a
track's height says nothing of its motion on the road).
"""
from __future__ import annotations

import numpy as np

from rtm3d_core.core.geometry import wrap_angle

STATE_SIZE = 6
X, Z, VX, VZ, YAW, YAW_RATE = range(STATE_SIZE)
# State indices of the measured quantities (x, z, yaw), in measurement order.
MEASURED = np.array([X, Z, YAW])


def transition(dt: float) -> np.ndarray:
    """F [6, 6]: position += velocity dt, yaw += yaw_rate dt."""
    F = np.eye(STATE_SIZE)
    F[X, VX] = F[Z, VZ] = F[YAW, YAW_RATE] = dt
    return F


def unit_process_noise(dt: float):
    """(Q of the ground plane, Q of the yaw) [6, 6] for a unit walk: [[dt^3 / 3, dt^2 / 2],
    [dt^2 / 2, dt]] over each (value, rate) pair, the discretised continuous white noise on the rate's
    derivative. Continuous, not per-step, noise: stamps are not evenly spaced, and two steps of dt / 2
    must add up to one of dt."""
    ground, yaw = np.zeros((STATE_SIZE, STATE_SIZE)), np.zeros((STATE_SIZE, STATE_SIZE))
    for value, rate, q in ((X, VX, ground), (Z, VZ, ground), (YAW, YAW_RATE, yaw)):
        q[value, value] = dt ** 3 / 3.0
        q[value, rate] = q[rate, value] = dt ** 2 / 2.0
        q[rate, rate] = dt
    return ground, yaw


def process_noise(dt: float, velocity_walk: np.ndarray, yaw_rate_walk: np.ndarray) -> np.ndarray:
    """Q [N, 6, 6] for the walks [N] of the velocity (m/s per sqrt(s)) and the yaw rate (rad/s per
    sqrt(s)): the change of each over one second."""
    ground, yaw = unit_process_noise(dt)
    return (np.square(velocity_walk)[:, None, None] * ground
            + np.square(yaw_rate_walk)[:, None, None] * yaw)


def predict(state: np.ndarray, cov: np.ndarray, dt: float, velocity_walk: np.ndarray,
            yaw_rate_walk: np.ndarray):
    """States [N, 6] and covariances [N, 6, 6] ``dt`` seconds later."""
    if len(state) == 0 or dt == 0.0:
        return state, cov
    F = transition(dt)
    state = state @ F.T
    state[:, YAW] = wrap_angle(state[:, YAW])
    return state, F @ cov @ F.T + process_noise(dt, velocity_walk, yaw_rate_walk)


def initial(measured: np.ndarray, noise: np.ndarray, speed_sigma: np.ndarray, yaw_rate_sigma: np.ndarray):
    """States and covariances of tracks born from measurements (x, z, yaw) [M, 3] with noise [M, 3, 3]:
    at rest, with the given uncertainty of the velocity and yaw rate."""
    m = len(measured)
    state = np.zeros((m, STATE_SIZE))
    state[:, MEASURED] = measured
    cov = np.zeros((m, STATE_SIZE, STATE_SIZE))
    cov[:, MEASURED[:, None], MEASURED[None, :]] = noise
    cov[:, VX, VX] = cov[:, VZ, VZ] = np.square(speed_sigma)
    cov[:, YAW_RATE, YAW_RATE] = np.square(yaw_rate_sigma)
    return state, cov


def update(state: np.ndarray, cov: np.ndarray, measured: np.ndarray, noise: np.ndarray):
    """Posterior states and covariances given measurements (x, z, yaw) [K, 3] with noise [K, 3, 3].

    The yaw innovation is wrapped (the measurements' yaw must already be on the track's side of the
    heading ambiguity, rtm3d_core.tracking.heading). The covariance is P - K H P, symmetrised: the
    measurement noise has a floor (config.py), so S is well conditioned and the cheaper form is as
    good as Joseph's here."""
    if len(state) == 0:
        return state, cov
    PHt = cov[:, :, MEASURED]  # [K, 6, 3]
    HP = PHt.transpose(0, 2, 1)
    S = HP[:, :, MEASURED] + noise
    K = np.linalg.solve(S, HP).transpose(0, 2, 1)  # P H^T S^-1 (S symmetric)
    innovation = measured - state[:, MEASURED]
    innovation[:, 2] = wrap_angle(innovation[:, 2])
    state = state + (K @ innovation[:, :, None])[:, :, 0]
    state[:, YAW] = wrap_angle(state[:, YAW])
    cov = cov - K @ HP
    return state, 0.5 * (cov + cov.transpose(0, 2, 1))


def predict_height(variance: np.ndarray, dt: float, walk_sigma: float) -> np.ndarray:
    """The height filter's variance ``dt`` seconds later (its mean does not move)."""
    return variance + walk_sigma ** 2 * abs(dt)


def update_height(height: np.ndarray, variance: np.ndarray, measured: np.ndarray, noise: np.ndarray):
    """Scalar Kalman update of the bottom-face heights [K] by measurements [K] of variance [K]."""
    gain = variance / (variance + noise)
    return height + gain * (measured - height), (1.0 - gain) * variance


def update_linear(state: np.ndarray, cov: np.ndarray, H: np.ndarray, innovation: np.ndarray, noise: np.ndarray):
    """Posterior states [K, 6] and covariances given linear measurements with Jacobians H [K, m, 6],
    innovations [K, m] and noise covariances [K, m, m] (of quantities that do not wrap: not the yaw)."""
    PHt = cov @ H.transpose(0, 2, 1)  # [K, 6, m]
    S = H @ PHt + noise
    K = np.linalg.solve(S, PHt.transpose(0, 2, 1)).transpose(0, 2, 1)  # P H^T S^-1 (S symmetric)
    state = state + (K @ innovation[:, :, None])[:, :, 0]
    state[:, YAW] = wrap_angle(state[:, YAW])
    cov = cov - K @ PHt.transpose(0, 2, 1)
    return state, 0.5 * (cov + cov.transpose(0, 2, 1))
