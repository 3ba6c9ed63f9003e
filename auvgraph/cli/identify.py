"""``auvgraph identify MISSION --out MODEL.json [--method ls|rls|pem] [--start BASE.json]
[--thrust | --no-thrust] [--accept-poor-fit] [--calibrate BASE.json]``."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help="identify (or calibrate) the hydrodynamic model from a mission with DVL lock",
        description="Identify the 3-DOF model (alpha1-11, beta1-10, gamma1-6, thrust coefficient) "
        "from MISSION alone (every RPM, speed and attitude range is the run's own), or with "
        "--calibrate fit alteration parameters on top of BASE.json. Prints the parameters, their "
        "standard errors, the samples used and left out, and the validation (open-loop RMS per "
        "axis in-sample and held out, boundedness over the RPM and pitch range seen). A model "
        "that fails the validation is not written (exit 2) unless --accept-poor-fit.",
    )
    p.add_argument("mission", type=Path, help="mission directory with valid DVL bottom lock")
    p.add_argument("--out", type=Path, required=True, help="model JSON file to write")
    p.add_argument("--method", choices=("ls", "rls", "pem"), default="rls",
                   help="batch least squares, recursive least squares, or prediction error (default rls)")
    p.add_argument("--forgetting", type=float, default=1.0, metavar="LAMBDA",
                   help="RLS forgetting factor (default 1.0)")
    p.add_argument("--calibrate", type=Path, default=None, metavar="BASE.json",
                   help="calibrate this baseline model instead of identifying from scratch")
    p.add_argument("--start", type=Path, default=None, metavar="BASE.json",
                   help="optional starting point: its thrust coefficient is held when the data "
                   "do not identify one, and its current terms are kept (default: none, the data "
                   "alone)")
    thrust = p.add_mutually_exclusive_group()
    thrust.add_argument("--thrust", dest="thrust_mode", action="store_const", const="force",
                        help="keep the free thrust coefficient whenever it is positive and fits "
                        "the surge, even if the identifiability test says it is poorly determined")
    thrust.add_argument("--no-thrust", dest="thrust_mode", action="store_const", const="hold",
                        help="hold the thrust coefficient (at --start's value, else the best of "
                        "the output-error profile); default: identified where the data excite it")
    p.add_argument("--accept-poor-fit", action="store_true",
                   help="write the model even if it fails the validation (the failed figures are "
                   "in its 'validation' field)")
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
