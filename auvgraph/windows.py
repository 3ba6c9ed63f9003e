"""Windowed smoothing of a long survey: overlapping sub-missions, stitched in their overlaps.

A day of dives can be smoothed in one batch (memory and time grow with its length,
docs/performance.md), or in windows: :func:`plan_windows` cuts the mission into
sub-missions of at most about ``window_s`` seconds that overlap by at least
``overlap_s`` around a surface GPS run; :func:`smooth_windowed` smooths each one
with the public smoothing function (:func:`auvgraph.methods.method_function`, the
one ``auvgraph smooth`` calls) and stitches the trajectories at the middle of each
overlap.

Where windows overlap and join
------------------------------
A window is a mission of its own, so its horizontal position must be anchored by
surface GPS fixes, and it should begin and end where the vehicle has an absolute
fix. So each **overlap is centred on a surface GPS run** (fixes less than
``GPS_RUN_GAP_S`` apart) and the windows are **joined at the middle of that run**:
the latest run that keeps the window within ``window_s`` (a later one if none
does). Around the join the overlap spans ``overlap_s``, widened outwards to the
nearest absolute fixes, a GPS fix or a valid DVL bottom-track ping (velocity over
ground: the position error grows only slowly after the last GPS fix): the next
window starts at the last fix at or before ``join − overlap_s/2``, this one ends at
the first fix at or after ``join + overlap_s/2``. Both windows then hold the whole
GPS run at their join, and everything the vehicle measured for ``overlap_s/2`` on
either side. The first window starts with the mission and the last ends with it.
Without surface GPS fixes there is nothing to anchor a window to, and the mission
is refused (:class:`auvgraph.errors.AuvgraphError`). A window that starts after the
mission gets the IMU bias prior the whole mission implies there (the turn-on prior
widened by the bias random walk since the start, :func:`bias_prior_at`), not the
turn-on prior itself.

Stitching and the joins
-----------------------
Window k supplies the trajectory from the previous join up to (not including)
its join with window k+1. At each join both windows' estimates are compared
(interpolated to the join time): ``summary["joins"]`` lists both positions, their
difference and the two 1-σ per axis. The windows share the data around the join,
so they agree well inside their σ when all is well; a difference beyond
``JOIN_SUSPECT_SIGMAS`` × the combined σ marks the solution "suspect". The current
profile merges the windows' layers depth by depth (inverse-variance weighted mean;
σ: the smallest of the windows', since the windows share data and their errors
are not independent). The status is the worst of the windows' and the joins';
each window's reasons are kept with its index.

Usage::

    auvgraph smooth MISSION --out RESULT --window 3600 --overlap 600
    python -m auvgraph.windows MISSION --out RESULT --window 3600 --overlap 600

(the same options and exit statuses as ``auvgraph smooth``: 0 written, 2 bad input,
3 failed verdict), or from Python ``smooth_windowed(mission, model, options,
window_s=3600, overlap_s=600)``.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from auvgraph.errors import AuvgraphError
from auvgraph.io.results import Result
from auvgraph.io.tables import CURRENT_COLUMNS, TRAJECTORY_COLUMNS, Manifest, Mission, Table

#: GPS fixes closer than this (s) belong to one surface run.
GPS_RUN_GAP_S = 10.0
#: A join whose windows differ by more than this many combined 1-σ makes the solution suspect.
JOIN_SUSPECT_SIGMAS = 3.0
DEFAULT_WINDOW_S = 3600.0
DEFAULT_OVERLAP_S = 600.0


@dataclass(frozen=True)
class Window:
    """One sub-mission: its span and its joins with the neighbours (None at the ends)."""

    t0: float
    t1: float
    join_before: float | None = None
    join_after: float | None = None


def gps_runs(mission: Mission) -> np.ndarray:
    """(R, 2) first and last fix time of each surface GPS run (fixes < ``GPS_RUN_GAP_S`` apart)."""
    if not mission.has("gps") or len(mission.gps) == 0:
        return np.empty((0, 2))
    t = np.asarray(mission.gps.columns["t"], dtype=float)
    t = t[np.isfinite(np.asarray(mission.gps.columns["sigma"], dtype=float))]
    if t.size == 0:
        return np.empty((0, 2))
    breaks = np.flatnonzero(np.diff(t) > GPS_RUN_GAP_S)
    return np.column_stack([t[np.r_[0, breaks + 1]], t[np.r_[breaks, t.size - 1]]])


def absolute_fix_times(mission: Mission) -> np.ndarray:
    """Sorted times of every GPS fix and every valid DVL bottom-track ping."""
    parts = []
    if mission.has("gps"):
        parts.append(np.asarray(mission.gps.columns["t"], dtype=float))
    if mission.has("dvl"):
        dvl = mission.dvl.columns
        parts.append(np.asarray(dvl["t"], dtype=float)[np.asarray(dvl["valid"]) > 0.5])
    return np.sort(np.concatenate(parts)) if parts else np.empty(0)


def _mission_span(mission: Mission) -> tuple[float, float]:
    t = np.asarray(mission.imu.columns["t"], dtype=float)
    return float(t[0]), float(t[-1])


def plan_windows(mission: Mission, window_s: float = DEFAULT_WINDOW_S,
                 overlap_s: float = DEFAULT_OVERLAP_S) -> list[Window]:
    """The windows of ``mission`` (see the module docstring); one window if it is short enough."""
    window_s, overlap_s = float(window_s), float(overlap_s)
    if not (np.isfinite(window_s) and np.isfinite(overlap_s)) or overlap_s <= 0 or window_s <= 2 * overlap_s:
        raise AuvgraphError(f"windowed smoothing: need 0 < overlap < window / 2, got window {window_s:g} s, "
                            f"overlap {overlap_s:g} s")
    t_start, t_end = _mission_span(mission)
    runs = gps_runs(mission)
    if runs.size == 0:
        raise AuvgraphError(f"mission {mission.name!r}: windowed smoothing needs surface GPS fixes to anchor "
                            "each window (gps.csv has none); smooth it in one batch")
    centres = runs.mean(axis=1)
    fixes = absolute_fix_times(mission)
    half = 0.5 * overlap_s
    spans: list[tuple[float, float]] = []
    joins: list[float] = []
    s = t_start
    while s + window_s < t_end:
        # the join: the middle of the latest surface run that keeps the window within window_s
        # (a later one if none does); the overlap of 2 x half around it, widened to absolute fixes
        usable = (centres > s + overlap_s) & (centres + half < t_end)
        if not usable.any():
            break
        fits = usable & (centres + half <= s + window_s)
        k = int(np.flatnonzero(fits)[-1] if fits.any() else np.flatnonzero(usable)[0])
        join = float(centres[k])
        before = fixes[(fixes > s) & (fixes <= join - half)]
        s_next = float(before[-1]) if before.size else float(runs[k, 0])
        if s_next <= s:   # a surface run that began before this window: its first fix after s
            s_next = float(fixes[fixes > s][0])
        after = fixes[fixes >= join + half]
        end = float(after[0]) if after.size else float(runs[k, 1])
        spans.append((s, end))
        joins.append(join)
        s = s_next
    spans.append((s, t_end))
    return [Window(t0=a, t1=b, join_before=joins[k - 1] if k else None,
                   join_after=joins[k] if k < len(joins) else None)
            for k, (a, b) in enumerate(spans)]


def sub_mission(mission: Mission, t0: float, t1: float, name: str | None = None) -> Mission:
    """The part of ``mission`` with ``t0 ≤ t ≤ t1`` in every timed stream (a mission of its own).

    ``current_truth.csv`` is kept whole (truth, not a measurement); the manifest's
    segments are clipped to the span, those outside it dropped. A part that starts
    after the mission carries the IMU bias prior the whole mission implies at its
    start (:func:`bias_prior_at`): the bias has walked since the vehicle was switched on.
    """
    streams = {}
    for key, table in mission.streams.items():
        cols = table.columns
        if "t" not in cols or key == "current_truth":
            streams[key] = table
            continue
        t = np.asarray(cols["t"], dtype=float)
        keep = (t >= t0) & (t <= t1)
        streams[key] = Table(table.name, {c: np.asarray(v)[keep] for c, v in cols.items()}, table.source)
    extra = copy.deepcopy(mission.manifest.extra)
    if "segments" in extra:
        extra["segments"] = [{**seg, "t0": max(seg["t0"], t0), "t1": min(seg["t1"], t1)}
                             for seg in extra["segments"] if seg["t1"] > t0 and seg["t0"] < t1]
        if not extra["segments"]:
            del extra["segments"]
    t_start = float(np.asarray(mission.imu.columns["t"], dtype=float)[0])
    if t0 > t_start:
        sensors = extra.setdefault("sensors", {})
        sensors["imu"] = {**(sensors.get("imu") or {}), **bias_prior_at(mission, t0 - t_start)}
    manifest = Manifest(name=name or mission.name, streams=dict(mission.manifest.streams),
                        description=mission.manifest.description, origin=mission.manifest.origin,
                        format=mission.manifest.format, extra=extra)
    notes = [n for n in mission.load_notes if n.get("t1", t1) >= t0 and n.get("t0", t0) <= t1]
    return Mission(manifest, streams, mission.root, load_notes=notes)


def bias_prior_at(mission: Mission, elapsed_s: float) -> dict:
    """IMU bias prior σ ``elapsed_s`` after the mission's start: √(σ₀² + q²·elapsed) per sensor.

    σ₀ and the random walk q are the graph's (the mission's ``sensors`` block, else
    the GraphConfig defaults). Without it a window late in a long day would pin the
    walked bias to the turn-on prior (on the 8 h survey, windows 6-8 read "suspect":
    bias-prior cost 4.8-8.8 per degree of freedom).
    """
    from auvgraph.graph.config import GraphConfig

    config = GraphConfig.from_mission(mission)
    elapsed = max(float(elapsed_s), 0.0)
    return {"accel_bias_sigma": float(np.hypot(config.accel_bias_sigma, config.accel_bias_rw * np.sqrt(elapsed))),
            "gyro_bias_sigma": float(np.hypot(config.gyro_bias_sigma, config.gyro_bias_rw * np.sqrt(elapsed)))}


@dataclass
class JoinReport:
    """The two windows' estimates at one join."""

    t: float
    position_before_m: np.ndarray     # (3,) NED, the window before (interpolated to t)
    position_after_m: np.ndarray      # (3,) NED, the window after
    sigma_before_m: np.ndarray        # (3,) 1-σ of the window before
    sigma_after_m: np.ndarray         # (3,)
    windows: tuple[int, int] = field(default=(0, 1))

    @property
    def difference_m(self) -> np.ndarray:
        """Window before − window after (NED, m)."""
        return self.position_before_m - self.position_after_m

    def record(self) -> dict:
        combined = np.hypot(self.sigma_before_m, self.sigma_after_m)
        return {"t": self.t, "windows": [w + 1 for w in self.windows],   # 1-based, as in the reasons
                "position_before_ned_m": [float(x) for x in self.position_before_m],
                "position_after_ned_m": [float(x) for x in self.position_after_m],
                "difference_ned_m": [float(x) for x in self.difference_m],
                "sigma_before_ned_m": [float(x) for x in self.sigma_before_m],
                "sigma_after_ned_m": [float(x) for x in self.sigma_after_m],
                "max_difference_over_combined_sigma": float(np.max(np.abs(self.difference_m) / combined))}


def position_at(result: Result, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(NED position, NED 1-σ) of ``result``'s trajectory interpolated to time ``t``."""
    cols = result.trajectory.columns
    tt = np.asarray(cols["t"], dtype=float)
    pos = np.array([np.interp(t, tt, cols[c]) for c in ("north", "east", "down")])
    sig = np.array([np.interp(t, tt, cols[c]) for c in ("sigma_north", "sigma_east", "sigma_down")])
    return pos, sig


def stitch(windows: list[Window], results: list[Result]) -> tuple[Table, np.ndarray | None]:
    """The trajectory of each window between its joins, end to end (and the position covariance)."""
    parts: dict[str, list[np.ndarray]] = {c: [] for c in TRAJECTORY_COLUMNS}
    covs = []
    for window, result in zip(windows, results):
        cols = result.trajectory.columns
        t = np.asarray(cols["t"], dtype=float)
        keep = np.ones(t.size, bool)
        if window.join_before is not None:
            keep &= t >= window.join_before
        if window.join_after is not None:
            keep &= t < window.join_after
        for c in TRAJECTORY_COLUMNS:
            parts[c].append(np.asarray(cols[c], dtype=float)[keep])
        cov = result.diagnostics.get("position_cov") if result.diagnostics else None
        covs.append(None if cov is None or len(cov) != t.size else np.asarray(cov)[keep])
    table = Table("trajectory", {c: np.concatenate(v) for c, v in parts.items()})
    cov = np.concatenate(covs) if all(c is not None for c in covs) else None
    return table, cov


def merge_currents(results: list[Result]) -> Table:
    """The windows' current profiles merged depth by depth (see the module docstring)."""
    rows: dict[float, list[tuple[float, float, float, float]]] = {}
    for result in results:
        c = result.currents.columns
        for i, depth in enumerate(np.asarray(c["depth"], dtype=float)):
            rows.setdefault(round(float(depth), 6), []).append(
                (float(c["cn"][i]), float(c["ce"][i]), float(c["sigma_cn"][i]), float(c["sigma_ce"][i])))
    depths = sorted(rows)
    out = {k: np.full(len(depths), np.nan) for k in CURRENT_COLUMNS}
    out["depth"] = np.asarray(depths, dtype=float)
    for i, depth in enumerate(depths):
        values = np.asarray(rows[depth])
        for j, (mean_col, sigma_col) in enumerate((("cn", "sigma_cn"), ("ce", "sigma_ce"))):
            v, s = values[:, j], values[:, j + 2]
            ok = np.isfinite(s) & (s > 0) & np.isfinite(v)
            if ok.any():
                w = 1.0 / s[ok] ** 2
                out[mean_col][i] = float(np.sum(w * v[ok]) / np.sum(w))
                out[sigma_col][i] = float(s[ok].min())
            elif np.isfinite(v).any():
                out[mean_col][i] = float(np.nanmean(v))
    return Table("currents", out)


def smooth_windowed(mission: Mission, model, options=None, window_s: float = DEFAULT_WINDOW_S,
                    overlap_s: float = DEFAULT_OVERLAP_S, method: str = "graph",
                    solve: Callable | None = None) -> Result:
    """Smooth ``mission`` in overlapping windows with ``method`` and stitch them (module docstring).

    ``solve(mission, model, options) -> Result`` replaces the method's function when
    given. The summary carries ``windows`` (span, join, status, iterations, runtime
    of each) and ``joins`` (:class:`JoinReport` records); ``diagnostics["window_results"]``
    holds each window's own Result.
    """
    from auvgraph.graph import verdict
    from auvgraph.methods import SmoothOptions, method_function

    options = SmoothOptions() if options is None else options
    if getattr(options, "online", False):
        raise AuvgraphError("windowed smoothing is a batch method; drop --online")
    windows = plan_windows(mission, window_s, overlap_s)
    if solve is None:
        solve = method_function(method)
    results, records = [], []
    for k, window in enumerate(windows):
        part = sub_mission(mission, window.t0, window.t1, name=f"{mission.name}-window{k + 1}")
        start = time.perf_counter()
        result = solve(part, model, options)
        runtime = time.perf_counter() - start
        if result.diagnostics:
            # the window's graph is not kept: memory stays that of one window
            result.diagnostics = {k: v for k, v in result.diagnostics.items() if k != "problem"}
        results.append(result)
        records.append({"t0": window.t0, "t1": window.t1, "join_after": window.join_after,
                        "status": result.summary.get("status", "ok"),
                        "iterations": result.summary.get("iterations"), "runtime_s": runtime})
    joins = []
    for k, window in enumerate(windows[:-1]):
        p_a, s_a = position_at(results[k], window.join_after)
        p_b, s_b = position_at(results[k + 1], window.join_after)
        joins.append(JoinReport(window.join_after, p_a, p_b, s_a, s_b, (k, k + 1)))
    trajectory, position_cov = stitch(windows, results)
    reasons = []
    for k, result in enumerate(results):
        for r in result.summary.get("reasons", []):
            reasons.append({**r, "window": k + 1, "message": f"window {k + 1}: {r.get('message', '')}"})
    for join in joins:
        rec = join.record()
        ratio = rec["max_difference_over_combined_sigma"]
        if not np.isfinite(ratio) or ratio > JOIN_SUSPECT_SIGMAS:
            reasons.append(verdict.reason(
                "window-join", "suspect",
                f"windows {join.windows[0] + 1} and {join.windows[1] + 1} differ by {ratio:.1f} combined "
                f"sigma at their join (t = {join.t:.1f} s)", ratio, JOIN_SUSPECT_SIGMAS))
    summary = {"method": f"{method}-windowed", "mission": mission.name, "window_s": float(window_s),
               "overlap_s": float(overlap_s), "windows": records, "joins": [j.record() for j in joins],
               "rejected": [dict(r, window=k + 1) for k, res in enumerate(results)
                            for r in res.summary.get("rejected", [])]}
    verdict.apply(summary, reasons)
    diagnostics = {"window_results": results, "windows": windows, "join_reports": joins}
    if position_cov is not None:
        diagnostics["position_cov"] = position_cov
    return Result(trajectory=trajectory, currents=merge_currents(results), summary=summary,
                  diagnostics=diagnostics)


def main(argv: list[str] | None = None) -> int:
    """``python -m auvgraph.windows MISSION --out RESULT --window S --overlap S [...]``."""
    parser = argparse.ArgumentParser(
        prog="python -m auvgraph.windows",
        description="Smooth a long mission in overlapping windows anchored at surface GPS fixes, "
                    "stitched at the middle of each overlap (docs/performance.md).")
    parser.add_argument("mission")
    parser.add_argument("--out", required=True)
    parser.add_argument("--window", type=float, default=DEFAULT_WINDOW_S, metavar="SECONDS")
    parser.add_argument("--overlap", type=float, default=DEFAULT_OVERLAP_S, metavar="SECONDS")
    parser.add_argument("--model", default=None, help="model JSON; default: the shipped Gavia baseline")
    parser.add_argument("--method", default="graph")
    parser.add_argument("--force", action="store_true", help="replace RESULT if it exists")
    parser.add_argument("--keep-failed", action="store_true")
    args = parser.parse_args(argv)
    from pathlib import Path

    from auvgraph.evaluate import solution_metrics
    from auvgraph.graph.verdict import headline
    from auvgraph.io.mission import load_mission
    from auvgraph.io.results import write_result
    from auvgraph.methods import SmoothOptions
    from auvgraph.model.modelfile import gavia_baseline, load_model

    try:
        out = Path(args.out)
        if out.exists() and not args.force:
            raise FileExistsError(f"{out} exists; choose another --out or pass --force")
        mission = load_mission(args.mission)
        model = load_model(args.model) if args.model else gavia_baseline()
        start = time.perf_counter()
        result = smooth_windowed(mission, model, SmoothOptions(), args.window, args.overlap, args.method)
    except (AuvgraphError, FileExistsError, ValueError) as exc:
        print(f"auvgraph windows: error: {exc}", file=sys.stderr)
        return 2
    result.summary["runtime_s"] = time.perf_counter() - start
    result.summary.update(solution_metrics(mission, result))
    status = result.summary["status"]
    if status != "ok":
        print(f"auvgraph windows: {headline(result.summary)}", file=sys.stderr)
    if status == "failed" and not args.keep_failed:
        return 3
    write_result(result, out, overwrite=args.force)
    print(f"{args.method}-windowed: {len(result.summary['windows'])} windows, wrote {out} in "
          f"{result.summary['runtime_s']:.1f} s ({status})")
    return 3 if status == "failed" else 0


if __name__ == "__main__":
    sys.exit(main())
