"""``auvgraph follow MISSION_DIR --out RESULT``: the navigator on a log that a logger is still writing.

Every ``--poll`` seconds the CSV files named by ``MISSION_DIR/mission.json`` are
read from where the last poll stopped; only complete lines (ending in a newline)
are taken, a partial last line waits for the next poll. The new rows of all
streams are merged in time order and pushed into
:class:`auvgraph.graph.navigator.Navigator`; each keyframe it commits appends one
line to ``RESULT/live.csv`` (the causal estimate, trajectory columns plus the
current at the vehicle and the health status; written with whole lines and
flushed, so it can be read at any time). Files that appear late are picked up
when they appear; a file that shrinks or is replaced (a logger restart) is read
again from its start, the rows already seen are dropped by the navigator and
the restart is reported; a line that does not parse is reported and skipped.

When ``mission.json`` says ``"log": {"complete": true}`` (``auvgraph replay``
writes it), or on SIGINT / SIGTERM, or after ``--idle-timeout`` seconds without a
new row, the rest is read, the smoothed result is computed
(:meth:`Navigator.finish`) and written into RESULT atomically (trajectory,
currents, summary, causal.csv and live.csv as it was written). Each change of the
live verdict (:attr:`Navigator.status_changes`) is said on stderr when its keyframe
is committed, and on a terminal a status line shows the newest keyframe.
``--rerun`` also streams the live estimate to a Rerun viewer on 127.0.0.1
(``--rerun-url``; :class:`LiveRecording` lists what it logs).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from auvgraph.cli.smooth import EXIT_FAILED_SOLUTION
from auvgraph.progress import Progress


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("follow", help="run the onboard navigator on a mission log being written",
                       description="Tail MISSION_DIR's CSV files as a logger appends them, append the live "
                       "estimate to RESULT/live.csv, and write the smoothed result into RESULT when the log "
                       "is complete (mission.json \"log\": {\"complete\": true}), on SIGINT, or when idle. Exit "
                       "status 3 when the smoothed result fails its verdict (it is kept, with live.csv, "
                       "for inspection).")
    p.add_argument("mission", type=Path, help="mission directory being written (FORMAT.md)")
    p.add_argument("--out", type=Path, required=True, help="result directory (live.csv during the run)")
    p.add_argument("--model", type=Path, default=None, help="model JSON; default: the Gavia baseline")
    p.add_argument("--fixed-lag", type=float, default=None, metavar="SECONDS",
                   help="bounded-memory fixed-lag navigator of this window (default: the full iSAM2, "
                        "whose memory grows with the log)")
    p.add_argument("--poll", type=float, default=0.1, help="seconds between reads (default 0.1)")
    p.add_argument("--idle-timeout", type=float, default=None, metavar="SECONDS",
                   help="finish after this long without a new row (default: wait for the log to complete)")
    p.add_argument("--wait", type=float, default=60.0, metavar="SECONDS",
                   help="how long to wait for mission.json to appear (default 60)")
    p.add_argument("--rerun", action="store_true", help="stream the live estimate to a Rerun viewer on 127.0.0.1")
    p.add_argument("--rerun-url", default=RERUN_URL, metavar="URL",
                   help="with --rerun: the viewer's gRPC address (default %(default)s)")
    p.add_argument("--reserve-mb", type=float, default=0.0, metavar="MB",
                   help="touch this much heap before the first row, so that the keyframes do not page-fault "
                        "for it (the real-time setting of docs/online.md, \"Page faults\"; default 0: none)")
    p.add_argument("--force", action="store_true", help="replace RESULT if it exists")
    p.set_defaults(func=run)


#: Where ``--rerun`` streams to: a Rerun viewer (or ``rerun --serve-grpc``) on this machine.
RERUN_URL = "rerun+http://127.0.0.1:9876/proxy"
LIVE_COLUMNS = ("t", "north", "east", "down", "vn", "ve", "vd", "sigma_north", "sigma_east", "sigma_down",
                "cn", "ce", "status")
#: Said at the start of a run without ``--fixed-lag`` (docs/online.md, "Which mode onboard").
FULL_ISAM2_NOTE = ("full iSAM2: every keyframe is kept, so memory grows with the log (docs/online.md, "
                   "\"Which mode onboard\"); --fixed-lag 30 keeps it flat")


class _Tail:
    """One CSV file read incrementally: complete lines only, restarts detected."""

    def __init__(self, path: Path, stream: str) -> None:
        self.path = path
        self.stream = stream
        self.offset = 0
        self.partial = b""
        self.header: list[str] | None = None
        self.ino = None
        self.restarts = 0
        self.bad_lines = 0

    def read(self, report) -> list[list[str]]:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return []
        if self.ino is not None and (st.st_ino != self.ino or st.st_size < self.offset):
            self.restarts += 1
            report(f"{self.path.name}: the logger restarted the file (read again from its start; rows "
                   "already seen are dropped)")
            self.offset, self.partial, self.header = 0, b"", None
        self.ino = st.st_ino
        if st.st_size == self.offset:
            return []
        with open(self.path, "rb") as f:
            f.seek(self.offset)
            data = f.read()
        self.offset += len(data)
        data = self.partial + data
        cut = data.rfind(b"\n")
        if cut < 0:
            self.partial = data
            return []
        self.partial = data[cut + 1:]
        out = []
        for line in data[:cut].decode("utf-8", "replace").split("\n"):
            line = line.strip()
            if not line:
                continue
            cells = line.split(",")
            if self.header is None:
                self.header = [c.strip() for c in cells]
                continue
            out.append(cells)
        return out


def run(args: argparse.Namespace) -> int:
    from auvgraph.errors import AuvgraphError
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.navigator import INPUT_STREAMS, Navigator
    from auvgraph.io.results import write_result
    from auvgraph.io.tables import STREAM_COLUMNS, Manifest
    from auvgraph.methods import SmoothOptions
    from auvgraph.model.modelfile import gavia_baseline, load_model

    out: Path = args.out
    if not args.reserve_mb >= 0:
        raise AuvgraphError(f"--reserve-mb must be 0 or more MB, not {args.reserve_mb:g}")
    if out.exists() and not args.force:
        raise FileExistsError(f"{out} exists; choose another --out or pass --force")
    model = load_model(args.model) if args.model else gavia_baseline()
    manifest_path = args.mission / "mission.json"
    deadline = time.monotonic() + args.wait
    while not manifest_path.exists():
        if time.monotonic() > deadline:
            raise AuvgraphError(f"{manifest_path}: no mission.json after {args.wait:g} s")
        time.sleep(args.poll)
    doc = _manifest(manifest_path)
    options = SmoothOptions(online=True, fixed_lag_s=args.fixed_lag)
    manifest = Manifest(name=doc.get("name", args.mission.name), streams={},
                        extra={k: v for k, v in doc.items() if k == "sensors"})

    class _M:  # what GraphConfig.from_mission reads: the manifest's sensor table
        pass

    probe = _M()
    probe.manifest = manifest
    try:
        config = GraphConfig.from_mission(probe, options, model)
    except (AttributeError, TypeError):
        config = GraphConfig()
    nav = Navigator(model, config, lag_s=args.fixed_lag, manifest=manifest, options=options)
    notes: list[str] = []
    bar = Progress("follow", unit="keyframes")   # on a terminal: the newest keyframe's time and status

    def report(msg: str) -> None:
        notes.append(msg)
        bar.note(f"auvgraph follow: {msg}")

    if args.fixed_lag is None:
        report(FULL_ISAM2_NOTE)
    if args.reserve_mb > 0:
        from auvgraph.graph import heap

        got = heap.reserve(args.reserve_mb)
        report(f"heap reserved: {got:.0f} MB touched before the loop" if got else
               "--reserve-mb: not available with this C library (glibc only); nothing reserved")

    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    out.mkdir(parents=True, exist_ok=True)
    live_path = out / "live.csv"
    live = open(live_path, "w", encoding="utf-8")
    live.write(",".join(LIVE_COLUMNS) + "\n")
    live.flush()
    viewer = _viewer(report, args.rerun_url, manifest.name) if args.rerun else None
    tails: dict[str, _Tail] = {}
    written = 0
    last_row = time.monotonic()
    order = {s: i for i, s in enumerate(INPUT_STREAMS)}
    with bar:   # (closed before the last lines are printed)
        try:
            while True:
                doc = _manifest(manifest_path) or doc
                complete = bool((doc.get("log") or {}).get("complete", False))
                for stream, fname in (doc.get("streams") or {}).items():
                    if stream in INPUT_STREAMS and stream not in tails:
                        tails[stream] = _Tail(args.mission / fname, stream)
                rows = []
                for stream, tail in tails.items():
                    cols = STREAM_COLUMNS[stream]
                    for cells in tail.read(report):
                        try:
                            idx = [tail.header.index(c) for c in cols]
                            vals = [float(cells[i]) for i in idx]
                        except (ValueError, IndexError):
                            tail.bad_lines += 1
                            if tail.bad_lines <= 3:
                                report(f"{tail.path.name}: a line that does not parse was skipped: {','.join(cells)[:80]!r}")
                            continue
                        rows.append((vals[0], order[stream], stream, vals[1:]))
                rows.sort(key=lambda r: (r[0], r[1]))
                for t, _, stream, vals in rows:
                    nav.push(stream, t, vals)
                if rows:
                    last_row = time.monotonic()
                written = _append_live(nav, live, written, viewer, report, bar)
                idle = args.idle_timeout is not None and time.monotonic() - last_row > args.idle_timeout
                if (complete and not rows) or stop["now"] or idle:
                    break
                time.sleep(args.poll)
            result = nav.finish()
            written = _append_live(nav, live, written, viewer, report, bar)
        finally:
            live.close()
            if viewer is not None:
                viewer.close()
            for s, h in old.items():
                signal.signal(s, h)
    result.summary["mission"] = manifest.name
    result.summary["follow"] = {"restarts": {s: t.restarts for s, t in tails.items() if t.restarts},
                                "bad_lines": {s: t.bad_lines for s, t in tails.items() if t.bad_lines},
                                "notes": notes, "interrupted": bool(stop["now"])}
    write_result(result, out, overwrite=True, copies={"live.csv": live_path})   # the onboard record as written
    status = result.summary.get("status", "ok")
    print(f"follow: {nav.K} keyframes; smoothed result written to {out} ({status})")
    if status != "ok":
        from auvgraph.graph.verdict import headline

        # The live file was the onboard record all along, so the result is kept whatever the
        # verdict; a failed one still ends with smooth's non-zero status.
        print(f"auvgraph follow: {headline(result.summary)}", file=sys.stderr)
    return EXIT_FAILED_SOLUTION if status == "failed" else 0


def _manifest(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}  # being replaced right now: read again at the next poll


def _append_live(nav, live, written: int, viewer, report=None, bar=None) -> int:
    """One line per keyframe committed since the last call (and the same keyframes to the viewer);
    each change of the live verdict among them to ``report``, the newest keyframe to ``bar``."""
    from auvgraph.graph.verdict import LEVELS

    if nav.K <= written:
        return written
    est = nav.estimate(profile=False)   # the live file and the viewer take the vehicle's layer only
    for k in range(written, nav.K):
        p, v, s = nav.causal_p[k], nav.causal_v[k], nav.causal_s[k]
        c = est.current if (est is not None and k == nav.K - 1) else [float("nan")] * 3
        status = LEVELS[int(nav.status_level[k])]   # the live verdict at that keyframe
        cells = [float(nav._t_kf[k]), *map(float, p), *map(float, v), *map(float, s), float(c[0]), float(c[1])]
        live.write(",".join(map(float.__repr__, cells)) + f",{status}\n")
    live.flush()
    if viewer is not None:
        viewer.log(nav, written)
    if report is not None:
        for k, level, text in status_changes(nav, written):
            if k > 0 or level > 0:   # (a run that stays ok reports nothing)
                report(f"t = {float(nav._t_kf[k]):.1f} s: live status {text}")
    if bar is not None:
        k = nav.K - 1
        bar.update(nav.K, f"t = {float(nav._t_kf[k]):.1f} s, status {LEVELS[int(nav.status_level[k])]}")
    return nav.K


def status_changes(nav, first: int) -> list[tuple[int, int, str]]:
    """(keyframe, level, text) of the live verdict's changes (:attr:`Navigator.status_changes`) at
    keyframes ``first`` on; the text is the verdict's :func:`~auvgraph.graph.verdict.headline`
    (without the navigator's "live: " before each sentence)."""
    from auvgraph.graph.verdict import LEVELS, headline

    return [(k, level, headline({"status": LEVELS[level],
                                 "reasons": [{**r, "message": r["message"].removeprefix("live: ")} for r in reasons]},
                                more_in=None))
            for k, level, reasons in nav.status_changes if k >= first]


class LiveRecording:
    """The live estimate as a Rerun stream (``--rerun``): what the viewer receives.

    Entities (NED, metres, timeline ``mission_time``): ``world`` RIGHT_HAND_Z_DOWN (static);
    ``world/live/position`` Points3D, one row per keyframe (the causal position);
    ``world/live/sigma`` Scalars, the horizontal 1-σ (m) where computed; ``world/live/status``
    TextLog, the live verdict at the first keyframe and each time it changes (level INFO /
    WARN / ERROR for ok / suspect / failed, with its headline: the first reason's sentence).
    """

    LEVEL = {0: "INFO", 1: "WARN", 2: "ERROR"}

    def __init__(self, rec) -> None:
        import rerun as rr

        self.rr, self.rec = rr, rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)

    def log(self, nav, first: int) -> None:
        import numpy as np

        rr, rec = self.rr, self.rec
        changes = {k: (level, text) for k, level, text in status_changes(nav, first)}
        for k in range(first, nav.K):
            rec.set_time("mission_time", duration=float(nav._t_kf[k]))
            rec.log("world/live/position", rr.Points3D([nav.causal_p[k]]))
            sig = nav.causal_s[k, :2]
            if np.all(np.isfinite(sig)):
                rec.log("world/live/sigma", rr.Scalars([float(np.hypot(*sig))]))
            if k in changes:
                level, text = changes[k]
                rec.log("world/live/status", rr.TextLog(text, level=self.LEVEL[level]))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def _viewer(report, url: str = RERUN_URL, name: str = "live") -> LiveRecording | None:
    """The live stream to the Rerun viewer at ``url``, or None (reported) without the SDK."""
    try:
        import rerun as rr

        rec = rr.RecordingStream("auvgraph-follow", recording_id=f"follow-{name}")
        rec.connect_grpc(url)
    except Exception as exc:  # no SDK or a bad address: the run goes on without it
        report(f"no Rerun viewer ({type(exc).__name__}: {str(exc)[:80]}); live.csv only")
        return None
    return LiveRecording(rec)
