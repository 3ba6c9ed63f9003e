"""Smoothing benchmark: bluewater-1h end to end, against bare GTSAM, and the online latencies.

Figures (``main() -> dict``):

* ``end_to_end_s``: load the mission directory, build the graph, solve (LM, QR),
  marginal sigmas, write the result directory (target ≤ 20 s);
* ``bare_gtsam_s``: the same already-built graph and initial values solved by a bare
  LM with MULTIFRONTAL_QR (no auvgraph code around it), and the ratio
  ``end_to_end_over_bare`` (target ≤ 2);
* ``isam2`` / ``fixed_lag``: per-keyframe update latency median / p99 / max (ms)
  over the first ``online_prefix_s`` seconds of the mission (the full iSAM2 grows
  with the chain; the fixed-lag smoother is flat) and the real-time factor
  (mission seconds processed per wall-clock second).

Run: ``python -m benchmarks smoothing`` or ``python benchmarks/smoothing.py``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import gtsam
import numpy as np

from auvgraph.graph.assembly import build_graph
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.online import solve_online
from auvgraph.graph.smoother import solve_problem
from auvgraph.io.mission import load_mission, write_mission
from auvgraph.io.results import write_result
from auvgraph.io.tables import Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline

SCENARIO = "bluewater-1h"


def _latency(ms: np.ndarray) -> dict:
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


def _prefix(mission: Mission, t_end: float) -> Mission:
    streams = {k: (v.select(v.t <= t_end) if "t" in v and k != "current_truth" else v)
               for k, v in mission.streams.items()}
    return Mission(mission.manifest, streams, mission.root)


def main(online_prefix_s: float = 900.0, fixed_lag_s: float = 30.0) -> dict:
    from auvgraph.sim.scenarios import simulate_scenario

    out: dict = {"scenario": SCENARIO}
    with tempfile.TemporaryDirectory(prefix="auvgraph-bench-") as tmp:
        mission_dir = Path(tmp) / SCENARIO
        write_mission(simulate_scenario(SCENARIO), mission_dir)
        model = gavia_baseline()
        options = SmoothOptions()

        # --- end to end -------------------------------------------------------
        t0 = time.perf_counter()
        mission = load_mission(mission_dir)
        t_load = time.perf_counter()
        problem = build_graph(mission, model, GraphConfig.from_mission(mission, options, model))
        t_build = time.perf_counter()
        result = solve_problem(mission, problem, options)
        t_solve = time.perf_counter()
        write_result(result, Path(tmp) / "result")
        t_end = time.perf_counter()
        out.update({
            "keyframes": problem.n_keyframes, "factors": int(problem.graph.size()),
            "load_s": t_load - t0, "build_s": t_build - t_load, "solve_and_sigmas_s": t_solve - t_build,
            "write_s": t_end - t_solve, "end_to_end_s": t_end - t0, "target_end_to_end_s": 20.0,
            "iterations": result.summary["iterations"],
        })
        if mission.has("truth"):
            from auvgraph.evaluate import solution_metrics
            m = solution_metrics(mission, result)
            out["final_error_pct_distance"] = m.get("final_error_pct_distance")

        # --- bare GTSAM on the same graph ---------------------------------------
        params = gtsam.LevenbergMarquardtParams()
        params.setLinearSolverType("MULTIFRONTAL_QR")
        params.setRelativeErrorTol(1e-7)  # as auvgraph.graph.batch.lm_params
        t0 = time.perf_counter()
        gtsam.LevenbergMarquardtOptimizer(problem.graph, problem.initial, params).optimize()
        bare = time.perf_counter() - t0
        out["bare_gtsam_s"] = bare
        out["end_to_end_over_bare"] = out["end_to_end_s"] / bare
        out["target_ratio"] = 2.0

        # --- online on a prefix ---------------------------------------------------
        short = _prefix(mission, mission.imu.t[0] + online_prefix_s)
        short_problem = build_graph(short, model, GraphConfig.from_mission(short, options, model))
        span = float(short_problem.t_kf[-1] - short_problem.t_kf[0])
        out["online_prefix_s"] = span
        for name, lag in (("isam2", None), ("fixed_lag", fixed_lag_s)):
            t0 = time.perf_counter()
            sol = solve_online(short_problem, lag_s=lag, sigma_every=0)
            wall = time.perf_counter() - t0
            out[name] = {**_latency(sol.latency_ms), "real_time_factor": span / wall,
                         "keyframes": short_problem.n_keyframes, "lag_s": lag}
        out["target_p99_ms"] = 10.0
    for key, value in out.items():
        print(f"{key}: {value}")
    return out


if __name__ == "__main__":
    main()
