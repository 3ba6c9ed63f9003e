"""The current profile: one water-velocity variable per depth layer, and its priors.

The water column is cut into horizontal layers of thickness Δz from depth
``top``: layer j covers [top + jΔz, top + (j+1)Δz) and has one NED water velocity
over ground C_j (m/s). The thesis' flow-profile smoother (§5.3.5, Algorithm 1)
limits the step between consecutive current estimates to ±0.001 m/s per sample;
the graph's equivalent is a random walk in depth,

    C_{j+1} − C_j ~ N(0, σ_z² Δz)        e = C_{j+1} − C_j     (NED, m/s)

with σ_z in m/s/√m, and optionally a random walk in time for a current that is
re-visited later (tide), C_new − C_old ~ N(0, σ_t² Δt).

A current that changes in time at every depth together (a tide turning, a wind
drift building up) would need a new state per layer every few seconds. Instead the
current is split into the layer profile and a depth-uniform part T that walks in
time blocks b,

    c(z, t) = C_{j(z)} + T_{b(t)},   with [T, Ṫ] an integrated random walk
                                     (:func:`common_current_transition_factor`)

An ADCP sees other depths at the same time, so it separates the two: the shear
C_{j'} − C_j at one moment carries no T. The vehicle's velocity over ground V_k is
split as V_k = W_k + T_b (:func:`linear_sum_factor`), and the water-relative
factors (model velocity, water track, ADCP bins) act on W_k and C_j exactly as
they would on V_k and a layer current, so they stay two-key built-in factors
(robust kernels included); the split is one linear three-key factor per keyframe.
"""

from __future__ import annotations

import gtsam
import numpy as np

from .linear import linear_factor, linear_factors
from .robust import robust


def linear_sum_factor(out_key: int, in_keys, sigma: float, in_dims=None) -> gtsam.LinearContainerFactor:
    """e = x_out − Σ_i P_i x_in_i (3-vectors; P_i picks the first three entries of a longer input).

    For definitions with a small σ: V = W + T, Q = C + T (T the first half of the
    depth-uniform current's [T, Ṫ] state: ``in_dims`` (3, 6))."""
    return linear_sum_factors([out_key], [[int(k) for k in in_keys]], sigma, in_dims)[0]


def linear_sum_factors(out_keys, in_keys, sigma: float, in_dims=None) -> list:
    """:func:`linear_sum_factor` for many relations of one shape at once: ``out_keys`` (N,),
    ``in_keys`` (N, n_in), ``in_dims`` the input dimensions (the same for every relation)."""
    in_keys = np.asarray(in_keys, dtype=np.uint64).reshape(len(out_keys), -1)
    in_dims = [3] * in_keys.shape[1] if in_dims is None else [int(d) for d in in_dims]
    if not float(sigma) > 0:
        raise ValueError("sigma must be positive")
    keys = np.column_stack([np.asarray(out_keys, dtype=np.uint64), in_keys])
    return linear_factors(keys, [np.eye(3)] + [-np.eye(3, d) for d in in_dims], np.eye(3) / float(sigma))


def common_current_start_factor(t_key: int, sigma_current, sigma_rate) -> gtsam.PriorFactorVector:
    """e = [T_0, Ṫ_0] (NED m/s, m/s²), σ per axis: the layers carry the mean current, T its change."""
    sig = np.concatenate([np.broadcast_to(np.asarray(sigma_current, dtype=float), (3,)),
                          np.broadcast_to(np.asarray(sigma_rate, dtype=float), (3,))])
    return gtsam.PriorFactorVector(int(t_key), np.zeros(6), gtsam.noiseModel.Diagonal.Sigmas(sig.copy()))


def common_current_transition_factor(t_prev: int, t_next: int, dt: float, sigma_rate_walk: float
                                     ) -> gtsam.LinearContainerFactor:
    """The depth-uniform current's state s = [T, Ṫ] over Δt: e = s_next − F s_prev, e ~ N(0, Q).

    Ṫ performs a random walk (σ_r in m/s²/√s, a white-noise jerk), so over Δt::

        F = [[I, Δt I], [0, I]],    Q = σ_r² [[Δt³/3 I, Δt²/2 I], [Δt²/2 I, Δt I]]

    A current that changes at a steady rate (a tide over an hour) costs nothing.
    Two keys only, the previous block and the next, so a fixed-lag window that
    holds the last block keeps every key a new factor needs.
    """
    if not dt > 0:
        raise ValueError("dt must be positive")
    dt = float(dt)
    eye = np.eye(3)
    F = np.block([[eye, dt * eye], [np.zeros((3, 3)), eye]])
    q = float(sigma_rate_walk) ** 2
    Q = q * np.block([[dt ** 3 / 3.0 * eye, dt ** 2 / 2.0 * eye], [dt ** 2 / 2.0 * eye, dt * eye]])
    L = np.linalg.cholesky(Q)
    W = np.linalg.solve(L, np.eye(6))
    return linear_factor([(t_next, np.eye(6)), (t_prev, -F)], sqrt_information=W)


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
