"""``auvgraph replay MISSION --out DIR [--speed X]``: write a mission into DIR as a logger would.

The rows of every input stream are appended to DIR/<stream>.csv in time order, at
``--speed`` times real time (each file flushed every ``--tick`` seconds of wall
time, whole lines only), so that ``auvgraph follow DIR`` can be rehearsed or
tested end to end. ``mission.json`` is written first with ``"log": {"complete":
false}`` and rewritten atomically with ``true`` after the last row; truth files
(``truth.csv``, ``current_truth.csv``) are copied at the end, as a reference
solution would be. Values are written with ``repr(float)``, so they read back
exactly.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="write a mission into a folder as a logger would (for follow)",
                       description="Write MISSION's rows into DIR at SPEED times real time, as a logger "
                       "appending CSV files would; mission.json marks the log complete at the end.")
    p.add_argument("mission", type=Path, help="mission directory (FORMAT.md)")
    p.add_argument("--out", type=Path, required=True, help="directory to write the live log into")
    p.add_argument("--speed", type=float, default=1.0, help="times real time (default 1)")
    p.add_argument("--tick", type=float, default=0.05, help="wall seconds between flushes (default 0.05)")
    p.add_argument("--force", action="store_true", help="write into an existing DIR")
    p.set_defaults(func=run)


def write_manifest(out: Path, manifest: dict, complete: bool) -> None:
    """mission.json with the log's state, replaced atomically."""
    doc = dict(manifest)
    doc["log"] = {"complete": bool(complete)}
    tmp = out / ".mission.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, out / "mission.json")


def run(args: argparse.Namespace) -> int:
    from auvgraph.errors import AuvgraphError
    from auvgraph.graph.navigator import INPUT_STREAMS, mission_rows
    from auvgraph.io.mission import format_csv, load_mission
    from auvgraph.io.tables import STREAM_COLUMNS

    if not args.speed > 0:
        raise AuvgraphError(f"--speed must be positive, not {args.speed:g}")
    mission = load_mission(args.mission)
    out: Path = args.out
    if out.exists() and any(out.iterdir()) and not args.force:
        raise FileExistsError(f"{out} exists and is not empty; choose another --out or pass --force")
    out.mkdir(parents=True, exist_ok=True)
    streams = [s for s in INPUT_STREAMS if mission.has(s) and len(mission.streams[s])]
    manifest = json.loads((Path(args.mission) / "mission.json").read_text(encoding="utf-8"))
    manifest["streams"] = {s: f"{s}.csv" for s in streams}
    files = {}
    for s in streams:
        f = open(out / f"{s}.csv", "w", encoding="utf-8")
        f.write(",".join(STREAM_COLUMNS[s]) + "\n")
        f.flush()
        files[s] = f
    write_manifest(out, manifest, complete=False)
    rows = list(mission_rows(mission))
    t0 = rows[0][0] if rows else 0.0
    start = time.monotonic()
    i = 0
    try:
        while i < len(rows):
            now_t = t0 + (time.monotonic() - start) * args.speed
            while i < len(rows) and rows[i][0] <= now_t:
                t, s, values = rows[i]
                files[s].write(",".join(map(float.__repr__, [t, *map(float, values)])) + "\n")
                i += 1
            for f in files.values():
                f.flush()
            if i < len(rows):
                time.sleep(max(0.0, min(args.tick, (rows[i][0] - now_t) / args.speed)))
    finally:
        for f in files.values():
            f.close()
    for extra in ("truth", "current_truth"):
        if mission.has(extra):
            (out / f"{extra}.csv").write_text(format_csv(mission.streams[extra], STREAM_COLUMNS[extra]),
                                              encoding="utf-8")
            manifest["streams"][extra] = f"{extra}.csv"
    write_manifest(out, manifest, complete=True)
    print(f"replay: wrote {len(rows)} rows of {len(streams)} streams into {out}")
    return 0
