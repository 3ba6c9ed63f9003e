"""A verdict on every solution: ``"ok"``, ``"suspect"`` or ``"failed"``, with its reasons.

Each check returns zero or more :class:`Reason` records, ``{"code", "level",
"message", "value", "threshold"}``, one per finding (a machine-readable code, a
sentence, the measured value and the threshold it was held against); the status
is the worst level among them (one key/value per check, merged into the worst,
as navigation stacks report health). Every threshold lives in
:class:`VerdictConfig`; docs/reliability.md lists them.

Checks, and which solutions they apply to:

* ``trajectory_checks`` (every method): positions and velocities finite; speeds
  and currents plausible against the mission's own envelope (the fastest speed
  the mission measured — DVL bottom track, water track, the surface GPS run — or
  the model's fitted speed range, whichever is larger); 1-σ position sigmas
  finite and not absurd (against the distance travelled), for methods that
  report sigmas.
* ``anchor_checks`` (the baselines): the trajectory against the surface GPS fixes
  and against the DVL bottom track where it is valid, as squared Mahalanobis
  distances held against χ² 95 % quantiles (suspect at worst: a comparison
  method that drifts is a poor solution, not a broken one); the graph tests the
  same measurements as factors (``factor_checks``).
* ``factor_checks`` (the graph, batch and full iSAM2): the normalised cost
  (χ² per degree of freedom) of each factor type at the solution, the fraction of
  GPS / DVL / water-track factors whose whitened residual exceeds the χ² 95 %
  quantile of its dimension, and the graph's total cost at the start and at the
  end (an initial error like 5e28 means the initial values were absurd). The priors
  of :data:`OVERRIDABLE_PRIORS` (the tidal rate, the model calibration) are
  reported when the data override them, without changing the status.
* ``solver_checks`` (the graph): the optimiser converged.

The model check (:mod:`auvgraph.graph.model_check`) adds its own reasons.

Cost: the residuals are those :func:`auvgraph.graph.smoother.residual_report`
already computes for the viewer; everything else is numpy on the result tables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvgraph.graph.config import GraphConfig
from auvgraph.graph.keyframes import rotations_at

LEVELS = ("ok", "suspect", "failed")

#: χ² 95 % quantiles by degrees of freedom (χ²(2) 95 % = 5.991).
CHI2_95 = {1: 3.841, 2: 5.991, 3: 7.815, 6: 12.592, 9: 16.919}

#: Effective dimension of each factor type's whitened error (GPS and depth leave
#: two, respectively one, components free with σ = 1e6: they carry no weight).
FACTOR_DOF = {"gps": 2, "depth": 1, "dvl": 3, "water_track": 3, "adcp": 3, "model_velocity": 3,
              "imu": 9, "bias_walk": 6, "bias_prior": 6, "current_prior": 3,
              "current_smoothness": 3, "current_time_walk": 3,
              "common_current_prior": 6, "common_current_walk": 6, "velocity_split": 3, "current_report": 3,
              "model_calibration_prior": 3, "model_calibration_walk": 3}

#: Standard normal quantile of the verdict's χ² tests: a false alarm of 1e-3 per test.
Z_1E3 = 3.0902


def chi2_quantile(dof: float, z: float = Z_1E3) -> float:
    """The χ²(dof) quantile at the standard normal quantile ``z`` (Wilson–Hilferty; for the
    default 1 − 1e-3 within 1 % of the exact value for dof ≥ 2, 3 % at dof = 1)."""
    k = max(float(dof), 1.0)
    return k * (1.0 - 2.0 / (9.0 * k) + z * np.sqrt(2.0 / (9.0 * k))) ** 3


#: Factor types whose residuals are tested one by one (innovation-style gate).
GATED_TYPES = ("gps", "dvl", "water_track")

#: Priors that state what is usual, not what was measured: the rate of the depth-uniform
#: current (a tidal stream's) and the model calibration (a vehicle that changed little since
#: its identification). Data that override them say the mission is unusual, not that the
#: solution is wrong: their cost is reported (level ok, with its figures) and does not make a
#: solution suspect. The measurement factors, and priors from a sensor's specification (the
#: IMU bias), are held to their cost as before.
OVERRIDABLE_PRIORS = ("common_current_prior", "model_calibration_prior")


@dataclass(frozen=True)
class VerdictConfig:
    """Every threshold of the verdict and of the model check (SI units).

    Normalised cost (χ²/dof of a factor type at the solution; a consistent type
    reads ≤ 1, measured 0.02–0.9 on the shipped missions):
    ``chi2_dof_suspect`` and ``chi2_dof_failed`` (the suspect limit is raised, for a type of
    few factors, to its χ²(n·dof) quantile at 1 − 1e-3 per dof). Residual gate: a GPS / DVL /
    water-track factor fails when its squared whitened residual exceeds the χ² 95 %
    quantile of its dimension (5.991 for GPS, 7.815 for DVL and water track); at
    the solution about 5 % or fewer should fail; ``gate_fraction_suspect`` /
    ``gate_fraction_failed`` of them failing is suspect / failed, tested only with
    at least ``gate_min_count`` factors of the type. ``initial_chi2_dof_suspect``:
    the graph's initial error per degree of freedom above this means initial
    values far from every measurement (measured 1e3–1e4 on good runs).
    ``final_chi2_dof_failed``: the final total cost per degree of freedom above
    this is a failed solution whatever else holds.

    Plausibility, relative to the mission's envelope V (the fastest speed it
    measured or the model's fitted speed range, whichever is larger):
    horizontal ground speed above ``speed_suspect_factor`` · V (99th percentile)
    or ``speed_failed_factor`` · V (maximum); an estimated current above
    ``current_suspect_factor`` · V or ``current_failed_factor`` · V.

    Covariance: marginal sigmas NaN at any keyframe is suspect, at more than
    ``nan_sigma_failed_fraction`` of them failed; a horizontal 1-σ above
    ``sigma_suspect_fraction`` (``sigma_failed_fraction``) of the distance
    travelled, and above ``sigma_floor_m``, is suspect (failed).

    Anchors of the baselines: GPS fixes against χ²(2) 95 % with the fix's σ;
    DVL bottom-track velocity against χ²(2) 95 % with σ = hypot(DVL σ,
    ``anchor_velocity_sigma``) (a filter's velocity between its grid points);
    the same fractions as the residual gate.

    Model check (:mod:`auvgraph.graph.model_check`): the model error is measured
    over windows of the model error's correlation time; the model-velocity σ is
    inflated to the measured level when it exceeds ``model_inflate_ratio`` times
    the stated RMS (and the measurement's own noise floor; 2×, because an RMS from
    the few windows of a short descent, 4 on a Tamar bottom lock, is itself only
    good to about 1/√(2W) ≈ 35 %: the Gavia baseline's heave reads 1.6–1.9× its
    stated 0.02 m/s there, which is not evidence of a wrong model); above
    ``model_suspect_ratio`` times it the solution is suspect. The model prior is
    dropped (no model-velocity factors, initial values from the sensors) when the
    model is not credible: its open-loop speed exceeds ``model_speed_factor`` times
    the mission's envelope V or is not finite (it diverges), or its measured
    horizontal error exceeds ``model_drop_error_fraction`` of the measured speed.
    Keyframes whose RPM lies beyond the model's fitted ``rpm_range`` by more than
    a factor ``rpm_outside_factor`` (above the top or below the bottom) get no
    model prior; more than ``rpm_outside_suspect_fraction`` of them: suspect
    (the model may be of another vehicle).
    """

    chi2_dof_suspect: float = 3.0
    chi2_dof_failed: float = 100.0
    gate_fraction_suspect: float = 0.2
    gate_fraction_failed: float = 0.5
    gate_min_count: int = 5
    initial_chi2_dof_suspect: float = 1e8
    final_chi2_dof_failed: float = 1e3
    speed_suspect_factor: float = 1.5
    speed_failed_factor: float = 3.0
    current_suspect_factor: float = 1.0
    current_failed_factor: float = 3.0
    nan_sigma_failed_fraction: float = 0.5
    sigma_suspect_fraction: float = 0.1
    sigma_failed_fraction: float = 1.0
    sigma_floor_m: float = 5.0
    anchor_velocity_sigma: float = 0.05
    model_inflate_ratio: float = 2.0
    model_suspect_ratio: float = 4.0
    model_speed_factor: float = 2.0
    model_drop_error_fraction: float = 0.5
    rpm_outside_factor: float = 1.5
    rpm_outside_suspect_fraction: float = 0.5


DEFAULT = VerdictConfig()


def reason(code: str, level: str, message: str, value=None, threshold=None) -> dict:
    """One finding: a code, its level (ok / suspect / failed), a sentence, value and threshold."""
    if level not in LEVELS:
        raise ValueError(f"level must be one of {LEVELS}, not {level!r}")
    return {"code": code, "level": level, "message": message,
            "value": _plain(value), "threshold": _plain(threshold)}


def _plain(x):
    if x is None or isinstance(x, (str, bool, int)):
        return x
    try:
        x = float(x)
    except (TypeError, ValueError):
        return x
    return x if np.isfinite(x) else None


def status_of(reasons: list[dict]) -> str:
    """The worst level among the reasons ("ok" when there are none)."""
    worst = 0
    for r in reasons:
        worst = max(worst, LEVELS.index(r.get("level", "ok")))
    return LEVELS[worst]


def apply(summary: dict, reasons: list[dict]) -> dict:
    """Write ``status`` and ``reasons`` (worst first) into ``summary``; returns it."""
    order = sorted(reasons, key=lambda r: -LEVELS.index(r.get("level", "ok")))
    summary["status"] = status_of(order)
    summary["reasons"] = order
    return summary


def headline(summary: dict, more_in: str | None = "summary.json") -> str:
    """One line: the status and the worst reason's sentence (for stderr and evaluate); the
    count of the other reasons at that level, and where they are (``more_in``, or nowhere)."""
    status = summary.get("status", "ok")
    worst = [r for r in summary.get("reasons", []) if r.get("level") == status]
    if not worst:
        return status
    more = len(worst) - 1
    where = f" in {more_in}" if more_in else ""
    return f"{status}: {worst[0]['message']}" + (f" (+{more} more{where})" if more else "")


# --- the mission's envelope --------------------------------------------------------------------
def model_speed_bound(envelope: float, model=None) -> float:
    """V_top (m/s): the larger of the mission's speed ``envelope`` and the model's fitted top
    speed; a model velocity above ``model_speed_factor`` × V_top diverges (docs/reliability.md)."""
    return max(float(envelope), model.fitted_top_speed) if model is not None else float(envelope)


def speed_envelope(mission, model=None) -> float:
    """V (m/s): the fastest horizontal speed the mission measures, or the model's fitted top speed.

    Measured speeds: the 99th percentile of valid DVL bottom-track and water-track
    speeds (body axes, 3-D norm) and the speed of the surface GPS run (fixes less
    than 5 s apart, over at least 10 s). Never below 0.5 m/s.
    """
    speeds = [0.5]
    for stream in ("dvl", "water_track"):
        v = valid_speeds(mission, stream)
        if v.size >= 3:
            speeds.append(float(np.percentile(v, 99)))
    gps = gps_run_speed(mission)
    if gps is not None:
        speeds.append(gps)
    return model_speed_bound(max(speeds), model)


def valid_speeds(mission, stream: str) -> np.ndarray:
    """Speeds (3-D norm of the body-axis velocity, m/s) of the valid, finite rows of a
    velocity stream (``dvl``, ``water_track``); empty when the mission has none."""
    if not mission.has(stream) or len(mission.streams[stream]) == 0:
        return np.zeros(0)
    from auvgraph.graph.streams import valid_velocity_rows

    tab = mission.streams[stream]
    v = tab.as_array("vx", "vy", "vz")
    return np.linalg.norm(v[valid_velocity_rows(tab["valid"], v)], axis=1)


def gps_run_speed(mission) -> float | None:
    """Mean horizontal ground speed over the longest run of GPS fixes (≥ 10 s), or None."""
    if not mission.has("gps") or len(mission.gps) < 3:
        return None
    g = mission.gps
    t = g.t
    runs = np.split(np.arange(t.size), np.flatnonzero(np.diff(t) > 5.0) + 1)
    run = max(runs, key=len)
    if run.size < 3 or t[run[-1]] - t[run[0]] < 10.0:
        return None
    tr = t[run]
    ne = np.column_stack([g["north"][run], g["east"][run]])
    A = np.column_stack([np.ones_like(tr), tr - tr.mean()])
    slope = np.linalg.lstsq(A, ne, rcond=None)[0][1]
    return float(np.hypot(*slope))


# --- checks that apply to every method ------------------------------------------------------
def trajectory_checks(mission, result, envelope: float, *, expects_sigmas: bool,
                      config: VerdictConfig = DEFAULT) -> list[dict]:
    """Finite states, plausible speeds and currents, sane sigmas (see the module docstring)."""
    out: list[dict] = []
    traj = result.trajectory
    if len(traj) == 0:
        return [reason("empty_trajectory", "failed", "the solution has no trajectory rows")]
    pos = traj.as_array("north", "east", "down")
    vel = traj.as_array("vn", "ve", "vd")
    bad = ~(np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(vel), axis=1))
    if bad.any():
        out.append(reason("non_finite_state", "failed",
                          f"position or velocity not finite at {int(bad.sum())} of {len(traj)} rows",
                          int(bad.sum()), 0))
        return out
    speed = np.hypot(vel[:, 0], vel[:, 1])
    p99, top = float(np.percentile(speed, 99)), float(speed.max())
    if top > config.speed_failed_factor * envelope:
        out.append(reason("implausible_speed", "failed",
                          f"horizontal speed reaches {top:.3g} m/s, more than {config.speed_failed_factor:g}× "
                          f"the mission's envelope of {envelope:.2f} m/s", top,
                          config.speed_failed_factor * envelope))
    elif p99 > config.speed_suspect_factor * envelope:
        out.append(reason("implausible_speed", "suspect",
                          f"horizontal speed (99th percentile) {p99:.2f} m/s exceeds {config.speed_suspect_factor:g}× "
                          f"the mission's envelope of {envelope:.2f} m/s", p99,
                          config.speed_suspect_factor * envelope))
    cur = result.currents
    if len(cur):
        c = np.hypot(cur["cn"], cur["ce"])
        if not np.all(np.isfinite(c)):
            out.append(reason("non_finite_current", "failed", "an estimated current is not finite"))
        elif c.size:
            cmax = float(c.max())
            if cmax > config.current_failed_factor * envelope:
                out.append(reason("implausible_current", "failed",
                                  f"estimated current reaches {cmax:.3g} m/s, more than "
                                  f"{config.current_failed_factor:g}× the mission's speed envelope of "
                                  f"{envelope:.2f} m/s", cmax, config.current_failed_factor * envelope))
            elif cmax > config.current_suspect_factor * envelope:
                out.append(reason("implausible_current", "suspect",
                                  f"estimated current reaches {cmax:.2f} m/s, faster than the vehicle "
                                  f"(envelope {envelope:.2f} m/s)", cmax, config.current_suspect_factor * envelope))
    if expects_sigmas:
        out.extend(_sigma_checks(traj, pos, config))
    return out


def _sigma_checks(traj, pos: np.ndarray, config: VerdictConfig) -> list[dict]:
    out = []
    sig = traj.as_array("sigma_north", "sigma_east")
    nan = ~np.all(np.isfinite(sig), axis=1)
    n = len(traj)
    if nan.any():
        frac = float(nan.mean())
        level = "failed" if frac > config.nan_sigma_failed_fraction else "suspect"
        out.append(reason("nan_sigma", level,
                          f"marginal covariance not computable (nearly indeterminate system) at {int(nan.sum())} "
                          f"of {n} keyframes", frac, config.nan_sigma_failed_fraction))
    if (~nan).any():
        distance = float(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1))) if n > 1 else 0.0
        s = float(np.max(np.hypot(sig[~nan, 0], sig[~nan, 1])))
        for level, frac in (("failed", config.sigma_failed_fraction), ("suspect", config.sigma_suspect_fraction)):
            limit = max(config.sigma_floor_m, frac * distance)
            if s > limit:
                out.append(reason("absurd_sigma", level,
                                  f"horizontal 1-σ reaches {s:.3g} m, above {frac:g}× the {distance:.0f} m travelled",
                                  s, limit))
                break
    return out


def anchor_checks(mission, result, config: VerdictConfig = DEFAULT, sensors=None) -> list[dict]:
    """The trajectory against the GPS fixes and the DVL bottom track it spans (the baselines).

    ``sensors``: the :class:`auvgraph.graph.config.GraphConfig` whose GPS depth limit and
    σ and DVL σ the fixes and pings are judged with (default: the graph's for this mission,
    ``GraphConfig.from_mission``, so a mission's own sensor σ applies here as in the graph)."""
    out: list[dict] = []
    traj = result.trajectory
    if len(traj) < 2:
        return out
    if sensors is None:
        sensors = GraphConfig.from_mission(mission)
    t = traj.t
    if mission.has("gps") and len(mission.gps):
        g = mission.gps
        inside = (g.t >= t[0]) & (g.t <= t[-1])
        if mission.has("depth") and len(mission.depth):
            inside &= np.interp(g.t, mission.depth.t, mission.depth["depth"]) <= sensors.gps_max_depth_m
        if inside.sum() >= config.gate_min_count:
            est = np.column_stack([np.interp(g.t[inside], t, traj[c]) for c in ("north", "east")])
            sig = np.where(g["sigma"][inside] > 0, g["sigma"][inside], sensors.gps_sigma_default)
            d2 = np.sum((est - np.column_stack([g["north"][inside], g["east"][inside]])) ** 2, axis=1) / sig ** 2
            out.extend(_gate("gps", d2, CHI2_95[2], config, "fixes", "the trajectory", worst="suspect"))
    if mission.has("dvl") and len(mission.dvl) and mission.has("attitude"):
        d = mission.dvl
        vb = d.as_array("vx", "vy", "vz")
        ok = (d["valid"] > 0.5) & np.all(np.isfinite(vb), axis=1) & (d.t >= t[0]) & (d.t <= t[-1])
        if ok.sum() >= config.gate_min_count:
            att = mission.attitude
            R = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], d.t[ok])
            v_ned = np.einsum("kij,kj->ki", R, vb[ok])[:, :2]
            est = np.column_stack([np.interp(d.t[ok], t, traj[c]) for c in ("vn", "ve")])
            s = np.hypot(sensors.dvl_sigma_body(vb[ok])[:, 0], config.anchor_velocity_sigma)
            d2 = np.sum((est - v_ned) ** 2, axis=1) / s ** 2
            out.extend(_gate("dvl", d2, CHI2_95[2], config, "bottom-track pings", "the trajectory's velocity",
                             worst="suspect"))
    return out


def _gate(stream: str, d2: np.ndarray, threshold: float, config: VerdictConfig, what: str,
          against: str, worst: str = "failed") -> list[dict]:
    """A reason when too many squared distances ``d2`` exceed ``threshold`` (at most level ``worst``)."""
    frac = float(np.mean(d2 > threshold))
    for level, limit in (("failed", config.gate_fraction_failed), ("suspect", config.gate_fraction_suspect)):
        if frac > limit:
            if LEVELS.index(level) > LEVELS.index(worst):
                level = worst
            return [reason(f"{stream}_inconsistent", level,
                           f"{100 * frac:.0f} % of {d2.size} {stream} {what} disagree with {against} "
                           f"(squared Mahalanobis distance above {threshold:g}, χ² 95 %)", frac, limit)]
    return []


# --- the graph --------------------------------------------------------------------------------
def factor_checks(residuals: dict, initial_error: float | None, final_error: float | None,
                  config: VerdictConfig = DEFAULT) -> tuple[list[dict], dict]:
    """Normalised cost per factor type, residual gates, total cost (see the module docstring).

    ``residuals``: ``{type: (times, whitened residual norms)}`` as
    :func:`auvgraph.graph.smoother.residual_report` returns. Returns the reasons
    and ``{type: {"n", "chi2_per_dof", "fraction_over_95"}}`` for summary.json.
    """
    out: list[dict] = []
    table: dict = {}
    total_dof = 0
    for kind, (_, norms) in residuals.items():
        norms = np.asarray(norms, dtype=float)
        if norms.size == 0:
            continue
        dof = FACTOR_DOF.get(kind, 3)
        total_dof += dof * norms.size
        d2 = norms ** 2
        chi2 = float(np.sum(d2) / (dof * norms.size)) if np.all(np.isfinite(d2)) else float("inf")
        entry = {"n": int(norms.size), "chi2_per_dof": chi2}
        if kind in GATED_TYPES:
            entry["fraction_over_95"] = float(np.mean(d2 > CHI2_95[dof]))
        table[kind] = entry
        # A type with few factors scatters widely about 1: it is suspect only when its cost is
        # also improbable for its degrees of freedom (one 6-dof bias prior at 3.7 per dof: p ≈ 1e-3).
        suspect_limit = max(config.chi2_dof_suspect, chi2_quantile(dof * norms.size) / (dof * norms.size))
        if kind in OVERRIDABLE_PRIORS:
            if not chi2 <= suspect_limit:
                out.append(reason(f"prior_overridden_{kind}", "ok",
                                  f"the data override the {kind} (normalised cost {chi2:.3g} per degree of "
                                  "freedom): the mission is unusual there and the estimate follows the data",
                                  chi2, suspect_limit))
            continue
        for level, limit in (("failed", config.chi2_dof_failed), ("suspect", suspect_limit)):
            if not chi2 <= limit:
                out.append(reason(f"cost_{kind}", level,
                                  f"{kind} factors have a normalised cost of {chi2:.3g} per degree of freedom "
                                  f"(a consistent type reads about 1 or less)", chi2, limit))
                break
        if kind in GATED_TYPES and norms.size >= config.gate_min_count:
            out.extend(_gate(kind, d2, CHI2_95[dof], config, "factors", "the solution"))
    total_dof = max(total_dof, 1)
    summary = {"factor_costs": table}
    if initial_error is not None and np.isfinite(initial_error):
        per = 2.0 * initial_error / total_dof
        summary["initial_chi2_per_dof"] = per
        if per > config.initial_chi2_dof_suspect:
            out.append(reason("absurd_initial_error", "suspect",
                              f"the graph's initial error is {initial_error:.3g} ({per:.3g} per degree of freedom): "
                              "the initial values were far from every measurement", per,
                              config.initial_chi2_dof_suspect))
    if final_error is not None:
        per = 2.0 * final_error / total_dof if np.isfinite(final_error) else float("inf")
        summary["final_chi2_per_dof"] = per if np.isfinite(per) else None
        if not per <= config.final_chi2_dof_failed:
            out.append(reason("final_cost", "failed",
                              f"the graph's final error is {final_error:.3g} ({per:.3g} per degree of freedom): "
                              "the measurements do not agree with the solution", per, config.final_chi2_dof_failed))
    return out, summary


def solver_checks(converged: bool, iterations: int, method: str = "") -> list[dict]:
    """The optimiser stopped on its convergence test, not on its iteration limit."""
    if converged:
        return []
    return [reason("not_converged", "suspect",
                   f"the optimiser ({method or 'batch'}) stopped after {iterations} iterations without converging",
                   iterations)]
