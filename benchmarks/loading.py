"""Loading speed: one hour of mission logs through ``load_mission`` versus ``numpy.loadtxt``.

Writes a one-hour mission with plain numpy (IMU 100 Hz = 360 000 rows, attitude and
controls 25 Hz, depth and DVL 1 Hz, truth 10 Hz) into a temporary directory, then
times ``load_mission`` (parsing and every validation check) against a bare
``numpy.loadtxt(delimiter=",", skiprows=1)`` of the same files. The target is a load
under 3 s; the ratio says what validation costs on top of parsing. The same hour is then
written with 6 significant digits, as loggers write their sensors, and timed again: its
large files are read by the compiled plain-number reader (:mod:`auvgraph.io.plain_numbers`),
which declines the full-precision files (more than 15 digits) at their first such cell.

Usage: ``python -m benchmarks.loading``.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from auvgraph.io.mission import load_mission, write_mission

DURATION_S = 3600.0
RATES_HZ = {"imu": 100.0, "attitude": 25.0, "controls": 25.0, "depth": 1.0, "dvl": 1.0, "truth": 10.0}
TARGET_S = 3.0
LOGGER_DIGITS = 6   # significant digits of the logger-precision copy (the simulator's sensor files have up to 6)


def _columns(stream: str, t: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    n = t.size
    noise = lambda s: rng.normal(0.0, s, n)  # noqa: E731
    if stream == "imu":
        return {"t": t, "fx": noise(0.05), "fy": noise(0.05), "fz": -9.81 + noise(0.05),
                "wx": noise(0.01), "wy": noise(0.01), "wz": noise(0.01)}
    if stream == "attitude":
        return {"t": t, "roll": noise(0.01), "pitch": -0.2 + noise(0.01), "yaw": 0.3 + 1e-3 * t}
    if stream == "controls":
        return {"t": t, "rpm": 700.0 + noise(1.0)}
    if stream == "depth":
        return {"t": t, "depth": 0.2 * t + noise(0.05)}
    if stream == "dvl":
        return {"t": t, "vx": 1.5 + noise(0.01), "vy": noise(0.01), "vz": noise(0.01),
                "altitude": np.full(n, 25.0), "valid": np.ones(n)}
    return {"t": t, "north": 1.5 * t, "east": noise(1.0), "down": 0.2 * t, "vn": np.full(n, 1.5),
            "ve": noise(0.01), "vd": np.full(n, 0.2), "roll": noise(0.01), "pitch": noise(0.01),
            "yaw": 0.3 + 1e-3 * t}


def write_hour_mission(root: Path, seed: int = 0, digits: int | None = None) -> Path:
    """Write the one-hour mission with plain numpy: ``repr`` floats (every digit of a double), or
    with ``digits`` significant digits, as a logger writes its sensors' readings."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True)
    files = {}
    cell = float.__repr__ if digits is None else f"{{:.{int(digits)}g}}".format
    for stream, rate in RATES_HZ.items():
        cols = _columns(stream, np.arange(0.0, DURATION_S, 1.0 / rate), rng)
        cells = [list(map(cell, c.tolist())) for c in cols.values()]
        text = "\n".join([",".join(cols), *map(",".join, zip(*cells))]) + "\n"
        files[stream] = f"{stream}.csv"
        (root / files[stream]).write_text(text)
    manifest = {"format": "auvgraph-mission/1", "name": "hour", "description": "loading benchmark",
                "streams": files}
    (root / "mission.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return root


def _bare_loadtxt(files) -> None:
    for f in files:
        np.loadtxt(f, delimiter=",", skiprows=1)


def _best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main(repeats: int = 3) -> dict:
    """Time the loaders; return the figures (seconds, rows, ratio, target)."""
    with tempfile.TemporaryDirectory(prefix="auvgraph-bench-") as tmp:
        root = write_hour_mission(Path(tmp) / "hour")
        files = [root / f"{s}.csv" for s in RATES_HZ]
        rows = {s: int(DURATION_S * r) for s, r in RATES_HZ.items()}
        size_mb = sum(f.stat().st_size for f in files) / 1e6

        t_loadtxt = _best_of(lambda: _bare_loadtxt(files), repeats)
        t_load = _best_of(lambda: load_mission(root), repeats)
        mission = load_mission(root)
        start = time.perf_counter()
        write_mission(mission, Path(tmp) / "copy")
        t_write = time.perf_counter() - start
        # the same hour at a logger's precision: the large files go through the compiled reader
        logged = write_hour_mission(Path(tmp) / "logged", digits=LOGGER_DIGITS)
        logged_files = [logged / f"{s}.csv" for s in RATES_HZ]
        t_loadtxt_logged = _best_of(lambda: _bare_loadtxt(logged_files), repeats)
        t_load_logged = _best_of(lambda: load_mission(logged), repeats)
    figures = {
        "load_mission_s": round(t_load, 3),
        "loadtxt_s": round(t_loadtxt, 3),
        "ratio_load_mission_over_loadtxt": round(t_load / t_loadtxt, 3),
        "logger_digits": LOGGER_DIGITS,
        "load_mission_logged_s": round(t_load_logged, 3),
        "loadtxt_logged_s": round(t_loadtxt_logged, 3),
        "ratio_load_mission_over_loadtxt_logged": round(t_load_logged / t_loadtxt_logged, 3),
        "write_mission_s": round(t_write, 3),
        "imu_rows": rows["imu"],
        "total_rows": sum(rows.values()),
        "text_mb": round(size_mb, 1),
        "target_load_s": TARGET_S,
        "meets_target": bool(t_load < TARGET_S),
    }
    print(f"one hour of logs: {figures['total_rows']} rows, {figures['text_mb']} MB of CSV")
    print(f"  load_mission (with validation): {t_load:.3f} s  (target < {TARGET_S:.0f} s)")
    print(f"  numpy.loadtxt of the same files: {t_loadtxt:.3f} s")
    print(f"  ratio load_mission / loadtxt:    {t_load / t_loadtxt:.2f}")
    print(f"  write_mission:                   {t_write:.3f} s")
    print(f"the same hour with {LOGGER_DIGITS} significant digits (a logger's precision):")
    print(f"  load_mission (with validation): {t_load_logged:.3f} s")
    print(f"  numpy.loadtxt of the same files: {t_loadtxt_logged:.3f} s")
    print(f"  ratio load_mission / loadtxt:    {t_load_logged / t_loadtxt_logged:.2f}")
    return figures


if __name__ == "__main__":
    main()
