"""Noise models shared by the factors: robust M-estimator wrapping and NED rotation.

A robust kernel ρ replaces the squared whitened residual ‖e‖² by ρ(‖e‖), which
GTSAM applies by iteratively re-weighting the whitened error (IRLS). Huber with
k = 1.345 keeps 95 % efficiency on Gaussian data while bounding the influence of
an outlier; Cauchy, Geman-McClure, Welsch and Tukey redescend (a far outlier gets
almost no weight), which is stronger but needs a good initial estimate.
"""

from __future__ import annotations

import gtsam
import numpy as np

_KERNELS = {
    "huber": (gtsam.noiseModel.mEstimator.Huber, 1.345),
    "cauchy": (gtsam.noiseModel.mEstimator.Cauchy, 0.1),
    "tukey": (gtsam.noiseModel.mEstimator.Tukey, 4.6851),
    "gemanmcclure": (gtsam.noiseModel.mEstimator.GemanMcClure, 1.0),
    "welsch": (gtsam.noiseModel.mEstimator.Welsch, 2.9846),
    "dcs": (gtsam.noiseModel.mEstimator.DCS, 1.0),
    "fair": (gtsam.noiseModel.mEstimator.Fair, 1.3998),
}
KERNELS = tuple(_KERNELS)


def robust(noise_model: gtsam.noiseModel.Base, kernel: str | None = "huber",
           k: float | None = None) -> gtsam.noiseModel.Base:
    """Wrap ``noise_model`` in the M-estimator ``kernel`` with threshold ``k``.

    The threshold is in units of the whitened residual (i.e. of σ). Defaults:
    huber 1.345, cauchy 0.1 (GTSAM's own default), tukey 4.6851, gemanmcclure 1.0,
    welsch 2.9846, dcs 1.0, fair 1.3998 (the 95 %-efficiency constants where they
    exist). ``kernel=None`` returns ``noise_model`` unchanged.
    """
    if kernel is None:
        return noise_model
    name = kernel.lower()
    if name not in _KERNELS:
        raise ValueError(f"unknown robust kernel {kernel!r}; choose one of {', '.join(KERNELS)} or None")
    estimator, default_k = _KERNELS[name]
    return gtsam.noiseModel.Robust.Create(estimator.Create(float(default_k if k is None else k)), noise_model)


def gaussian_ned(R_nb: np.ndarray, sigma_body) -> gtsam.noiseModel.Gaussian:
    """Gaussian noise of a body-axes 3-vector error expressed in NED.

    A measurement with independent body-axes errors σ_b = (σ_x, σ_y, σ_z) rotated
    to NED by the body-to-NED rotation R_nb has covariance
    Σ_n = R_nb diag(σ_b²) R_nbᵀ, information Σ_n⁻¹ = R_nb diag(1/σ_b²) R_nbᵀ
    (no inversion needed). GTSAM factors it by Cholesky, which is exact to
    ~(σ_max/σ_min)² · 1e-16; for σ ratios above 1e4 the square-root information
    diag(1/σ_b) R_nbᵀ is triangularised by QR instead (:func:`sqrt_information`).
    """
    R = np.asarray(R_nb.matrix() if isinstance(R_nb, gtsam.Rot3) else R_nb, dtype=float)
    sigma = np.asarray(sigma_body, dtype=float)
    if sigma.shape != (3,):
        sigma = np.broadcast_to(sigma, (3,))
    lo, hi = sigma.min(), sigma.max()
    if not lo > 0:
        raise ValueError("sigma_body must be positive")
    if hi < 1e4 * lo:
        return gtsam.noiseModel.Gaussian.Information((R / sigma ** 2) @ R.T)
    return sqrt_information((R / sigma).T)


def sqrt_information(M: np.ndarray) -> gtsam.noiseModel.Gaussian:
    """Gaussian noise with information MᵀM for any square full-rank M.

    GTSAM's Gaussian.SqrtInformation takes an upper-triangular R (its
    covariance() and solves rely on it), so M is reduced by QR, M = Q U, and U
    (with UᵀU = MᵀM, rows signed so that its diagonal is positive) is passed.
    """
    upper = np.linalg.qr(np.asarray(M, dtype=float), mode="r")
    # Row signs are free (UᵀU is unchanged); GTSAM reads a diagonal U as 1/σ.
    upper *= np.where(np.diag(upper) < 0, -1.0, 1.0)[:, None]
    return gtsam.noiseModel.Gaussian.SqrtInformation(upper)
