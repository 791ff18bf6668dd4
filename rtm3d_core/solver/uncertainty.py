"""How sure the solver is of each box: pose covariance and reprojection error at its final fit.

The calibrated energy (rtm3d_core.solver.solve) is a sum of squared *whitened* residuals: every keypoint
coordinate, dimension, yaw, log-depth and ground residual is divided by its measured standard
deviation. Its Gauss-Newton Hessian H = J^T J (all residual rows, the priors' included) is then the
information matrix of the 7 parameters (ry, Tx, Ty, Tz, h, w, l), and H^-1 their covariance (the
Laplace approximation at the minimum; exact for a linear model with Gaussian errors). The pose
covariance is the (x, y, z, yaw) block of the full inverse - the dimensions are marginalised, not
held fixed - after moving y from the bottom-face centre to the box centre (y_c = Ty - h/2, so the
height's uncertainty and its correlation with Ty count too).

With the paper's energy the weights are not inverse variances, so no covariance is reported there.
"""
from __future__ import annotations

import numpy as np

#: Rows of the pose (x, y, z, yaw of the box centre) as a linear map of the solver parameters
#: (ry, Tx, Ty, Tz, h, w, l): y_centre = Ty - h / 2 (camera y points down).
CENTER_POSE_FROM_PARAMS = np.array([
    [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0, -0.5, 0.0, 0.0],
    [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
])
MAX_VARIANCE_INFLATION = 1e10


def parameter_covariance(jacobian: np.ndarray, prior_hessian: np.ndarray) -> np.ndarray:
    """(J^T J + H_prior)^-1 per object, [N, 7, 7]; NaN where the information matrix is singular.

    ``jacobian`` [N, R, 7] of the whitened keypoint residuals, ``prior_hessian`` [N, 7, 7] the prior
    terms' J^T J (rtm3d_core.solver.solve keeps them apart because their Jacobian is constant)."""
    J = np.asarray(jacobian, dtype=np.float64)
    H = J.transpose(0, 2, 1) @ J + np.asarray(prior_hessian, dtype=np.float64)
    n, k = H.shape[0], H.shape[-1]
    cov = np.full((n, k, k), np.nan)
    finite = np.isfinite(H).all((1, 2)) & (np.einsum("nii->ni", H) > 0).all(1)
    if finite.any():
        # Scaled to a unit diagonal (metres vs radians no longer matter), the inverse's diagonal is
        # 1 / (1 - R^2) of each parameter against the others: above MAX_VARIANCE_INFLATION a parameter
        # is (nearly) unconstrained and the row is reported as NaN. The ridge only keeps inv from
        # raising on an exactly singular row (it changes the others by ~1e-12 relative).
        Hf = H[finite]
        d = 1.0 / np.sqrt(np.einsum("nii->ni", Hf))
        Hn = Hf * d[:, :, None] * d[:, None, :]
        inv = np.linalg.inv(Hn + 1e-12 * np.eye(k))
        bad = ~(np.einsum("nii->ni", inv) <= MAX_VARIANCE_INFLATION).all(1)
        inv = inv * d[:, :, None] * d[:, None, :]
        inv[bad] = np.nan
        cov[finite] = inv
    return cov


def center_pose_covariance(params_covariance: np.ndarray) -> np.ndarray:
    """[N, 4, 4] covariance of the box centre's (x, y, z) and yaw from the parameters' [N, 7, 7]."""
    A = CENTER_POSE_FROM_PARAMS
    return A @ np.asarray(params_covariance, dtype=np.float64) @ A.T


def reprojection_rms(residual: np.ndarray, sqrt_weight: np.ndarray) -> np.ndarray:
    """RMS distance in pixels between the fitted box's projected keypoints and the keypoints it was
    fitted to, over each object's used keypoints (weight > 0); NaN for an object without any.

    ``residual`` [N, 18] = sqrt(w) (projected - observed) as the solver forms it, ``sqrt_weight`` [N, 9]."""
    r = np.asarray(residual, dtype=np.float64).reshape(-1, 9, 2)
    sw = np.asarray(sqrt_weight, dtype=np.float64)
    used = sw > 0
    pixels = np.divide(r, sw[..., None], out=np.zeros_like(r), where=used[..., None])
    count = used.sum(1)
    squared = np.where(used, (pixels ** 2).sum(-1), 0.0).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(squared / np.maximum(count, 1)), np.nan)


def sigma_shares(error: np.ndarray, sigma: np.ndarray) -> tuple:
    """(share with |error| <= 1 sigma, share with |error| <= 2 sigma) over finite pairs; (nan, nan) if none.

    For a calibrated Gaussian: 0.683 and 0.954."""
    e, s = np.abs(np.asarray(error, float)), np.asarray(sigma, float)
    ok = np.isfinite(e) & np.isfinite(s) & (s > 0)
    if not ok.any():
        return float("nan"), float("nan")
    return float(np.mean(e[ok] <= s[ok])), float(np.mean(e[ok] <= 2 * s[ok]))
