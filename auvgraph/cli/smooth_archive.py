"""``auvgraph smooth-archive DIR --out OUT [--workers N] [--scheduler ADDRESS]``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from auvgraph.methods import METHODS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "smooth-archive",
        help="re-localise every mission in a directory tree in parallel (Dask)",
        description="Find every mission (a directory with mission.json) below DIR, solve each on a "
        "Dask cluster (a local one by default, or the scheduler at ADDRESS) and write the results "
        "to the same relative paths below OUT. Missions that fail validation are skipped and "
        "reported; the others go on. A solution that fails its verdict (summary.json status) is "
        "not written. Exit status 2 if any mission was skipped, else 3 if any solution failed "
        "its verdict, else 0.",
    )
    p.add_argument("archive", type=Path, help="directory tree of missions")
    p.add_argument("--out", type=Path, required=True, help="output directory for the results")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of an existing Dask scheduler (e.g. tcp://127.0.0.1:8786)")
    p.add_argument("--method", default="graph", choices=list(METHODS))
    p.add_argument("--model", type=Path, default=None, help="model JSON; default the Gavia baseline")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from auvgraph.archive import exit_status, find_missions, outcomes_json, outcomes_table, smooth_archive
    from auvgraph.errors import AuvgraphError
    from auvgraph.progress import Progress

    if not args.archive.is_dir():
        raise AuvgraphError(f"{args.archive}: not a directory")
    if args.workers < 1:
        raise AuvgraphError(f"--workers must be at least 1, not {args.workers}")
    n = len(find_missions(args.archive))
    if n == 0:
        raise AuvgraphError(f"{args.archive}: no mission (no mission.json) below this directory")
    with Progress("archive", total=n) as bar:
        outcomes = smooth_archive(args.archive, args.out, workers=args.workers, scheduler=args.scheduler,
                                  method=args.method, model_path=str(args.model) if args.model else None,
                                  progress=bar)
    print(outcomes_table(outcomes))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "archive-summary.json").write_text(json.dumps(outcomes_json(outcomes), indent=2) + "\n")
    bad = [o for o in outcomes if o.status != "ok"]
    ok = len(outcomes) - len(bad)
    print(f"{ok} of {len(outcomes)} missions solved; {len(bad)} skipped" + (": " + ", ".join(o.mission for o in bad) if bad else ""))
    suspect = [o.mission for o in outcomes if o.verdict == "suspect"]
    if suspect:
        print(f"{len(suspect)} suspect (see their summary.json reasons): " + ", ".join(suspect))
    return exit_status(outcomes)
