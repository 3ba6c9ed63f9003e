"""Water-relative velocity measurements: DVL water track and ADCP bins.

Both measure the vehicle's velocity relative to water, in body axes, rotated to
NED with the measured INS attitude R_nb (treated as known, as in
model_velocity.py).

- DVL water track (thesis §5.4: ±0.3 m/s, prone to bubbles and outages): the
  water at the vehicle, layer j, is left behind at v_wt:

      V_k = C_j + R_nb v_wt            e = V_k − C_j − R_nb v_wt      (NED, m/s)

- ADCP bin (1200 kHz, 0.5 m bins, ±0.1 m/s, thesis Table 5.1): the water in a bin
  at range r along body z (up- or down-looking) moves relative to the vehicle at
  u_rel, so the water of the bin's layer j' is

      C_j' = V_k + R_nb u_rel          e = C_j' − V_k − R_nb u_rel     (NED, m/s)

  The bin's depth is z_k + (R_nb [0, 0, r])_down (:func:`adcp_bin_depth`).

Body-axes σ are rotated to NED, Σ = R_nb diag(σ²) R_nbᵀ; the usual isotropic σ gives
σ² I (GTSAM's Isotropic model, nothing to factor). :func:`water_track_factors` and
:func:`adcp_bin_factors` make the factors of many pings at once (the batch
assembly's ~30 000 ADCP groups on an hour).
"""

from __future__ import annotations

import gtsam
import numpy as np

from .robust import gaussian_ned, robust


def _matrix(R_nb) -> np.ndarray:
    return np.asarray(R_nb.matrix() if isinstance(R_nb, gtsam.Rot3) else R_nb, dtype=float)


def _noise(R: np.ndarray, sigma_body, robust_kernel, robust_k) -> gtsam.noiseModel.Base:
    """Body-axes σ rotated to NED: R diag(σ²) Rᵀ, which for the usual isotropic σ is σ² I
    whatever R (an Isotropic model: no matrix to factor per factor)."""
    sigma = np.broadcast_to(np.asarray(sigma_body, dtype=float), (3,))
    if sigma[0] == sigma[1] == sigma[2] and sigma[0] > 0:
        base = gtsam.noiseModel.Isotropic.Sigma(3, float(sigma[0]))
    else:
        base = gaussian_ned(R, sigma)
    return robust(base, robust_kernel, robust_k)


def water_track_factor(v_key: int, c_key: int, R_nb, v_wt_body, sigma_body,
                       robust_kernel: str | None = None, robust_k: float | None = None
                       ) -> gtsam.BetweenFactorVector:
    """e = V_k − C_j − R_nb v_wt (NED, m/s): BetweenFactorVector(C_j, V_k, R_nb v_wt)."""
    R = _matrix(R_nb)
    noise = _noise(R, sigma_body, robust_kernel, robust_k)
    return gtsam.BetweenFactorVector(c_key, v_key, R @ np.asarray(v_wt_body, dtype=float).reshape(3), noise)


def adcp_bin_factor(v_key: int, c_key: int, R_nb, u_rel_body, sigma_body,
                    robust_kernel: str | None = None, robust_k: float | None = None
                    ) -> gtsam.BetweenFactorVector:
    """e = C_j' − V_k − R_nb u_rel (NED, m/s): BetweenFactorVector(V_k, C_j', R_nb u_rel).

    ``u_rel_body`` is the bin's water velocity relative to the vehicle in body
    axes (an ADCP reports the water's velocity; a DVL water track reports the
    vehicle's, the opposite sign).
    """
    R = _matrix(R_nb)
    noise = _noise(R, sigma_body, robust_kernel, robust_k)
    return gtsam.BetweenFactorVector(v_key, c_key, R @ np.asarray(u_rel_body, dtype=float).reshape(3), noise)


def water_track_factors(v_keys, c_keys, R_nb: np.ndarray, v_wt_body: np.ndarray, sigma_body: np.ndarray,
                        robust_kernel: str | None = None, robust_k: float | None = None) -> list:
    """:func:`water_track_factor` of N pings at once: keys (N,), R_nb (N,3,3), v_wt_body and
    sigma_body (N,3); the rotations done in one array operation."""
    return [gtsam.BetweenFactorVector(c, v, m, noise) for v, c, m, noise in
            zip(v_keys, c_keys, _rotated(R_nb, v_wt_body), _noises(R_nb, sigma_body, robust_kernel, robust_k))]


def adcp_bin_factors(v_keys, c_keys, R_nb: np.ndarray, u_rel_body: np.ndarray, sigma_body: np.ndarray,
                     robust_kernel: str | None = None, robust_k: float | None = None) -> list:
    """:func:`adcp_bin_factor` of N (ping, layer) groups at once: keys (N,), R_nb (N,3,3),
    u_rel_body and sigma_body (N,3); the rotations done in one array operation."""
    return [gtsam.BetweenFactorVector(v, c, m, noise) for v, c, m, noise in
            zip(v_keys, c_keys, _rotated(R_nb, u_rel_body), _noises(R_nb, sigma_body, robust_kernel, robust_k))]


def _rotated(R_nb: np.ndarray, x_body: np.ndarray) -> np.ndarray:
    """R_nb x (N,3) for R_nb (N,3,3) and x (N,3)."""
    R = np.asarray(R_nb, dtype=float).reshape(-1, 3, 3)
    return np.matmul(R, np.asarray(x_body, dtype=float).reshape(-1, 3, 1))[:, :, 0]


def _noises(R_nb: np.ndarray, sigma_body: np.ndarray, robust_kernel, robust_k) -> list:
    """The noise model of each row (as :func:`_noise`)."""
    R = np.asarray(R_nb, dtype=float).reshape(-1, 3, 3)
    sigma = np.broadcast_to(np.asarray(sigma_body, dtype=float), (len(R), 3))
    iso = (sigma[:, 0] == sigma[:, 1]) & (sigma[:, 1] == sigma[:, 2]) & (sigma[:, 0] > 0)
    Isotropic = gtsam.noiseModel.Isotropic.Sigma
    return [robust(Isotropic(3, s) if ok else gaussian_ned(Ri, si), robust_kernel, robust_k)
            for Ri, si, s, ok in zip(R, sigma, sigma[:, 0].tolist(), iso.tolist())]


def adcp_bin_depth(vehicle_depth, R_nb, bin_range) -> np.ndarray:
    """Depth (m) of a bin at signed range r along body z: z_k + r (R_nb)[2, 2].

    r > 0 for a down-looking ADCP, r < 0 for up-looking. ``R_nb`` (3, 3) or
    (N, 3, 3) with ``vehicle_depth`` (N,).
    """
    R = np.asarray(R_nb, dtype=float)
    return np.asarray(vehicle_depth, dtype=float) + np.asarray(bin_range, dtype=float) * R[..., 2, 2]
