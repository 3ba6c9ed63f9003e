"""Noise models shared by the factors: robust M-estimator wrapping and NED rotation.

A robust kernel ρ replaces the squared whitened residual ‖e‖² by ρ(‖e‖), which
GTSAM applies by iteratively re-weighting the whitened error (IRLS). Huber with
k = 1.345 on a scalar error keeps 95 % efficiency on Gaussian data while bounding the influence of
an outlier; Cauchy, Geman-McClure, Welsch and Tukey redescend (a far outlier gets
almost no weight), which is stronger but needs a good initial estimate.
"""

from __future__ import annotations

import functools
import math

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

    The threshold is on the norm of the whole whitened error (in σ), which is what
    GTSAM's robust model weighs. Defaults, for a scalar error: huber 1.345, cauchy 0.1
    (GTSAM's own default), tukey 4.6851, gemanmcclure 1.0, welsch 2.9846, dcs 1.0, fair
    1.3998 (the 95 %-efficiency constants where they exist); for a d-vector error the
    default is mapped by :func:`vector_threshold` so that Gaussian inliers cross it as
    often as a scalar's cross the scalar constant. A ``k`` given is used as it is.
    ``kernel=None`` returns ``noise_model`` unchanged.
    """
    if kernel is None:
        return noise_model
    name = kernel.lower()
    if name not in _KERNELS:
        raise ValueError(f"unknown robust kernel {kernel!r}; choose one of {', '.join(KERNELS)} or None")
    estimator, default_k = _KERNELS[name]
    if k is None:
        k = vector_threshold(default_k, int(noise_model.dim()))
    return gtsam.noiseModel.Robust.Create(estimator.Create(float(k)), noise_model)


def _chi2_cdf(x: float, d: int) -> float:
    """P(χ²_d ≤ x): the regularised lower incomplete gamma P(d/2, x/2) by its series (a few
    lines here rather than ``scipy.special``, whose import alone costs ~0.26 s of the
    solving path's 0.5 s start-up budget)."""
    a, y = 0.5 * d, 0.5 * x
    if y <= 0.0:
        return 0.0
    term = total = 1.0 / a
    n = 0
    while term > 1e-16 * total:
        n += 1
        term *= y / (a + n)
        total += term
    return min(1.0, total * math.exp(a * math.log(y) - y - math.lgamma(a)))


@functools.lru_cache(maxsize=64)
def vector_threshold(k: float, d: int) -> float:
    """The threshold on ‖e‖ of a ``d``-vector whitened error that a Gaussian inlier passes as
    often as |e| ≤ ``k`` for a scalar one: P(χ²_d > k_d²) = P(χ²_1 > k²).

    GTSAM's robust noise model weighs the norm of the whole whitened error, so a scalar
    constant on a 3-vector would down-weight 61 % of perfect inliers (Huber 1.345: the norm
    of a 3-D standard normal exceeds it that often) where it means to down-weight 18 %;
    k_d is 1.856 for d = 2 and 2.216 for d = 3 at Huber's 1.345 (bisection on the χ²
    distribution function, cached)."""
    if d <= 1:
        return float(k)
    target = _chi2_cdf(k * k, 1)
    lo, hi = 0.0, k * k + 10.0 * d
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _chi2_cdf(mid, d) < target else (lo, mid)
    return math.sqrt(0.5 * (lo + hi))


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
