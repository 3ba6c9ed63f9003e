"""``auvgraph replay`` into a folder while ``auvgraph follow`` tails it, end to end (tamar-m1).

At the end the smoothed result must equal ``smooth --online`` on the finished
mission (within 0.05 m) and ``live.csv`` must hold, row for row, the navigator's
causal estimates (``causal.csv`` of ``smooth --online``). The tail reader takes
complete lines only and reads a restarted file again from its start. ``--rerun``
streams the same estimates to a local Rerun server, which saves what it receives.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from auvgraph.cli.follow import _Tail
from auvgraph.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "datasets" / "tamar-m1"


def _csv(path: Path, cols: int | None = None) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, usecols=None if cols is None else range(cols))


def _complete_log(tmp_path: Path) -> Path:
    """A copy of tamar-m1 whose manifest marks the log complete (follow reads it all, then finishes)."""
    mission = tmp_path / "m1"
    shutil.copytree(MISSION, mission)
    manifest = json.loads((mission / "mission.json").read_text())
    manifest["log"] = {"complete": True}
    (mission / "mission.json").write_text(json.dumps(manifest))
    return mission


def test_replay_while_follow_runs_gives_the_online_solution(tmp_path):
    live_dir, result = tmp_path / "live", tmp_path / "followed"
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    follow = subprocess.Popen([sys.executable, "-m", "auvgraph", "--quiet", "follow", str(live_dir), "--out",
                               str(result), "--poll", "0.05", "--wait", "60", "--reserve-mb", "64"], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(0.3)   # follow starts before the log exists
        assert main(["--quiet", "replay", str(MISSION), "--out", str(live_dir), "--speed", "50"]) == 0
        out, err = follow.communicate(timeout=180)
    finally:
        follow.kill()
    assert follow.returncode == 0, err
    online = tmp_path / "online"
    assert main(["--quiet", "smooth", str(MISSION), "--out", str(online), "--online"]) == 0
    traj, ref = _csv(result / "trajectory.csv"), _csv(online / "trajectory.csv")
    assert traj.shape == ref.shape
    assert np.max(np.hypot(traj[:, 1] - ref[:, 1], traj[:, 2] - ref[:, 2])) < 0.05
    live, causal = _csv(result / "live.csv", cols=10), _csv(online / "causal.csv")
    assert live.shape == causal.shape and len(live) > 150
    np.testing.assert_array_equal(live, causal)


def test_follow_refuses_a_negative_heap_reserve(tmp_path, capsys):
    assert main(["follow", str(tmp_path / "log"), "--out", str(tmp_path / "r"), "--reserve-mb", "-1"]) == 2
    assert "--reserve-mb must be 0 or more MB" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_tail_takes_complete_lines_and_rereads_a_restarted_file(tmp_path):
    path = tmp_path / "depth.csv"
    notes = []
    tail = _Tail(path, "depth")
    assert tail.read(notes.append) == []            # the file appears late
    path.write_bytes(b"t,depth\n0.0,1.5\n1.0,1.")
    assert tail.read(notes.append) == [["0.0", "1.5"]]
    with open(path, "ab") as f:
        f.write(b"6\n2.0,1.7\n")
    assert tail.read(notes.append) == [["1.0", "1.6"], ["2.0", "1.7"]]
    path.write_bytes(b"t,depth\n0.0,1.5\n")         # the logger restarts the file
    assert tail.read(notes.append) == [["0.0", "1.5"]]
    assert tail.restarts == 1 and "restarted" in notes[0]


def test_replay_refuses_a_bad_speed(tmp_path, capsys):
    assert main(["replay", str(MISSION), "--out", str(tmp_path / "x"), "--speed", "0"]) == 2
    assert "speed" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_follow_ends_with_status_3_when_the_smoothed_result_fails(tmp_path, monkeypatch, capsys):
    """A failed verdict is never an exit 0: follow keeps the result (and live.csv) but says so."""
    from auvgraph.graph.navigator import Navigator

    mission = _complete_log(tmp_path)
    real = Navigator.finish

    def failing(self, *args, **kwargs):
        result = real(self, *args, **kwargs)
        result.summary["status"] = "failed"
        result.summary["reasons"] = [{"code": "test", "level": "failed", "message": "made to fail"}]
        return result

    monkeypatch.setattr(Navigator, "finish", failing)
    assert main(["--quiet", "follow", str(mission), "--out", str(tmp_path / "r"), "--poll", "0.05",
                 "--wait", "5"]) == 3
    assert "auvgraph follow: failed: made to fail" in capsys.readouterr().err
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["status"] == "failed"
    assert (tmp_path / "r" / "live.csv").is_file()


def test_follow_reports_each_change_of_the_live_status_when_it_happens(tmp_path, capsys):
    """The RPM log stops half-way: the keyframe whose live verdict turns suspect is announced on
    stderr with the reason, at the time live.csv's status column changes."""
    mission = _complete_log(tmp_path)
    lines = (mission / "controls.csv").read_text().splitlines(keepends=True)
    (mission / "controls.csv").write_text("".join(lines[: len(lines) // 2]))
    assert main(["--quiet", "follow", str(mission), "--out", str(tmp_path / "r"), "--poll", "0.05",
                 "--wait", "5"]) == 0
    err = capsys.readouterr().err
    changes = [line for line in err.splitlines() if "live status" in line]
    assert changes and "live status suspect: " in changes[0] and "controls (RPM) log stale" in changes[0]
    t_announced = float(changes[0].split("t = ")[1].split(" s:")[0])
    status = np.loadtxt(tmp_path / "r" / "live.csv", delimiter=",", skiprows=1, usecols=(0, 12), dtype=str)
    first_suspect = float(status[np.flatnonzero(status[:, 1] != "ok")[0], 0])
    assert t_announced == pytest.approx(first_suspect, abs=0.05)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert any("live status suspect" in note for note in summary["follow"]["notes"])


def test_follow_says_when_its_memory_grows_with_the_log(tmp_path, capsys):
    """Without --fixed-lag the navigator keeps every keyframe: follow says so at the start (stderr and
    summary.follow.notes); with --fixed-lag it does not."""
    from auvgraph.cli.follow import FULL_ISAM2_NOTE

    mission = _complete_log(tmp_path)
    for name, extra in (("full", []), ("lag", ["--fixed-lag", "10"])):
        assert main(["--quiet", "follow", str(mission), "--out", str(tmp_path / name), "--poll", "0.05",
                     "--wait", "5", *extra]) == 0
        err = capsys.readouterr().err
        notes = json.loads((tmp_path / name / "summary.json").read_text())["follow"]["notes"]
        said = "memory grows with the log" in err
        assert said == (name == "full") and (FULL_ISAM2_NOTE in notes) == (name == "full")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.filterwarnings("ignore:RRD file has no footer")   # a stream saved as it arrives has none
def test_follow_streams_the_live_estimate_to_a_rerun_viewer(tmp_path):
    """``--rerun`` to a local Rerun server (``rerun --save``: it listens as a viewer does and writes
    what it receives): one position per keyframe, equal to live.csv's (float32), and the status."""
    import signal

    from rerun.chunk import RrdReader

    mission = _complete_log(tmp_path)
    port, received = _free_port(), tmp_path / "received.rrd"
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    rerun = Path(sys.executable).with_name("rerun")
    server = subprocess.Popen([str(rerun), "--save", str(received), "--port", str(port)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20.0
        while "Listening" not in (line := server.stderr.readline()):   # the server is up
            assert line and time.monotonic() < deadline, "the rerun server did not start"
        assert main(["--quiet", "follow", str(mission), "--out", str(tmp_path / "r"), "--poll", "0.05",
                     "--rerun", "--rerun-url", f"rerun+http://127.0.0.1:{port}/proxy"]) == 0
        time.sleep(1.0)
    finally:
        server.send_signal(signal.SIGINT)
        server.wait(timeout=20)
    chunks = list(RrdReader(received).stream())
    positions = [c.to_record_batch() for c in chunks if str(c.entity_path) == "/world/live/position"]
    pos = np.array([p[0] for b in positions for p in b.column("Points3D:positions").to_pylist()])
    t = np.concatenate([np.asarray(b.column("mission_time").to_pylist(), dtype="timedelta64[ns]")
                        .astype(float) * 1e-9 for b in positions])
    order = np.argsort(t)
    live = _csv(tmp_path / "r" / "live.csv", cols=4)
    assert len(pos) == len(live) > 150
    np.testing.assert_allclose(t[order], live[:, 0], atol=1e-6)
    np.testing.assert_allclose(pos[order], live[:, 1:4], rtol=1e-6, atol=1e-3)
    status = [c for c in chunks if str(c.entity_path) == "/world/live/status"]
    assert status and "ok" in str(status[0].to_record_batch().column("TextLog:text").to_pylist()[0])
