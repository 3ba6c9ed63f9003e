"""``--method graph``: the factor-graph smoother end to end, ``solve(mission, model, options)``.

Builds the graph (:mod:`auvgraph.graph.assembly`), solves it in batch (LM, QR) or
online (iSAM2 / fixed-lag, ``options.online``), and turns the estimate into an
:class:`auvgraph.io.results.Result`: the trajectory at the keyframe times with 1-σ
NED position sigmas, the current profile of the visited layers, a summary and
the diagnostics listed in docs/design.md.

Online (``options.online``): ``trajectory.csv`` is the estimate at the end (full
iSAM2: after the final relinearisation, with marginal sigmas of the whole graph;
fixed lag: each keyframe's estimate when it left the window, with its causal
sigma, a conservative bound), ``causal.csv`` what the vehicle knew at each
keyframe time.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from auvgraph.errors import InsufficientDataError
from auvgraph.events import bottom_lock_time
from auvgraph.graph import batch as batch_solver
from auvgraph.graph import false_lock, verdict
from auvgraph.graph import online as online_solver
from auvgraph.graph.assembly import FaultChecks, GraphProblem, build_graph, reported_states
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.keyframes import nearest_keyframe, rotations_at, time_runs
from auvgraph.graph.streams import dvl as dvl_stream
from auvgraph.io.results import Result
from auvgraph.io.tables import CURRENT_COLUMNS, TRAJECTORY_COLUMNS, Mission, Table
from factors.keys import C, T, V, W, X

#: Measurement types whose large residuals are reported as down-weighted by the robust kernel.
MEASUREMENT_TYPES = ("gps", "depth", "dvl", "water_track", "adcp", "model_velocity")
#: Whitened residual norm above which a measurement is listed as down-weighted.
DOWNWEIGHT_REPORT_SIGMAS = 3.0


def solve(mission, model, options, checks: FaultChecks = FaultChecks()) -> Result:
    """Smooth ``mission`` with the factor graph; batch unless ``options.online``.

    Online, the rows go through :class:`auvgraph.graph.navigator.Navigator` in time
    order (causal checks, ``causal.csv`` the onboard estimate); its smoothed solution
    is this batch solve on every row (full iSAM2) or the fixed-lag window estimates.

    Valid DVL bottom-track pings first pass the false-lock test
    (:func:`dvl_false_lock_gate`); the rejected ones stay out of the graph and are
    reported. Raises InsufficientDataError when the data cannot determine a solution.
    """
    config = GraphConfig.from_mission(mission, options, model)
    if options is not None and getattr(options, "online", False):
        # onboard: the mission's rows pushed in time order through the streaming navigator
        from auvgraph.graph.navigator import run_mission

        return run_mission(mission, model, options, checks=checks, lag_s=getattr(options, "fixed_lag_s", None),
                           config=config)[1]
    exclude, reports = dvl_false_lock_gate(mission, model, config, checks)
    problem = build_graph(mission, model, config, checks=checks, dvl_exclude=exclude,
                          dvl_exclude_reports=reports)
    return solve_problem(mission, problem, options)


def dvl_false_lock_gate(mission, model, config: GraphConfig, checks: FaultChecks = FaultChecks()
                        ) -> tuple[np.ndarray | None, list[dict]]:
    """Reject DVL pings that are valid = 1 but read the water, not the ground (a false lock).

    Pre-pass: the same graph without the DVL factors is solved (batch) up to the last
    ping judged; it gives, at each ping, the predicted ground velocity V̂ and the
    current Ĉ of its layer with their marginal covariances, the vehicle's positions
    and depths. Every valid ping goes, with those, its water-track ping (if any) and
    its altitude, to the rule of :mod:`auvgraph.graph.false_lock` (velocity,
    altitude and persistence evidence per segment of pings, rejected above
    ``checks.dvl_gate_likelihood_ratio``). The pings judged are the first
    ``checks.dvl_gate_window_s`` of each segment: a false lock starts where the beams
    first report valid or jump to another target; a segment that begins as a true
    lock is then carried by the DVL factors' robust kernel, and a long survey under
    bottom lock costs little.

    Returns (bool per dvl.csv row: rejected; None when nothing was tested) and the
    ``rejected`` records, one per rejected segment with its evidence. The online
    navigator applies the same rule causally (its own prediction, the data so far).
    """
    if checks.dvl_gate_chi2 is None or not mission.has("dvl") or len(mission.dvl) == 0:
        return None, []
    d = mission.dvl
    vb_all = d.as_array("vx", "vy", "vz")
    rows = np.flatnonzero(dvl_stream.usable(d["valid"], vb_all))
    if rows.size == 0:
        return None, []
    att = mission.attitude
    R = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], d.t[rows])
    v_ned = np.einsum("kij,kj->ki", R, vb_all[rows])
    bottom = dvl_stream.bottom_depth(mission, d.t[rows], d["altitude"][rows])
    # the depth sensor's part of the implied seabed's σ
    bottom_sigma = config.depth_sigma(np.nan_to_num(dvl_stream.depth_at(mission, d.t[rows])))
    seg = false_lock.segments(d.t[rows], bottom, v_ned, checks, np.hypot(checks.dvl_gate_altitude_sigma_m,
                                                                          bottom_sigma))
    tested = dvl_stream.segment_onsets(d.t[rows], seg, checks.dvl_gate_window_s)
    t_end = float(d.t[rows[tested][-1]]) + 1.0
    without = Mission(mission.manifest,
                      {k: (v.select(v.t <= t_end) if "t" in v and k != "current_truth" else v)
                       for k, v in mission.streams.items() if k != "dvl"}, mission.root)
    try:
        prior = build_graph(without, model, config, checks=dataclasses.replace(checks, dvl_gate_chi2=None))
    except InsufficientDataError:
        return None, []   # no prediction without the DVL (no GPS): nothing to test against
    span = (d.t[rows] >= prior.t_kf[0]) & (d.t[rows] <= prior.t_kf[-1])
    if not (span & tested).any():
        return None, []
    rows, R, v_ned, bottom, tested = rows[span], R[span], v_ned[span], bottom[span], tested[span]
    bottom_sigma = bottom_sigma[span]
    # The prediction only has to be good to a fraction of its own sigma: a looser stop.
    pre = _optimise(mission, prior, step_tol=0.1)
    values = pre.values
    tree = pre.tree if pre.tree is not None else batch_solver.bayes_tree(prior.graph, values)
    t = d.t[rows]
    k_of, shift = nearest_keyframe(prior.t_kf, t)
    n = len(rows)
    v_hat, c_hat = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    P_v, P_c = np.full((n, 3, 3), np.nan), np.full((n, 3, 3), np.nan)
    keys, where = np.unique(k_of[tested], return_inverse=True)
    states = prior.layer_state_of_keyframe[keys]
    has_c = np.array([s >= 0 and values.exists(C(int(s))) for s in states], bool)
    P_v[tested] = batch_solver.vector_covariances(tree, [V(int(k)) for k in keys])[where]
    v_hat[tested] = np.array([values.atVector(V(int(k))) for k in keys])[where]
    c_k = np.zeros((len(keys), 3))
    c_k[has_c] = [values.atVector(C(int(s))) for s in states[has_c]]
    Pc_k = np.full((len(keys), 3, 3), np.nan)
    if has_c.any():
        Pc_k[has_c] = batch_solver.vector_covariances(tree, [C(int(s)) for s in states[has_c]])
    # the spread of the layers' currents about this one (the depth-uniform part T cancels)
    layer_c = np.array([values.atVector(C(int(s)))[:2] for s in prior.layer_states]).reshape(-1, 2)
    spread = np.zeros(n)
    if len(layer_c):
        spread[tested] = np.sqrt(np.mean(np.sum((layer_c[None, :, :] - c_k[where][:, None, :2]) ** 2, axis=2),
                                         axis=1))
    split = prior.common_of_keyframe is not None
    if split:   # with the depth-uniform current T the current at the vehicle is C + T = C + V − W
        for i in np.flatnonzero(has_c):
            k = int(keys[i])
            c_k[i] += values.atVector(V(k)) - values.atVector(W(k))
    # no current state (no model, no water track, no ADCP): the current is unknown (the broad σ)
    broad = checks.dvl_gate_current_broad * (prior.model_check.envelope if prior.model_check is not None
                                             else verdict.speed_envelope(mission))
    Pc_k[~has_c] = np.eye(3) * broad ** 2
    c_hat[tested], P_c[tested] = c_k[where], Pc_k[where]
    position, _ = _states(values, prior.n_keyframes)
    sig = dvl_stream.sigma(config, vb_all[rows], shift)
    R_kf = prior.R_nb[k_of]
    model_cov = np.full((n, 3, 3), np.nan)
    if prior.has_model:
        rms = np.asarray(prior.config.model_velocity_rms, dtype=float)
        model_cov = np.einsum("kij,j,klj->kil", R_kf, rms ** 2, R_kf)
    # the prediction's own uncertainty about the water-relative velocity V̂ − Ĉ (joint
    # marginal; the rule uses one shared value per segment: taken at its middle ping)
    # (and, with T, of the current C + V − W: joint marginals are costly, so one per segment)
    seg = seg[span]
    for label in np.unique(seg[tested]):
        members = np.flatnonzero((seg == label) & tested)
        i = members[members.size // 2]
        k_i, s_i = int(k_of[i]), int(prior.layer_state_of_keyframe[k_of[i]])
        if s_i >= 0 and values.exists(C(s_i)):
            vel = W(k_i) if split else V(k_i)   # the water-relative velocity is vel − C
            rel = _combination_covariance(tree, [vel, C(s_i)], [1.0, -1.0])
            if np.all(np.isfinite(rel)):
                model_cov[members] = rel
            if split:
                cur = _combination_covariance(tree, [V(k_i), W(k_i), C(s_i)], [1.0, -1.0, 1.0])
                if np.all(np.isfinite(cur)):
                    P_c[members] = cur
    water, water_cov = dvl_stream.water_at(mission, t, R, config)
    pings = false_lock.Pings(
        t=t, velocity=v_ned, velocity_cov=np.einsum("kij,kj,klj->kil", R, sig ** 2, R), bottom=bottom,
        position=position[k_of, :2], water=water, water_cov=water_cov, v_hat=v_hat, v_cov=P_v, c_hat=c_hat,
        c_cov=P_c, model_cov=model_cov, current_spread=spread, tested=tested, bottom_sigma=bottom_sigma)
    bounds = dvl_stream.seabed_bounds(mission, position, prior.t_kf, checks)
    judged = false_lock.judge(pings, bounds, checks, broad)
    exclude = np.zeros(len(d), bool)
    exclude[rows[judged.rejected]] = True
    return exclude, false_lock.reports(judged, "the smoother's prediction without DVL",
                                       checks.dvl_gate_likelihood_ratio)


def _combination_covariance(tree, keys, coefficients) -> np.ndarray:
    """Covariance of Σ a_i x_i over 3-vector keys (V − C, C + V − W) from their joint marginal (NaN if none)."""
    try:
        joint = tree.jointMarginalCovariance([int(k) for k in keys]).fullMatrix()
    except RuntimeError:
        return np.full((3, 3), np.nan)
    A = np.hstack([a * np.eye(3) for a in coefficients])
    return A @ joint @ A.T


def _optimise(mission, problem: GraphProblem, **solver_options) -> batch_solver.BatchSolution:
    """Batch solve (batch.solve_batch); an indeterminate system becomes InsufficientDataError."""
    try:
        return batch_solver.solve_batch(problem.graph, problem.initial, **solver_options)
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


def solve_problem(mission, problem: GraphProblem, options=None) -> Result:
    """Solve an already built graph (batch, or online if ``options.online``) into a Result."""
    if options is not None and getattr(options, "online", False):
        return _solve_online(mission, problem, options)
    return _solve_batch(mission, problem)


def _solve_batch(mission, problem: GraphProblem) -> Result:
    sol = _optimise(mission, problem)
    values = sol.values
    tree = sol.tree if sol.tree is not None else batch_solver.bayes_tree(problem.graph, values)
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
    _report_calibration(summary, problem, values, tree)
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


def _solve_online(mission, problem: GraphProblem, options) -> Result:
    lag = getattr(options, "fixed_lag_s", None)
    sol = online_solver.solve_online(problem, lag_s=lag)
    K = problem.n_keyframes
    values = sol.final_values
    if lag is None:
        tree = batch_solver.bayes_tree(problem.graph, values)
        pos_cov = batch_solver.position_covariances(tree, values, K)
        cur_cov = batch_solver.vector_covariances(tree, reported_current_keys(problem, reported_layer_states(problem)))
        residuals, downweighted = residual_report(problem, values)
        final_error = float(problem.graph.error(values))
    else:
        # the window only: report the causal sigmas for the trajectory
        pos_cov = np.zeros((K, 3, 3))
        pos_cov[:, [0, 1, 2], [0, 1, 2]] = sol.causal_sigma ** 2
        cur_cov = np.full((len(reported_layer_states(problem)), 3, 3), np.nan)
        residuals, downweighted, final_error = {}, [], float("nan")
    # factors the online smoother left out: non-finite at the prediction, or of an
    # update that threw (docs/reliability.md)
    rejected = _load_notes(mission) + problem.rejected + list(sol.rejected) + downweighted
    summary = _summary(problem, "graph-online", rejected)
    if lag is None:
        _note_missing_sigmas(summary, pos_cov, cur_cov)
        _report_calibration(summary, problem, values, tree)
    lat = sol.latency_ms
    summary.update({
        "iterations": sol.extra_updates, "final_graph_error": final_error,
        "update_latency_ms": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                              "max": float(lat.max())},
        "fixed_lag_s": lag, "dropped_factors_fixed_lag": sol.dropped_factors,
    })
    truth_metrics = causal_truth_metrics(mission, problem.t_kf, sol.causal_position, sol.causal_sigma)
    summary.update(truth_metrics)
    cur = {s: v for s, v in sol.final_current.items()}
    if problem.report_keys and lag is None:
        cur.update(reported_currents(problem, values))
    currents = current_table(problem, cur, reported_layer_states(problem), cur_cov)
    causal = trajectory_table(problem.t_kf, sol.causal_position, sol.causal_velocity, None,
                              sigma=sol.causal_sigma, name="causal")
    diagnostics = {"position_cov": pos_cov, "imu_outliers_t": problem.imu_outliers_t,
                   "residuals": residuals, "rejected": rejected, "latency_ms": lat, "problem": problem}
    result = Result(trajectory=trajectory_table(problem.t_kf, sol.final_position, sol.final_velocity, pos_cov),
                    currents=currents, summary=summary, extra_tables={"causal.csv": causal},
                    diagnostics=diagnostics)
    initial_error = float(problem.graph.error(problem.initial)) if lag is None else None
    return _with_verdict(mission, problem, result, residuals, initial_error,
                         final_error if lag is None else None, [])


def _load_notes(mission) -> list[dict]:
    """What the loader repaired (``Mission.load_notes``, e.g. duplicated rows dropped)."""
    return [dict(note) for note in getattr(mission, "load_notes", [])]


#: A calibration parameter whose posterior σ is above this fraction of its prior's was not
#: observed by the mission: the prior holds and the summary says so.
CALIBRATION_OBSERVED_RATIO = 0.7
CALIBRATION_NAMES = ("surge_scale", "sway_offset_mps", "heave_offset_mps")


def _report_calibration(summary: dict, problem: GraphProblem, values: gtsam.Values, tree) -> None:
    """summary["model_calibration"]: the estimated A(0) with its σ and what the mission observed.

    ``surge_scale`` is 1 + k_u (the factor on the model's surge), the offsets are in
    m/s; a parameter is "observed" when the data shrank its σ below
    :data:`CALIBRATION_OBSERVED_RATIO` of the prior's (which data do: the water
    track sees the water-relative velocity directly; GPS at the surface and the
    DVL bottom lock see it against the current where the heading changes)."""
    key = problem.calibration_key
    if key is None or not values.exists(key):
        return
    a = values.atVector(key)
    cov = batch_solver.vector_covariances(tree, [key])[0]
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0)) if np.all(np.isfinite(cov)) else np.full(3, np.nan)
    prior = np.asarray(problem.config.model_calibration_sigma, dtype=float)
    observed = [bool(np.isfinite(s) and s < CALIBRATION_OBSERVED_RATIO * p) for s, p in zip(sig, prior)]
    est = [1.0 + float(a[0]), float(a[1]), float(a[2])]
    summary["model_calibration"] = {
        name: {"value": v, "sigma": float(sg) if np.isfinite(sg) else None, "prior_sigma": float(p), "observed": o}
        for name, v, sg, p, o in zip(CALIBRATION_NAMES, est, sig, prior, observed)}
    held = [n for n, o in zip(CALIBRATION_NAMES, observed) if not o]
    if held:
        summary.setdefault("notes", []).append(
            "model calibration: " + ", ".join(held) + " not observed by this mission (the prior holds)")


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


def _states(values: gtsam.Values, K: int) -> tuple[np.ndarray, np.ndarray]:
    position = np.array([values.atPose3(X(k)).translation() for k in range(K)])
    velocity = np.array([values.atVector(V(k)) for k in range(K)])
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
    reads in σ: a measurement above 3 σ has been down-weighted by the kernel.
    """
    graph = problem.graph
    norms = np.full(graph.size(), np.nan)
    skip = {"attitude", "start_prior"}
    for i in range(graph.size()):
        if problem.factor_type[i] in skip:
            continue
        f = graph.at(i)
        try:
            e = f.noiseModel().whiten(f.unwhitenedError(values))
            norms[i] = float(np.linalg.norm(e))
        except (AttributeError, RuntimeError):
            norms[i] = float(np.sqrt(2.0 * f.error(values)))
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
