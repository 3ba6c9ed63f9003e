"""``auvgraph export bag RESULT --out OUT.mcap [--mission MISSION]``.

Writes a result directory as a ROS 2 MCAP bag (nav_msgs/Odometry in map / base_link,
ENU / FLU, and the current profile) for RViz and Foxglove; the topics and frames are
in :mod:`auvgraph.io.bagexport` and docs/import.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a result in other tools' formats (ROS 2 MCAP bag)",
                       description="Write a result directory in another tool's format.")
    kinds = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    b = kinds.add_parser("bag", help="a ROS 2 MCAP bag (nav_msgs/Odometry, current profile)",
                         description="Write RESULT as an MCAP file: /auvgraph/odometry (nav_msgs/Odometry, "
                         "map ENU -> base_link FLU), /auvgraph/current_profile and /auvgraph/currents.")
    b.add_argument("result", type=Path, help="result directory (FORMAT.md)")
    b.add_argument("--out", type=Path, required=True, help="MCAP file to create (.mcap)")
    b.add_argument("--mission", type=Path, default=None,
                   help="the mission solved: adds its attitude as the orientation (and twist in base_link)")
    b.add_argument("--log-clock", action="store_true",
                   help="stamp messages on the imported log's clock (the mission's import.time_zero_ns; needs --mission)")
    b.add_argument("--force", action="store_true", help="replace OUT if it exists")
    b.set_defaults(func=run_bag)


def run_bag(args: argparse.Namespace) -> int:
    from auvgraph.errors import AuvgraphError
    from auvgraph.io.bagexport import export_result_bag
    from auvgraph.io.mission import load_mission

    mission = load_mission(args.mission) if args.mission is not None else None
    epoch = 0
    if args.log_clock:
        if mission is None:
            raise AuvgraphError("--log-clock needs --mission (the clock is in its mission.json import.time_zero_ns)")
        epoch = int(mission.manifest.extra.get("import", {}).get("time_zero_ns", 0))
    out = export_result_bag(args.result, args.out, mission, epoch_ns=epoch, overwrite=args.force)
    print(f"exported {args.result}: wrote {out}")
    return 0
