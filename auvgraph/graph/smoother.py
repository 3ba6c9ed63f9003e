"""``--method graph``: the factor-graph smoother end to end, ``solve(mission, model, options)``.

Builds the graph (:mod:`auvgraph.graph.assembly`), solves it in batch, and turns
the estimate into an :class:`auvgraph.io.results.Result`: the trajectory at the
keyframe times with 1-σ NED position sigmas, the current profile of the visited
layers, a summary and the diagnostics listed in docs/design.md.

Online (``options.online``): the mission's rows go through the streaming navigator
(:mod:`auvgraph.graph.navigator`), the one online path. ``causal.csv`` is what the
vehicle knew at each keyframe time; ``trajectory.csv`` the smoothed solution (full
iSAM2: this module's batch solve of every row received; fixed lag: each keyframe's
estimate when it left the window, with its causal sigma, a conservative bound).
"""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np

from auvgraph.errors import InsufficientDataError
from auvgraph.events import bottom_lock_time
from auvgraph.graph import batch as batch_solver
from auvgraph.graph import false_lock, verdict
from auvgraph.graph.assembly import (
    FaultChecks,
    GraphProblem,
    build_graph,
    common_current_start,
    reported_states,
    start_prior_factors,
)
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.keyframes import nearest_keyframe, rotations_at, time_runs
from auvgraph.graph.streams import dvl as dvl_stream
from auvgraph.io.results import Result
from auvgraph.io.tables import CURRENT_COLUMNS, TRAJECTORY_COLUMNS, Table
from factors.keys import A, C, T, V, W, X

#: Measurement types whose large residuals are reported as down-weighted by the robust kernel.
MEASUREMENT_TYPES = ("gps", "depth", "dvl", "water_track", "adcp", "model_velocity")
#: Whitened residual norm above which a measurement is listed as down-weighted.
DOWNWEIGHT_REPORT_SIGMAS = 3.0


def solve(mission, model, options, checks: FaultChecks = FaultChecks()) -> Result:
    """Smooth ``mission`` with the factor graph; batch unless ``options.online``.

    Online, the rows go through :class:`auvgraph.graph.navigator.Navigator` in time
    order (causal checks, ``causal.csv`` the onboard estimate); its smoothed solution
    is this batch solve on every row (full iSAM2) or the fixed-lag window estimates.

    Batch: the graph is built once with every usable DVL ping
    (:func:`build_and_gate`); the false-lock pre-pass is a sub-graph of it (its
    factors less the DVL ones, :func:`false_lock_prepass`); the rejected pings stay
    out of the solve and are reported. The solve starts from the built initial
    values, not from the pre-pass solution (:func:`start_values`, measured in
    docs/design.md: it saved no iteration on bluewater-1h or a survey day and moved
    the results by up to the solver's stopping tolerance, 1.5 cm on tamar-m4).
    Raises InsufficientDataError when the data cannot determine a solution.
    """
    config = GraphConfig.from_mission(mission, options, model)
    if options is not None and getattr(options, "online", False):
        # onboard: the mission's rows pushed in time order through the streaming navigator
        from auvgraph.graph.navigator import run_mission

        return run_mission(mission, model, options, checks=checks, lag_s=getattr(options, "fixed_lag_s", None),
                           config=config)[1]
    problem, _ = build_and_gate(mission, model, config, checks)
    return solve_problem(mission, problem, options)


@dataclasses.dataclass
class PrePass:
    """The DVL false-lock pre-pass on the one graph (:func:`false_lock_prepass`).

    ``exclude``: bool per ``dvl.csv`` row, rejected (None: nothing was tested);
    ``reports``: the ``rejected`` records; ``values``: the pre-pass solution (the
    keys of its windows' sub-graphs; None when it was not solved); ``factors``: the
    size of those sub-graphs together; ``windows``: their (first, last) keyframes;
    ``iterations``: Gauss–Newton's, summed over the windows; ``rebuilt``: the graph
    was built again without the rejected pings (:func:`build_and_gate`)."""

    exclude: np.ndarray | None = None
    reports: list = dataclasses.field(default_factory=list)
    values: gtsam.Values | None = None
    factors: int = 0
    windows: list = dataclasses.field(default_factory=list)
    iterations: int = 0
    rebuilt: bool = False


def build_and_gate(mission, model, config: GraphConfig, checks: FaultChecks = FaultChecks()
                   ) -> tuple[GraphProblem, PrePass]:
    """One graph, built once, and its false-lock pre-pass (issue 18).

    The graph is built with every usable DVL ping; :func:`false_lock_prepass` solves
    its sub-graph without the DVL factors and judges the pings. Where nothing is
    rejected (nearly every mission) that graph is the one solved: it is the graph
    the two builds gave before. Where the gate rejects pings, the graph is built
    once more with ``dvl_exclude``: the rejected pings were seen by what the build
    derives from the pings in use (the model check, which measures the model error
    against the bottom track; the ADCP thinning on the lock times; the initial
    velocity), and a false lock there is not harmless (a run half false, half true
    in one depth band reads as model error and inflates the model's σ). The
    keyframes stay at every usable ping (a rejected ping's keyframe is a keyframe
    without a DVL factor), so the pre-pass solution maps onto the rebuilt graph key
    by key. Returns (the problem to solve, the pre-pass)."""
    problem = build_graph(mission, model, config, checks=checks)
    gate = false_lock_prepass(mission, problem, checks)
    if gate.exclude is not None and gate.exclude.any():
        problem = build_graph(mission, model, config, checks=checks, dvl_exclude=gate.exclude,
                              dvl_exclude_reports=gate.reports)
        gate.rebuilt = True
    return problem, gate


def dvl_false_lock_gate(mission, model, config: GraphConfig, checks: FaultChecks = FaultChecks()
                        ) -> tuple[np.ndarray | None, list[dict]]:
    """(bool per ``dvl.csv`` row: rejected, or None; the ``rejected`` records): the graph
    built with every usable ping and :func:`false_lock_prepass` on it (the studies'
    and tests' entry point; :func:`solve` keeps the graph and the pre-pass solution)."""
    if checks.dvl_gate_chi2 is None or not mission.has("dvl") or len(mission.dvl) == 0:
        return None, []
    gate = false_lock_prepass(mission, build_graph(mission, model, config, checks=checks), checks)
    return gate.exclude, gate.reports


#: Surface GPS fixes closer than this (s) belong to one surface run (a pre-pass window starts at a run).
GPS_RUN_GAP_S = 60.0
#: Factor types that are a prior on one long-lived variable (a bias, a layer state, the calibration):
#: a pre-pass window that uses such a variable from before its start keeps its prior.
_BOUNDARY_PRIORS = ("current_prior", "model_calibration_prior", "bias_prior", "common_current_prior")


def prepass_windows(problem: GraphProblem, t_first: np.ndarray, t_last: np.ndarray) -> list[tuple[int, int]]:
    """(k0, k1) keyframe windows of the pre-pass, one per tested segment (its first and
    last tested ping times), overlapping ones merged.

    A window runs from the start of the last surface GPS run before the segment
    (fixes less than :data:`GPS_RUN_GAP_S` apart; the mission's start for the first
    run) to the keyframe 1 s after the segment's last tested ping. A single descent
    therefore has one window from the first keyframe, the span the pre-pass always
    had; a survey day has one per dive, so the pre-pass grows with the number of
    dives, not with the square of the day (each window's solve is one dive's)."""
    t_kf = problem.t_kf
    gps_t = np.sort(problem.factor_time[np.asarray(problem.factor_type) == "gps"])
    starts = gps_t[np.concatenate([[0], np.flatnonzero(np.diff(gps_t) > GPS_RUN_GAP_S) + 1])] if gps_t.size \
        else np.zeros(0)
    out: list[list[int]] = []
    for a, b in sorted(zip(np.asarray(t_first, float).tolist(), np.asarray(t_last, float).tolist())):
        j = int(np.searchsorted(starts, a, side="right")) - 1
        k0 = 0 if j <= 0 else max(int(np.searchsorted(t_kf, starts[j], side="right")) - 1, 0)
        k1 = int(np.searchsorted(t_kf, b + 1.0, side="right")) - 1
        if k1 < k0 + 1:
            continue
        if out and k0 <= out[-1][1]:
            out[-1][1] = max(out[-1][1], k1)
        else:
            out.append([k0, k1])
    return [(a, b) for a, b in out]


def prepass_factors(problem: GraphProblem, k1: int, k0: int = 0) -> np.ndarray:
    """Graph indices of the pre-pass sub-graph of keyframes ``k0``..``k1``: every factor of
    ``problem`` but the DVL ones whose step (the keyframe from which all its variables
    exist) lies in the window; from a window that starts later than the first
    keyframe, also not those that touch a keyframe's pose or velocity before ``k0``."""
    step = np.asarray(problem.factor_step)
    keep = (step <= int(k1)) & (step >= int(k0))
    keep[np.asarray(problem.dvl_factor_index, dtype=np.int64)] = False
    idx = np.flatnonzero(keep)
    if k0 > 0:
        ks = problem.key_step
        graph = problem.graph
        per_keyframe = {ord("x"), ord("v"), ord("w")}
        early = lambda key: ks.get(key, 0) < k0 and gtsam.Symbol(key).chr() in per_keyframe  # noqa: E731
        idx = np.array([i for i in idx.tolist() if not any(early(key) for key in graph.at(i).keys())],
                       dtype=np.int64)
    return idx


def boundary_priors(problem: GraphProblem) -> dict:
    """The one-key priors of the long-lived variables (bias, layer state, T block, calibration),
    by key: what a window that starts later keeps of them (:func:`prepass_problem`). One pass over
    the graph's factor types, so the pre-pass makes it once for all its windows, not per window
    (an 8 h day: 546 052 factors, eight windows)."""
    priors = {}
    for i in np.flatnonzero(np.isin(np.asarray(problem.factor_type), _BOUNDARY_PRIORS)).tolist():
        f = problem.graph.at(i)
        keys = f.keys()
        if len(keys) == 1:
            priors[int(keys[0])] = f
    return priors


def prepass_problem(problem: GraphProblem, k1: int, k0: int = 0, mission=None, priors: dict | None = None
                    ) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The pre-pass sub-graph of keyframes ``k0``..``k1`` (:func:`prepass_factors`) and its
    initial values (the built ones).

    A window from a later keyframe (``k0`` > 0) starts as a mission does: weak start
    priors on X(k0), V(k0) (:func:`~auvgraph.graph.assembly.emit_start_priors`), and
    each long-lived variable from before it (bias, layer state, T block, calibration)
    keeps its own prior or, where it has none of its own (a bias or T block linked to
    the previous one), the first one's (the sensor's specification; T starting
    afresh). The window's initial positions are shifted to pass through its first
    GPS fix (``mission``), as the built ones pass through the mission's first.
    ``priors``: :func:`boundary_priors` of ``problem`` (made here when not given)."""
    graph = gtsam.NonlinearFactorGraph()
    for i in prepass_factors(problem, k1, k0).tolist():
        graph.add(problem.graph.at(i))
    used = np.unique(np.asarray(graph.keyVector(), dtype=np.uint64))
    values = problem.initial.extract(used.tolist())   # the window's keys only (a copy of the day's is O(day))
    if k0 <= 0:
        return graph, values
    if priors is None:
        priors = boundary_priors(problem)
    first_bias = next((f for k, f in priors.items() if gtsam.Symbol(k).chr() == ord("b")), None)
    cfg = problem.config
    for key in used.tolist():
        if problem.key_step.get(int(key), 0) >= k0:
            continue
        kind = chr(gtsam.Symbol(int(key)).chr())
        if int(key) in priors:
            graph.add(priors[int(key)])
        elif kind == "b" and first_bias is not None:
            graph.add(gtsam.PriorFactorConstantBias(int(key), gtsam.imuBias.ConstantBias(), first_bias.noiseModel()))
        elif kind == "t" and cfg is not None:
            graph.add(common_current_start(cfg, int(key)))
    if mission is not None and mission.has("gps"):
        g = mission.gps
        inside = np.flatnonzero((g.t >= problem.t_kf[k0]) & (g.t <= problem.t_kf[k1]))
        fix = [i for i in inside.tolist() if np.isfinite(g["north"][i]) and np.isfinite(g["east"][i])]
        if fix:
            i = fix[0]
            k, _ = nearest_keyframe(problem.t_kf, np.array([g.t[i]]))
            off = np.array([g["north"][i], g["east"][i], 0.0]) - values.atPose3(X(int(k[0]))).translation()
            off[2] = 0.0
            for kk in range(k0, k1 + 1):
                if values.exists(X(kk)):
                    P = values.atPose3(X(kk))
                    values.update(X(kk), gtsam.Pose3(P.rotation(), P.translation() + off))
    # the weak start priors of a mission's first keyframe, on the window's first
    for f in start_prior_factors(k0, values.atPose3(X(k0)).translation(), values.atVector(V(k0))):
        graph.add(f)
    return graph, values


def false_lock_prepass(mission, problem: GraphProblem, checks: FaultChecks = FaultChecks()) -> PrePass:
    """Reject DVL pings that are valid = 1 but read the water, not the ground (a false lock).

    Pre-pass: the sub-graph of ``problem`` (built with every usable ping) without the
    DVL factors is solved (batch) over each window of :func:`prepass_windows` (from
    the surface GPS run before a tested segment to the keyframe after its last ping
    judged; one window from the first keyframe on a single descent). It gives, at
    each ping, the predicted ground velocity V̂ and the current Ĉ of its layer with
    their marginal covariances, the vehicle's positions and depths. Every valid ping
    of the windows goes, with those, its water-track ping (if any) and its altitude,
    to the rule of :mod:`auvgraph.graph.false_lock` (velocity, altitude and
    persistence evidence per segment of pings, rejected above
    ``checks.dvl_gate_likelihood_ratio``); the seabed bounds are the vehicle's depths
    in the windows. The pings judged are the first ``checks.dvl_gate_window_s`` of
    each segment: a false lock starts where the beams first report valid or jump to
    another target; a segment that begins as a true lock is then carried by the DVL
    factors' robust kernel, and a long survey under bottom lock costs little.

    Returns a :class:`PrePass`: (bool per dvl.csv row: rejected; None when nothing
    was tested), the ``rejected`` records, one per rejected segment with its
    evidence, and the pre-pass solution. The online navigator applies the same rule
    causally (its own prediction, the data so far).
    """
    if checks.dvl_gate_chi2 is None or not mission.has("dvl") or len(mission.dvl) == 0:
        return PrePass()
    config = problem.config
    d = mission.dvl
    vb_all = d.as_array("vx", "vy", "vz")
    rows = np.flatnonzero(dvl_stream.usable(d["valid"], vb_all))
    if rows.size == 0:
        return PrePass()
    att = mission.attitude
    R = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], d.t[rows])
    v_ned = np.einsum("kij,kj->ki", R, vb_all[rows])
    bottom = dvl_stream.bottom_depth(mission, d.t[rows], d["altitude"][rows])
    # the depth sensor's part of the implied seabed's σ
    bottom_sigma = config.depth_sigma(np.nan_to_num(dvl_stream.depth_at(mission, d.t[rows])))
    seg = false_lock.segments(d.t[rows], bottom, v_ned, checks, np.hypot(checks.dvl_gate_altitude_sigma_m,
                                                                          bottom_sigma))
    tested = dvl_stream.segment_onsets(d.t[rows], seg, checks.dvl_gate_window_s)
    t_all = d.t[rows]
    labels, first = np.unique(seg[tested], return_index=True)
    last = np.array([t_all[tested][seg[tested] == s][-1] for s in labels])   # a few segments
    windows = prepass_windows(problem, t_all[tested][first], last)
    t_kf = problem.t_kf
    span = np.zeros(len(rows), bool)
    for k0, k1 in windows:
        span |= (t_all >= t_kf[k0]) & (t_all <= t_kf[k1])
    if not (span & tested).any():
        return PrePass()
    rows, R, v_ned, bottom, tested = rows[span], R[span], v_ned[span], bottom[span], tested[span]
    bottom_sigma, seg = bottom_sigma[span], seg[span]
    t = d.t[rows]
    k_of, shift = nearest_keyframe(t_kf, t)
    n = len(rows)
    v_hat, c_hat = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    P_v, P_c = np.full((n, 3, 3), np.nan), np.full((n, 3, 3), np.nan)
    spread = np.zeros(n)
    # no current state (no model, no water track, no ADCP): the current is unknown (the broad σ)
    broad = checks.dvl_gate_current_broad * (problem.model_check.envelope if problem.model_check is not None
                                             else verdict.speed_envelope(mission))
    sig = dvl_stream.sigma(config, vb_all[rows], shift)
    R_kf = problem.R_nb[k_of]
    model_cov = np.full((n, 3, 3), np.nan)
    if problem.has_model:
        rms = np.asarray(config.model_velocity_rms, dtype=float)
        model_cov = np.einsum("kij,j,klj->kil", R_kf, rms ** 2, R_kf)
    position = np.full((len(t_kf), 3), np.nan)
    bounds = []
    solution = gtsam.Values()
    n_factors = iterations = 0
    priors = boundary_priors(problem) if any(k0 > 0 for k0, _ in windows) else None   # (only those need it)
    for k0, k1 in windows:
        graph, initial = prepass_problem(problem, k1, k0, mission, priors)
        # The prediction only has to be good to a fraction of its own sigma: a looser stop, and the
        # point where Cholesky stops checked by one more Cholesky elimination, not QR (whose tree the
        # main solve's sigmas need; here ~6x a Cholesky one, for marginals that agree to 5e-7 relative)
        pre = _optimise(mission, graph, initial, step_tol=0.1, check="cholesky")
        n_factors, iterations = n_factors + int(graph.size()), iterations + int(pre.iterations)
        values = pre.values
        tree = pre.tree if pre.tree is not None else batch_solver.bayes_tree(graph, values)
        here = (k_of >= k0) & (k_of <= k1)
        _predict(problem, values, tree, k_of, here & tested, seg, broad, v_hat, P_v, c_hat, P_c, spread,
                 model_cov)
        position[k0:k1 + 1] = _states(values, k1 + 1, k0)[0]
        bounds.append(dvl_stream.seabed_bounds(mission, position[k0:k1 + 1], t_kf[k0:k1 + 1], checks))
        del tree, graph
        # keys of an earlier window keep its estimate (it had the data before)
        fresh = np.setdiff1d(np.asarray(values.keys(), dtype=np.uint64), np.asarray(solution.keys(), dtype=np.uint64))
        solution.insert(values.extract(fresh.tolist()))
    water, water_cov = dvl_stream.water_at(mission, t, R, config)
    pings = false_lock.Pings(
        t=t, velocity=v_ned, velocity_cov=np.einsum("kij,kj,klj->kil", R, sig ** 2, R), bottom=bottom,
        position=position[k_of, :2], water=water, water_cov=water_cov, v_hat=v_hat, v_cov=P_v, c_hat=c_hat,
        c_cov=P_c, model_cov=model_cov, current_spread=spread, tested=tested, bottom_sigma=bottom_sigma)
    judged = false_lock.judge(pings, _joined_bounds(bounds), checks, broad)
    exclude = np.zeros(len(d), bool)
    exclude[rows[judged.rejected]] = True
    return PrePass(exclude=exclude, reports=false_lock.reports(judged, "the smoother's prediction without DVL",
                                                               checks.dvl_gate_likelihood_ratio),
                   values=solution, factors=n_factors, windows=list(windows), iterations=iterations)


def _predict(problem: GraphProblem, values: gtsam.Values, tree, k_of: np.ndarray, sel: np.ndarray, seg: np.ndarray,
             broad: float, v_hat, P_v, c_hat, P_c, spread, model_cov) -> None:
    """The pre-pass prediction at the pings ``sel`` of one window (filled in place): V̂ and
    Ĉ (C + V − W with T) with their marginals, the layers' spread about Ĉ, and per
    segment the joint marginal of the water-relative velocity V̂ − Ĉ (``model_cov``)."""
    if not sel.any():
        return
    keys, where = np.unique(k_of[sel], return_inverse=True)
    states = problem.layer_state_of_keyframe[keys]
    has_c = np.array([s >= 0 and values.exists(C(int(s))) for s in states], bool)
    P_v[sel] = batch_solver.vector_covariances(tree, [V(int(k)) for k in keys])[where]
    v_hat[sel] = np.array([values.atVector(V(int(k))) for k in keys])[where]
    c_k = np.zeros((len(keys), 3))
    c_k[has_c] = [values.atVector(C(int(s))) for s in states[has_c]]
    Pc_k = np.full((len(keys), 3, 3), np.nan)
    if has_c.any():
        Pc_k[has_c] = batch_solver.vector_covariances(tree, [C(int(s)) for s in states[has_c]])
    # the spread of the layers' currents about this one (the depth-uniform part T cancels)
    layer_c = np.array([values.atVector(C(int(s)))[:2] for s in problem.layer_states
                        if values.exists(C(int(s)))]).reshape(-1, 2)
    if len(layer_c):
        spread[sel] = np.sqrt(np.mean(np.sum((layer_c[None, :, :] - c_k[where][:, None, :2]) ** 2, axis=2), axis=1))
    split = problem.common_of_keyframe is not None
    if split:   # with the depth-uniform current T the current at the vehicle is C + T = C + V − W
        for i in np.flatnonzero(has_c):
            k = int(keys[i])
            c_k[i] += values.atVector(V(k)) - values.atVector(W(k))
    Pc_k[~has_c] = np.eye(3) * broad ** 2
    c_hat[sel], P_c[sel] = c_k[where], Pc_k[where]
    # the prediction's own uncertainty about the water-relative velocity V̂ − Ĉ (joint
    # marginal; the rule uses one shared value per segment: taken at its middle ping)
    # (and, with T, of the current C + V − W: joint marginals are costly, so one per segment)
    for label in np.unique(seg[sel]):
        members = np.flatnonzero((seg == label) & sel)
        i = members[members.size // 2]
        k_i, s_i = int(k_of[i]), int(problem.layer_state_of_keyframe[k_of[i]])
        if s_i >= 0 and values.exists(C(s_i)):
            vel = W(k_i) if split else V(k_i)   # the water-relative velocity is vel − C
            rel = _combination_covariance(tree, [vel, C(s_i)], [1.0, -1.0])
            if np.all(np.isfinite(rel)):
                model_cov[members] = rel
            if split:
                cur = _combination_covariance(tree, [V(k_i), W(k_i), C(s_i)], [1.0, -1.0, 1.0])
                if np.all(np.isfinite(cur)):
                    P_c[members] = cur


def _joined_bounds(bounds: list) -> false_lock.SeabedBounds:
    """One :class:`~auvgraph.graph.false_lock.SeabedBounds` of the windows' own."""
    if len(bounds) == 1:
        return bounds[0]
    cat = lambda name: np.concatenate([getattr(b, name) for b in bounds])  # noqa: E731
    return false_lock.SeabedBounds(position=cat("position"), depth=cat("depth"), invalid_t=cat("invalid_t"),
                                   invalid_position=cat("invalid_position"), invalid_depth=cat("invalid_depth"),
                                   max_range=bounds[0].max_range, min_range=bounds[0].min_range)


def _combination_covariance(tree, keys, coefficients) -> np.ndarray:
    """Covariance of Σ a_i x_i over 3-vector keys (V − C, C + V − W), NaN if none: by one triangular
    solve up the tree (:func:`auvgraph.graph.batch.combination_covariance`; GTSAM's joint marginal
    of the keys gave the same to 6e-8 relative on bluewater-1h, in 2-8x the time)."""
    return batch_solver.combination_covariance(tree, keys, [a * np.eye(3) for a in coefficients])


def _optimise(mission, graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
              **solver_options) -> batch_solver.BatchSolution:
    """Batch solve (batch.solve_batch); an indeterminate system becomes InsufficientDataError."""
    try:
        return batch_solver.solve_batch(graph, initial, **solver_options)
    except RuntimeError as exc:
        if "ndeterminant" not in str(exc) and "ndeterminate" not in str(exc):
            raise
        raise InsufficientDataError(
            f"mission {mission.name!r}: the measurements do not determine the trajectory "
            f"(GTSAM found the linear system indeterminate near {_variable_in(str(exc))})") from None


def _variable_in(message: str) -> str:
    """The variable a GTSAM indeterminate-system message names, or 'an unobserved state'."""
    import re

    found = re.search(r"variable\s+(\w+)", message)
    return f"variable {found.group(1)}" if found else "an unobserved state"


def solve_problem(mission, problem: GraphProblem, options=None, start: gtsam.Values | None = None) -> Result:
    """Solve an already built graph in batch into a Result.

    ``start``: the initial values of the solve in place of ``problem.initial``
    (:func:`start_values`: the false-lock pre-pass solution where it has one).
    A graph built from the whole mission has seen all of it, so it has no causal
    estimate: ``options.online`` is refused; the onboard solution is :func:`solve`
    with ``online`` (the streaming navigator, :mod:`auvgraph.graph.navigator`)."""
    if options is not None and getattr(options, "online", False):
        raise ValueError("solve_problem solves a graph built from the whole mission, which has no causal estimate: "
                         "for the onboard solution use solve(mission, model, SmoothOptions(online=True)) "
                         "or auvgraph.graph.navigator.Navigator")
    return _solve_batch(mission, problem, start)


def start_values(problem: GraphProblem, gate: PrePass | None) -> gtsam.Values:
    """The initial values of the solve: the pre-pass solution for the keys it holds, the
    built initial values (the bounded dead reckoning) for the rest, their positions
    shifted to continue from the last pre-pass keyframe before them (the dead
    reckoning passes through the first GPS fix; the pre-pass has used the DVL-free
    data since). The same optimum, reached from elsewhere: the result differs from
    the solve from ``problem.initial`` by up to the stopping tolerance (2 cm steps).
    Measured (docs/design.md): Gauss–Newton iterations on tamar-m1..m6 5/6/5/6/6/6 →
    5/4/6/4/5/6, bluewater-500 7 → 6, bluewater-1h 7 → 7 (the pre-pass covers its
    first 400 s only), the 2 h survey day 9 → 9; so :func:`solve` does not use it."""
    if gate is None or gate.values is None or gate.values.size() == 0:
        return problem.initial
    start = gtsam.Values(problem.initial)
    # the pre-pass keys the graph has (a rebuild without some pings may have fewer)
    known = gate.values.extract(np.intersect1d(np.asarray(gate.values.keys(), dtype=np.uint64),
                                               np.asarray(start.keys(), dtype=np.uint64)).tolist())
    start.update(known)
    K = problem.n_keyframes
    for _, k1 in gate.windows:   # the keyframes from after a window to the next one
        stop = min([k0 for k0, _ in gate.windows if k0 > k1], default=K)
        if k1 + 1 >= stop or not known.exists(X(k1)):
            continue
        off = known.atPose3(X(k1)).translation() - problem.initial.atPose3(X(k1)).translation()
        for k in range(k1 + 1, stop):
            pose = problem.initial.atPose3(X(k))
            start.update(X(k), gtsam.Pose3(pose.rotation(), pose.translation() + off))
    return start


def _solve_batch(mission, problem: GraphProblem, start: gtsam.Values | None = None) -> Result:
    sol = _optimise(mission, problem.graph, problem.initial if start is None else start)
    values = sol.values
    tree = sol.tree if sol.tree is not None else batch_solver.bayes_tree(problem.graph, values)
    sol, test = hold_unsupported_calibration(mission, problem, sol, tree)
    values = sol.values
    pos_cov = batch_solver.position_covariances(tree, values, problem.n_keyframes)
    reported = reported_layer_states(problem)
    cur_cov = batch_solver.vector_covariances(tree, reported_current_keys(problem, reported))
    position, velocity = _states(values, problem.n_keyframes)
    residuals, downweighted = residual_report(problem, values)
    rejected = _load_notes(mission) + problem.rejected + downweighted
    summary = _summary(problem, "graph", rejected)
    summary.update({"iterations": sol.iterations, "initial_graph_error": sol.initial_error,
                    "final_graph_error": sol.final_error})
    _note_missing_sigmas(summary, pos_cov, cur_cov)
    _report_calibration(summary, problem, values, tree, test)
    _report_common_current(summary, problem, values)
    currents = current_table(problem, reported_currents(problem, values), reported, cur_cov)
    diagnostics = {"position_cov": pos_cov, "imu_outliers_t": problem.imu_outliers_t,
                   "residuals": residuals, "rejected": rejected, "problem": problem}
    result = Result(trajectory=trajectory_table(problem.t_kf, position, velocity, pos_cov),
                    currents=currents, summary=summary, diagnostics=diagnostics)
    return _with_verdict(mission, problem, result, residuals, sol.initial_error, sol.final_error,
                         verdict.solver_checks(sol.converged, sol.iterations, sol.method))


def _with_verdict(mission, problem: GraphProblem, result: Result, residuals: dict, initial_error, final_error,
                  extra: list[dict], vconfig: verdict.VerdictConfig = verdict.DEFAULT) -> Result:
    """summary.json's ``status`` and ``reasons`` (:mod:`auvgraph.graph.verdict`) and the model check."""
    check = problem.model_check
    model_reasons = list(check.reasons) if check is not None else []
    envelope = check.envelope if check is not None else verdict.speed_envelope(mission)
    if check is not None and problem.has_model:
        # the model's fitted speeds are part of the envelope when it is used
        envelope = max(envelope, float(np.max(np.abs(check.record.get("open_loop_max_speed") or 0.0))))
    reasons = model_reasons + list(extra)
    reasons += verdict.trajectory_checks(mission, result, envelope, expects_sigmas=True, config=vconfig)
    found, costs = verdict.factor_checks(residuals, initial_error, final_error, vconfig) if residuals else ([], {})
    reasons += found
    summary = result.summary
    summary.update(costs)
    if check is not None:
        summary["model_check"] = check.record
    verdict.apply(summary, reasons)
    return result


def _load_notes(mission) -> list[dict]:
    """What the loader repaired (``Mission.load_notes``, e.g. duplicated rows dropped)."""
    return [dict(note) for note in getattr(mission, "load_notes", [])]


#: A calibration parameter whose posterior σ is above this fraction of its prior's was not
#: observed by the mission: the prior holds and the summary says so.
CALIBRATION_OBSERVED_RATIO = 0.7
CALIBRATION_NAMES = ("surge_scale", "sway_offset_mps", "heave_offset_mps")


def _calibration_blocks(problem: GraphProblem) -> np.ndarray:
    b_kf = problem.calibration_of_keyframe
    return np.unique(b_kf) if b_kf is not None and len(b_kf) else np.array([0])


def calibration_test(problem: GraphProblem, values: gtsam.Values, tree, hold: bool = True) -> dict | None:
    """Which calibration parameters the mission's data show: the estimate at the mission's end
    (A(b) of the last block) against the identified model, per parameter.

    z_i = a_i / σ_i with the free solve's marginal σ. A parameter with |z_i| below
    ``config.model_calibration_min_z`` (2: the two-sided 95 % test) is ``held`` at the
    identified model. Estimating it anyway costs: where the model is right, a surge scale
    or a sway offset that one turn cannot tell from a drifting accelerometer bias wanders
    by its σ and the track with it (docs/model.md, "The model calibrated on the
    mission"). Returns ``{"key", "estimate", "sigma", "z", "held"}`` (held: parameter indices; none
    with ``hold`` False, the test off or a σ not finite), or None when the graph has no calibration."""
    key = problem.calibration_key
    if key is None:
        return None
    key = A(int(_calibration_blocks(problem)[-1]))   # the calibration at the end of the mission
    if not values.exists(key):
        return None
    a = np.asarray(values.atVector(key), dtype=float)
    cov = batch_solver.vector_covariances(tree, [key])[0]
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0)) if np.all(np.isfinite(cov)) else np.full(3, np.nan)
    z = np.divide(a, sig, out=np.full(3, np.nan), where=sig > 0)
    min_z = problem.config.model_calibration_min_z
    held = [] if not hold or min_z is None or not np.all(np.isfinite(z)) else [int(i) for i in np.flatnonzero(np.abs(z) < min_z)]
    return {"key": key, "estimate": a, "sigma": sig, "z": z, "held": held}


def hold_unsupported_calibration(mission, problem: GraphProblem, sol, tree) -> tuple:
    """The batch solution ``sol`` after the calibration test (:func:`calibration_test`):
    ``(solution, test)``.

    Where the test holds parameters, the track is re-solved from the free solution with them
    held at the identified model (:func:`calibration_held_graph`), by Cholesky steps until one
    moves no state by more than the stopping tolerance, without a check elimination (no tree is
    kept: bluewater-1h, one step, 5 -> 6 iterations, 1.30 -> 0.80 CPU s with the check it had
    before, the same track). The covariances stay the free solve's
    (``tree``, QR): they keep what the data leave uncertain about the model, which a held
    parameter does not remove."""
    test = calibration_test(problem, sol.values, tree)
    if test is None or not test["held"]:
        return sol, test
    held = _optimise(mission, calibration_held_graph(problem, test["held"]), sol.values, check="none",
                     ordering=sol.ordering)
    return dataclasses.replace(sol, values=held.values, iterations=sol.iterations + held.iterations,
                               final_error=held.final_error, converged=held.converged), test


def calibration_held_graph(problem: GraphProblem, held) -> gtsam.NonlinearFactorGraph:
    """The problem's graph with the parameters ``held`` (indices into (k_u, b_v, b_w)) held at the
    identified model in every calibration block (:func:`factors.model_velocity.calibration_hold_factor`)."""
    from factors.model_velocity import calibration_hold_factor

    graph = gtsam.NonlinearFactorGraph(problem.graph)
    for b in _calibration_blocks(problem):
        graph.add(calibration_hold_factor(A(int(b)), held))
    return graph


def _report_calibration(summary: dict, problem: GraphProblem, values: gtsam.Values, tree,
                        test: dict | None = None) -> None:
    """summary["model_calibration"]: the calibration at the mission's end, A(b) of its last block
    (``model_calibration_block_s``; A(0) when there is one), with its σ and what the mission observed.

    ``surge_scale`` is 1 + k_u (the factor on the model's surge), the offsets are in
    m/s. ``estimate`` and ``sigma`` are what the data say (the free solve, ``z`` their
    ratio against the identified model); ``value`` is what the track used: the estimate,
    or the identified model where the parameter is ``held`` (:func:`calibration_test`).
    A parameter is "observed" when the data shrank its σ below
    :data:`CALIBRATION_OBSERVED_RATIO` of the prior's (which data do: the water
    track sees the water-relative velocity directly; GPS at the surface and the
    DVL bottom lock see it against the current where the heading changes)."""
    if test is None:
        test = calibration_test(problem, values, tree, hold=False)
    if test is None:
        return
    sig, prior = test["sigma"], np.asarray(problem.config.model_calibration_sigma, dtype=float)
    observed = [bool(np.isfinite(s) and s < CALIBRATION_OBSERVED_RATIO * p) for s, p in zip(sig, prior)]
    shift = np.array([1.0, 0.0, 0.0])   # the surge as a scale 1 + k_u
    used = np.asarray(values.atVector(test["key"]), dtype=float) + shift
    summary["model_calibration"] = {
        name: {"value": float(u), "estimate": float(e), "sigma": float(sg) if np.isfinite(sg) else None,
               "z": float(z) if np.isfinite(z) else None, "held": i in test["held"],
               "prior_sigma": float(p), "observed": o}
        for i, (name, u, e, sg, z, p, o) in enumerate(zip(CALIBRATION_NAMES, used, test["estimate"] + shift, sig,
                                                          test["z"], prior, observed))}
    notes = summary.setdefault("notes", [])
    unseen = [n for n, o in zip(CALIBRATION_NAMES, observed) if not o]
    if unseen:
        notes.append("model calibration: " + ", ".join(unseen) + " not observed by this mission (the prior holds)")
    held = [CALIBRATION_NAMES[i] for i in test["held"]]
    if held:
        notes.append(f"model calibration: {', '.join(held)} held at the identified model (estimate within "
                     f"{problem.config.model_calibration_min_z:g} σ of it)")


def _report_common_current(summary: dict, problem: GraphProblem, values: gtsam.Values) -> None:
    """summary["common_current"]: the depth-uniform part T of the current over the mission.

    Its largest horizontal speed and its rate at the start, middle and end (NED m/s
    and m/s²): a tide turning or a wind drift building shows here, apart from the
    depth profile of currents.csv."""
    b_kf = problem.common_of_keyframe
    if b_kf is None or len(b_kf) == 0:
        return
    blocks = np.unique(b_kf)
    est = np.array([values.atVector(T(int(b))) for b in blocks if values.exists(T(int(b)))]).reshape(-1, 6)
    if len(est) == 0:
        return
    speed = np.hypot(est[:, 0], est[:, 1])
    pick = est[[0, len(est) // 2, -1]]
    summary["common_current"] = {
        "block_s": float(problem.config.common_current_block_s), "blocks": int(len(est)),
        "max_speed_mps": float(speed.max()),
        "rate_mps2": {name: [float(r[3]), float(r[4])] for name, r in zip(("start", "middle", "end"), pick)},
    }


def _note_missing_sigmas(summary: dict, pos_cov: np.ndarray, cur_cov: np.ndarray) -> None:
    n_pos = int(np.sum(~np.isfinite(pos_cov[:, 0, 0])))
    n_cur = int(np.sum(~np.isfinite(cur_cov[:, 0, 0]))) if len(cur_cov) else 0
    if n_pos or n_cur:
        summary["notes"].append(f"marginal covariance not computable (nearly indeterminate linear system) "
                                f"at {n_pos} keyframes and {n_cur} layer states: sigmas there are NaN")


def _states(values: gtsam.Values, K: int, k0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(position, velocity) (K − k0, 3) of keyframes k0..K−1."""
    position = np.array([values.atPose3(X(k)).translation() for k in range(k0, K)])
    velocity = np.array([values.atVector(V(k)) for k in range(k0, K)])
    return position, velocity


def trajectory_table(t, position, velocity, cov, sigma=None, name="trajectory") -> Table:
    """TRAJECTORY_COLUMNS from (K,3) NED position, velocity and (K,3,3) covariance or (K,3) sigma."""
    if sigma is None:
        sigma = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0)) if cov is not None \
            else np.full_like(position, np.nan)
    cols = dict(zip(TRAJECTORY_COLUMNS, (t, *position.T, *velocity.T, *sigma.T)))
    return Table.from_arrays(name, **cols)


def reported_layer_states(problem: GraphProblem) -> np.ndarray:
    """Per visited layer (increasing depth), the index of its state used by the most factors."""
    return reported_states(problem.layer_index, problem.layer_usage)


def reported_current_keys(problem: GraphProblem, reported: np.ndarray) -> list[int]:
    """The key whose marginal is the current reported for each state at ``reported``.

    C(s), or with the depth-uniform current T (:class:`~auvgraph.graph.assembly.CommonCurrent`)
    Q(s) = C(s) + T(b) at the middle of the state's use."""
    return [int(problem.report_keys.get(int(s), C(int(s)))) for s in problem.layer_states[reported]]


def reported_currents(problem: GraphProblem, values: gtsam.Values) -> dict:
    """Layer state -> its current estimate (NED m/s): Q(s) where reported with T, else C(s)."""
    out = {}
    for s in problem.layer_states:
        key = problem.report_keys.get(int(s), C(int(s)))
        if values.exists(key):
            out[int(s)] = values.atVector(key)
        elif values.exists(C(int(s))):
            out[int(s)] = values.atVector(C(int(s)))
    return out


def current_table(problem: GraphProblem, estimates: dict, reported: np.ndarray, cov: np.ndarray) -> Table:
    """CURRENT_COLUMNS, one row per visited layer; ``cov`` (len(reported),3,3) NED."""
    rows = []
    for n, i in enumerate(reported):
        s = int(problem.layer_states[i])
        if s not in estimates:
            continue
        c = estimates[s]
        sig = np.sqrt(np.maximum(np.diag(cov[n]), 0.0)) if np.all(np.isfinite(cov[n])) else np.full(3, np.nan)
        rows.append((problem.layer_depths[i], c[0], c[1], sig[0], sig[1]))
    arr = np.array(rows, dtype=float).reshape(-1, 5)
    return Table.from_arrays("currents", **dict(zip(CURRENT_COLUMNS, arr.T)))


def residual_report(problem: GraphProblem, values: gtsam.Values) -> tuple[dict, list[dict]]:
    """Whitened residual norm per factor, grouped by type; large measurement residuals listed.

    The norm is ‖Σ^{-1/2} e‖ of the base Gaussian (before the robust kernel), so it
    reads in σ; the kernel down-weights a measurement above its threshold
    (:func:`factors.robust.vector_threshold`: 1.345 for a scalar, 2.216 for a 3-vector).
    """
    graph = problem.graph
    norms = np.full(graph.size(), np.nan)
    skip = {"attitude", "start_prior"}
    at = graph.at
    robust = gtsam.noiseModel.Robust
    sqrt = math.sqrt
    for i, kind in enumerate(problem.factor_type):
        if kind in skip:
            continue
        f = at(i)
        noise_model = getattr(f, "noiseModel", None)
        try:
            nm = noise_model() if noise_model is not None else None
            if isinstance(nm, robust):   # the base Gaussian's whitened error, before the kernel
                e = nm.whiten(f.unwhitenedError(values))
                norms[i] = sqrt(float(e.dot(e)))
            else:   # Gaussian (or a linear factor): error = ½‖Σ^{-1/2} e‖²
                norms[i] = sqrt(2.0 * f.error(values))
        except RuntimeError:
            norms[i] = sqrt(2.0 * f.error(values))
    types = np.asarray(problem.factor_type)
    residuals = {}
    for kind in np.unique(types):
        sel = (types == kind) & np.isfinite(norms)
        if sel.any():
            residuals[str(kind)] = (problem.factor_time[sel], norms[sel])
    flagged = []
    if problem.config is not None and problem.config.robust_kernel is not None:
        for kind in MEASUREMENT_TYPES:
            sel = np.flatnonzero((types == kind) & (norms > DOWNWEIGHT_REPORT_SIGMAS))
            if kind == "model_velocity":
                continue  # a Gaussian prior, not robust: large values are shown in residuals only
            for t0, t1 in time_runs(problem.factor_time[sel], 2.0):
                flagged.append({"stream": kind, "t0": t0, "t1": t1,
                                "reason": f"robust kernel down-weighted (whitened residual > {DOWNWEIGHT_REPORT_SIGMAS:g} σ)"})
    return residuals, flagged


def _summary(problem: GraphProblem, method: str, rejected: list[dict]) -> dict:
    counts = {}
    for kind in problem.factor_type:
        counts[kind] = counts.get(kind, 0) + 1
    return {
        "method": method,
        "keyframes": int(problem.n_keyframes),
        "layers": int(len(np.unique(problem.layer_index))) if len(problem.layer_states) else 0,
        "layer_states": int(len(problem.layer_states)),
        "factors": counts,
        "model_prior": bool(problem.has_model),
        "notes": list(problem.notes),
        "imu_samples_rejected": int(len(problem.imu_outliers_t)),
        "rejected": rejected,
    }


def causal_truth_metrics(mission, t_kf: np.ndarray, causal_position: np.ndarray,
                         causal_sigma: np.ndarray) -> dict:
    """Causal horizontal error just before bottom lock (what the vehicle knew then), where
    the mission has truth: the keyframe before the first bottom lock after the first fix."""
    if not mission.has("truth") or len(t_kf) == 0:
        return {}
    tr = mission.truth
    gps_t = mission.gps.t if mission.has("gps") and len(mission.gps) else np.zeros(1)
    t_lock = bottom_lock_time(mission, after=float(gps_t[0]))
    if t_lock is None:
        return {}
    k = int(np.searchsorted(t_kf, t_lock - 1e-9)) - 1
    if k < 0:
        return {}
    t = t_kf[k]
    true_ne = np.array([np.interp(t, tr.t, tr["north"]), np.interp(t, tr.t, tr["east"])])
    err = float(np.linalg.norm(causal_position[k, :2] - true_ne))
    return {"bottom_lock_t": t_lock, "causal_error_at_bottom_lock_m": err,
            "causal_sigma_at_bottom_lock_m": float(np.hypot(*causal_sigma[k, :2]))}
