"""Onboard benchmark: the streaming navigator row by row, everything per keyframe included.

What is timed is what a vehicle pays: every row of the mission pushed into
:class:`auvgraph.graph.navigator.Navigator` in arrival order, and for each
keyframe its whole commit (the stream handlers' assembly and checks, the model's
ODE step, the prediction, the iSAM2 update and the estimate read-out;
``sigma_every=0`` as onboard, where the covariance is read when asked for).

Figures (``main() -> dict``), each with its target (issues 15 and 18):

* ``bluewater-1h`` full iSAM2 and 30 s fixed lag: per-keyframe wall time median /
  p99 / max (target p99 ≤ 10 ms; ≤ 7 ms on the development machine), the same
  in CPU time of the thread (what a shared, loaded machine does not inflate), the
  CPU used at real time by the whole push loop, rows between keyframes included,
  as % of one core (the mission's IMU is 100 Hz; target ≤ 10 %), and the resident
  memory at 10 % of the run and at its end (fixed lag: growth ≤ 10 %). Since the
  handover fixed lag's window grows from lag to lag + period between handovers and
  shrinks back (on bluewater-1h its resident memory swings by ~20 % each cycle),
  one sample depends on where in that cycle it falls; the largest sample over
  10-20 % of the run against the largest over its last 10 % (each a tenth of the
  run, ≥ one 120 s cycle when the run is ≥ 20 min) compares like with like.
* ``before``: the same runs with the navigator of :data:`BASELINE_REV` (exported
  with ``git archive`` into a temporary directory and run there), taken in the
  same run of the benchmark, alternating with the current code, so both see the
  same machine.
* with ``--reserve-mb MB``: the current code once more, with that much heap touched before its loop
  (:func:`auvgraph.graph.heap.reserve`, the real-time setting of docs/online.md: no page faults in
  the keyframes for the memory reserved); every run reports the minor page faults of its loop.
* with ``--repeat N``: per tree and mode, each run's CPU p99 and, from each keyframe's least
  CPU over the N runs, a median / p99 / max that leaves out most of what the host did
  meanwhile (:func:`keyframe_minimum`; not a target, a reading of the code's own cost).
* ``survey-8h`` (``--survey``, about 10 minutes): the 30 s fixed lag over the
  simulated 8 h day (57 600 keyframes): latency and the resident memory from 10 %
  of the day to its end (target ≤ 10 % growth).

``--missions``: the closing table instead (:func:`mission_table`): on the six tamar missions
and bluewater-500, the batch's final error and, for the navigator in both modes, the causal
error at the moment of bottom lock (before and after) and the final smoothed error, and
whether it stays within 10 % of the batch's (a few minutes).

Each run is a fresh interpreter (its memory figures are its own). Run:
``python -m benchmarks online`` (bluewater-1h, before and after), ``python -m
benchmarks.online [--survey] [--no-baseline] [--baseline REV] [--until SECONDS]
[--mission DIR] [--repeat N] [--reserve-mb MB] [--missions]``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "bluewater-1h"
LAG_S = 30.0
#: The navigator before the per-keyframe work of issue 15's closing (the commit it started from).
BASELINE_REV = "ba7a02f"
TARGETS = {"p99_ms": 10.0, "p99_ms_dev_machine": 7.0, "cpu_pct_real_time": 10.0, "fixed_lag_rss_growth_pct": 10.0}

#: One run, in a fresh interpreter whose working directory is the code under test (``-c``
#: puts it first on sys.path). Argv: mission directory, lag (0: full iSAM2), end time (0: all), heap to
#: reserve before the loop in MB (0: none; a tree without :mod:`auvgraph.graph.heap` reserves none).
_RUNNER = r'''
import json, os, resource, sys, time
import numpy as np
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.navigator import Navigator, mission_rows
from auvgraph.io.mission import load_mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline

def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20

mission = load_mission(sys.argv[1])
lag = float(sys.argv[2]) or None
t_end = float(sys.argv[3]) or np.inf
reserved = 0.0
try:
    from auvgraph.graph import heap
except ImportError:   # (a tree before the heap module)
    heap = None
if heap is not None and float(sys.argv[4]) > 0:
    reserved = heap.reserve(float(sys.argv[4]))
model = gavia_baseline()
options = SmoothOptions(online=True, fixed_lag_s=lag)
config = GraphConfig.from_mission(mission, options, model)
nav = Navigator(model, config, lag_s=lag, sigma_every=0, manifest=mission.manifest, options=options)
wall, cpu, rss = [], [], []
commit = nav._commit

def timed(t_k):
    w, c = time.perf_counter(), time.thread_time()
    commit(t_k)
    cpu.append(1e3 * (time.thread_time() - c))
    wall.append(1e3 * (time.perf_counter() - w))
    if len(wall) % 50 == 1:
        rss.append((len(wall), rss_mb(), heap.heap_in_use_mb() if heap is not None else None))

nav._commit = timed
rows = [r for r in mission_rows(mission) if r[0] <= t_end]
span = rows[-1][0] - rows[0][0]
del mission
faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
w0, c0 = time.perf_counter(), time.process_time()
for t, name, values in rows:
    nav.push(name, t, values)
loop_wall, loop_cpu = time.perf_counter() - w0, time.process_time() - c0
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0
wall, cpu = np.array(wall), np.array(cpu)
n = np.array([r[0] for r in rss])
mb = np.array([r[1] for r in rss])
early = int(np.searchsorted(n, len(wall) // 10))
tenth = max(len(wall) // 10, 1)

def peak(lo, hi, series=mb):  # the largest sample in keyframes [lo, hi) (a fixed lag's window grows between handovers)
    sel = (n >= lo) & (n < hi)
    return float(series[sel].max()) if sel.any() else float("nan")

p_early, p_late = peak(tenth, 2 * tenth), peak(len(wall) - tenth, len(wall) + 1)
# what the C allocator has handed out (with a reserve, the RSS is the reserve): the largest sample over
# 10-20 % of the run against the largest over its last 10 %, as the RSS peaks (the handover cycle)
heap_mb = np.array([np.nan if r[2] is None else r[2] for r in rss])
heap_10, heap_end = (None, None) if np.isnan(heap_mb).all() else (
    peak(tenth, 2 * tenth, heap_mb), peak(len(wall) - tenth, len(wall) + 1, heap_mb))
out = {"keyframes": len(wall), "mission_s": span, "loop_wall_s": loop_wall,
       "median_ms": float(np.median(wall)), "p99_ms": float(np.percentile(wall, 99)), "max_ms": float(wall.max()),
       "cpu_median_ms": float(np.median(cpu)), "cpu_p99_ms": float(np.percentile(cpu, 99)),
       "cpu_max_ms": float(cpu.max()), "cpu_pct_real_time": 100.0 * loop_cpu / span,
       "rss_at_10pct_mb": float(mb[early]), "rss_at_end_mb": float(mb[-1]),
       "rss_growth_pct": float(100.0 * (mb[-1] - mb[early]) / mb[early]),
       "rss_peak_10_20pct_mb": p_early, "rss_peak_last_10pct_mb": p_late,
       "rss_peak_growth_pct": float(100.0 * (p_late - p_early) / p_early),
       "load_average": os.getloadavg()[0], "reserved_mb": reserved, "minor_faults": int(faults),
       "heap_in_use_peak_10_20pct_mb": heap_10, "heap_in_use_peak_last_10pct_mb": heap_end,
       "cpu_ms": [round(float(x), 3) for x in cpu]}
print(json.dumps(out))
'''


#: The closing table of issue 15: per mission (a directory, or a scenario simulated by name) the
#: batch's final error and, for the navigator (full iSAM2 and the fixed lag), the causal error at
#: the moment of bottom lock and the final smoothed error. Argv: mission, "batch" or not.
_MISSION_RUNNER = r'''
import json, sys
from pathlib import Path
from auvgraph.evaluate import solution_metrics
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.model.modelfile import gavia_baseline
name, with_batch, lag_s = sys.argv[1], sys.argv[2] == "1", float(sys.argv[3])
if Path(name).is_dir():
    from auvgraph.io.mission import load_mission
    mission = load_mission(name)
else:
    from auvgraph.sim.scenarios import simulate_scenario
    mission = simulate_scenario(name)
solve, model, out = method_function("graph"), gavia_baseline(), {}
runs = {"isam2": SmoothOptions(online=True), "fixed_lag": SmoothOptions(online=True, fixed_lag_s=lag_s)}
if with_batch:
    runs = {"batch": SmoothOptions(), **runs}
for label, options in runs.items():
    result = solve(mission, model, options)
    m = {**result.summary, **solution_metrics(mission, result)}
    out[label] = {"final_error_m": m.get("final_error_m"), "status": m.get("status"),
                  "causal_error_at_bottom_lock_m": m.get("causal_error_at_bottom_lock_m"),
                  "causal_sigma_at_bottom_lock_m": m.get("causal_sigma_at_bottom_lock_m")}
print(json.dumps(out))
'''
MISSIONS = tuple(str(ROOT / "datasets" / f"tamar-m{i}") for i in range(1, 7)) + ("bluewater-500",)


def mission_table(baseline: str | None = BASELINE_REV, missions=MISSIONS) -> dict:
    """Causal error at bottom lock and final smoothed error, batch and navigator, before and after."""
    out: dict = {}
    lines = ["| mission | batch final (m) | full iSAM2: causal at lock before / after (m), final (m) | "
             "fixed lag 30 s: causal at lock before / after (m), final (m) | final within 10 % of batch "
             "(full / fixed lag) |", "|---|---|---|---|---|"]
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    with tempfile.TemporaryDirectory(prefix="auvgraph-online-") as tmp:
        before_root = None
        if baseline:
            before_root = Path(baseline) if Path(baseline).is_dir() else export(baseline, Path(tmp) / "before")
        for name in missions:
            row = {}
            for label, root, batch in (("before", before_root, False), ("after", ROOT, True)):
                if root is None:
                    continue
                done = subprocess.run([sys.executable, "-c", _MISSION_RUNNER, name, "1" if batch else "0",
                                       str(LAG_S)], cwd=root, env={**env, "PYTHONPATH": str(root)},
                                      capture_output=True, text=True, check=True)
                row[label] = json.loads(done.stdout.strip().splitlines()[-1])
            out[Path(name).name] = row
            a, b = row["after"], row.get("before", {})
            cells = [_fmt(a["batch"]["final_error_m"])]
            for mode in ("isam2", "fixed_lag"):
                cells.append(f"{_fmt(b.get(mode, {}).get('causal_error_at_bottom_lock_m'))} / "
                             f"{_fmt(a[mode]['causal_error_at_bottom_lock_m'])}, {_fmt(a[mode]['final_error_m'])}")
            within = ["yes" if a[m]["final_error_m"] <= 1.1 * a["batch"]["final_error_m"] else "no"
                      for m in ("isam2", "fixed_lag")]
            cells.append(" / ".join(within))
            lines.append(f"| {Path(name).name} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    print("\n".join(lines))
    return out


def _fmt(x) -> str:
    return "–" if x is None else f"{x:.3g}"


def run(code_root: Path, mission_dir: Path, lag_s: float | None, until_s: float = 0.0, reserve_mb: float = 0.0
        ) -> dict:
    """One navigator run of ``mission_dir`` with the code in ``code_root``, in its own interpreter
    (``reserve_mb``: :func:`auvgraph.graph.heap.reserve` before the loop)."""
    env = {**os.environ, "PYTHONPATH": str(code_root), "RERUN_ANALYTICS": "0"}
    done = subprocess.run([sys.executable, "-c", _RUNNER, str(mission_dir), str(lag_s or 0.0), str(until_s),
                           str(reserve_mb)],
                          cwd=code_root, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def export(rev: str, into: Path) -> Path:
    """The package as it was at ``rev`` (``git archive``), for the before figures."""
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "auvgraph", "factors"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def _simulated(name: str, into: Path) -> Path:
    from auvgraph.io.mission import write_mission
    from auvgraph.sim.scenarios import simulate_scenario

    path = into / name
    write_mission(simulate_scenario(name), path)
    return path


def _row(label: str, r: dict) -> str:
    return (f"| {label} | {r['median_ms']:.2f} / {r['p99_ms']:.2f} / {r['max_ms']:.0f} | "
            f"{r['cpu_median_ms']:.2f} / {r['cpu_p99_ms']:.2f} / {r['cpu_max_ms']:.0f} | "
            f"{r['cpu_pct_real_time']:.2f} % | {_growth(r['rss_at_10pct_mb'], r['rss_at_end_mb'])} | "
            f"{_growth(r['rss_peak_10_20pct_mb'], r['rss_peak_last_10pct_mb'])} | "
            f"{_growth(r['heap_in_use_peak_10_20pct_mb'], r['heap_in_use_peak_last_10pct_mb'])} | "
            f"{r['minor_faults']:.3g} | {r['load_average']:.1f} |")


def _growth(a: float | None, b: float | None) -> str:
    """"a → b MB (±x %)"; "–" when not measured (the heap in use of a tree without the heap module)."""
    return "–" if a is None or b is None else f"{a:.0f} → {b:.0f} MB ({100.0 * (b - a) / a:+.1f} %)"


def main(baseline: str | None = BASELINE_REV, survey: bool = False, until_s: float = 0.0,
         mission_dir: Path | None = None, repeat: int = 1, reserve_mb: float = 0.0) -> dict:
    """``repeat``: the before/after pairs of both modes that many times, alternating (the p99 moves
    by about a millisecond between runs of the same code on a shared host); ``out[mode]`` is the
    first run, ``out["repeats"]`` every run's CPU median / p99 / max, ``out["keyframe_minimum"]``
    the same of each keyframe's least CPU over the runs (:func:`keyframe_minimum`). ``reserve_mb`` > 0: the
    current code also runs with that much heap reserved before its loop (:mod:`auvgraph.graph.heap`, the
    real-time setting of docs/online.md), as a third run "reserved" beside before and after."""
    out: dict = {"scenario": SCENARIO, "targets": TARGETS, "baseline_rev": baseline}
    lines = ["| run | wall median / p99 / max (ms) | CPU median / p99 / max (ms) | CPU at real time "
             "(one core) | RSS 10 % → end | RSS peak 10-20 % → last 10 % | heap in use, peak 10-20 % → last 10 % | minor page faults "
             "| load |", "|---|---|---|---|---|---|---|---|---|"]
    per_keyframe: dict[str, list] = {}   # run name -> every repeat's per-keyframe CPU ms
    with tempfile.TemporaryDirectory(prefix="auvgraph-online-") as tmp:
        tmp = Path(tmp)
        mission = mission_dir or _simulated(SCENARIO, tmp)
        before_root = None
        if baseline:  # a revision, or a directory holding the package as it was
            before_root = Path(baseline) if Path(baseline).is_dir() else export(baseline, tmp / "before")
        for i in range(max(int(repeat), 1)):
            for mode, lag in (("isam2", None), ("fixed_lag", LAG_S)):
                # before and after back to back, so that both see the same machine
                for label, root, mb in (("before", before_root, 0.0), ("after", ROOT, 0.0),
                                        ("reserved", ROOT if reserve_mb > 0 else None, reserve_mb)):
                    if root is None:
                        continue
                    r = run(root, mission, lag, until_s, mb)
                    if i == 0:
                        if label == "after":
                            out[mode] = r
                        else:
                            out.setdefault(label, {})[mode] = r
                    out.setdefault("repeats", {}).setdefault(f"{mode} {label}", []).append(
                        [r["cpu_median_ms"], r["cpu_p99_ms"], r["cpu_max_ms"]])
                    per_keyframe.setdefault(f"{mode} {label}", []).append(r.pop("cpu_ms"))
                    name = f"{SCENARIO} {mode}" + {"before": f", before ({baseline})", "after": "",
                                                   "reserved": f", heap reserved ({reserve_mb:g} MB)"}[label]
                    lines.append(_row(name + (f", run {i + 1}" if repeat > 1 else ""), r))
        if survey:
            day = _simulated("survey-8h", tmp)
            out["survey_8h_fixed_lag"] = r = run(ROOT, day, LAG_S)
            r.pop("cpu_ms")
            lines.append(_row("survey-8h fixed_lag", r))
    print("\n".join(lines))
    for name, runs in out.get("repeats", {}).items() if repeat > 1 else ():
        p99 = sorted(r[1] for r in runs)
        print(f"{name}: CPU p99 over {len(p99)} runs " + ", ".join(f"{x:.2f}" for x in p99)
              + f" ms (median {statistics.median(p99):.2f})")
        least = keyframe_minimum(per_keyframe[name])
        out.setdefault("keyframe_minimum", {})[name] = least
        print(f"{name}: each keyframe's least CPU over the {len(p99)} runs, median / p99 / max "
              f"{least['median_ms']:.2f} / {least['p99_ms']:.2f} / {least['max_ms']:.1f} ms")
    return out


def keyframe_minimum(runs: list) -> dict:
    """Each keyframe's least CPU time over repeated runs of the same code, and its median, p99, max.

    The navigator is deterministic, so a keyframe costs the same work in every run; what
    differs between runs is what the host did meanwhile (on this shared machine the dearest
    2 % of two runs' keyframes, 35 each over the first 900 s of bluewater-1h, had 5 in
    common). The least of the runs leaves out most of that, but not a slow spell that every
    run met at that keyframe; the targets are on the single runs' p99, which include the host."""
    n = min(len(r) for r in runs)
    least = np.min(np.array([r[:n] for r in runs], dtype=float), axis=0)
    return {"keyframes": int(n), "median_ms": float(np.median(least)), "p99_ms": float(np.percentile(least, 99)),
            "max_ms": float(least.max())}


if __name__ == "__main__":
    argv = sys.argv[1:]
    rev = None if "--no-baseline" in argv else (argv[argv.index("--baseline") + 1] if "--baseline" in argv
                                                 else BASELINE_REV)
    until = float(argv[argv.index("--until") + 1]) if "--until" in argv else 0.0
    given = Path(argv[argv.index("--mission") + 1]) if "--mission" in argv else None  # bluewater-1h written before
    repeat = int(argv[argv.index("--repeat") + 1]) if "--repeat" in argv else 1
    reserve = float(argv[argv.index("--reserve-mb") + 1]) if "--reserve-mb" in argv else 0.0
    if "--missions" in argv:
        print(json.dumps(mission_table(rev), indent=2))
    else:
        print(json.dumps(main(rev, survey="--survey" in argv, until_s=until, mission_dir=given, repeat=repeat,
                              reserve_mb=reserve), indent=2))
