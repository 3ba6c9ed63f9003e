"""Build the notebooks quickstart, thesis-figures and online-smoothing from this file.

The notebooks are generated, not edited by hand, so that their source is reviewable
Python and the committed ``.ipynb`` files stay clean (no outputs, fixed cell ids):

    python notebooks/build_notebooks.py            # (re)write the three notebooks
    python notebooks/build_notebooks.py --check    # exit 1 if a notebook is out of date

``identification.ipynb`` is written elsewhere (the model part of the package) and is
not touched here. Each notebook reads ``AUVGRAPH_NOTEBOOK_SMALL=1`` (set by
``tests/test_notebooks.py``) and then runs on its small variant of the data.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

KERNELSPEC = {"name": "python3", "display_name": "Python 3 (ipykernel)", "language": "python"}


def md(text: str) -> tuple[str, str]:
    return ("markdown", textwrap.dedent(text).strip("\n"))


def code(text: str) -> tuple[str, str]:
    return ("code", textwrap.dedent(text).strip("\n"))


# Every notebook's first code cell reads the small-data switch and ends its imports with
# ``%matplotlib inline``: auvgraph.viz.plots selects the Agg backend when imported (its
# figures are files), and the inline backend has to be selected again to show figures.
SETUP_NOTE = ("`AUVGRAPH_NOTEBOOK_SMALL=1` (the test suite sets it) selects the small "
              "variant described below.")


# --- quickstart ----------------------------------------------------------------------

QUICKSTART = [
    md("""
    # auvgraph quickstart: one Tamar descent from simulation to Rerun

    This notebook follows one mission the way a user works with the package:

    1. **simulate** a Tamar-estuary descent (thesis Table 5.2) with `auvgraph.sim`;
    2. **look** at the sensor streams: depth, pitch and speed, with the moment the DVL
       first locks on to the bottom;
    3. **smooth** it with the factor graph (`graph`) and with the thesis pipeline (`thesis`);
    4. **evaluate** both against the simulated truth (the Markdown table of `auvgraph evaluate`);
    5. **plot** the plan-view tracks against the truth, with the graph's 2σ ellipses;
    6. **write** the results and a Rerun recording, and open it with `auvgraph view`.

    """ + SETUP_NOTE + """ Small: mission 1 with a 15 s surface run and a 10 s level run at the
    bottom (the shortest variant); otherwise mission 5 with the
    scenario's default timing. Files are written under `results/quickstart/` of the working
    directory.
    """),
    code("""
    import os
    import time
    from pathlib import Path

    import matplotlib.pyplot as plt
    import numpy as np
    from IPython.display import Markdown, display
    from matplotlib.patches import Ellipse

    from auvgraph.cli.main import main as auvgraph_cli
    from auvgraph.evaluate import evaluate_results, markdown_table, solution_metrics
    from auvgraph.graph.smoother import bottom_lock_time
    from auvgraph.io.mission import write_mission
    from auvgraph.io.results import write_result
    from auvgraph.methods import SmoothOptions, method_function
    from auvgraph.model.modelfile import gavia_baseline
    from auvgraph.sim.scenarios import SCENARIOS, simulate_scenario
    from auvgraph.viz.plots import tracks_figure
    from auvgraph.viz.recording import write_recording

    %matplotlib inline

    SMALL = os.environ.get("AUVGRAPH_NOTEBOOK_SMALL") == "1"
    OUT = Path("results") / "quickstart"
    print("small variant" if SMALL else "full variant", "| output directory:", OUT.resolve())
    """),
    md("""
    ## 1. Simulate a mission

    `simulate_scenario(name, seed=None, **overrides)` flies the scenario's plan with the
    simulated "true" vehicle and samples every sensor; the same name, seed and overrides
    give the same mission. The overrides `surface_run` and `level_run` shorten the GPS
    run at the surface and the level run at the bottom.
    """),
    code("""
    if SMALL:
        scenario, overrides = "tamar-m1", {"surface_run": 15.0, "level_run": 10.0}
    else:
        scenario, overrides = "tamar-m5", {}
    mission = simulate_scenario(scenario, **overrides)

    print(f"{scenario}: {SCENARIOS[scenario].summary} (seed {SCENARIOS[scenario].default_seed})")
    print(mission.manifest.description)
    print()
    print(f"{'stream':14s} {'rows':>6s} {'rate (Hz)':>10s}")
    for name, table in mission.streams.items():
        if "t" in table and len(table) > 1:
            span = table.t[-1] - table.t[0]
            rate = f"{(len(table) - 1) / span:10.1f}" if span > 0 else f"{'-':>10s}"
        else:
            rate = f"{'-':>10s}"
        print(f"{name:14s} {len(table):6d} {rate}")
    print("\\nsegments:", mission.manifest.extra["segments"])
    """),
    md("""
    ## 2. Look at the streams

    Depth from the pressure sensor and from the truth, pitch from the INS attitude, and
    speed: the truth's speed over ground, the water-track speed through the water and the
    DVL bottom-track speed, the latter two only where the sensor marks its sample valid.
    The grey band is the descent; the dashed line is the first valid DVL bottom-track ping
    after the surface run (bottom lock).
    """),
    code("""
    truth = mission.truth
    t_lock = bottom_lock_time(mission, after=float(mission.gps.t[0]))
    descent = next(s for s in mission.manifest.extra["segments"] if s["name"] == "descent")

    fig, (ax_depth, ax_pitch, ax_speed) = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    ax_depth.plot(mission.depth.t, mission.depth["depth"], ".", ms=3, label="depth sensor")
    ax_depth.plot(truth.t, truth["down"], "k--", lw=1, label="truth")
    ax_depth.invert_yaxis()
    ax_depth.set_ylabel("depth (m)")
    ax_pitch.plot(mission.attitude.t, np.degrees(mission.attitude["pitch"]), lw=1)
    ax_pitch.set_ylabel("pitch (deg)")

    speed_truth = np.linalg.norm(truth.as_array("vn", "ve", "vd"), axis=1)
    ax_speed.plot(truth.t, speed_truth, "k--", lw=1, label="truth, over ground")
    for stream, label in (("water_track", "water track, through water"), ("dvl", "DVL bottom track")):
        if mission.has(stream):
            table = mission.streams[stream]
            valid = table["valid"] > 0.5
            speed = np.linalg.norm(table.as_array("vx", "vy", "vz"), axis=1)
            ax_speed.plot(table.t[valid], speed[valid], ".", ms=4, label=label + " (valid)")
    ax_speed.set_ylabel("speed (m/s)")
    ax_speed.set_xlabel("mission time (s)")
    for ax in (ax_depth, ax_pitch, ax_speed):
        ax.axvspan(descent["t0"], descent["t1"], color="0.9", zorder=0)
        if t_lock is not None:
            ax.axvline(t_lock, color="C3", ls="--", lw=1)
        ax.grid(alpha=0.3)
    ax_depth.legend(fontsize=8)
    ax_speed.legend(fontsize=8)
    fig.suptitle(f"{mission.name}: sensor streams (bottom lock at t = {t_lock:.1f} s)", fontsize=10)
    fig.tight_layout()
    """),
    md("""
    ## 3. Smooth: the factor graph and the thesis pipeline

    `method_function(name)` is the `solve(mission, model, options)` of each method of
    `auvgraph smooth --method NAME`. Both use the Gavia baseline model
    (`gavia_baseline()`, METHOD.md §1); the simulated vehicle differs from it by a few
    per cent, as a real vehicle differs from its identified model. As `auvgraph smooth`
    does, the run time and the truth metrics go into each result's summary.
    """),
    code("""
    model = gavia_baseline()
    results = {}
    for method in ("graph", "thesis"):
        start = time.perf_counter()
        result = method_function(method)(mission, model, SmoothOptions())
        result.summary["runtime_s"] = time.perf_counter() - start
        result.summary["mission"] = mission.name
        result.summary.update(solution_metrics(mission, result))
        results[method] = result
        print(f"{method:7s} {len(result.trajectory):4d} trajectory rows, "
              f"{len(result.currents):3d} current layers, {result.summary['runtime_s']:.2f} s")
    """),
    md("""
    ## 4. Evaluate

    `evaluate_results` recomputes the metrics of each result against `truth.csv` and
    `current_truth.csv` (definitions in `auvgraph.evaluate`); `markdown_table` is the table
    `auvgraph evaluate` prints. The thesis pipeline produces no position sigmas, hence no
    2σ coverage.
    """),
    code("""
    rows = evaluate_results(mission, list(results.values()))
    display(Markdown(markdown_table(rows)))
    """),
    md("""
    ## 5. Tracks in plan view, with 2σ

    `auvgraph.viz.plots.tracks_figure` draws the tracks (thesis Figure 5.7 style); on its
    plan view we add the graph's 2σ ellipses from the trajectory's `sigma_north` and
    `sigma_east` columns (axis-aligned, every few keyframes). Below it: the graph's
    horizontal error against its 2σ radius over time.
    """),
    code("""
    graph_track = results["graph"].trajectory
    fig = tracks_figure(mission, list(results.values()))
    plan = fig.axes[0]
    every = max(1, len(graph_track) // 25)
    for k in range(0, len(graph_track), every):
        plan.add_patch(Ellipse((graph_track["east"][k], graph_track["north"][k]),
                               width=4 * graph_track["sigma_east"][k], height=4 * graph_track["sigma_north"][k],
                               fill=False, color="C0", lw=0.8, alpha=0.7))
    plan.set_title("plan view; ellipses: graph 2σ", fontsize=9)

    true_ne = np.column_stack([np.interp(graph_track.t, truth.t, truth[c]) for c in ("north", "east")])
    error = np.linalg.norm(graph_track.as_array("north", "east") - true_ne, axis=1)
    radius_2sigma = 2 * np.hypot(graph_track["sigma_north"], graph_track["sigma_east"])
    fig2, ax = plt.subplots(figsize=(9, 3))
    ax.plot(graph_track.t, error, label="graph: horizontal error")
    ax.fill_between(graph_track.t, 0, radius_2sigma, color="C0", alpha=0.2,
                    label="graph: 2σ radius, 2·sqrt(σn² + σe²)")
    if t_lock is not None:
        ax.axvline(t_lock, color="C3", ls="--", lw=1, label="bottom lock")
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("metres")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig2.tight_layout()
    """),
    md("""
    ## 6. Write the results and a Rerun recording

    `write_mission` and `write_result` write the FORMAT.md directories (atomically);
    `write_result(..., recording=...)` adds `recording.rrd`, written by
    `auvgraph.viz.recording.write_recording` (what `auvgraph smooth --rrd` does). The
    command line reads the same directories back: `auvgraph evaluate` below prints the
    table of section 4 from the files.
    """),
    code("""
    write_mission(mission, OUT / "mission", overwrite=True)
    for method, result in results.items():
        write_result(result, OUT / method, overwrite=True,
                     recording=lambda path, result=result: write_recording(path, mission, [result]))
        files = sorted(p.name for p in (OUT / method).iterdir())
        print(f"{OUT / method}: {', '.join(files)}")
    print()
    status = auvgraph_cli(["evaluate", str(OUT / "mission"), str(OUT / "graph"), str(OUT / "thesis")])
    print("auvgraph evaluate exit status:", status)
    """),
    md("""
    To look at both solutions in the Rerun viewer (3-D tracks with the uncertainty
    ellipsoids, velocities against the truth, current profiles, diagnostics), run in a
    terminal (the native viewer opens when there is a display; otherwise the web viewer is
    served on 127.0.0.1 and its address printed):
    """),
    code("""
    print("auvgraph view", OUT / "graph", OUT / "thesis")
    """),
    md("""
    ## What the numbers say

    The sentences below are composed from the evaluation rows of section 4, not typed in.
    """),
    code("""
    by_method = {row["method"]: row for row in rows}
    g, th = by_method["graph"], by_method["thesis"]
    better = "smaller" if g["final_error_m"] < th["final_error_m"] else "larger"
    lines = [
        f"- Mission `{mission.name}`: the truth travelled {g['distance_travelled_m']:.1f} m over the evaluated "
        f"span (from t = {g['evaluation_start_s']:.1f} s); first DVL bottom lock at t = {t_lock:.1f} s.",
        f"- Final horizontal error: graph {g['final_error_m']:.2f} m ({g['final_error_pct_distance']:.2f} % of "
        f"distance), thesis pipeline {th['final_error_m']:.2f} m ({th['final_error_pct_distance']:.2f} %): "
        f"the graph's is {better}.",
        f"- Horizontal velocity RMS: graph {g['velocity_rms_mps']:.3f} m/s, thesis {th['velocity_rms_mps']:.3f} m/s.",
        f"- Current-profile RMS: graph {g['current_rms_mps']:.3f} m/s, thesis {th['current_rms_mps']:.3f} m/s.",
        f"- The truth lies inside the graph's 2σ ellipse at {100 * g['coverage_2sigma']:.0f} % of its evaluated "
        f"trajectory rows (for a correct 2-D Gaussian estimate: 1 − e⁻² = {100 * (1 - np.exp(-2)):.1f} %); "
        f"largest error / 2σ radius over the whole track: {np.max(error / radius_2sigma):.2f}.",
    ]
    display(Markdown("\\n".join(lines)))
    """),
    md("""
    ## What you saw

    - A simulated Tamar descent: a GPS run at the surface, a descent through the sheared
      current without bottom lock, then the DVL locking on in the last metres.
    - The factor graph and the thesis pipeline smoothing the same mission, and their errors
      against the truth in the table printed by the package (and again by `auvgraph evaluate`
      from the written files).
    - The plan-view tracks against the truth, the graph's 2σ ellipses, and its error
      against its own 2σ radius over time; the comparisons in the previous cell are
      computed from those rows.
    - A result directory per method with `recording.rrd`, to open with `auvgraph view`.

    Next: `thesis-figures.ipynb` (all methods on the six Tamar missions) and
    `online-smoothing.ipynb` (what the vehicle knew at each moment, with iSAM2).
    """),
]


# --- thesis-figures --------------------------------------------------------------------

THESIS_FIGURES = [
    md("""
    # The thesis figures: all methods on the six Tamar missions

    Thesis §5.4 compares the re-localisation methods on six descents in the Tamar estuary
    (Table 5.2: 20–31 m deep, mean flow 0.08–0.86 m/s). This notebook runs every method of
    `auvgraph.methods.METHODS` on the shipped simulated Tamar missions (`datasets/tamar-m*`),
    prints the methods × missions table, and draws the four thesis-style figures with
    `auvgraph.viz.plots.thesis_figures`: Figure 5.4 (velocity RMS), 5.6 (current profiles),
    5.7 (tracks) and 5.8 (final error in % of distance travelled).

    """ + SETUP_NOTE + """ **Small: two missions only, `tamar-m1` (the weakest flow,
    0.08 m/s) and `tamar-m5` (0.71 m/s), with every method**; otherwise all six missions.
    The figures are written under `results/thesis-figures/` of the working directory.
    """),
    code("""
    import os
    import time
    from pathlib import Path

    import numpy as np
    from IPython.display import Image, Markdown, display

    from auvgraph.evaluate import evaluate_results, markdown_table, solution_metrics
    from auvgraph.experiments import summary_table
    from auvgraph.io.mission import load_mission
    from auvgraph.methods import METHODS, SmoothOptions, method_function
    from auvgraph.model.modelfile import gavia_baseline
    from auvgraph.sim.datasets import DATASETS_DIR
    from auvgraph.viz.plots import thesis_figures

    %matplotlib inline

    SMALL = os.environ.get("AUVGRAPH_NOTEBOOK_SMALL") == "1"
    MISSIONS = ["tamar-m1", "tamar-m5"] if SMALL else [f"tamar-m{k}" for k in range(1, 7)]
    METHOD_NAMES = list(METHODS)
    OUT = Path("results") / "thesis-figures"
    print("missions:", ", ".join(MISSIONS))
    print("methods: ", ", ".join(METHOD_NAMES))
    print("datasets:", DATASETS_DIR)
    """),
    md("""
    ## The missions

    Each shipped mission records what it was simulated to reproduce (the thesis' Table 5.2
    row) and what the simulation gave (descent time, mean flow over the water column the
    vehicle dives through) in `manifest.extra["simulation"]`.
    """),
    code("""
    missions = {name: load_mission(DATASETS_DIR / name) for name in MISSIONS}
    lines = ["| mission | depth (m) | descent (s), Table 5.2 | descent (s), simulated | "
             "mean flow (m/s), Table 5.2 | mean flow (m/s), simulated | duration (s) |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for name, mission in missions.items():
        sim = mission.manifest.extra["simulation"]
        row = sim["table_5_2"]
        lines.append(f"| {name} | {row['depth_m']:g} | {row['descent_s']:g} | {sim['descent_time_s']:.1f} | "
                     f"{row['mean_flow_mps']:.2f} | {sim['mean_flow_mps']:.2f} | {mission.imu.t[-1]:.0f} |")
    display(Markdown("\\n".join(lines)))
    """),
    md("""
    ## Every method on every mission

    Each method gets the mission and the Gavia baseline model; the run time and the truth
    metrics are stored in the result's summary, as `auvgraph smooth` does. A method that
    fails stops the notebook: nothing is hidden.
    """),
    code("""
    model = gavia_baseline()
    results_by_mission = {}
    rows = []
    for name, mission in missions.items():
        results = []
        for method in METHOD_NAMES:
            start = time.perf_counter()
            result = method_function(method)(mission, model, SmoothOptions())
            result.summary["runtime_s"] = time.perf_counter() - start
            result.summary["mission"] = name
            result.summary.update(solution_metrics(mission, result))
            results.append(result)
        results_by_mission[name] = (mission, results)
        rows += evaluate_results(mission, results, labels=METHOD_NAMES)
        print(f"{name}: " + ", ".join(f"{r.method} {r.summary['runtime_s']:.2f} s" for r in results))
    """),
    md("""
    ## The methods × missions table

    Final position error in % of the distance travelled (thesis §5.4.2), in metres, the
    horizontal velocity RMS and the current-profile RMS against the truth (the metrics and
    the span they are evaluated over are defined in `auvgraph.evaluate`); below, the full
    evaluation table of each mission.
    """),
    code("""
    display(Markdown("**Final error, % of distance travelled**\\n\\n"
                     + summary_table(rows, METHOD_NAMES, MISSIONS)))
    display(Markdown("**Final error, m**\\n\\n" + summary_table(rows, METHOD_NAMES, MISSIONS, key="final_error_m")))
    velocity_cm = [{**r, "velocity_rms_cmps": 100 * r["velocity_rms_mps"]} for r in rows]
    display(Markdown("**Horizontal velocity RMS, cm/s**\\n\\n"
                     + summary_table(velocity_cm, METHOD_NAMES, MISSIONS, key="velocity_rms_cmps")))
    display(Markdown("**Current-profile RMS, m/s** (– where a method estimates no profile)\\n\\n"
                     + summary_table(rows, METHOD_NAMES, MISSIONS, key="current_rms_mps")))
    for name in MISSIONS:
        display(Markdown(f"**{name}**\\n\\n" + markdown_table([r for r in rows if r["mission"] == name])))
    """),
    md("""
    ## The four figures

    `thesis_figures(rows, out_dir, results_by_mission=...)` writes Figures 5.4 and 5.8
    (all missions, grouped bars) and Figures 5.6 and 5.7 (one of each per mission) as PNG
    files, and returns their paths.
    """),
    code("""
    paths = thesis_figures(rows, OUT, results_by_mission=results_by_mission)
    for path in paths:
        print(path)
    """),
    code("""
    for path in paths:
        display(Markdown(f"`{path.name}`"))
        display(Image(filename=str(path)))
    """),
    md("""
    ## What the numbers say

    Composed from the rows above: the best method per mission (smallest final error in
    metres), and each method's median final error over the missions run here.
    """),
    code("""
    lines = []
    for name in MISSIONS:
        mine = [r for r in rows if r["mission"] == name]
        best = min(mine, key=lambda r: r["final_error_m"])
        flow = missions[name].manifest.extra["simulation"]["mean_flow_mps"]
        lines.append(f"- `{name}` (mean flow {flow:.2f} m/s): smallest final error by `{best['method']}`, "
                     f"{best['final_error_m']:.2f} m = {best['final_error_pct_distance']:.2f} % of distance.")
    median = {m: float(np.median([r["final_error_pct_distance"] for r in rows if r["method"] == m]))
              for m in METHOD_NAMES}
    ranking = sorted(median, key=median.get)
    lines.append("- Median final error over these missions, % of distance travelled: "
                 + ", ".join(f"`{m}` {median[m]:.2f}" for m in ranking) + ".")
    display(Markdown("\\n".join(lines)))
    """),
    md("""
    ## What you saw

    - The shipped Tamar missions with their Table 5.2 targets beside what the simulation
      produced.
    - Every method of `auvgraph.methods.METHODS` (listed in the first code cell) on each
      mission, their errors in the methods × missions tables, and the four thesis-style
      figures written by `auvgraph.viz.plots.thesis_figures`.
    - Which method did best on each mission, and the ranking by median error, as the
      previous cell computed them from the rows (with the small variant: over two missions
      only; run without `AUVGRAPH_NOTEBOOK_SMALL` for all six).

    The same table from the command line: `python -m auvgraph.experiments --missions
    datasets/tamar-m1 ... datasets/tamar-m6 --out results/table`.
    """),
]


# --- online-smoothing ------------------------------------------------------------------

ONLINE = [
    md("""
    # Online smoothing with iSAM2: what the vehicle knew, and when

    `auvgraph smooth --online` pushes the mission's rows, in the order a logger writes them,
    into the streaming navigator (`auvgraph.graph.navigator.Navigator`). At each keyframe it
    assembles the factors of the rows that have arrived (each stream's handler with its
    causal checks), runs one iSAM2 update and records the estimate of the current state. That
    **causal** estimate is what a vehicle could have used for navigation at t_k. When the rows
    end, `finish()` gives the **smoothed** solution: with full iSAM2 the batch smoother on
    every row received, so it is the batch solution of the mission. This notebook shows

    - what each keyframe adds to the graph,
    - the causal and the smoothed position error over time against the truth, with the
      bottom-lock moment marked,
    - the per-keyframe cost,
    - the current profile: in hindsight, and as the navigator held it at three moments, and
    - the fixed-lag (bounded-memory) variant.

    """ + SETUP_NOTE + """ Small: the shipped `tamar-m5` mission (Table 5.2 mean flow 0.71 m/s);
    otherwise a simulated `bluewater-500` descent (a 500 m water column, well over a thousand
    keyframes: the runs then take minutes, not seconds).
    """),
    code("""
    import os
    import time

    import matplotlib.pyplot as plt
    import numpy as np
    from IPython.display import Markdown, display

    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.navigator import Navigator, mission_rows, run_mission
    from auvgraph.graph.smoother import solve
    from auvgraph.io.mission import load_mission
    from auvgraph.methods import SmoothOptions
    from auvgraph.model.modelfile import gavia_baseline
    from auvgraph.sim.datasets import DATASETS_DIR
    from auvgraph.sim.scenarios import simulate_scenario
    from auvgraph.viz.plots import current_profile_figure

    %matplotlib inline

    SMALL = os.environ.get("AUVGRAPH_NOTEBOOK_SMALL") == "1"
    mission = load_mission(DATASETS_DIR / "tamar-m5") if SMALL else simulate_scenario("bluewater-500")
    print(mission.name, "|", mission.manifest.description)
    print(f"duration {mission.imu.t[-1]:.0f} s, {len(mission.imu)} IMU samples")
    """),
    md("""
    ## The rows, and what each keyframe adds

    The mission's rows are pushed into a navigator one at a time, in a logger's order
    (`mission_rows`), as `run_mission` does; on the way, `estimate()` is kept at three
    moments (the profile section below plots them). `finish()` then gives the smoothed
    result. Each factor the navigator made carries the keyframe at which its rows were
    there (`nav.book.steps`). Below: how many factors of each kind iSAM2 has received by
    each keyframe (a flat line: none of that kind arrives).
    """),
    code("""
    model = gavia_baseline()
    online_options = SmoothOptions(online=True)
    nav = Navigator(model, GraphConfig.from_mission(mission, online_options, model),
                    manifest=mission.manifest, options=online_options)
    rows = list(mission_rows(mission))
    moments = list(np.quantile([t for t, _, _ in rows], [0.4, 0.7, 0.95]))
    snapshots = []   # the navigator's estimate at those moments
    start = time.perf_counter()
    for t, name, values in rows:
        if moments and t >= moments[0]:
            moments.pop(0)
            snapshots.append(nav.estimate())
        nav.push(name, t, values)
    online = nav.finish(mission)
    online_s = time.perf_counter() - start
    causal = online.extra_tables["causal.csv"]
    kinds = np.asarray(nav.book.types)
    steps = np.asarray(nav.book.steps)
    K = nav.K
    print(f"{K} keyframes, {len(kinds)} factors, {len(nav.layers.states)} current-layer states")

    names, counts = np.unique(kinds, return_counts=True)
    print("factors by kind:", ", ".join(f"{name} {count}" for name, count in zip(names, counts)))

    fig, ax = plt.subplots(figsize=(9, 3.5))
    for kind in ("imu", "model_velocity", "depth", "gps", "water_track", "adcp", "dvl"):
        count = np.cumsum(np.bincount(steps[kinds == kind], minlength=K)[:K])
        ax.step(causal.t, count, where="post", label=f"{kind} ({count[-1]})")
    ax.set_yscale("symlog", linthresh=1)
    ax.set_xlabel("keyframe time (s)")
    ax.set_ylabel("measurement factors\\ngiven to iSAM2 so far")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    """),
    md("""
    ## The onboard result, and the batch one

    The navigator's result carries the causal estimate in `extra_tables["causal.csv"]` (the
    same columns as `trajectory.csv`, with the causal sigmas), the per-keyframe cost in
    `summary["update_latency_ms"]` and `diagnostics["latency_ms"]`, and the onboard
    decisions (rejections, each with the time it was decided) in `summary["rejected"]`.
    `solve` without `online` is the batch smoother (`auvgraph smooth`).
    """),
    code("""
    start = time.perf_counter()
    batch = solve(mission, model, SmoothOptions())
    batch_s = time.perf_counter() - start

    smoothed = online.trajectory
    gap = np.linalg.norm(smoothed.as_array("north", "east", "down") - batch.trajectory.as_array("north", "east", "down"),
                         axis=1)
    print(f"navigator: {online_s:.2f} s for {K} keyframes (every row pushed one at a time); batch: {batch_s:.2f} s")
    print(f"smoothed (finish()) vs batch: largest position difference {gap.max():.3f} m")
    print("summary:", {k: online.summary[k] for k in ("update_latency_ms", "bottom_lock_t",
                                                      "causal_error_at_bottom_lock_m",
                                                      "causal_sigma_at_bottom_lock_m") if k in online.summary})
    """),
    md("""
    ## Causal vs smoothed vs truth

    The horizontal position error of the causal estimate (what iSAM2 knew right after
    keyframe k), of the smoothed estimate and of the batch solution, with the causal
    estimate's own 2σ radius. Between the last GPS fix and bottom lock nothing observes the
    position over ground: the causal estimate rests on the IMU, the vehicle model, the water
    track and the ADCP's current layers. At bottom lock the DVL observes the velocity over
    ground, and the smoother carries that information back through the descent (the current
    layers the vehicle passed are re-estimated).
    """),
    code("""
    truth = mission.truth
    t_lock = online.summary.get("bottom_lock_t")


    def horizontal_error(track):
        true_ne = np.column_stack([np.interp(track.t, truth.t, truth[c]) for c in ("north", "east")])
        return np.linalg.norm(track.as_array("north", "east") - true_ne, axis=1)


    err_causal, err_smoothed, err_batch = (horizontal_error(x) for x in (causal, smoothed, batch.trajectory))
    causal_2sigma = 2 * np.hypot(causal["sigma_north"], causal["sigma_east"])

    fig, ax = plt.subplots(figsize=(9, 4))
    ax.fill_between(causal.t, 0, causal_2sigma, color="C1", alpha=0.15, label="causal 2σ radius")
    ax.plot(causal.t, err_causal, color="C1", label="causal (iSAM2 at t_k)")
    ax.plot(smoothed.t, err_smoothed, color="C0", label="smoothed (finish())")
    ax.plot(batch.trajectory.t, err_batch, color="C2", ls=":", label="batch")
    if mission.has("gps"):
        ax.plot(mission.gps.t, np.zeros(len(mission.gps)), "|", color="goldenrod", ms=10, label="GPS fixes")
    if t_lock is not None:
        ax.axvline(t_lock, color="C3", ls="--", label=f"bottom lock, t = {t_lock:.1f} s")
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("horizontal error (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    """),
    md("""
    ## Per-keyframe cost

    Wall time of each keyframe's commit: the stream handlers' assembly and checks, the
    model's step, the prediction, the iSAM2 update and the read-out of the new state.
    Measured on this machine while it runs: the numbers depend on the load
    (`python -m benchmarks.online` measures them on a whole hour).
    """),
    code("""
    latency = online.diagnostics["latency_ms"]
    fig, (ax_hist, ax_time) = plt.subplots(1, 2, figsize=(10, 3.5))
    ax_hist.hist(latency, bins=40, color="C0")
    ax_hist.set_xlabel("keyframe cost (ms)")
    ax_hist.set_ylabel("keyframes")
    ax_time.plot(causal.t, latency, ".", ms=3)
    if t_lock is not None:
        ax_time.axvline(t_lock, color="C3", ls="--", label="bottom lock")
        ax_time.legend(fontsize=8)
    ax_time.set_xlabel("keyframe time (s)")
    ax_time.set_ylabel("cost (ms)")
    for ax in (ax_hist, ax_time):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    stats = online.summary["update_latency_ms"]
    print(f"cost over {len(latency)} keyframes: median {stats['median']:.1f} ms, p99 {stats['p99']:.1f} ms, "
          f"max {stats['max']:.1f} ms")
    """),
    md("""
    ## The current profile

    The current of each visited layer in hindsight (the batch solution, `graph`) with its
    ±2σ band, and the truth (thesis Figure 5.6 style). How the estimate evolved while the
    vehicle descended is in the next cell: the navigator's `estimate().profile` at three
    moments of the mission.
    """),
    code("""
    fig = current_profile_figure(mission, [batch])
    print(f"{len(batch.currents)} layers; largest 2σ of the north current "
          f"{2 * np.nanmax(batch.currents['sigma_cn']):.3f} m/s")
    """),
    md("""
    ### The profile as the vehicle knew it

    `auvgraph.graph.navigator.Navigator` takes the mission's rows one at a time, as a
    vehicle would (`push`), and `estimate()` gives at any moment the position, velocity,
    the current at the vehicle's layer and the profile so far: each layer state of the
    current layer epoch (a new one every `layer_epoch_max_s`, 120 s) with its 1-σ. Below,
    the north current of that profile at the three moments kept during the run above, with
    its ±2σ band.
    """),
    code("""
    fig, ax = plt.subplots(figsize=(5, 5))
    for i, est in enumerate(snapshots):
        if est is None or not est.profile:   # before the first keyframe, or out of every layer
            continue
        depth, cn, _, sigma_cn, _ = np.array(est.profile).T
        ax.plot(cn, depth, color=f"C{i}", label=f"t = {est.t:.0f} s ({len(depth)} layers)")
        ax.fill_betweenx(depth, cn - 2 * sigma_cn, cn + 2 * sigma_cn, color=f"C{i}", alpha=0.2)
        print(f"t = {est.t:6.0f} s: {len(depth)} layers {depth.min():.0f}–{depth.max():.0f} m, "
              f"σ north median {np.median(sigma_cn):.3f} m/s, status {est.status}")
    ax.invert_yaxis()
    ax.set_xlabel("north current (m/s)")
    ax.set_ylabel("depth (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    """),
    md("""
    ## Bounded memory: the fixed-lag variant

    `SmoothOptions(online=True, fixed_lag_s=...)` (`auvgraph smooth --online --fixed-lag`)
    marginalises what is older than the lag, so the cost per keyframe stops growing with the
    mission; a keyframe's smoothed estimate is then its estimate when it leaves the window.
    The same rows, with a 10 s window:
    """),
    code("""
    LAG_S = 10.0
    start = time.perf_counter()
    nav_lag, lagged = run_mission(mission, model, SmoothOptions(online=True, fixed_lag_s=LAG_S), lag_s=LAG_S)
    lagged_s = time.perf_counter() - start
    err_lag_causal = horizontal_error(lagged.extra_tables["causal.csv"])
    err_lag_final = horizontal_error(lagged.trajectory)
    lag_stats = lagged.summary["update_latency_ms"]
    print(f"fixed lag {LAG_S:g} s: {lagged_s:.2f} s in all; cost median {lag_stats['median']:.1f} ms, "
          f"max {lag_stats['max']:.1f} ms (full iSAM2: {stats['median']:.1f} / {stats['max']:.1f} ms)")
    print(f"factors dropped (would touch a variable already marginalised): {nav_lag.step.dropped}")
    print(f"largest horizontal error: causal {err_lag_causal.max():.2f} m, on leaving the window "
          f"{err_lag_final.max():.2f} m (batch: {err_batch.max():.2f} m)")
    """),
    md("""
    ## What the numbers say

    Composed from the arrays above.
    """),
    code("""
    lines = []
    if t_lock is not None:
        k_lock = int(np.searchsorted(causal.t, t_lock)) - 1
        lines.append(f"- Just before bottom lock (t = {causal.t[k_lock]:.1f} s) the causal error was "
                     f"{err_causal[k_lock]:.2f} m (its 2σ radius {causal_2sigma[k_lock]:.2f} m); the smoothed "
                     f"error at the same time is {err_smoothed[k_lock]:.2f} m.")
    lines.append(f"- Largest horizontal error over the mission: causal {err_causal.max():.2f} m, smoothed "
                 f"{err_smoothed.max():.2f} m, batch {err_batch.max():.2f} m.")
    inside = float(np.mean(err_causal <= causal_2sigma))
    lines.append(f"- The causal error stayed within its 2σ radius at {100 * inside:.0f} % of the keyframes.")
    lines.append(f"- The smoothed solution differs from batch by at most {gap.max():.3f} m.")
    lines.append(f"- Cost per keyframe: median {stats['median']:.1f} ms, max {stats['max']:.1f} ms over {K} keyframes "
                 f"({causal.t[-1] - causal.t[0]:.0f} s of mission).")
    display(Markdown("\\n".join(lines)))
    """),
    md("""
    ## What you saw

    - The factors that reach iSAM2 at each keyframe: IMU and model-velocity factors at every
      keyframe, GPS only at the surface, DVL bottom track only after bottom lock.
    - The causal error (what the vehicle knew at each moment) beside the smoothed and batch
      errors, with the bottom-lock moment marked — all printed above from the arrays.
    - The distribution of the per-keyframe cost on this machine, and the fixed-lag variant's
      cost and errors beside it.
    - The batch current profile against the truth, and the profile the streaming navigator
      held at three moments of the mission, with its σ.

    The command line equivalent: `auvgraph smooth MISSION --out RESULT --online` writes
    `causal.csv` beside `trajectory.csv`; `auvgraph follow` runs the same navigator on a log
    as it is written.
    """),
]


NOTEBOOKS = {
    "quickstart.ipynb": QUICKSTART,
    "thesis-figures.ipynb": THESIS_FIGURES,
    "online-smoothing.ipynb": ONLINE,
}


def build(name: str, cells: list[tuple[str, str]]) -> nbformat.NotebookNode:
    """A clean notebook (no outputs, no execution counts, ids ``<stem>-NN``)."""
    nb = new_notebook()
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    nb.metadata["language_info"] = {"name": "python"}
    stem = Path(name).stem
    for i, (kind, source) in enumerate(cells):
        cell = new_markdown_cell(source) if kind == "markdown" else new_code_cell(source)
        cell["id"] = f"{stem}-{i:02d}"
        nb.cells.append(cell)
    nbformat.validate(nb)
    return nb


def render(nb: nbformat.NotebookNode) -> str:
    return nbformat.writes(nb) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only check that the notebooks are up to date")
    parser.add_argument("--out", type=Path, default=HERE, help="directory for the notebooks (default: here)")
    args = parser.parse_args(argv)
    stale = []
    for name, cells in NOTEBOOKS.items():
        text = render(build(name, cells))
        path = args.out / name
        if args.check:
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                stale.append(name)
            continue
        path.write_text(text, encoding="utf-8")
        print(f"wrote {path}")
    if stale:
        print("out of date (run python notebooks/build_notebooks.py): " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
