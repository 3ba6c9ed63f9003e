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
"""

from __future__ import annotations

import gtsam
import numpy as np

from .robust import gaussian_ned, robust


def _matrix(R_nb) -> np.ndarray:
    return np.asarray(R_nb.matrix() if isinstance(R_nb, gtsam.Rot3) else R_nb, dtype=float)


def water_track_factor(v_key: int, c_key: int, R_nb, v_wt_body, sigma_body,
                       robust_kernel: str | None = None, robust_k: float | None = None
                       ) -> gtsam.BetweenFactorVector:
    """e = V_k − C_j − R_nb v_wt (NED, m/s): BetweenFactorVector(C_j, V_k, R_nb v_wt)."""
    R = _matrix(R_nb)
    noise = robust(gaussian_ned(R, sigma_body), robust_kernel, robust_k)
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
    noise = robust(gaussian_ned(R, sigma_body), robust_kernel, robust_k)
    return gtsam.BetweenFactorVector(v_key, c_key, R @ np.asarray(u_rel_body, dtype=float).reshape(3), noise)


def adcp_bin_depth(vehicle_depth, R_nb, bin_range) -> np.ndarray:
    """Depth (m) of a bin at signed range r along body z: z_k + r (R_nb)[2, 2].

    r > 0 for a down-looking ADCP, r < 0 for up-looking. ``R_nb`` (3, 3) or
    (N, 3, 3) with ``vehicle_depth`` (N,).
    """
    R = np.asarray(R_nb, dtype=float)
    return np.asarray(vehicle_depth, dtype=float) + np.asarray(bin_range, dtype=float) * R[..., 2, 2]
