"""``auvgraph identify MISSION --out MODEL.json [--method ls|rls|pem] [--calibrate BASE.json]``."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help="identify (or calibrate) the hydrodynamic model from a mission with DVL lock",
        description="Identify the 3-DOF model (alpha1-11, beta1-10, gamma1-6, thrust coefficient) "
        "from MISSION, or with --calibrate fit alteration parameters on top of BASE.json. "
        "Prints the parameters, their standard errors and the fit per axis.",
    )
    p.add_argument("mission", type=Path, help="mission directory with valid DVL bottom lock")
    p.add_argument("--out", type=Path, required=True, help="model JSON file to write")
    p.add_argument("--method", choices=("ls", "rls", "pem"), default="rls",
                   help="batch least squares, recursive least squares, or prediction error (default rls)")
    p.add_argument("--forgetting", type=float, default=1.0, metavar="LAMBDA",
                   help="RLS forgetting factor (default 1.0)")
    p.add_argument("--calibrate", type=Path, default=None, metavar="BASE.json",
                   help="calibrate this baseline model instead of identifying from scratch")
    p.add_argument("--thrust", action="store_true", help="identify the thrust coefficient too")
    p.add_argument("--segments", type=lambda text: [s for s in text.split(",") if s], default=None,
                   metavar="NAMES", help="use only these named segments of the mission manifest, "
                   "comma separated (e.g. run1,run2,run3,run4)")
    p.add_argument("--force", action="store_true", help="replace MODEL.json if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from auvgraph.model.identification import run_identify
    from auvgraph.progress import Stages

    with Stages("identify", ("identify",)) as stages:
        stages.start("identify")
        return run_identify(args)
