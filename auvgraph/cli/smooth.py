"""``auvgraph smooth MISSION --out RESULT [--model MODEL.json] [--method NAME] [--online] [--rrd] [--keep-failed]``
``[--window SECONDS [--overlap SECONDS]]``.

``--window`` smooths a long mission in overlapping windows anchored at surface GPS
runs and stitched at the middle of each overlap (:func:`auvgraph.windows.smooth_windowed`,
docs/performance.md); the result has the same files, and summary.json gains
``windows`` and ``joins``. A batch method only: with ``--online`` it is bad input.

Every solution carries a verdict (summary.json ``status``: "ok", "suspect" or
"failed", with its ``reasons``; :mod:`auvgraph.graph.verdict`). Exit status:
0 written ("ok" or "suspect"; a suspect solution is also announced in one line
on stderr), 2 bad input (nothing written), 3 the solution failed its verdict
(one line on stderr; nothing written unless ``--keep-failed``, which writes it
with status "failed" for inspection and still exits 3).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from auvgraph.errors import AuvgraphError
from auvgraph.methods import METHODS, SmoothOptions

#: Exit status of a run whose solution failed its verdict (docs/reliability.md).
EXIT_FAILED_SOLUTION = 3


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "smooth",
        help="re-localise a mission (batch factor graph by default)",
        description="Re-localise MISSION and write a result directory (trajectory.csv, "
        "currents.csv, summary.json, optionally recording.rrd). Nothing is written "
        "to RESULT unless the run succeeds. Every solution gets a verdict (summary.json "
        "status ok / suspect / failed); exit status 3 when it failed (nothing written "
        "without --keep-failed), 2 on bad input.",
    )
    p.add_argument("mission", type=Path, help="mission directory (FORMAT.md)")
    p.add_argument("--out", type=Path, required=True, help="result directory to create")
    p.add_argument("--model", type=Path, default=None,
                   help="model JSON (auvgraph-model/1); default: the shipped Gavia baseline")
    p.add_argument("--method", default="graph", choices=list(METHODS),
                   help="solution method (default: graph)")
    p.add_argument("--online", action="store_true",
                   help="graph: incremental iSAM2 smoother; also writes the causal estimate (causal.csv)")
    p.add_argument("--fixed-lag", type=float, default=None, metavar="SECONDS",
                   help="with --online: bounded-memory fixed-lag smoother of this window")
    p.add_argument("--keyframe-rate", type=float, default=SmoothOptions.keyframe_rate_hz,
                   metavar="HZ", help="graph: keyframes per second (default %(default)s)")
    p.add_argument("--layer-thickness", type=float, default=SmoothOptions.layer_thickness_m,
                   metavar="M", help="graph: current-layer thickness in metres (default %(default)s)")
    p.add_argument("--imu-gate", choices=("robust", "thesis", "none"), default=SmoothOptions.imu_gate,
                   help="IMU outlier handling: robust kernel (default), the thesis' OR gate, or none")
    p.add_argument("--window", type=float, default=None, metavar="SECONDS",
                   help="smooth in overlapping windows of about this length, joined at surface GPS runs "
                        "(long surveys: time and memory of one window; docs/performance.md)")
    p.add_argument("--overlap", type=float, default=None, metavar="SECONDS",
                   help="with --window: overlap of neighbouring windows around their join (default 600)")
    p.add_argument("--rrd", action="store_true", help="also write recording.rrd (Rerun)")
    p.add_argument("--geojson", type=Path, default=None, metavar="FILE",
                   help="also write the tracks as GeoJSON (WGS-84; needs the mission's origin)")
    p.add_argument("--force", action="store_true", help="replace RESULT if it exists")
    p.add_argument("--keep-failed", action="store_true",
                   help="write RESULT even when the solution fails its verdict (status \"failed\" in "
                        "summary.json, for inspection); the exit status stays 3")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from auvgraph.progress import Stages

    if args.out.exists() and not args.force:
        raise FileExistsError(f"{args.out} exists; choose another --out or pass --force")
    with Stages("smooth", ("load", "solve", "write")) as stages:
        stages.start("load")
        return _run(args, stages)


def _run(args: argparse.Namespace, stages) -> int:
    from auvgraph.evaluate import solution_metrics
    from auvgraph.io.mission import load_mission
    from auvgraph.io.results import write_result
    from auvgraph.methods import method_function
    from auvgraph.model.modelfile import gavia_baseline, load_model

    mission = load_mission(args.mission)
    if getattr(args, "geojson", None) is not None:
        from auvgraph.viz.geojson import mission_origin

        mission_origin(mission)  # fail before solving if the mission has no origin
    model = load_model(args.model) if args.model else gavia_baseline()
    options = SmoothOptions(
        online=args.online,
        fixed_lag_s=args.fixed_lag,
        keyframe_rate_hz=args.keyframe_rate,
        layer_thickness_m=args.layer_thickness,
        imu_gate=args.imu_gate,
    )
    solve = method_function(args.method)
    window = getattr(args, "window", None)
    overlap = getattr(args, "overlap", None)
    if overlap is not None and window is None:
        raise AuvgraphError("--overlap needs --window")
    if window is not None:
        from auvgraph.windows import DEFAULT_OVERLAP_S, plan_windows, smooth_windowed

        if args.online:
            raise AuvgraphError("--window smooths in batch windows; drop --online")
        overlap = DEFAULT_OVERLAP_S if overlap is None else overlap
        plan_windows(mission, window, overlap)   # bad window options or no GPS: fail before solving

        def solve(mission, model, options, _method=args.method):
            return smooth_windowed(mission, model, options, window, overlap, _method)
    stages.start("solve")
    start = time.perf_counter()
    result = solve(mission, model, options)
    runtime = time.perf_counter() - start
    result.summary.setdefault("method", args.method + ("-online" if args.online and args.method == "graph" else ""))
    result.summary["mission"] = mission.name
    result.summary["runtime_s"] = runtime
    result.summary.update(solution_metrics(mission, result))
    status = result.summary.get("status", "ok")
    if status != "ok":
        from auvgraph.graph.verdict import headline

        tail = ""
        if status == "failed":
            tail = "; written for inspection (--keep-failed)" if args.keep_failed else \
                "; nothing written (--keep-failed writes it)"
        print(f"auvgraph smooth: {headline(result.summary)}{tail}", file=sys.stderr)
        if status == "failed" and not args.keep_failed:
            return EXIT_FAILED_SOLUTION

    recording = None
    if args.rrd:
        from auvgraph.viz.recording import write_recording

        def recording(path: Path) -> None:
            write_recording(path, mission, [result])

    stages.start("write")
    write_result(result, args.out, recording=recording, overwrite=args.force)
    if getattr(args, "geojson", None) is not None:
        from auvgraph.viz.geojson import write_geojson

        write_geojson(args.geojson, mission, [result])
    print(f"{args.method}: wrote {args.out} in {runtime:.2f} s ({status})")
    return EXIT_FAILED_SOLUTION if status == "failed" else 0
