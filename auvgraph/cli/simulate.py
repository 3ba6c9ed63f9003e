"""``auvgraph simulate SCENARIO --out DIR [--seed N]``."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate a scenario into a mission directory",
        description="Simulate SCENARIO (e.g. tamar-m5, trevallyn-id, bluewater-500) with all "
        "sensors and known truth, and write it as a mission directory. The same seed "
        "gives byte-identical files.",
    )
    p.add_argument("scenario", help="scenario name (see `auvgraph simulate --list`)", nargs="?")
    p.add_argument("--out", type=Path, help="mission directory to create")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's shipped seed)")
    p.add_argument("--list", action="store_true", help="list the scenarios and exit")
    p.add_argument("--force", action="store_true", help="replace DIR if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from auvgraph.io.mission import write_mission
    from auvgraph.sim.scenarios import SCENARIOS, simulate_scenario

    if args.list:
        for name, scenario in SCENARIOS.items():
            print(f"{name:18s} {scenario.summary}")
        return 0
    if not args.scenario or not args.out:
        raise SystemExit("auvgraph simulate: error: SCENARIO and --out are required")
    from auvgraph.progress import Stages

    with Stages("simulate", ("simulate", "write")) as stages:
        stages.start("simulate")
        mission = simulate_scenario(args.scenario, seed=args.seed)
        stages.start("write")
        write_mission(mission, args.out, overwrite=args.force)
    print(f"simulated {args.scenario}: wrote {args.out}")
    return 0
