"""Smoothing benchmark: bluewater-1h end to end, against bare GTSAM and the thesis
pipeline, and the online smoothers over the whole hour.

Figures (``main() -> dict``), each with its target:

Timed figures of the batch (end to end, bare solves) are the best of ``REPEATS``
runs each, taken side by side.

* ``end_to_end_s``: load the mission directory, ``--method graph`` exactly as the
  command line runs it (DVL false-lock pre-pass, graph, solve, sigmas), write the
  result directory (target ≤ 20 s). ``phases``: the same without the false-lock
  pre-pass, split into load / build / solve (Gauss–Newton) / marginal sigmas
  (one pass over the Bayes tree) / residual report.
* ``bare_gtsam``: the already-built graph and initial values solved by bare GTSAM
  optimizers with MULTIFRONTAL_QR and no auvgraph code around them — LM (relative
  tolerance 1e-7, as the project used before) and Gauss–Newton (same tolerance) —
  and ``end_to_end_over_bare`` against the faster of the two (target ≤ 2).
* ``thesis``: the thesis pipeline (``--method thesis``) on the same mission, its
  time and final error beside ours.
* ``isam2`` / ``fixed_lag``: per-keyframe update latency median / p99 / max (ms)
  over the whole hour (target p99 ≤ 10 ms), the real-time factor (mission seconds
  per wall-clock second), and the resident memory at 10 % and at 100 % of the
  hour (fixed lag: growth within 10 %). Each runs in its own subprocess (graph
  built there, then fed keyframe by keyframe), so its memory figures are its own.

Run: ``python -m benchmarks smoothing`` or ``python -m benchmarks.smoothing``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gtsam
import numpy as np

from auvgraph.graph import batch as batch_solver
from auvgraph.graph.assembly import build_graph
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.online import solve_online
from auvgraph.graph.smoother import reported_layer_states, residual_report
from auvgraph.io.mission import load_mission, write_mission
from auvgraph.io.results import write_result
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.model.modelfile import gavia_baseline

SCENARIO = "bluewater-1h"
REPEATS = 2  # end to end and bare solves: the best of this many, side by side
TARGETS = {"end_to_end_s": 20.0, "end_to_end_over_bare": 2.0, "online_p99_ms": 10.0,
           "fixed_lag_rss_growth_pct": 10.0}


def _latency(ms: np.ndarray) -> dict:
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def _final_error_pct(mission, result):
    if not mission.has("truth"):
        return None
    from auvgraph.evaluate import solution_metrics

    return solution_metrics(mission, result).get("final_error_pct_distance")


def _end_to_end(mission_dir: Path, out_dir: Path, model, options) -> dict:
    """Load, ``--method graph`` through the methods registry, write: the user's path."""
    t0 = time.perf_counter()
    mission = load_mission(mission_dir)
    result = method_function("graph")(mission, model, options)
    write_result(result, out_dir)
    wall = time.perf_counter() - t0
    return {"end_to_end_s": wall, "target_end_to_end_s": TARGETS["end_to_end_s"],
            "iterations": result.summary.get("iterations"),
            "final_error_pct_distance": _final_error_pct(mission, result)}


def _phases(mission_dir: Path, model, options) -> tuple[dict, object, object]:
    """The batch pipeline without the false-lock pre-pass, phase by phase."""
    t = [time.perf_counter()]
    mission = load_mission(mission_dir)
    t.append(time.perf_counter())
    problem = build_graph(mission, model, GraphConfig.from_mission(mission, options, model))
    t.append(time.perf_counter())
    sol = batch_solver.solve_batch(problem.graph, problem.initial)
    t.append(time.perf_counter())
    tree = sol.tree if sol.tree is not None else batch_solver.bayes_tree(problem.graph, sol.values)
    batch_solver.position_covariances(tree, sol.values, problem.n_keyframes)
    batch_solver.current_covariances(tree, problem.layer_states[reported_layer_states(problem)])
    t.append(time.perf_counter())
    residual_report(problem, sol.values)
    t.append(time.perf_counter())
    names = ("load_s", "build_s", "solve_s", "sigmas_s", "residuals_s")
    phases = {n: t[i + 1] - t[i] for i, n in enumerate(names)}
    phases["total_s"] = t[-1] - t[0]
    phases.update({"iterations": sol.iterations, "solver": sol.method, "keyframes": problem.n_keyframes,
                   "factors": int(problem.graph.size()), "layer_states": int(len(problem.layer_states))})
    return phases, mission, problem


def _bare(problem) -> dict:
    """The same graph solved by bare GTSAM optimizers (no auvgraph code)."""
    out = {}
    lm = gtsam.LevenbergMarquardtParams()
    lm.setLinearSolverType("MULTIFRONTAL_QR")
    lm.setRelativeErrorTol(1e-7)
    t0 = time.perf_counter()
    gtsam.LevenbergMarquardtOptimizer(problem.graph, problem.initial, lm).optimize()
    out["lm_s"] = time.perf_counter() - t0
    gn = gtsam.GaussNewtonParams()
    gn.setLinearSolverType("MULTIFRONTAL_QR")
    gn.setRelativeErrorTol(1e-7)
    t0 = time.perf_counter()
    gtsam.GaussNewtonOptimizer(problem.graph, problem.initial, gn).optimize()
    out["gauss_newton_s"] = time.perf_counter() - t0
    return out


def _online(mission_dir: Path, lag_s: float | None) -> dict:
    """One online run in a fresh subprocess, so that its resident memory is its own."""
    args = [sys.executable, "-m", "benchmarks.smoothing", "--online", str(mission_dir), str(lag_s or 0.0)]
    done = subprocess.run(args, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def online_run(mission_dir: str, lag_s: float | None) -> dict:
    """In this process: build the graph of the mission, feed it keyframe by keyframe."""
    model = gavia_baseline()
    options = SmoothOptions()
    mission = load_mission(mission_dir)
    problem = build_graph(mission, model, GraphConfig.from_mission(mission, options, model))
    span = float(problem.t_kf[-1] - problem.t_kf[0])
    rss_before = _rss_now_mb()
    t0 = time.perf_counter()
    sol = solve_online(problem, lag_s=lag_s, sigma_every=0, memory_every=50)
    wall = time.perf_counter() - t0
    rss = sol.rss_mb
    sampled = np.flatnonzero(np.isfinite(rss))
    early = sampled[np.searchsorted(sampled, len(rss) // 10)]
    late = sampled[-1]
    lat = sol.latency_ms
    out = {**_latency(lat), "target_p99_ms": TARGETS["online_p99_ms"],
           "real_time_factor": span / wall, "wall_s": wall, "keyframes": problem.n_keyframes,
           "lag_s": lag_s, "adcp": sol.adcp, "rejected": len(sol.rejected),
           "rss_before_online_mb": rss_before, "rss_at_10pct_mb": float(rss[early]),
           "rss_at_end_mb": float(rss[late]),
           "rss_growth_10pct_to_end_mb": float(rss[late] - rss[early]),
           "rss_growth_pct": float(100.0 * (rss[late] - rss[early]) / rss[early])}
    if sol.handover_keyframes:
        rest = np.ones(lat.size, bool)
        rest[sol.handover_keyframes] = False
        out.update({"handovers": len(sol.handover_keyframes),
                    "handover_latency_ms_max": float(lat[sol.handover_keyframes].max()),
                    "p99_ms_without_handovers": float(np.percentile(lat[rest], 99))})
    return out


def _rss_now_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def main(fixed_lag_s: float = 30.0) -> dict:
    from auvgraph.sim.scenarios import simulate_scenario

    out: dict = {"scenario": SCENARIO}
    model = gavia_baseline()
    options = SmoothOptions()
    with tempfile.TemporaryDirectory(prefix="auvgraph-bench-") as tmp:
        mission_dir = Path(tmp) / SCENARIO
        write_mission(simulate_scenario(SCENARIO), mission_dir)

        # best of REPEATS on both sides of the ratio (single runs varied 1.50–2.10 on this machine)
        runs = [_end_to_end(mission_dir, Path(tmp) / f"result{i}", model, options) for i in range(REPEATS)]
        out.update(min(runs, key=lambda r: r["end_to_end_s"]))
        out["end_to_end_runs_s"] = [round(r["end_to_end_s"], 2) for r in runs]
        phases, mission, problem = _phases(mission_dir, model, options)
        out["phases"] = phases

        bare_runs = [_bare(problem) for _ in range(REPEATS)]
        bare = {name: min(b[name] for b in bare_runs) for name in bare_runs[0]}
        bare["runs"] = bare_runs
        out["bare_gtsam"] = bare
        out["end_to_end_over_bare"] = out["end_to_end_s"] / min(bare["lm_s"], bare["gauss_newton_s"])
        out["end_to_end_over_bare_lm"] = out["end_to_end_s"] / bare["lm_s"]
        out["target_ratio"] = TARGETS["end_to_end_over_bare"]

        t0 = time.perf_counter()
        thesis = method_function("thesis")(mission, model, options)
        out["thesis"] = {"wall_s": time.perf_counter() - t0,
                         "final_error_pct_distance": _final_error_pct(mission, thesis)}

        out["isam2"] = _online(mission_dir, None)
        out["fixed_lag"] = _online(mission_dir, fixed_lag_s)
        out["fixed_lag"]["target_rss_growth_pct"] = TARGETS["fixed_lag_rss_growth_pct"]
    for key, value in out.items():
        print(f"{key}: {value}")
    return out


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--online":
        print(json.dumps(online_run(sys.argv[2], float(sys.argv[3]) or None)))
    else:
        main()
