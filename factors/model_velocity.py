"""Model-velocity prior: the vehicle moves through the water at the model's velocity.

The calm-water hydrodynamic model (thesis §2.3, eqs 2.9–2.11 / 5.1–5.3) predicts
the vehicle's velocity relative to the water, v_model, in body axes. The water in
current layer j moves over ground at C_j (NED), so the velocity over ground is
(thesis eq 5.6 / 3.1 rearranged)

    V_k = C_j + R_nb v_model        e = V_k − C_j − R_nb v_model   (NED, m/s)

with R_nb the body-to-NED rotation at keyframe k. This is
``BetweenFactorVector(C_j, V_k, R_nb v_model)``, whose error is V_k − C_j − m.

R_nb is the measured INS attitude (heading ±0.010°, pitch ±0.005° RMS, thesis
Table 2.1) and is treated as known, not as a function of the pose variable. The
error this introduces is |δR v_model| ≤ δθ |v_model| = 1.75e-4 rad × 2 m/s ≈
0.35 mm/s, two orders below the model's own error (0.04–0.13 m/s, Table 2.4), and
keeps the factor linear so it can be a C++ built-in (no Python callback).
"""

from __future__ import annotations

import gtsam
import numpy as np

from .linear import linear_factors
from .robust import gaussian_ned, robust

#: Body-axes RMS error (u, v, w) of the baseline model against DVL-aided INS, m/s (thesis Table 2.4).
BASELINE_MODEL_RMS = (0.13, 0.03, 0.02)
#: Body-axes RMS error (u, v, w) after calibration in Lake Ohau, m/s (thesis Table 2.4 / §2.6).
CALIBRATED_MODEL_RMS = (0.04, 0.01, 0.01)


def _matrix(R_nb) -> np.ndarray:
    return np.asarray(R_nb.matrix() if isinstance(R_nb, gtsam.Rot3) else R_nb, dtype=float)


def model_velocity_factor(v_key: int, c_key: int, R_nb, v_model_body, sigma_body,
                          robust_kernel: str | None = None, robust_k: float | None = None
                          ) -> gtsam.BetweenFactorVector:
    """e = V_k − C_j − R_nb v_model (NED, m/s), body-axes sigma rotated to NED.

    ``v_key`` is V(k), ``c_key`` is C(j) of the layer at the vehicle's depth;
    ``v_model_body`` (3,) is the model's water-relative velocity in body axes;
    ``sigma_body`` (3,) its 1-σ error in body axes (see :func:`model_sigma`,
    inflated for time correlation with :func:`correlated_sigma`).
    """
    R = _matrix(R_nb)
    measured = R @ np.asarray(v_model_body, dtype=float).reshape(3)
    noise = robust(gaussian_ned(R, sigma_body), robust_kernel, robust_k)
    return gtsam.BetweenFactorVector(c_key, v_key, measured, noise)


def calibration_matrix(v_model_body) -> np.ndarray:
    """M(v_m) (3,3): the body-velocity change per calibration parameter a = (k_u, b_v, b_w).

    The calibrated water-relative velocity is v_m + M a = ((1 + k_u) u_m, v_m + b_v, w_m + b_w):
    a surge scale (a thrust or drag change since identification) and sway and heave
    offsets (a trim or payload change), the thesis' alteration (eqs 2.16–2.17) reduced
    to what a mission can observe."""
    v = np.asarray(v_model_body, dtype=float).reshape(3)
    return np.diag([v[0], 1.0, 1.0])


def calibrated_model_velocity_factor(v_key: int, c_key: int, a_key: int, R_nb, v_model_body, sigma_body
                                     ) -> gtsam.LinearContainerFactor:
    """e = V_k − C_j − R_nb (v_model + M(v_model) a) (NED, m/s), body-axes sigma rotated to NED.

    The model-velocity prior with the calibration state a = A(0) (:func:`calibration_matrix`):
    linear in V, C and a (R_nb and v_model are known), so it is one linear three-key
    factor (:func:`calibrated_model_velocity_factors` with one keyframe); at a = 0 it equals
    :func:`model_velocity_factor`. Gaussian, as that factor is.
    """
    return calibrated_model_velocity_factors([v_key], [c_key], [a_key], _matrix(R_nb)[None],
                                             np.asarray(v_model_body, dtype=float).reshape(1, 3), sigma_body)[0]


def calibrated_model_velocity_factors(v_keys, c_keys, a_keys, R_nb, v_model_body, sigma_body) -> list:
    """:func:`calibrated_model_velocity_factor` for N keyframes at once: keys (N,), ``R_nb``
    (N,3,3), ``v_model_body`` (N,3), ``sigma_body`` (3,) shared (the same factors)."""
    R = np.asarray(R_nb, dtype=float).reshape(-1, 3, 3)
    v = np.asarray(v_model_body, dtype=float).reshape(-1, 3)
    sig = np.broadcast_to(np.asarray(sigma_body, dtype=float), (3,))
    Rt = R.transpose(0, 2, 1)
    sqrt_info = (1.0 / sig)[None, :, None] * Rt     # diag(1/σ) Rᵀ: Σ_NED = R diag(σ²) Rᵀ
    M = np.zeros((len(v), 3, 3))
    M[:, 0, 0], M[:, 1, 1], M[:, 2, 2] = v[:, 0], 1.0, 1.0   # calibration_matrix(v_k) for every k
    keys = np.column_stack([np.asarray(v_keys, dtype=np.uint64), np.asarray(c_keys, dtype=np.uint64),
                            np.asarray(a_keys, dtype=np.uint64)])
    return linear_factors(keys, [np.eye(3), -np.eye(3), -(R @ M)], sqrt_info,
                          rhs=np.einsum("kij,kj->ki", R, v))


def calibration_prior_factor(a_key: int, sigma) -> gtsam.PriorFactorVector:
    """e = a (the calibration starts at the identified model), σ per parameter (k_u, b_v, b_w)."""
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (3,)).copy()
    return gtsam.PriorFactorVector(int(a_key), np.zeros(3), gtsam.noiseModel.Diagonal.Sigmas(sig))


def calibration_walk_factor(a_prev: int, a_next: int, walk_per_sqrt_s, dt_s: float) -> gtsam.BetweenFactorVector:
    """e = A(b+1) − A(b) (the calibration drifts slowly), σ_i = walk_i √Δt per parameter (k_u, b_v, b_w).

    A random walk of the calibration between blocks of keyframes: over a mission it
    lets a trim or buoyancy drift show, and it keeps each A(b) in its own block's
    factors only (one state for the whole mission sits in every keyframe's factor).
    """
    sig = np.broadcast_to(np.asarray(walk_per_sqrt_s, dtype=float), (3,)) * np.sqrt(max(float(dt_s), 0.0))
    if not np.all(sig > 0):
        raise ValueError("the calibration walk needs a positive sigma and time step")
    return gtsam.BetweenFactorVector(int(a_prev), int(a_next), np.zeros(3), gtsam.noiseModel.Diagonal.Sigmas(sig))


def calibration_hold_factor(a_key: int, axes, sigma: float = 1e-5) -> gtsam.LinearContainerFactor:
    """e_i = a_i / σ for the parameters ``axes`` (indices into (k_u, b_v, b_w)) only: those held
    at the identified model (a_i = 0) while the others stay free.

    A parameter the mission's data do not show is held rather than estimated (see
    ``GraphConfig.model_calibration_min_z``). The rows select the held parameters, so the
    free ones get no information from this factor; σ (default 1e-5, i.e. 0.001 % of surge
    and 0.01 mm/s) is small enough to hold and large enough to keep the elimination
    well conditioned against the prior's 0.05–0.1. A enters linearly, so the factor is a
    linear one at the zero point (exact)."""
    rows = np.eye(3)[np.asarray(sorted(set(int(i) for i in axes)), dtype=int)]
    if rows.shape[0] == 0:
        raise ValueError("calibration_hold_factor needs at least one parameter to hold")
    zero = gtsam.Values()
    zero.insert(int(a_key), np.zeros(3))
    jacobian = gtsam.JacobianFactor(int(a_key), rows / float(sigma), np.zeros(rows.shape[0]),
                                    gtsam.noiseModel.Unit.Create(rows.shape[0]))
    return gtsam.LinearContainerFactor(jacobian, zero)


def model_sigma(velocity_rms=BASELINE_MODEL_RMS, speed: float = 0.0, speed_fraction: float = 0.0,
                floor: float = 1e-3) -> np.ndarray:
    """Body-axes 1-σ of the model's water-relative velocity error, m/s.

    σ_i = max(floor, sqrt(rms_i² + (speed_fraction · speed)²)). The RMS term is the
    model's measured accuracy against DVL-aided INS (thesis Table 2.4: baseline
    0.13, 0.03, 0.02 m/s; calibrated 0.04, 0.01, 0.01 m/s), the optional
    proportional term covers running outside the fitted RPM/speed range. The
    model error is not white: it is a slowly varying bias of the open-loop
    integration (thesis §2.5.3), so apply :func:`correlated_sigma` before using
    it on every keyframe.
    """
    rms = np.broadcast_to(np.asarray(velocity_rms, dtype=float), (3,))
    return np.maximum(floor, np.sqrt(rms ** 2 + (speed_fraction * speed) ** 2))


def correlated_sigma(sigma, correlation_time_s: float, keyframe_dt: float, form: str = "ar1"):
    """Per-keyframe σ that gives time-correlated errors their true weight.

    If the model error is a first-order Gauss-Markov (AR(1)) process with
    variance σ² and correlation time τ, sampled every Δt (ρ = exp(−Δt/τ)), the
    mean of N samples has variance (σ²/N)(1 + ρ)/(1 − ρ) for N ≫ 1: correlated
    samples carry less information than independent ones. Treating the factors
    as independent is right only if each uses

        σ_eff = σ sqrt((1 + ρ)/(1 − ρ))       (form="ar1", the default)

    which is σ for τ ≪ Δt and ≈ σ sqrt(2τ/Δt) for τ ≫ Δt. ``form="simple"`` is
    the rule of thumb σ sqrt(max(1, τ/Δt)) (one independent sample per
    correlation time), a factor √2 more optimistic for τ ≫ Δt.
    """
    sigma = np.asarray(sigma, dtype=float)
    if keyframe_dt <= 0:
        raise ValueError("keyframe_dt must be positive")
    if correlation_time_s <= 0:
        return sigma.copy()
    if form == "simple":
        return sigma * np.sqrt(max(1.0, correlation_time_s / keyframe_dt))
    if form != "ar1":
        raise ValueError(f"form must be 'ar1' or 'simple', not {form!r}")
    rho = np.exp(-keyframe_dt / correlation_time_s)
    return sigma * np.sqrt((1.0 + rho) / (1.0 - rho))
