"""``auvgraph evaluate MISSION RESULT...``."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="compare results against the mission's truth",
        description="Final position error (m and %% of distance travelled), horizontal velocity "
        "RMS, current-profile RMS and 2-sigma coverage of each RESULT against MISSION's "
        "truth, and each result's verdict (status ok / suspect / failed); prints a Markdown "
        "table, one row per result, then one line per result that is not ok.",
    )
    p.add_argument("mission", type=Path, help="mission directory with truth.csv")
    p.add_argument("results", type=Path, nargs="+", help="result directories")
    p.add_argument("--plot", type=Path, default=None, metavar="DIR", help="also write PNG figures here")
    p.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the rows as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from auvgraph.evaluate import run_evaluate
    from auvgraph.progress import Stages

    with Stages("evaluate", ("evaluate",)) as stages:
        stages.start("evaluate")
        return run_evaluate(args)
