"""Mission and result I/O: bit-exact round trips, atomic writes, a loader that only reads."""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

import numpy as np
import pytest

from auvgraph.errors import MissionFormatError
from auvgraph.io import mission as mission_io
from auvgraph.io.mission import load_mission, read_csv_table, write_mission
from auvgraph.io.results import Result, load_result, write_result
from auvgraph.io.tables import CURRENT_COLUMNS, STREAM_COLUMNS, TRAJECTORY_COLUMNS, Manifest, Mission, Origin, Table


def assert_same_bits(a: np.ndarray, b: np.ndarray, what: str = "") -> None:
    """Equal float64 bit patterns (every NaN counts as the same NaN)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, what
    nan = np.isnan(a)
    np.testing.assert_array_equal(nan, np.isnan(b), err_msg=what)
    np.testing.assert_array_equal(a[~nan].view(np.uint64), b[~nan].view(np.uint64), err_msg=what)


def assert_same_mission(m1: Mission, m2: Mission) -> None:
    assert set(m1.streams) == set(m2.streams)
    for stream, table in m1.streams.items():
        other = m2.streams[stream]
        assert set(table.column_names) == set(other.column_names), stream
        for col in table.column_names:
            assert_same_bits(table[col], other[col], f"{stream}.{col}")
    assert m1.manifest.name == m2.manifest.name
    assert m1.manifest.description == m2.manifest.description
    assert m1.manifest.origin == m2.manifest.origin
    assert m1.manifest.extra == m2.manifest.extra


def snapshot(root: Path) -> dict[str, tuple[int, int, bytes | None]]:
    """Every entry under ``root`` with its mtime (ns), size and contents."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.lstat()
            out[str(p.relative_to(root))] = (st.st_mtime_ns, st.st_size, p.read_bytes() if p.is_file() else None)
    out["."] = (root.stat().st_mtime_ns, 0, None)
    return out


# --------------------------------------------------------------------------- missions

def test_loaded_tables_have_the_format_columns(tiny_mission):
    mission = load_mission(tiny_mission)
    for stream, table in mission.streams.items():
        assert table.column_names[:len(STREAM_COLUMNS[stream])] == STREAM_COLUMNS[stream] or stream == "current_truth"
        assert all(table[c].dtype == np.float64 for c in table.column_names)
        assert table.source == tiny_mission / f"{stream}.csv"
    assert mission.imu is mission.streams["imu"]
    assert mission.controls["fin"].shape == (100,)  # extra command columns are kept
    assert mission.manifest.origin == Origin(-41.2167, 146.9)
    assert mission.manifest.extra["segments"] == [{"name": "all", "t0": 0.0, "t1": 4.0}]
    assert mission.root == tiny_mission
    with pytest.raises(AttributeError):
        _ = mission.sonar


def test_round_trip_is_bit_exact_and_byte_stable(tiny_mission, tmp_path):
    original = load_mission(tiny_mission)
    write_mission(original, tmp_path / "copy")
    copy = load_mission(tmp_path / "copy")
    assert_same_mission(original, copy)
    write_mission(copy, tmp_path / "copy2")
    for f in sorted((tmp_path / "copy").iterdir()):
        assert f.read_bytes() == (tmp_path / "copy2" / f.name).read_bytes(), f.name
    # The fixture writes floats with repr too, so even the first write is byte-identical.
    for f in sorted(tiny_mission.glob("*.csv")):
        assert f.read_bytes() == (tmp_path / "copy" / f.name).read_bytes(), f.name


def test_round_trip_of_extreme_floats(tmp_path):
    extremes = np.array([0.0, -0.0, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308,
                         0.1 + 0.2, 1 / 3, -123456789.123456789, 2.0**-1074 * 3, np.nextafter(1.0, 2.0)])
    n = extremes.size
    t = np.cumsum(np.full(n, 0.01)) + 1e9  # epoch-like times keep their last bits
    streams = {
        "imu": Table.from_arrays("imu", t=t, fx=np.zeros(n), fy=np.zeros(n), fz=np.full(n, -9.81),
                                 wx=np.zeros(n), wy=np.zeros(n), wz=np.zeros(n)),
        "attitude": Table.from_arrays("attitude", t=t, roll=np.zeros(n), pitch=np.zeros(n), yaw=np.zeros(n)),
        "depth": Table.from_arrays("depth", t=t, depth=np.linspace(0, 1, n)),
        "controls": Table.from_arrays("controls", t=t, rpm=np.full(n, 700.0), fin=extremes),
    }
    manifest = Manifest(name="extremes", streams={}, origin=Origin(0.1, 0.2),
                        extra={"simulation": {"seed": np.int64(3), "alpha": np.array([0.5294, -2.5098])}})
    write_mission(Mission(manifest, streams), tmp_path / "m")
    loaded = load_mission(tmp_path / "m")
    assert_same_bits(loaded.controls["fin"], extremes)
    assert_same_bits(loaded.imu.t, t)
    assert loaded.manifest.extra == {"simulation": {"seed": 3, "alpha": [0.5294, -2.5098]}}


def test_mission_json_key_order(tiny_mission, tmp_path):
    mission = load_mission(tiny_mission)
    mission.manifest.extra = {"simulation": {"seed": 1}, "sensors": {}, "segments": []}
    write_mission(mission, tmp_path / "m")
    text = (tmp_path / "m" / "mission.json").read_text()
    keys = list(json.loads(text))
    assert keys == ["format", "name", "description", "origin", "streams", "simulation", "sensors", "segments"]
    assert text.startswith('{\n  "format": "auvgraph-mission/1",\n')
    streams = json.loads(text)["streams"]
    assert list(streams) == list(mission.streams)  # FORMAT.md stream order
    assert all(streams[s] == f"{s}.csv" for s in streams)


def test_write_refuses_to_overwrite_unless_asked(tiny_mission, tmp_path):
    mission = load_mission(tiny_mission)
    out = write_mission(mission, tmp_path / "out" / "m")
    with pytest.raises(FileExistsError):
        write_mission(mission, out)
    mission.manifest.name = "renamed"
    write_mission(mission, out, overwrite=True)
    assert load_mission(out).name == "renamed"
    assert sorted(p.name for p in out.parent.iterdir()) == ["m"]  # nothing left beside


def test_write_mission_refuses_unknown_streams_and_missing_columns(tmp_path):
    manifest = Manifest(name="x", streams={})
    with pytest.raises(ValueError, match="unknown stream 'sonar'"):
        write_mission(Mission(manifest, {"sonar": Table.from_arrays("sonar", t=[0.0])}), tmp_path / "a")
    with pytest.raises(ValueError, match="depth"):
        write_mission(Mission(manifest, {"depth": Table.from_arrays("depth", t=[0.0])}), tmp_path / "b")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("exc_type", [RuntimeError, KeyboardInterrupt])
def test_failed_mission_write_leaves_nothing(tiny_mission, tmp_path, monkeypatch, exc_type):
    mission = load_mission(tiny_mission)
    calls = []
    real = mission_io.format_csv

    def failing(table, columns=()):
        calls.append(table.name)
        if len(calls) == 3:
            raise exc_type("interrupted mid-write")
        return real(table, columns)

    monkeypatch.setattr(mission_io, "format_csv", failing)
    out = tmp_path / "out" / "deeper" / "m"
    with pytest.raises(exc_type):
        write_mission(mission, out)
    assert len(calls) == 3
    assert not (tmp_path / "out").exists()  # not even the parents it had to create
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny"]


def test_failed_overwrite_keeps_the_old_mission(tiny_mission, tmp_path, monkeypatch):
    mission = load_mission(tiny_mission)
    out = write_mission(mission, tmp_path / "out" / "m")
    before = snapshot(out)
    monkeypatch.setattr(mission_io, "manifest_json", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        write_mission(mission, out, overwrite=True)
    assert snapshot(out) == before
    assert sorted(p.name for p in out.parent.iterdir()) == ["m"]


# --------------------------------------------------------------------------- the loader only reads

_WRITE_EVENTS = ("os.rename", "os.replace", "os.remove", "os.rmdir", "os.mkdir", "os.chmod",
                 "os.truncate", "os.utime", "os.symlink", "os.link", "shutil.rmtree", "shutil.move")
_audit: dict[str, list] = {"events": [], "on": []}


def _audit_hook(event: str, args: tuple) -> None:
    if not _audit["on"]:
        return
    if event == "open":
        mode = args[1] if len(args) > 1 else "r"
        flags = args[2] if len(args) > 2 else 0
        writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
            isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_APPEND))
        if writing:
            _audit["events"].append((event, args))
    elif event in _WRITE_EVENTS:
        _audit["events"].append((event, args))


sys.addaudithook(_audit_hook)


def test_loader_opens_nothing_for_writing(tiny_mission):
    _audit["events"].clear()
    _audit["on"].append(True)
    try:
        load_mission(tiny_mission)
    finally:
        _audit["on"].clear()
    assert _audit["events"] == []


def test_audit_hook_would_see_a_write(tiny_mission):
    # The check above must be able to fail: a write during auditing is recorded.
    _audit["events"].clear()
    _audit["on"].append(True)
    try:
        (tiny_mission / "scratch.txt").write_text("x")
    finally:
        _audit["on"].clear()
    assert [e for e, _ in _audit["events"]] == ["open"]


def test_loader_leaves_the_directory_untouched(tiny_mission):
    before = snapshot(tiny_mission)
    load_mission(tiny_mission)
    assert snapshot(tiny_mission) == before


def test_loader_reads_a_read_only_mission(tiny_mission):
    # Tests may run as root (write permission is then not enforced), so the audit
    # and snapshot tests above are the real check; this one covers a normal user.
    before = snapshot(tiny_mission)
    paths = [tiny_mission, *tiny_mission.iterdir()]
    for p in paths:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    try:
        mission = load_mission(tiny_mission)
        assert len(mission.imu) == 400
    finally:
        for p in paths:
            p.chmod(p.stat().st_mode | stat.S_IWUSR)
    after = snapshot(tiny_mission)
    assert {k: v[1:] for k, v in after.items()} == {k: v[1:] for k, v in before.items()}
    assert sorted(after) == sorted(before)


def test_a_failed_load_writes_nothing_either(tiny_mission):
    (tiny_mission / "imu.csv").write_text("t,fx\n0.0,oops\n")
    before = snapshot(tiny_mission)
    with pytest.raises(MissionFormatError):
        load_mission(tiny_mission)
    assert snapshot(tiny_mission) == before


# --------------------------------------------------------------------------- read_csv_table

def test_read_csv_table_header_only_gives_empty_columns(tmp_path):
    path = tmp_path / "currents.csv"
    path.write_text(",".join(CURRENT_COLUMNS) + "\n")
    table = read_csv_table(path, "currents", CURRENT_COLUMNS)
    assert len(table) == 0 and table.column_names == CURRENT_COLUMNS


def test_read_csv_table_single_column_and_single_row(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("t\n1.5")  # no final newline
    assert_same_bits(read_csv_table(path, "x", ("t",)).t, np.array([1.5]))


def test_read_csv_table_missing_file(tmp_path):
    with pytest.raises(MissionFormatError, match="nothing.csv: is missing"):
        read_csv_table(tmp_path / "nothing.csv", "x", ("t",))


# --------------------------------------------------------------------------- results

def make_result(n: int = 5, seed: int = 0) -> Result:
    rng = np.random.default_rng(seed)
    traj = {c: rng.normal(size=n) for c in TRAJECTORY_COLUMNS}
    traj["t"] = np.arange(n) * 0.1
    traj["sigma_down"] = np.full(n, np.nan)
    cur = {c: rng.normal(size=3) for c in CURRENT_COLUMNS}
    cur["depth"] = np.array([0.5, 1.5, 2.5])
    causal = Table.from_arrays("causal", t=traj["t"], north=rng.normal(size=n))
    return Result(Table("trajectory", traj), Table("currents", cur),
                  {"method": "graph", "mission": "tiny", "runtime_s": np.float64(1.25),
                   "distance_travelled_m": 10.0, "final_error_m": float("nan"), "rejected": []},
                  {"causal.csv": causal}, {"position_cov": np.zeros((n, 3, 3))})


def test_result_round_trip(tmp_path):
    result = make_result()
    write_result(result, tmp_path / "r")
    loaded = load_result(tmp_path / "r")
    for col in TRAJECTORY_COLUMNS:
        assert_same_bits(loaded.trajectory[col], result.trajectory[col], col)
    for col in CURRENT_COLUMNS:
        assert_same_bits(loaded.currents[col], result.currents[col], col)
    assert_same_bits(loaded.extra_tables["causal.csv"]["north"], result.extra_tables["causal.csv"]["north"])
    assert loaded.summary == {"format": "auvgraph-result/1", "method": "graph", "mission": "tiny",
                              "runtime_s": 1.25, "distance_travelled_m": 10.0, "final_error_m": None,
                              "rejected": []}
    assert loaded.method == "graph"


def test_result_with_a_recording(tmp_path):
    seen = []

    def recording(path: Path) -> None:
        seen.append(path.name)
        path.write_bytes(b"RRF2")

    write_result(make_result(), tmp_path / "r", recording=recording)
    assert seen == ["recording.rrd"]
    assert (tmp_path / "r" / "recording.rrd").read_bytes() == b"RRF2"


@pytest.mark.parametrize("exc_type", [RuntimeError, KeyboardInterrupt])
def test_failed_result_write_leaves_nothing(tmp_path, exc_type):
    def recording(path: Path) -> None:
        path.write_bytes(b"half a recording")
        raise exc_type("viewer crashed")

    with pytest.raises(exc_type):
        write_result(make_result(), tmp_path / "r", recording=recording)
    assert list(tmp_path.iterdir()) == []


def test_failed_result_overwrite_keeps_the_old_result(tmp_path):
    out = write_result(make_result(seed=1), tmp_path / "r")
    before = snapshot(out)

    def recording(path: Path) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_result(make_result(seed=2), out, recording=recording, overwrite=True)
    assert snapshot(out) == before
    write_result(make_result(seed=2), out, overwrite=True)
    assert_same_bits(load_result(out).trajectory["north"], make_result(seed=2).trajectory["north"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_write_result_refuses_existing_and_bad_names(tmp_path):
    write_result(make_result(), tmp_path / "r")
    with pytest.raises(FileExistsError):
        write_result(make_result(), tmp_path / "r")
    bad = make_result()
    bad.extra_tables = {"../escape.csv": bad.trajectory}
    with pytest.raises(ValueError, match="plain new"):
        write_result(bad, tmp_path / "r2")


@pytest.mark.parametrize("summary, fragment", [
    (None, "no summary.json"),
    ("{not json", "not valid JSON"),
    ('{"format": "auvgraph-result/9"}', "unknown result format"),
])
def test_load_result_errors(tmp_path, summary, fragment):
    out = write_result(make_result(), tmp_path / "r")
    if summary is None:
        (out / "summary.json").unlink()
    else:
        (out / "summary.json").write_text(summary)
    with pytest.raises(MissionFormatError, match=fragment) as info:
        load_result(out)
    assert "summary.json" in str(info.value)


def test_load_result_names_a_broken_trajectory_line(tmp_path):
    out = write_result(make_result(), tmp_path / "r")
    lines = (out / "trajectory.csv").read_text().split("\n")
    lines[3] = lines[3].replace(",", ",x", 1)
    (out / "trajectory.csv").write_text("\n".join(lines))
    with pytest.raises(MissionFormatError, match=r"trajectory.csv, line 4: column north"):
        load_result(out)


def test_load_mission_accepts_the_manifest_path(tiny_mission):
    assert load_mission(tiny_mission / "mission.json").root == tiny_mission
    with pytest.raises(MissionFormatError, match="imu.csv: is not a directory"):
        load_mission(tiny_mission / "imu.csv")


def test_table_repr_is_short(tiny_mission):
    assert repr(load_mission(tiny_mission).imu) == "Table('imu', 400 rows: t, fx, fy, fz, wx, wy, wz)"
