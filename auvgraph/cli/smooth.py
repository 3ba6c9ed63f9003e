"""``auvgraph smooth MISSION --out RESULT [--model MODEL.json] [--method NAME] [--online] [--rrd]``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from auvgraph.methods import METHODS, SmoothOptions


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "smooth",
        help="re-localise a mission (batch factor graph by default)",
        description="Re-localise MISSION and write a result directory (trajectory.csv, "
        "currents.csv, summary.json, optionally recording.rrd). Nothing is written "
        "to RESULT unless the run succeeds.",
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
    p.add_argument("--rrd", action="store_true", help="also write recording.rrd (Rerun)")
    p.add_argument("--geojson", type=Path, default=None, metavar="FILE",
                   help="also write the tracks as GeoJSON (WGS-84; needs the mission's origin)")
    p.add_argument("--force", action="store_true", help="replace RESULT if it exists")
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
    stages.start("solve")
    start = time.perf_counter()
    result = solve(mission, model, options)
    runtime = time.perf_counter() - start
    result.summary.setdefault("method", args.method + ("-online" if args.online and args.method == "graph" else ""))
    result.summary["mission"] = mission.name
    result.summary["runtime_s"] = runtime
    result.summary.update(solution_metrics(mission, result))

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
    print(f"{args.method}: wrote {args.out} in {runtime:.2f} s")
    return 0
