"""``auvgraph view RESULT...``."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="open the Rerun recording(s) of one or more results",
        description="Open recording.rrd of each RESULT in the Rerun viewer: the native viewer "
        "when there is a display, otherwise the web viewer served on 127.0.0.1 (the address "
        "is printed).",
    )
    p.add_argument("results", type=Path, nargs="+", help="result directories (of one mission)")
    p.add_argument("--web", action="store_true", help="serve the web viewer even with a display")
    p.add_argument("--port", type=int, default=9090, help="web viewer port on 127.0.0.1")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from auvgraph.viz.view import run_view

    return run_view(args)
