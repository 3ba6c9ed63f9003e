"""Multi-hour surveys: batch smoothing of the ``survey-8h`` day at 1, 2, 4 (and 8) hours.

For each length the mission is simulated (``survey-8h`` with ``duration`` = the
length and ``dive_duration`` = 3600 s, so every variant is the same hour repeated:
one dive per hour, and the growth measures the smoother, not a change of shape) and
written to disk; then a fresh interpreter runs ``auvgraph smooth MISSION --out
RESULT`` (the command-line entry point, :func:`auvgraph.cli.main.main`) and reports
its wall time and its peak resident memory (``ru_maxrss``), and the resident memory
once the smoothing path is imported (gtsam, numpy, scipy: the base), so that the
data's share, peak − base, can be told apart.

Figures (``main() -> dict``): per length the simulation time, the smoothing wall
time, peak and base memory; the growth exponents b of time ∝ hoursᵇ and memory ∝
hoursᵇ (least squares on the logs over all lengths, and between consecutive
lengths), targets: time ≤ 1.15, memory ≤ 1.1 (on the data's share, peak − base;
the whole peak's exponent is printed too). Each length's DVL false-lock pre-pass
(``auvgraph.graph.smoother.false_lock_prepass`` on the graph, which is built first
and not timed: the pre-pass is a sub-graph of the one graph) is also run alone in a
fresh interpreter, so that the growth of the rest (smoothing time − pre-pass time)
is printed beside the whole; its peak memory includes that build. Times are wall-clock and CPU seconds of the process
(``*_cpu_s``, ``cpu_time_exponent``): on a loaded shared host the CPU seconds
are the steadier measure of the same work. The longest length (2 h or more) is also smoothed in
windows (``auvgraph smooth --window 3600 --overlap 600``) and, at every join, both
windows' positions are compared with the batch's in units of each window's own
reported 1-σ (``windowed``; ``--no-windows`` skips it).

Not in the default ``make bench`` set: 1 + 2 + 4 h take about 6 minutes on a quiet
2-core machine (8 h adds about 10 more). Run: ``python -m benchmarks survey`` or
``python -m benchmarks.survey [--hours 1 2 4 8]``.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HOURS = (1, 2, 4)
DIVE_S = 3600.0
WINDOW_S, OVERLAP_S = 3600.0, 600.0
TARGETS = {"time_exponent": 1.15, "memory_exponent": 1.1}


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def child(argv: list[str]) -> dict:
    """In a fresh interpreter: run a command-line entry point, report wall time and memory."""
    kind, mission, out = argv[:3]
    # the base: the smoothing path imported (gtsam, numpy, scipy), nothing read yet
    import auvgraph.graph.smoother  # noqa: F401
    import auvgraph.methods  # noqa: F401

    if kind == "smooth":
        from auvgraph.cli.main import main as entry

        args = ["--quiet", "smooth", mission, "--out", out]
    elif kind == "prepass":
        def entry(a):
            from auvgraph.graph.assembly import build_graph
            from auvgraph.graph.config import GraphConfig
            from auvgraph.graph.smoother import false_lock_prepass
            from auvgraph.io.mission import load_mission
            from auvgraph.methods import SmoothOptions
            from auvgraph.model.modelfile import gavia_baseline

            m = load_mission(a[0])
            model = gavia_baseline()
            problem = build_graph(m, model, GraphConfig.from_mission(m, SmoothOptions(), model))
            t, c = time.perf_counter(), time.process_time()
            gate = false_lock_prepass(m, problem)
            print(json.dumps({"prepass_windows": len(gate.windows), "prepass_factors": gate.factors,
                              "graph_factors": int(problem.graph.size())}), file=sys.stderr)
            return time.perf_counter() - t, time.process_time() - c

        args = [mission]
    else:
        from auvgraph.cli.main import main as entry

        args = ["--quiet", "smooth", mission, "--out", out, "--window", str(WINDOW_S), "--overlap", str(OVERLAP_S)]
    base = _rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    status = entry(args)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if kind == "prepass":   # the pre-pass alone, without loading the mission
        (wall, cpu), status = status, 0
    return {"status": status, "wall_s": wall, "cpu_s": cpu, "peak_rss_mb": peak, "base_rss_mb": base}


def _run_child(kind: str, mission: Path, out: Path) -> dict:
    done = subprocess.run([sys.executable, "-m", "benchmarks.survey", "--child", kind, str(mission), str(out)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{kind} of {mission.name} failed: {done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def exponent(hours, values) -> float:
    """b of values ∝ hoursᵇ, least squares on the logs."""
    return float(np.polyfit(np.log(hours), np.log(values), 1)[0])


def _joins_against_batch(result_dir: Path, batch_dir: Path) -> list[dict]:
    from auvgraph.io.results import load_result

    summary = json.loads((result_dir / "summary.json").read_text())
    batch = load_result(batch_dir).trajectory.columns
    out = []
    for join in summary["joins"]:
        p_batch = np.array([np.interp(join["t"], batch["t"], batch[c]) for c in ("north", "east", "down")])
        worst = 0.0
        for side in ("before", "after"):
            diff = np.asarray(join[f"position_{side}_ned_m"]) - p_batch
            worst = max(worst, float(np.max(np.abs(diff) / np.asarray(join[f"sigma_{side}_ned_m"]))))
        out.append({"t": join["t"], "max_abs_diff_over_window_sigma": round(worst, 3)})
    return out


def main(hours=HOURS, windows: bool = True) -> dict:
    from auvgraph.io.mission import write_mission
    from auvgraph.sim.scenarios import simulate_scenario

    hours = tuple(int(h) for h in hours)
    out: dict = {"scenario": "survey-8h", "dive_duration_s": DIVE_S, "hours": list(hours),
                 "load_average_start": list(os.getloadavg())}
    rows = []
    with tempfile.TemporaryDirectory(prefix="auvgraph-survey-") as tmp:
        for h in hours:
            t0 = time.perf_counter()
            mission = simulate_scenario("survey-8h", duration=3600.0 * h, dive_duration=DIVE_S)
            simulate_s = time.perf_counter() - t0
            mission_dir = write_mission(mission, Path(tmp) / f"survey-{h}h")
            del mission
            run = _run_child("smooth", mission_dir, Path(tmp) / f"result-{h}h")
            pre = _run_child("prepass", mission_dir, Path(tmp) / "unused")
            row = {"hours": h, "simulate_s": round(simulate_s, 1), "smooth_s": round(run["wall_s"], 1),
                   "peak_rss_mb": round(run["peak_rss_mb"]), "base_rss_mb": round(run["base_rss_mb"]),
                   "data_rss_mb": round(run["peak_rss_mb"] - run["base_rss_mb"]), "exit": run["status"],
                   "smooth_cpu_s": round(run["cpu_s"], 1), "prepass_cpu_s": round(pre["cpu_s"], 1),
                   "prepass_s": round(pre["wall_s"], 1), "prepass_peak_rss_mb": round(pre["peak_rss_mb"]),
                   "smooth_without_prepass_cpu_s": round(run["cpu_s"] - pre["cpu_s"], 1),
                   "load_average": round(os.getloadavg()[0], 1)}
            rows.append(row)
            print(row, flush=True)
        longest = max(hours)
        if windows and longest >= 2:
            name = f"survey-{longest}h"
            win = _run_child("windows", Path(tmp) / name, Path(tmp) / f"windowed-{longest}h")
            joins = _joins_against_batch(Path(tmp) / f"windowed-{longest}h", Path(tmp) / f"result-{longest}h")
            out["windowed"] = {"hours": longest, "smooth_s": round(win["wall_s"], 1),
                               "peak_rss_mb": round(win["peak_rss_mb"]), "exit": win["status"], "joins": joins,
                               "every_join_within_1_sigma": all(j["max_abs_diff_over_window_sigma"] <= 1.0
                                                                for j in joins)}
    out["runs"] = rows
    if len(rows) >= 2:
        h = [r["hours"] for r in rows]
        out["time_exponent"] = exponent(h, [r["smooth_s"] for r in rows])
        out["memory_exponent"] = exponent(h, [max(r["data_rss_mb"], 1) for r in rows])
        out["peak_memory_exponent"] = exponent(h, [r["peak_rss_mb"] for r in rows])
        # CPU seconds: a loaded shared host disturbs them far less than wall time
        out["cpu_time_exponent"] = exponent(h, [r["smooth_cpu_s"] for r in rows])
        out["cpu_time_exponent_without_prepass"] = exponent(h, [max(r["smooth_without_prepass_cpu_s"], 0.1)
                                                                for r in rows])
        out["prepass_cpu_time_exponent"] = exponent(h, [max(r["prepass_cpu_s"], 0.1) for r in rows])
        out["prepass_share_of_cpu_time"] = [round(r["prepass_cpu_s"] / r["smooth_cpu_s"], 3) for r in rows]
        out["time_exponent_pairs"] = [round(exponent(h[i:i + 2], [r["smooth_s"] for r in rows[i:i + 2]]), 3)
                                      for i in range(len(rows) - 1)]
        out["memory_exponent_pairs"] = [round(exponent(h[i:i + 2], [max(r["data_rss_mb"], 1) for r in rows[i:i + 2]]), 3)
                                        for i in range(len(rows) - 1)]
        out.update({f"target_{k}": v for k, v in TARGETS.items()})
    out["load_average_end"] = list(os.getloadavg())
    for key, value in out.items():
        print(f"{key}: {value}")
    return out


if __name__ == "__main__":
    if len(sys.argv) >= 5 and sys.argv[1] == "--child":
        print(json.dumps(child(sys.argv[2:5])))
    else:
        argv = sys.argv[1:]
        no_windows = "--no-windows" in argv
        argv = [a for a in argv if a != "--no-windows"]
        if len(argv) > 1 and argv[0] == "--hours":
            main(tuple(int(h) for h in argv[1:]), windows=not no_windows)
        else:
            main(windows=not no_windows)
