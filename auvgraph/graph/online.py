"""Online smoother: iSAM2 (or a fixed-lag iSAM2) fed keyframe by keyframe.

At keyframe k the update adds exactly the factors that would have arrived
onboard by then (``GraphProblem.factor_step == k``) and the variables first seen
at k. New states are initialised from the smoother's own prediction: the pose and
velocity by the preintegrated IMU from the previous keyframe's current estimate
(``pim.predict``), a new current layer from the estimate of the layer the vehicle
is leaving. An independent dead reckoning would push every velocity over the
relinearisation threshold and make each update re-eliminate the whole chain
(GTSAM-NOTES.md).

At the end (full iSAM2 only) the estimate is relinearised once at itself (an
iSAM2 with threshold 0 given the whole graph: one Gauss–Newton step), because the
loose per-type relinearisation thresholds leave stale IRLS weights on robust
factors (tamar-m1 with Huber: 0.08 m from batch before, 5 mm after; without a
robust kernel 3 mm before). ``OnlineSolution.incremental_position`` keeps the
estimate before that step.

After each update the causal estimate of X(k), V(k) — what the vehicle knew at
t_k — is recorded; its 1-σ comes from ``marginalCovariance`` every
``sigma_every`` updates (the call costs more than the update itself on long
chains). Per-update latency (update + estimate) is recorded.

Fixed-lag: ``gtsam.IncrementalFixedLagSmoother(lag)`` marginalises variables whose
last timestamp is older than ``lag`` seconds, so memory and latency stay flat.
Every variable touched by a step's factors gets that step's timestamp (a current
layer in use stays in the window). Factors that would touch an already
marginalised variable (a layer revisited after the lag) are dropped and counted.
The "final" fixed-lag estimate of a keyframe is its estimate when it leaves the
window.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from auvgraph.graph.assembly import GraphProblem
from factors.keys import B, C, V, X


@dataclass
class OnlineSolution:
    """What the online smoother knew at each keyframe, and at the end."""

    causal_position: np.ndarray       # (K,3) NED, estimate of X(k) right after update k
    causal_velocity: np.ndarray       # (K,3)
    causal_sigma: np.ndarray          # (K,3) 1-σ NED (NaN where not computed)
    final_values: gtsam.Values        # estimate after the last update (window only for fixed lag)
    final_position: np.ndarray        # (K,3)
    final_velocity: np.ndarray        # (K,3)
    latency_ms: np.ndarray            # (K,) wall time of each update step
    dropped_factors: int = 0
    lag_s: float | None = None
    extra_updates: int = 0
    final_current: dict = field(default_factory=dict)  # layer state -> (3,) estimate
    incremental_position: np.ndarray | None = None  # (K,3) before the final relinearisation step


#: Per-type relinearisation thresholds (tangent-space units; Pose3 is [rotation, translation]).
RELINEARIZE_THRESHOLDS = {
    "x": [3e-5, 3e-5, 3e-5, 0.5, 0.5, 0.5],
    "v": [0.1, 0.1, 0.1],
    "b": [1e-3, 1e-3, 1e-3, 1e-5, 1e-5, 1e-5],
    "c": [0.1, 0.1, 0.1],
}


def isam2_params(relinearize_threshold: float | dict | None = None, relinearize_skip: int = 1) -> gtsam.ISAM2Params:
    """iSAM2 with QR factorisation (GTSAM-NOTES: Cholesky fails on these chains).

    Relinearisation thresholds per variable type (``relinearize_threshold`` None):
    the strong nonlinearity of this graph is the rotation, through R_0ᵀ in the
    ImuFactor: a rotation change δθ moves the predicted velocity by δθ·gΔt
    (5 mm/s per 1e-3 rad at Δt = 0.5 s), so rotations relinearise at 3e-5 rad
    (below the INS attitude σ); positions, velocities, biases and currents enter
    linearly given the rotation, so their thresholds are loose (0.5 m, 0.1 m/s,
    0.1 m/s). With one scalar threshold (0.01) every arrival of new current
    information moved the whole chain over it and each update re-eliminated most
    of the tree (median 3.3 ms vs 1.5 ms per update on a 100-keyframe test
    descent; the final estimate matched batch to 0.025 m vs 0.027 m here). A float
    sets one threshold for all.
    """
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    if relinearize_threshold is None:
        relinearize_threshold = RELINEARIZE_THRESHOLDS
    if isinstance(relinearize_threshold, dict):
        thresholds = gtsam.ISAM2ThresholdMap()
        for symbol, value in relinearize_threshold.items():
            thresholds.insert((symbol, np.asarray(value, dtype=float)))
        params.setRelinearizeThreshold(thresholds)
    else:
        params.setRelinearizeThreshold(float(relinearize_threshold))
    params.relinearizeSkip = int(relinearize_skip)
    return params


def _step_slices(problem: GraphProblem) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(problem.factor_step, kind="stable")
    bounds = np.searchsorted(problem.factor_step[order], np.arange(problem.n_keyframes + 1))
    return order, bounds


def solve_online(problem: GraphProblem, lag_s: float | None = None, sigma_every: int = 1,
                 final_iterations: int = 5, relinearize_threshold: float | dict | None = None,
                 final_relinearize: bool = True) -> OnlineSolution:
    """Feed ``problem`` to iSAM2 (``lag_s`` None) or a fixed-lag smoother, keyframe by keyframe."""
    K = problem.n_keyframes
    params = isam2_params(relinearize_threshold)
    fixed_lag = lag_s is not None
    smoother = gtsam.IncrementalFixedLagSmoother(float(lag_s), params) if fixed_lag else gtsam.ISAM2(params)
    order, bounds = _step_slices(problem)
    new_keys_at: dict[int, list[int]] = {}
    for key, step in problem.key_step.items():
        new_keys_at.setdefault(int(step), []).append(int(key))
    init = problem.initial
    t_kf = problem.t_kf
    bias_of = problem.bias_of_keyframe
    layer_of = problem.layer_state_of_keyframe

    causal_p = np.full((K, 3), np.nan)
    causal_v = np.full((K, 3), np.nan)
    causal_s = np.full((K, 3), np.nan)
    final_p = np.full((K, 3), np.nan)
    final_v = np.full((K, 3), np.nan)
    latency = np.zeros(K)
    last_touch: dict[int, float] = {}
    dropped = 0
    prev_nav: gtsam.NavState | None = None
    prev_bias = gtsam.imuBias.ConstantBias()
    current_guess: dict[int, np.ndarray] = {}
    oldest_kept = 0  # fixed lag: keyframes before this have left the window

    for k in range(K):
        start = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        stamps: dict[int, float] = {}
        for key in new_keys_at.get(k, []):
            values.insert(key, _initial_guess(key, k, init, prev_nav, prev_bias, problem, current_guess))
        for i in order[bounds[k]:bounds[k + 1]]:
            factor = problem.graph.at(int(i))
            keys = factor.keys()
            if fixed_lag and any(key in last_touch and last_touch[key] < t_kf[k] - lag_s for key in keys):
                dropped += 1
                continue
            graph.add(factor)
            for key in keys:
                stamps[key] = t_kf[k]
        if fixed_lag:
            last_touch.update(stamps)
            smoother.update(graph, values, stamps)
            est = smoother
        else:
            smoother.update(graph, values)
            est = smoother
        pose = est.calculateEstimatePose3(X(k))
        vel = est.calculateEstimateVector(V(k))
        bias = est.calculateEstimateConstantBias(B(int(bias_of[k])))
        causal_p[k] = pose.translation()
        causal_v[k] = vel
        if sigma_every and k % sigma_every == 0:
            try:
                cov = smoother.marginalCovariance(X(k))[3:6, 3:6]
            except RuntimeError:  # nearly indeterminate at this step: sigma stays NaN
                cov = None
            if cov is not None:
                R = pose.rotation().matrix()
                causal_s[k] = np.sqrt(np.diag(R @ cov @ R.T))
        prev_nav = gtsam.NavState(pose, vel)
        prev_bias = bias
        if layer_of[k] >= 0:
            current_guess[int(layer_of[k])] = est.calculateEstimateVector(C(int(layer_of[k])))
        if fixed_lag:
            # keyframes about to leave the window: record their smoothed estimate
            while oldest_kept < k and t_kf[oldest_kept] < t_kf[k] - 0.9 * lag_s:
                final_p[oldest_kept] = est.calculateEstimatePose3(X(oldest_kept)).translation()
                final_v[oldest_kept] = est.calculateEstimateVector(V(oldest_kept))
                oldest_kept += 1
        latency[k] = 1e3 * (time.perf_counter() - start)

    extra = 0
    incremental_values = None
    if not fixed_lag:
        for _ in range(final_iterations):
            smoother.update()
            extra += 1
        if final_relinearize:
            # End of mission: relinearise every variable once at the online estimate
            # (an iSAM2 with threshold 0 given the whole graph = one Gauss-Newton step).
            # Needed with robust kernels: iSAM2 keeps each factor's IRLS weight from its
            # linearisation point, and loose per-type thresholds leave some stale.
            incremental_values = smoother.calculateEstimate()
            polish = gtsam.ISAM2(isam2_params(0.0))
            polish.update(problem.graph, incremental_values)
            for _ in range(2):
                polish.update()
                extra += 1
            smoother = polish
    values = smoother.calculateEstimate()
    for k in range(oldest_kept, K):
        final_p[k] = values.atPose3(X(k)).translation()
        final_v[k] = values.atVector(V(k))
    incremental_p = None
    if incremental_values is not None:
        incremental_p = np.array([incremental_values.atPose3(X(k)).translation() for k in range(K)])
    currents = {}
    for s in problem.layer_states:
        if values.exists(C(int(s))):
            currents[int(s)] = values.atVector(C(int(s)))
    return OnlineSolution(causal_position=causal_p, causal_velocity=causal_v, causal_sigma=causal_s,
                          final_values=values, final_position=final_p, final_velocity=final_v,
                          latency_ms=latency, dropped_factors=dropped, lag_s=lag_s,
                          extra_updates=extra, final_current=currents, incremental_position=incremental_p)


def _initial_guess(key: int, k: int, init: gtsam.Values, prev_nav, prev_bias, problem: GraphProblem,
                   current_guess: dict):
    """The smoother's own prediction for a variable first seen at keyframe k."""
    sym = gtsam.Symbol(key)
    ch = chr(sym.chr())
    if ch == "x" or ch == "v":
        if prev_nav is None or k == 0:
            return init.atPose3(key) if ch == "x" else init.atVector(key)
        nav = problem.imu_pims[k - 1].predict(prev_nav, prev_bias)
        if ch == "x":
            # attitude from the INS log (tighter than the prediction)
            return gtsam.Pose3(gtsam.Rot3(problem.R_nb[k]), nav.position())
        return nav.velocity()
    if ch == "b":
        return prev_bias
    if ch == "c":
        # the layer the vehicle is leaving (or any estimated one) is the best guess
        prev_state = int(problem.layer_state_of_keyframe[k - 1]) if k > 0 else -1
        if prev_state in current_guess:
            return np.array(current_guess[prev_state])
        return init.atVector(key)
    raise ValueError(f"unexpected key {sym}")
