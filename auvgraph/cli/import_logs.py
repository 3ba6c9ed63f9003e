"""``auvgraph import bag BAG --map MAP.toml --out MISSION`` and
``auvgraph import pd0 FILE --map MAP.toml --mission BASE --out MISSION``.

Converts vehicle logs to a mission directory (FORMAT.md) as a map file describes
them (docs/import.md); a PD0 file's DVL / ADCP streams join a base mission (a PD0
file holds no IMU, so it is never a mission by itself). Bad maps and bags give one line naming the file and topic,
exit status 2, and nothing written; rejected samples (e.g. GPS fixes without a fix)
are listed on stderr and in mission.json ``import.rejected``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import", help="convert vehicle logs (ROS 2 / ROS 1 bags, RDI PD0 files) to a mission",
                       description="Convert vehicle logs to a mission directory as MAP.toml describes "
                       "them (docs/import.md). Nothing is written unless the conversion succeeds.")
    kinds = p.add_subparsers(dest="source", metavar="SOURCE", required=True)
    b = kinds.add_parser("bag", help="a ROS 2 bag (MCAP or sqlite3 directory) or a ROS 1 .bag file",
                         description="Convert the topics MAP.toml names to a mission directory.")
    b.add_argument("bag", type=Path, help="ROS 2 bag directory, or ROS 1 .bag file")
    b.add_argument("--map", type=Path, required=True, help="map file (TOML; docs/import.md)")
    b.add_argument("--out", type=Path, required=True, help="mission directory to create")
    b.add_argument("--force", action="store_true", help="replace MISSION if it exists")
    b.set_defaults(func=run_bag)
    d = kinds.add_parser("pd0", help="a Teledyne RDI PD0 file (DVL / ADCP) added to a base mission",
                         description="Add the bottom track, water track and / or ADCP profile of a PD0 file "
                         "to the mission BASE (e.g. from `import bag`) and write MISSION. BASE is not changed.")
    d.add_argument("pd0", type=Path, help="PD0 file (binary ensembles, e.g. *.000 or *.pd0)")
    d.add_argument("--map", type=Path, required=True, help="PD0 map file (TOML; docs/import.md)")
    d.add_argument("--mission", type=Path, required=True, help="base mission directory the streams join")
    d.add_argument("--out", type=Path, required=True, help="mission directory to create")
    d.add_argument("--force", action="store_true", help="replace MISSION if it exists (it may be BASE)")
    d.add_argument("--replace", action="store_true", help="replace streams BASE already has (dvl, ...)")
    d.set_defaults(func=run_pd0)


def _print_report(report, unit: str = "message(s)") -> None:
    for r in report.rejected:
        print(f"auvgraph import: rejected {r['rows']} {r['stream']} {unit} on {r['topic']}: {r['reason']}",
              file=sys.stderr)
    for note in report.notes:
        print(f"auvgraph import: {note}", file=sys.stderr)


def run_bag(args: argparse.Namespace) -> int:
    from auvgraph.io.bags import import_bag

    if args.out.exists() and not args.force:
        raise FileExistsError(f"{args.out} exists; choose another --out or pass --force")
    out, report = import_bag(args.bag, args.map, args.out, overwrite=args.force)
    _print_report(report)
    counts = ", ".join(f"{k} {v}" for k, v in report.counts.items())
    print(f"imported {args.bag}: wrote {out} ({counts})")
    return 0



def run_pd0(args: argparse.Namespace) -> int:
    from auvgraph.io.pd0 import import_pd0

    out, report = import_pd0(args.pd0, args.map, args.mission, args.out, overwrite=args.force, replace=args.replace)
    _print_report(report, "row(s)")
    counts = ", ".join(f"{k} {v}" for k, v in report.counts.items())
    print(f"imported {args.pd0} into {args.mission}: wrote {out} ({counts})")
    return 0
