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
the whole peak's exponent is printed too). With the 8 h run (``--hours 1 2 4 8``),
the 8 h day is also smoothed in windows (``python -m auvgraph.windows``, 3600 s
windows, 600 s overlap) and its joins compared with the batch.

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
    else:
        from auvgraph.windows import main as windows_main

        def entry(a):
            return windows_main(a)

        args = [mission, "--out", out, "--window", str(WINDOW_S), "--overlap", str(OVERLAP_S)]
    base = _rss_mb()
    t0 = time.perf_counter()
    status = entry(args)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"status": status, "wall_s": wall, "peak_rss_mb": peak, "base_rss_mb": base}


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
        out.append({"t": join["t"], "max_abs_diff_over_window_sigma": worst})
    return out


def main(hours=HOURS) -> dict:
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
            row = {"hours": h, "simulate_s": round(simulate_s, 1), "smooth_s": round(run["wall_s"], 1),
                   "peak_rss_mb": round(run["peak_rss_mb"]), "base_rss_mb": round(run["base_rss_mb"]),
                   "data_rss_mb": round(run["peak_rss_mb"] - run["base_rss_mb"]), "exit": run["status"]}
            rows.append(row)
            print(row, flush=True)
        if 8 in hours:
            win = _run_child("windows", Path(tmp) / "survey-8h", Path(tmp) / "windowed-8h")
            out["windowed_8h"] = {"smooth_s": round(win["wall_s"], 1), "peak_rss_mb": round(win["peak_rss_mb"]),
                                  "exit": win["status"],
                                  "joins": _joins_against_batch(Path(tmp) / "windowed-8h", Path(tmp) / "result-8h")}
    out["runs"] = rows
    if len(rows) >= 2:
        h = [r["hours"] for r in rows]
        out["time_exponent"] = exponent(h, [r["smooth_s"] for r in rows])
        out["memory_exponent"] = exponent(h, [max(r["data_rss_mb"], 1) for r in rows])
        out["peak_memory_exponent"] = exponent(h, [r["peak_rss_mb"] for r in rows])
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
    elif len(sys.argv) > 2 and sys.argv[1] == "--hours":
        main(tuple(int(h) for h in sys.argv[2:]))
    else:
        main()
