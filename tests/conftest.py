"""Shared fixtures: a small valid mission written with plain numpy (no simulator).

``tiny_mission`` is the path of a few-second mission directory holding every
stream of FORMAT.md; ``make_tiny_mission(directory, ...)`` writes one anywhere.
The values are only roughly physical (a vehicle at 1.5 m/s, descending); tests
that need consistent truth should use the simulator.
"""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest


def pytest_configure(config):
    """Ctrl-C reaches the children the tests interrupt, however the suite was started.

    A shell starts a background job with SIGINT ignored, and an ignored signal stays ignored
    across exec: the tests that send SIGINT to a child (an interrupted ``smooth``, the Rerun
    server) then waited out their timeouts. With a handler in this process instead, each child
    starts with SIGINT at its default, as under a terminal."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)

TINY_MISSION_STREAMS = (
    "imu", "attitude", "controls", "depth", "gps", "dvl",
    "water_track", "adcp", "truth", "current_truth",
)


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    rows = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    lines = [",".join(names)] + [",".join(repr(v) for v in row) for row in rows.tolist()]
    path.write_text("\n".join(lines) + "\n")


def make_tiny_mission(directory: str | Path, seconds: float = 4.0, seed: int = 0,
                      streams: tuple[str, ...] = TINY_MISSION_STREAMS) -> Path:
    """Write a valid mission of ``seconds`` seconds into the new directory ``directory``.

    Rates: IMU 100 Hz, attitude and controls 25 Hz, depth, GPS, DVL, water track and
    ADCP 1 Hz (ADCP with 3 bins per ping), truth 10 Hz. The DVL's second ping is
    invalid (valid = 0, NaN velocities), as FORMAT.md allows.
    """
    rng = np.random.default_rng(seed)
    root = Path(directory)
    root.mkdir(parents=True)

    def times(rate: float) -> np.ndarray:
        return np.arange(0.0, seconds, 1.0 / rate)

    speed, pitch, yaw0, descent = 1.5, -0.2, 0.3, 0.3
    t = times(100.0)
    n = t.size
    tables = {
        "imu": {"t": t, "fx": rng.normal(0.0, 0.05, n), "fy": rng.normal(0.0, 0.05, n),
                "fz": -9.81 + rng.normal(0.0, 0.05, n), "wx": rng.normal(0.0, 0.01, n),
                "wy": rng.normal(0.0, 0.01, n), "wz": 0.02 + rng.normal(0.0, 0.01, n)},
    }
    t = times(25.0)
    tables["attitude"] = {"t": t, "roll": rng.normal(0.0, 0.01, t.size), "pitch": np.full(t.size, pitch),
                          "yaw": yaw0 + 0.02 * t}
    tables["controls"] = {"t": t, "rpm": np.full(t.size, 700.0), "fin": rng.normal(0.0, 0.1, t.size)}
    t = times(1.0)
    tables["depth"] = {"t": t, "depth": 0.5 + descent * t + rng.normal(0.0, 0.01, t.size)}
    tables["gps"] = {"t": t, "north": rng.normal(0.0, 2.0, t.size), "east": rng.normal(0.0, 2.0, t.size),
                     "sigma": np.full(t.size, 2.5)}
    vx = speed + rng.normal(0.0, 0.01, t.size)
    valid = np.ones(t.size)
    valid[1 % t.size] = 0.0
    dvl = {"t": t, "vx": vx, "vy": rng.normal(0.0, 0.01, t.size), "vz": rng.normal(0.0, 0.01, t.size),
           "altitude": 20.0 - descent * t, "valid": valid}
    for col in ("vx", "vy", "vz", "altitude"):
        dvl[col] = np.where(valid == 0.0, np.nan, dvl[col])
    tables["dvl"] = dvl
    tables["water_track"] = {"t": t, "vx": vx - 0.1, "vy": rng.normal(0.0, 0.02, t.size),
                             "vz": rng.normal(0.0, 0.02, t.size), "valid": np.ones(t.size)}
    bins = np.arange(3.0)
    ta = np.repeat(t, bins.size) + np.tile(bins * 1e-3, t.size)  # bins of one ping: distinct times
    tables["adcp"] = {"t": ta, "bin": np.tile(bins, t.size), "range": np.tile(1.0 + 0.5 * bins, t.size),
                      "ux": rng.normal(-speed, 0.05, ta.size), "uy": rng.normal(0.0, 0.05, ta.size),
                      "uz": rng.normal(0.0, 0.05, ta.size), "valid": np.ones(ta.size)}
    t = times(10.0)
    yaw = yaw0 + 0.02 * t
    tables["truth"] = {"t": t, "north": speed * np.cos(yaw) * t, "east": speed * np.sin(yaw) * t,
                       "down": 0.5 + descent * t, "vn": speed * np.cos(yaw), "ve": speed * np.sin(yaw),
                       "vd": np.full(t.size, descent), "roll": np.zeros(t.size),
                       "pitch": np.full(t.size, pitch), "yaw": yaw}
    depth = np.arange(0.0, 10.0, 1.0)
    tables["current_truth"] = {"depth": depth, "cn": 0.2 - 0.01 * depth, "ce": np.full(depth.size, 0.05),
                               "cd": np.zeros(depth.size)}
    files = {}
    for stream in streams:
        files[stream] = f"{stream}.csv"
        _write_csv(root / files[stream], tables[stream])
    manifest = {"format": "auvgraph-mission/1", "name": "tiny", "description": "a few seconds, every stream",
                "origin": {"lat": -41.2167, "lon": 146.9}, "streams": files,
                "sensors": {"depth": {"sigma_floor": 0.01}},
                "segments": [{"name": "all", "t0": 0.0, "t1": float(seconds)}]}
    (root / "mission.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return root


@pytest.fixture
def tiny_mission(tmp_path: Path) -> Path:
    """Path of a valid few-second mission with every stream (see make_tiny_mission)."""
    return make_tiny_mission(tmp_path / "tiny")


@pytest.fixture(scope="session")
def verify_recording():
    """``verify_recording(path)``: assert that Rerun's own ``rerun rrd verify`` accepts a
    recording we wrote (the viewer binary ships with rerun-sdk, so its absence fails)."""
    import os
    import subprocess

    from auvgraph.viz.view import find_rerun_binary

    binary = find_rerun_binary()
    assert binary is not None, "the rerun binary of rerun-sdk was not found"

    def verify(path: Path) -> None:
        run = subprocess.run([binary, "rrd", "verify", str(path)], capture_output=True, timeout=120,
                             env={**os.environ, "RERUN_ANALYTICS": "0"})
        said = run.stderr.decode()
        assert run.returncode == 0, f"rerun rrd verify {path}: {said[-500:]}"
        # A file that is not a recording at all is skipped with "0 files verified" and exit 0.
        assert "1 file verified" in said, f"rerun rrd verify {path} verified nothing: {said[-300:]}"

    return verify
