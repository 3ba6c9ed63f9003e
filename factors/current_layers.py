"""The current profile: one water-velocity variable per depth layer, and its priors.

The water column is cut into horizontal layers of thickness Δz from depth
``top``: layer j covers [top + jΔz, top + (j+1)Δz) and has one NED water velocity
over ground C_j (m/s). The thesis' flow-profile smoother (§5.3.5, Algorithm 1)
limits the step between consecutive current estimates to ±0.001 m/s per sample;
the graph's equivalent is a random walk in depth,

    C_{j+1} − C_j ~ N(0, σ_z² Δz)        e = C_{j+1} − C_j     (NED, m/s)

with σ_z in m/s/√m, and optionally a random walk in time for a current that is
re-visited later (tide), C_new − C_old ~ N(0, σ_t² Δt).
"""

from __future__ import annotations

import gtsam
import numpy as np

from .robust import robust


def layer_of_depth(depth, thickness: float, top: float = 0.0) -> np.ndarray:
    """Layer index j = floor((depth − top)/Δz) (int array); depths above ``top`` go to layer 0."""
    if thickness <= 0:
        raise ValueError("layer thickness must be positive")
    d = np.asarray(depth, dtype=float)
    return np.maximum(np.floor((d - top) / thickness), 0).astype(np.int64)


def layer_centre_depth(j, thickness: float, top: float = 0.0):
    """Depth (m, positive down) of the centre of layer j: top + (j + ½)Δz."""
    return top + (np.asarray(j, dtype=float) + 0.5) * thickness


def layer_smoothness_factor(c_j: int, c_j1: int, sigma_per_sqrt_m: float, thickness: float,
                            vertical_sigma: float | None = None,
                            robust_kernel: str | None = None) -> gtsam.BetweenFactorVector:
    """e = C_{j+1} − C_j (NED, m/s), σ = σ_z √Δz on north and east.

    The down component gets ``vertical_sigma`` (m/s, absolute, not per √m) if
    given, else the same σ_z √Δz.
    """
    if thickness <= 0:
        raise ValueError("layer thickness must be positive")
    horizontal = float(sigma_per_sqrt_m) * np.sqrt(float(thickness))
    down = horizontal if vertical_sigma is None else float(vertical_sigma)
    noise = robust(gtsam.noiseModel.Diagonal.Sigmas(np.array([horizontal, horizontal, down])), robust_kernel)
    return gtsam.BetweenFactorVector(c_j, c_j1, np.zeros(3), noise)


def current_time_walk_factor(c_old: int, c_new: int, sigma_per_sqrt_s, dt: float) -> gtsam.BetweenFactorVector:
    """e = C_new − C_old (NED, m/s), σ = σ_t √Δt per axis (σ_t in m/s/√s, scalar or (3,))."""
    if dt <= 0:
        raise ValueError("dt must be positive")
    sigma = np.broadcast_to(np.asarray(sigma_per_sqrt_s, dtype=float), (3,)) * np.sqrt(float(dt))
    return gtsam.BetweenFactorVector(c_old, c_new, np.zeros(3), gtsam.noiseModel.Diagonal.Sigmas(sigma))


def current_prior_factor(c_key: int, mean, sigma) -> gtsam.PriorFactorVector:
    """e = C_j − mean (NED, m/s), σ per axis (3,).

    A weak prior (e.g. σ = 2 m/s) keeps unobserved layers determined; a small
    down σ (e.g. 0.01 m/s) encodes "no vertical current".
    """
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (3,))
    return gtsam.PriorFactorVector(c_key, np.asarray(mean, dtype=float).reshape(3),
                                   gtsam.noiseModel.Diagonal.Sigmas(sigma.copy()))
