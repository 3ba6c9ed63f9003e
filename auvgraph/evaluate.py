"""Metrics of a solution against the mission's truth, the comparison table, ``auvgraph evaluate``.

Definitions (all horizontal quantities are north/east, NED metres and m/s):

``final_error_m``
    ‖p̂(t_N) − p(t_N)‖ horizontal, at the last trajectory time t_N, truth
    linearly interpolated (thesis Figure 5.8: the error at the end of the mission).
``evaluation_start_s``
    The start of the evaluated span, the same for every method on a mission: the
    descent start t_d (the last surface GPS fix before the depth first exceeds
    1 m, :func:`auvgraph.events.descent_start`), or the first
    trajectory time when the mission has no GPS. The surface run before t_d is
    under GPS for every method and is not evaluated: counting it would lengthen
    the denominator of the percentage for methods whose trajectory includes it.
``distance_travelled_m``
    The 3-D path length Σ‖p(t_{i+1}) − p(t_i)‖ of the **truth** over the
    evaluated span [max(t_d, t_0), t_N] (truth rows inside the span plus the two
    interpolated end points), when the mission has truth.csv; otherwise the
    3-D path length of the result's own trajectory. The truth is used when
    available so that the denominator of the percentage does not depend on the
    estimate (a wiggling estimate must not lower its own error percentage).
    ``distance_source`` says which.
``final_error_pct_distance``
    100 · final_error_m / distance_travelled_m (thesis §5.4.2, "% of distance
    travelled").
``velocity_rms_mps``
    sqrt(mean_i ‖v̂_h(t_i) − v_h(t_i)‖²) over the trajectory rows in the
    evaluated span (thesis Figure 5.4, horizontal velocity RMS).
``current_rms_mps``
    sqrt(mean_j ‖ĉ_j − c(d_j)‖²) over the result's current layers j whose depth
    d_j lies within the depths the vehicle visited during the trajectory span,
    with current_truth.csv interpolated linearly in depth (and, for a current
    that changes in time, in time at the first time the vehicle reached d_j).
    None when the result has no current layers.
``coverage_2sigma``
    Fraction of trajectory rows in the evaluated span with (Δn/σ_n)² + (Δe/σ_e)² ≤ 2² (Mahalanobis
    distance with the diagonal sigmas). None when the sigmas are NaN. For a
    correct Gaussian 2-D estimate the expected value is 1 − e⁻² ≈ 0.865.
``coverage_rows`` / ``coverage_inside``
    The counts behind ``coverage_2sigma`` (rows with sigmas, rows inside), so that
    the coverage can be pooled over missions (:func:`pooled_coverage`).
``status`` / ``reasons``
    The solution's verdict as written by ``auvgraph smooth`` (summary.json,
    :mod:`auvgraph.graph.verdict`), shown as the table's last column, with one
    line per result that is not "ok"; "–" for a result written before verdicts.
``final_nees`` / ``final_inside_2sigma``
    (Δn/σ_n)² + (Δe/σ_e)² of the final error (χ² with 2 dof for a calibrated
    Gaussian estimate: mean 2) and whether it is ≤ 2². None without sigmas.

Pooling. Along one descent the error of a smoother is nearly one offset (how well
the surface fixes average out), so one mission's coverage is close to 0 or 1 and
says little; :func:`pooled_coverage` sums the rows over missions and counts the
missions whose final error lies inside the 2-σ ellipse (k of n, Binomial(n,
0.865) when calibrated), with the intervals of :func:`binomial_interval` and
:func:`nees_interval`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from auvgraph.io.tables import Table

TRUTH_METRICS = ("final_error_m", "final_error_pct_distance", "velocity_rms_mps",
                 "current_rms_mps", "coverage_2sigma")


def path_length(points: np.ndarray) -> float:
    """Σ ‖p_{i+1} − p_i‖ of an (N, D) polyline."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def truth_path_length(truth: Table, t0: float, t1: float) -> float:
    """3-D path length of the truth between t0 and t1 (end points interpolated)."""
    inside = (truth.t > t0) & (truth.t < t1)
    t = np.concatenate([[t0], truth.t[inside], [t1]])
    pts = np.column_stack([np.interp(t, truth.t, truth[c]) for c in ("north", "east", "down")])
    return path_length(pts)


def _interp_columns(table: Table, names, t: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, table.t, table[c]) for c in names])


def current_truth_at(current_truth: Table, depth: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) north/east truth current at ``depth`` (and times ``t`` when the table has a t column).

    Linear in depth (held beyond the table's depths); for a time-varying table,
    linear in time between the profiles at the bracketing times.
    """
    depth = np.asarray(depth, dtype=float)
    if "t" not in current_truth or t is None:
        order = np.argsort(current_truth["depth"], kind="stable")
        d = current_truth["depth"][order]
        return np.column_stack([np.interp(depth, d, current_truth[c][order]) for c in ("cn", "ce")])
    times = np.unique(current_truth["t"])
    profiles = []
    for tk in times:  # one profile per distinct time; few of them
        rows = current_truth["t"] == tk
        order = np.argsort(current_truth["depth"][rows], kind="stable")
        d = current_truth["depth"][rows][order]
        profiles.append(np.column_stack([np.interp(depth, d, current_truth[c][rows][order])
                                         for c in ("cn", "ce")]))
    profiles = np.stack(profiles)  # (T, N, 2)
    t = np.broadcast_to(np.asarray(t, dtype=float), depth.shape)
    j = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
    j1 = np.clip(j + 1, 0, len(times) - 1)
    span = times[j1] - times[j]
    w = np.where(span > 0, np.clip((t - times[j]) / np.where(span > 0, span, 1.0), 0, 1), 0.0)
    idx = np.arange(len(depth))
    return profiles[j, idx] * (1 - w)[:, None] + profiles[j1, idx] * w[:, None]


def _current_rms(mission, result, truth: Table, t0: float, t1: float):
    cur = result.currents
    if len(cur) == 0 or not mission.has("current_truth"):
        return None
    inside = (truth.t >= t0) & (truth.t <= t1)
    t_path = truth.t[inside] if inside.any() else truth.t
    d_path = truth["down"][inside] if inside.any() else truth["down"]
    visited = (cur["depth"] >= d_path.min()) & (cur["depth"] <= d_path.max())
    if not visited.any():
        return None
    depths = cur["depth"][visited]
    times = None
    if "t" in mission.current_truth:
        # the first time the vehicle reached each layer depth (descending through it)
        reached = np.maximum.accumulate(d_path)
        k = np.clip(np.searchsorted(reached, depths, side="left"), 0, len(t_path) - 1)
        times = t_path[k]
    true_c = current_truth_at(mission.current_truth, depths, times)
    est = np.column_stack([cur["cn"][visited], cur["ce"][visited]])
    return float(np.sqrt(np.mean(np.sum((est - true_c) ** 2, axis=1))))


def evaluation_start(mission, default: float) -> float:
    """The method-independent start of the evaluated span (see the module docstring)."""
    from auvgraph.errors import InsufficientDataError
    from auvgraph.events import descent_start

    try:
        return max(descent_start(mission), default)
    except InsufficientDataError:
        return default


def solution_metrics(mission, result) -> dict:
    """The summary.json metrics of ``result`` on ``mission`` (see the module docstring).

    Without truth.csv only ``distance_travelled_m`` (of the estimate) is returned.
    """
    traj = result.trajectory
    if len(traj) == 0:
        return {"distance_travelled_m": 0.0, "distance_source": "estimate"}
    est_pos = traj.as_array("north", "east", "down")
    metrics: dict = {}
    if not mission.has("truth") or len(mission.truth) < 2:
        metrics["distance_travelled_m"] = path_length(est_pos)
        metrics["distance_source"] = "estimate"
        return metrics
    truth = mission.truth
    overlap = (traj.t >= truth.t[0]) & (traj.t <= truth.t[-1])
    if not overlap.any():
        metrics["distance_travelled_m"] = path_length(est_pos)
        metrics["distance_source"] = "estimate"
        return metrics
    t_start = evaluation_start(mission, float(traj.t[overlap][0]))
    overlap &= traj.t >= t_start
    if not overlap.any():
        overlap[np.flatnonzero((traj.t >= truth.t[0]) & (traj.t <= truth.t[-1]))[-1]] = True
    t = traj.t[overlap]
    t0, t1 = float(t[0]), float(t[-1])
    metrics["evaluation_start_s"] = t0
    distance = truth_path_length(truth, t0, t1)
    true_pos = _interp_columns(truth, ("north", "east"), t)
    true_vel = _interp_columns(truth, ("vn", "ve"), t)
    err = traj.as_array("north", "east")[overlap] - true_pos
    verr = traj.as_array("vn", "ve")[overlap] - true_vel
    final = float(np.hypot(*err[-1]))
    metrics["distance_travelled_m"] = distance
    metrics["distance_source"] = "truth"
    metrics["final_error_m"] = final
    metrics["final_error_pct_distance"] = 100.0 * final / distance if distance > 0 else None
    metrics["velocity_rms_mps"] = float(np.sqrt(np.mean(np.sum(verr ** 2, axis=1))))
    metrics["current_rms_mps"] = _current_rms(mission, result, truth, t0, t1)
    sig = traj.as_array("sigma_north", "sigma_east")[overlap]
    ok = np.all(np.isfinite(sig) & (sig > 0), axis=1)
    if ok.any():
        m2 = np.sum((err[ok] / sig[ok]) ** 2, axis=1)
        metrics["coverage_2sigma"] = float(np.mean(m2 <= 4.0))
        metrics["coverage_rows"] = int(m2.size)
        metrics["coverage_inside"] = int(np.sum(m2 <= 4.0))
    else:
        metrics["coverage_2sigma"] = None
        metrics["coverage_rows"] = metrics["coverage_inside"] = None
    if ok[-1]:
        nees = float(np.sum((err[-1] / sig[-1]) ** 2))
        metrics["final_nees"] = nees
        metrics["final_inside_2sigma"] = bool(nees <= 4.0)
    else:
        metrics["final_nees"] = metrics["final_inside_2sigma"] = None
    return metrics


#: Probability that a 2-D Gaussian error lies inside its 2-σ ellipse: 1 − e⁻².
GAUSSIAN_2SIGMA_2D = 1.0 - math.exp(-2.0)


def between_fix_error(mission, result, gap_s: float = 10.0) -> dict:
    """The worst horizontal error between two consecutive GPS fixes, in % of the distance between them.

    The metric of a mid-water survey, whose final error the last surface fix pins.

    For every interval between consecutive fixes longer than ``gap_s`` (a dive): the
    largest |error| of the smoothed track strictly inside it, over the truth's path
    length from the one fix to the next. Returns the worst interval's ``pct``, ``error_m``,
    ``distance_m``, ``t`` (of the worst error) and ``per_interval`` (pct of each)."""
    gps_t = np.asarray(mission.gps.t, dtype=float)
    truth = mission.truth
    truth_ne = truth.as_array("north", "east")
    traj = result.trajectory
    est = traj.as_array("north", "east")
    out = []
    for g in np.flatnonzero(np.diff(gps_t) > gap_s):
        a, b = gps_t[g], gps_t[g + 1]
        inside = (traj.t > a) & (traj.t < b)
        if not inside.any():
            continue
        t = traj.t[inside]
        err = np.linalg.norm(est[inside] - _interp_columns(truth, ("north", "east"), t), axis=1)
        dist = path_length(truth_ne[(truth.t >= a) & (truth.t <= b)])   # horizontal, over the truth's samples
        i = int(np.argmax(err))
        out.append({"pct": 100.0 * float(err[i]) / dist, "error_m": float(err[i]), "distance_m": dist,
                    "t": float(t[i])})
    if not out:
        raise ValueError("between_fix_error: the mission has no interval between GPS fixes")
    worst = max(out, key=lambda r: r["pct"])
    return dict(worst, per_interval=[r["pct"] for r in out])


def binomial_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper–Pearson (exact) interval of a proportion from k successes in n trials."""
    from scipy.stats import beta

    if n <= 0:
        return (math.nan, math.nan)
    a = 0.5 * (1.0 - level)
    lo = 0.0 if k <= 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k >= n else float(beta.ppf(1.0 - a, k + 1, n - k))
    return (lo, hi)


def binomial_acceptance(n: int, p: float = GAUSSIAN_2SIGMA_2D, level: float = 0.95) -> tuple[int, int]:
    """(lo, hi): the central range of k ~ Binomial(n, p) holding at least ``level`` of it
    (P(k < lo) ≤ (1 − level)/2 and P(k > hi) ≤ (1 − level)/2)."""
    from scipy.stats import binom

    a = 0.5 * (1.0 - level)
    lo = int(binom.ppf(a, n, p))
    if binom.cdf(lo - 1, n, p) > a:  # ppf gives the smallest k with cdf ≥ a; keep P(k < lo) ≤ a
        lo -= 1
    hi = int(binom.isf(a, n, p))
    if binom.sf(hi, n, p) > a:
        hi += 1
    return (max(lo, 0), min(hi, n))


def nees_interval(n: int, dof: int = 2, level: float = 0.95) -> tuple[float, float]:
    """Central interval of the mean of n independent χ²(dof) values (a calibrated NEES):
    χ²_{n·dof} quantiles divided by n."""
    from scipy.stats import chi2

    if n <= 0:
        return (math.nan, math.nan)
    a = 0.5 * (1.0 - level)
    return (float(chi2.ppf(a, n * dof)) / n, float(chi2.ppf(1.0 - a, n * dof)) / n)


def pooled_coverage(rows: list[dict]) -> dict:
    """Coverage pooled over missions, from :func:`solution_metrics` rows (one method).

    Rows without sigmas (``coverage_rows`` None) or with an ``error`` are skipped.
    Returns ``missions`` (n, the missions with sigmas), ``rows`` / ``rows_inside``
    (all evaluated rows of those missions) and ``coverage`` (their ratio),
    ``coverage_se`` (its standard error with the mission as the unit, since rows of
    one mission are not independent; None for n < 2), ``final_inside`` (k, missions
    whose final error lies inside 2 σ, of ``final_missions``), ``final_rate`` (k/n),
    ``mean_final_nees``; all None when no mission has sigmas.
    """
    use = [r for r in rows if "error" not in r and r.get("coverage_rows")]
    out = {"missions": len(use), "rows": None, "rows_inside": None, "coverage": None, "coverage_se": None,
           "final_missions": None, "final_inside": None, "final_rate": None, "mean_final_nees": None}
    if not use:
        return out
    n_rows = np.array([r["coverage_rows"] for r in use], dtype=float)
    n_in = np.array([r["coverage_inside"] for r in use], dtype=float)
    p = float(n_in.sum() / n_rows.sum())
    out.update(rows=int(n_rows.sum()), rows_inside=int(n_in.sum()), coverage=p)
    if len(use) > 1:
        # ratio estimator with clusters (missions): se² = Σ(inside_i − p·rows_i)² / (n(n−1) · mean(rows)²)
        n = len(use)
        out["coverage_se"] = float(np.sqrt(np.sum((n_in - p * n_rows) ** 2) / (n * (n - 1))) / n_rows.mean())
    finals = [r for r in use if r.get("final_nees") is not None]
    if finals:
        k = sum(bool(r["final_inside_2sigma"]) for r in finals)
        out.update(final_missions=len(finals), final_inside=int(k), final_rate=k / len(finals),
                   mean_final_nees=float(np.mean([r["final_nees"] for r in finals])))
    return out


def evaluate_results(mission, results: list, labels: list[str] | None = None) -> list[dict]:
    """One row per result: label, method, runtime and :func:`solution_metrics` (recomputed)."""
    rows = []
    for i, result in enumerate(results):
        label = labels[i] if labels and i < len(labels) else (result.method or f"result{i + 1}")
        row = {"label": label, "method": result.method, "mission": mission.name,
               "runtime_s": result.summary.get("runtime_s"),
               "status": result.summary.get("status", "–"), "reasons": result.summary.get("reasons", [])}
        row.update(solution_metrics(mission, result))
        rows.append(row)
    return rows


def _fmt(value, digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}f}"


TABLE_COLUMNS = (
    ("label", "result", None),
    ("final_error_m", "final error (m)", 2),
    ("final_error_pct_distance", "% of distance", 2),
    ("velocity_rms_mps", "velocity RMS (m/s)", 3),
    ("current_rms_mps", "current RMS (m/s)", 3),
    ("coverage_2sigma", "2σ coverage", 2),
    ("runtime_s", "runtime (s)", 2),
    ("status", "status", None),
)


def markdown_table(rows: list[dict]) -> str:
    """A Markdown table of :func:`evaluate_results` rows (– for a missing value)."""
    lines = ["| " + " | ".join(h for _, h, _ in TABLE_COLUMNS) + " |",
             "|" + "|".join("---" if d is None else "---:" for _, _, d in TABLE_COLUMNS) + "|"]
    for row in rows:
        cells = [str(row.get(k, "")) if d is None else _fmt(row.get(k), d) for k, _, d in TABLE_COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_evaluate(args) -> int:
    """``auvgraph evaluate MISSION RESULT... [--plot DIR] [--json FILE]``."""
    from auvgraph.io.mission import load_mission
    from auvgraph.io.results import _jsonable, load_result

    mission = load_mission(args.mission)
    results = [load_result(p) for p in args.results]
    labels = [Path(p).name for p in args.results]
    rows = evaluate_results(mission, results, labels)
    print(f"mission {mission.name}" + ("" if mission.has("truth") else " (no truth.csv: no error metrics)"))
    print(markdown_table(rows), end="")
    for row, result in zip(rows, results):
        if row["status"] not in ("ok", "–"):
            from auvgraph.graph.verdict import headline

            print(f"{row['label']}: {headline(result.summary)}")
    if args.json is not None:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(_jsonable(rows), indent=2) + "\n")
    if args.plot is not None:
        try:
            from auvgraph.viz.plots import thesis_figures
        except ImportError:
            print("auvgraph evaluate: --plot needs auvgraph.viz.plots.thesis_figures, which is not available")
            return 1
        written = thesis_figures(rows, Path(args.plot), missions={mission.name: (mission, results)})
        print(f"wrote {len(written)} figures to {args.plot}")
    return 0
