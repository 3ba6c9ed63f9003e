"""The same relations as Python ``gtsam.CustomFactor`` s — NOT used on the estimator's hot path.

A CustomFactor calls back into Python on every linearisation, and inside GTSAM's
optimizers each call deep-copies the whole Values into Python (GTSAM-NOTES.md:
~0.75 ms per call at 8 000 variables). These exist for two jobs only:

1. the benchmark ratio built-in / CustomFactor (benchmarks/factors.py);
2. hand-derived Jacobians checked against numerical derivatives
   (tests/test_factors_*.py), including :func:`body_velocity_factor`, which has
   no built-in (the attitude taken from the pose variable, not from the INS).

Pose3 perturbations are on the right, in GTSAM's tangent order
[rotation (3), translation (3)]: R ← R Exp(ω), p ← p + R δp.
"""

from __future__ import annotations

import gtsam
import numpy as np

from .robust import gaussian_ned


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def model_velocity_factor(v_key: int, c_key: int, R_nb, v_model_body, sigma_body) -> gtsam.CustomFactor:
    """e = V_k − C_j − R_nb v_model (NED, m/s); ∂e/∂V = I, ∂e/∂C = −I. Keys [V, C]."""
    R = np.asarray(R_nb.matrix() if isinstance(R_nb, gtsam.Rot3) else R_nb, dtype=float)
    measured = R @ np.asarray(v_model_body, dtype=float).reshape(3)
    eye = np.eye(3)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        v = values.atVector(this.keys()[0])
        c = values.atVector(this.keys()[1])
        if H is not None:
            H[0] = eye
            H[1] = -eye
        return v - c - measured

    return gtsam.CustomFactor(gaussian_ned(R, sigma_body), [v_key, c_key], error)


def depth_factor(x_key: int, depth: float, sigma: float) -> gtsam.CustomFactor:
    """e = p_down − depth (m, 1-dim); ∂e/∂[ω, δp] = [0, 0, 0, R[2, :]]."""
    depth = float(depth)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        pose = values.atPose3(this.keys()[0])
        if H is not None:
            J = np.zeros((1, 6))
            J[0, 3:] = pose.rotation().matrix()[2]
            H[0] = J
        return np.array([pose.translation()[2] - depth])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, float(sigma)), [x_key], error)


def body_velocity_factor(x_key: int, v_key: int, c_key: int | None, v_body, sigma_body) -> gtsam.CustomFactor:
    """e = R_kᵀ (V_k − C_j) − v_body (body axes, m/s), attitude from the pose X(k).

    With u = V_k − C_j (or V_k alone when ``c_key`` is None: a body-frame DVL
    bottom-track factor): ∂e/∂ω = [R_kᵀ u]×, ∂e/∂δp = 0, ∂e/∂V = R_kᵀ,
    ∂e/∂C = −R_kᵀ (from R Exp(ω)ᵀ u ≈ Rᵀu + [Rᵀu]× ω).
    """
    target = np.asarray(v_body, dtype=float).reshape(3)
    keys = [x_key, v_key] + ([] if c_key is None else [c_key])
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.broadcast_to(np.asarray(sigma_body, dtype=float), (3,)).copy())

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        ks = this.keys()
        pose = values.atPose3(ks[0])
        u = values.atVector(ks[1])
        if len(ks) == 3:
            u = u - values.atVector(ks[2])
        Rt = pose.rotation().matrix().T
        u_body = Rt @ u
        if H is not None:
            Jx = np.zeros((3, 6))
            Jx[:, :3] = _skew(u_body)
            H[0] = Jx
            H[1] = Rt
            if len(ks) == 3:
                H[2] = -Rt
        return u_body - target

    return gtsam.CustomFactor(noise, keys, error)
