"""Absolute anchors: GPS at the surface, depth, DVL bottom track, INS attitude.

All errors are in NED (m, m/s) unless stated; "unconstrained" components get
σ = 1e6 (whitened weight 1e-6), which GTSAM's QR elimination handles without
loss (checked in tests/test_factors_anchors.py).

- GPS fix:      e = p_k − [n, e, ·]              GPSFactor on X(k), σ = [σ, σ, 1e6]
- depth:        e = p_k,down − z                 GPSFactor on X(k), σ = [1e6, 1e6, σ]
- DVL bottom:   e = V_k − R_nb v_body            PriorFactorVector on V(k)
- attitude:     e = Log(R_INSᵀ R_k) (body axes)  PriorFactorPose3 on X(k)
"""

from __future__ import annotations

import gtsam
import numpy as np

from .robust import gaussian_ned, robust, sqrt_information

UNCONSTRAINED = 1e6


def _matrix(R_nb) -> np.ndarray:
    return np.asarray(R_nb.matrix() if isinstance(R_nb, gtsam.Rot3) else R_nb, dtype=float)


def gps_factor(x_key: int, north: float, east: float, sigma: float,
               robust_kernel: str | None = None, robust_k: float | None = None) -> gtsam.GPSFactor:
    """e = p_k − [north, east, p_down] (NED, m): a horizontal fix, σ on north and east.

    The GPS antenna is taken at the body origin (no lever arm) and the down
    component is left free (σ = 1e6): depth comes from the depth sensor.
    """
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma, sigma, UNCONSTRAINED], dtype=float))
    return gtsam.GPSFactor(x_key, np.array([north, east, 0.0], dtype=float),
                           robust(noise, robust_kernel, robust_k))


def depth_factor(x_key: int, depth: float, sigma: float,
                 robust_kernel: str | None = None, robust_k: float | None = None,
                 north_east=None) -> gtsam.GPSFactor:
    """e = p_k,down − depth (m), north and east free (σ = 1e6).

    The Keller 33Xe depth sensor is good to 0.1 % of depth (thesis Table 5.1);
    σ is the caller's (e.g. max(0.01, 0.001·depth)). ``north_east`` (2,) m sets
    the free components' nominal value (default 0, 0): their weight 1e-12 pulls
    nothing, but far from the origin (17 km: whitened 0.017) passing the initial
    estimate keeps the reported error at truth near zero.
    """
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([UNCONSTRAINED, UNCONSTRAINED, sigma], dtype=float))
    n, e = (0.0, 0.0) if north_east is None else (float(north_east[0]), float(north_east[1]))
    return gtsam.GPSFactor(x_key, np.array([n, e, depth], dtype=float),
                           robust(noise, robust_kernel, robust_k))


def dvl_velocity_factor(v_key: int, R_nb, v_body, sigma_body,
                        robust_kernel: str | None = None, robust_k: float | None = None
                        ) -> gtsam.PriorFactorVector:
    """e = V_k − R_nb v_body (NED, m/s): DVL bottom-track velocity over ground.

    ``v_body`` (3,) in body axes, rotated with the measured INS attitude R_nb
    (treated as known: 0.01° × 2 m/s ≈ 0.35 mm/s, below the DVL's ±4 mm/s,
    thesis Table 2.1); body-axes σ rotated to NED.
    """
    R = _matrix(R_nb)
    noise = robust(gaussian_ned(R, sigma_body), robust_kernel, robust_k)
    return gtsam.PriorFactorVector(v_key, R @ np.asarray(v_body, dtype=float).reshape(3), noise)


def euler_rate_matrix(roll: float, pitch: float) -> np.ndarray:
    """E with ω_body = E [φ̇, θ̇, ψ̇] for Z-Y-X Euler angles (NED to body).

    E = [[1, 0, −sinθ], [0, cosφ, sinφ cosθ], [0, −sinφ, cosφ cosθ]]; a small
    change δ(φ, θ, ψ) of the Euler angles is the body-axes rotation vector E δ.
    """
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    return np.array([[1.0, 0.0, -sp], [0.0, cr, sr * cp], [0.0, -sr, cr * cp]])


def inverse_euler_rate_matrix(roll: float, pitch: float) -> np.ndarray:
    """E⁻¹ = [[1, sinφ tanθ, cosφ tanθ], [0, cosφ, −sinφ], [0, sinφ/cosθ, cosφ/cosθ]] (pitch ≠ ±90°)."""
    sr, cr, cp = np.sin(roll), np.cos(roll), np.cos(pitch)
    tp = np.tan(pitch)
    return np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])


def attitude_factor(x_key: int, R_nb, sigma_rpy, position=None,
                    robust_kernel: str | None = None) -> gtsam.PriorFactorPose3:
    """e_rot = Log(R_INSᵀ R_k) (body axes, rad); translation free (weight 1e-6).

    A PriorFactorPose3 whose noise lives in GTSAM's Pose3 tangent order
    [rotation (3), translation (3)] (checked in the tests). The INS reports
    roll, pitch, yaw with σ_rpy (thesis Table 2.1: pitch ±0.005°, heading
    ±0.010°); a small Euler error δ maps to the body rotation vector E δ (see
    :func:`euler_rate_matrix`), so the rotation block of the information is
    E⁻ᵀ diag(1/σ_rpy²) E⁻¹, exact for every attitude away from pitch ±90°. The
    6×6 information is block diagonal, so GTSAM's Cholesky factors each block on
    its own and the 1e-12 translation weight costs no precision.
    ``position`` (3,) NED sets the prior's translation (default 0); with weight
    1e-12 it does not pull the estimate, it only keeps the reported error small.
    (GTSAM's AttitudeFactor constrains only the gravity direction, not yaw.)
    """
    rot = R_nb if isinstance(R_nb, gtsam.Rot3) else gtsam.Rot3(_matrix(R_nb))
    roll, pitch, _ = rot.rpy()
    if abs(np.cos(pitch)) < 1e-6:
        raise ValueError("attitude_factor: pitch at ±90° (gimbal lock) has no roll/yaw sigma")
    sigma = np.asarray(sigma_rpy, dtype=float)
    if sigma.shape != (3,):
        sigma = np.broadcast_to(sigma, (3,))
    e_inv = inverse_euler_rate_matrix(roll, pitch)
    information = np.zeros((6, 6))
    information[:3, :3] = (e_inv.T / sigma ** 2) @ e_inv
    information[3, 3] = information[4, 4] = information[5, 5] = UNCONSTRAINED ** -2
    t = np.zeros(3) if position is None else np.asarray(position, dtype=float).reshape(3)
    noise = robust(gtsam.noiseModel.Gaussian.Information(information), robust_kernel)
    return gtsam.PriorFactorPose3(x_key, gtsam.Pose3(rot, t), noise)


def position_prior_factor(x_key: int, pose_or_position, sigma_xyz, sigma_rot=None):
    """A prior on the position (NED, m) or on the whole pose.

    - ``pose_or_position`` a (3,) NED position: GPSFactor, e = p_k − p (NED),
      σ = sigma_xyz per NED axis; the attitude is not touched.
    - a gtsam.Pose3: PriorFactorPose3 with σ = [sigma_rot (3, body axes, rad),
      sigma_xyz (3)]; the translation error of a Pose3 prior is in the prior's
      body axes, so sigma_xyz must be isotropic unless the rotation is identity
      (a non-isotropic σ is rotated: sqrt info diag(1/σ) R). ``sigma_rot``
      defaults to 1e6 (position only).
    """
    sxyz = np.broadcast_to(np.asarray(sigma_xyz, dtype=float), (3,))
    if not isinstance(pose_or_position, gtsam.Pose3):
        p = np.asarray(pose_or_position, dtype=float).reshape(3)
        return gtsam.GPSFactor(x_key, p, gtsam.noiseModel.Diagonal.Sigmas(sxyz.copy()))
    pose = pose_or_position
    srot = np.broadcast_to(np.asarray(UNCONSTRAINED if sigma_rot is None else sigma_rot, dtype=float), (3,))
    sqrt_info = np.zeros((6, 6))
    sqrt_info[:3, :3] = np.diag(1.0 / srot)
    sqrt_info[3:, 3:] = pose.rotation().matrix() / sxyz[:, None]
    return gtsam.PriorFactorPose3(x_key, pose, sqrt_information(sqrt_info))
