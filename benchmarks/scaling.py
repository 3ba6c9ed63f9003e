"""Scaling benchmark: end-to-end time and peak memory of ``--method graph`` against mission length.

Missions of 15 min, 30 min, 1 h and 2 h are flown with the bluewater-1h plan
(``simulate_scenario("bluewater-1h", duration=...)``) over a 100 m seabed, so
that the 15 min mission still has a survey leg (the 300 m default needs at least
~20 min for descent and ascent): the same descent, turns and ascent, a survey
that grows with the duration. Each mission is smoothed in its own subprocess
(load, ``--method graph`` as the command line runs it, write), so that peak
resident memories (VmHWM, see :func:`_peak_rss_mb`) do not mix.

Figures: per duration the wall time and the peak RSS, both also net of the
process baseline after the imports (Python + numpy + GTSAM, the same for every
size); the growth exponents b of t ∝ T^b and of RSS ∝ T^b, least squares in
log–log over the four sizes (targets: time ≤ 1.15, memory ≤ 1.1).

Run: ``python -m benchmarks scaling`` or ``python -m benchmarks.scaling``.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DURATIONS_S = (900.0, 1800.0, 3600.0, 7200.0)
SEABED_M = 100.0
TARGETS = {"time_exponent": 1.15, "memory_exponent": 1.1}


def _peak_rss_mb() -> float:
    """Peak resident memory of this process (MiB): VmHWM of /proc/self/status.

    Not ``getrusage(...).ru_maxrss``: Linux keeps that high-water mark across
    fork + exec, so a child started by a big parent reports the parent's peak
    (measured here: every size reported the parent's 1 594 MiB). VmHWM belongs to
    the address space, which exec replaces."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def measure_one(mission_dir: str) -> dict:
    """In this process: load, smooth (``--method graph``), write; wall time and peak RSS."""
    from auvgraph.io.mission import load_mission
    from auvgraph.io.results import write_result
    from auvgraph.methods import SmoothOptions, method_function
    from auvgraph.model.modelfile import gavia_baseline

    solve = method_function("graph")
    baseline = _peak_rss_mb()
    with tempfile.TemporaryDirectory(prefix="auvgraph-scaling-") as tmp:
        t0 = time.perf_counter()
        mission = load_mission(mission_dir)
        result = solve(mission, gavia_baseline(), SmoothOptions())
        write_result(result, Path(tmp) / "result")
        wall = time.perf_counter() - t0
    return {"wall_s": wall, "peak_rss_mb": _peak_rss_mb(), "baseline_rss_mb": baseline,
            "keyframes": int(result.summary.get("keyframes", 0))}


def _exponent(x, y) -> float:
    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def main(durations=DURATIONS_S) -> dict:
    from auvgraph.io.mission import write_mission
    from auvgraph.sim.scenarios import simulate_scenario

    rows = []
    with tempfile.TemporaryDirectory(prefix="auvgraph-scaling-") as tmp:
        for duration in durations:
            mission_dir = Path(tmp) / f"bluewater-{int(duration)}s"
            write_mission(simulate_scenario("bluewater-1h", duration=float(duration), seabed_depth=SEABED_M),
                          mission_dir)
            done = subprocess.run([sys.executable, "-m", "benchmarks.scaling", "--one", str(mission_dir)],
                                  capture_output=True, text=True, check=True)
            row = json.loads(done.stdout.strip().splitlines()[-1])
            row["duration_s"] = float(duration)
            row["net_rss_mb"] = row["peak_rss_mb"] - row["baseline_rss_mb"]
            rows.append(row)
            print(f"{duration:6.0f} s: {row['wall_s']:6.1f} s, peak {row['peak_rss_mb']:.0f} MiB "
                  f"(net {row['net_rss_mb']:.0f} MiB), {row['keyframes']} keyframes", flush=True)
    T = [r["duration_s"] for r in rows]
    out = {
        "seabed_m": SEABED_M,
        "runs": {f"{int(r['duration_s'])}s": {k: v for k, v in r.items() if k != "duration_s"} for r in rows},
        "time_exponent": _exponent(T, [r["wall_s"] for r in rows]),
        "memory_exponent": _exponent(T, [r["peak_rss_mb"] for r in rows]),
        "net_memory_exponent": _exponent(T, [r["net_rss_mb"] for r in rows]),
        "target_time_exponent": TARGETS["time_exponent"],
        "target_memory_exponent": TARGETS["memory_exponent"],
    }
    for key, value in out.items():
        if key != "runs":
            print(f"{key}: {value}")
    return out


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--one":
        print(json.dumps(measure_one(sys.argv[2])))
    else:
        main()
