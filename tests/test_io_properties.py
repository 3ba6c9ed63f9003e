"""Property tests of the mission I/O (hypothesis, derandomized and without a database).

- Any corruption of a valid mission makes ``load_mission`` raise MissionFormatError
  (and nothing else) with a message naming a file of the mission; corruptions that
  always break the format also name the corrupted file and line.
- Valid random missions and tables round-trip bit for bit, and the same values give
  the same bytes.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import make_tiny_mission
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from auvgraph.errors import MissionFormatError
from auvgraph.io.mission import format_csv, load_mission, read_csv_table, write_mission
from auvgraph.io.tables import STREAM_COLUMNS, Manifest, Mission, Table
from auvgraph.io.validation import PLAUSIBLE_LIMITS, STREAMS_WITH_VALIDITY

SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


class MissionFiles(dict):
    """File name -> bytes of a mission, with a short repr for hypothesis' reports."""

    def __repr__(self) -> str:
        return f"<mission files {sorted(self)}>"


@pytest.fixture(scope="module")
def base_files(tmp_path_factory) -> MissionFiles:
    """The files of a valid tiny mission, as bytes (copied fresh into each example)."""
    root = make_tiny_mission(tmp_path_factory.mktemp("base") / "m", seconds=2.0)
    load_mission(root)  # the base really is valid
    return MissionFiles({p.name: p.read_bytes() for p in root.iterdir()})


def materialise(files: dict[str, bytes]) -> tuple[Path, Path]:
    tmp = Path(tempfile.mkdtemp(prefix="auvgraph-prop-"))
    root = tmp / "m"
    root.mkdir()
    for name, data in files.items():
        (root / name).write_bytes(data)
    return tmp, root


def load_expecting_format_error(files: dict[str, bytes]) -> MissionFormatError | None:
    """Load the mission; any failure must be a MissionFormatError naming a file in it.

    (A corrupted manifest may name a file that does not exist; that is still a file
    of the mission directory.)
    """
    tmp, root = materialise(files)
    try:
        load_mission(root)
    except MissionFormatError as exc:
        assert exc.file.startswith(str(root) + "/") and len(exc.file) > len(str(root)) + 1, str(exc)
        assert str(exc).startswith(exc.file) and exc.problem, str(exc)
        return exc
    finally:
        shutil.rmtree(tmp)
    return None


CSV_FILES = [f"{s}.csv" for s in STREAM_COLUMNS]


def split_lines(data: bytes) -> list[str]:
    return data.decode().split("\n")[:-1]


def join_lines(lines: list[str]) -> bytes:
    return ("\n".join(lines) + "\n").encode()


# --------------------------------------------------------------------------- corruptions that always break the format

@settings(max_examples=120, **SETTINGS)
@given(data=st.data())
def test_deleted_required_column(base_files, data):
    fname = data.draw(st.sampled_from(CSV_FILES))
    stream = fname[:-4]
    column = data.draw(st.sampled_from(STREAM_COLUMNS[stream]))
    lines = [ln.split(",") for ln in split_lines(base_files[fname])]
    j = lines[0].index(column)
    files = dict(base_files, **{fname: join_lines([",".join(c[:j] + c[j + 1:]) for c in lines])})
    exc = load_expecting_format_error(files)
    assert exc is not None and Path(exc.file).name == fname and exc.line == 1
    assert f"missing the column {column}" in exc.problem


GARBAGE = st.text(alphabet="abcxyz_#\"' ;:/\\", min_size=1, max_size=8).filter(lambda s: s.strip().lower() not in ("nan", "inf"))


@settings(max_examples=120, **SETTINGS)
@given(data=st.data())
def test_garbage_cell(base_files, data):
    fname = data.draw(st.sampled_from(CSV_FILES))
    lines = split_lines(base_files[fname])
    line = data.draw(st.integers(2, len(lines)))
    header = lines[0].split(",")
    col = data.draw(st.integers(0, len(header) - 1))
    garbage = data.draw(GARBAGE)
    cells = lines[line - 1].split(",")
    cells[col] = data.draw(st.sampled_from([garbage, cells[col] + garbage, garbage + cells[col]]))
    lines[line - 1] = ",".join(cells)
    exc = load_expecting_format_error(dict(base_files, **{fname: join_lines(lines)}))
    assert exc is not None and Path(exc.file).name == fname and exc.line == line, str(exc)


@settings(max_examples=80, **SETTINGS)
@given(data=st.data())
def test_nan_where_not_allowed(base_files, data):
    fname = data.draw(st.sampled_from(CSV_FILES))
    stream = fname[:-4]
    lines = split_lines(base_files[fname])
    header = lines[0].split(",")
    line = data.draw(st.integers(2, len(lines)))
    cells = lines[line - 1].split(",")
    if stream in STREAMS_WITH_VALIDITY and cells[header.index("valid")] == "0.0":
        candidates = [c for c in ("t", "valid") if c in header]
    else:
        candidates = header
    column = data.draw(st.sampled_from(candidates))
    cells[header.index(column)] = data.draw(st.sampled_from(["nan", "NaN", "-nan"]))
    lines[line - 1] = ",".join(cells)
    exc = load_expecting_format_error(dict(base_files, **{fname: join_lines(lines)}))
    assert exc is not None and Path(exc.file).name == fname and exc.line == line, str(exc)


@settings(max_examples=60, **SETTINGS)
@given(data=st.data())
def test_shuffled_times(base_files, data):
    fname = data.draw(st.sampled_from([f for f in CSV_FILES if f != "current_truth.csv"]))
    lines = split_lines(base_files[fname])
    i = data.draw(st.integers(2, len(lines) - 1))
    j = data.draw(st.integers(i + 1, len(lines)))
    lines[i - 1], lines[j - 1] = lines[j - 1], lines[i - 1]
    exc = load_expecting_format_error(dict(base_files, **{fname: join_lines(lines)}))
    assert exc is not None and Path(exc.file).name == fname, str(exc)
    assert exc.line is not None and i <= exc.line <= j


# --------------------------------------------------------------------------- corruptions that may or may not break it

@settings(max_examples=100, **SETTINGS)
@given(data=st.data())
def test_truncated_file(base_files, data):
    fname = data.draw(st.sampled_from([*CSV_FILES, "mission.json"]))
    raw = base_files[fname]
    cut = data.draw(st.integers(0, len(raw) - 1))
    exc = load_expecting_format_error(dict(base_files, **{fname: raw[:cut]}))
    if cut <= raw.index(b"\n") or fname == "mission.json":
        assert exc is not None and Path(exc.file).name == fname, str(exc)


@settings(max_examples=150, **SETTINGS)
@given(data=st.data())
def test_random_bytes(base_files, data):
    fname = data.draw(st.sampled_from([*CSV_FILES, "mission.json"]))
    raw = bytearray(base_files[fname])
    junk = data.draw(st.binary(min_size=1, max_size=16))
    at = data.draw(st.integers(0, len(raw)))
    mode = data.draw(st.sampled_from(["insert", "overwrite", "replace_file"]))
    if mode == "insert":
        raw[at:at] = junk
    elif mode == "overwrite":
        raw[at:at + len(junk)] = junk
    else:
        raw = bytearray(junk)
    exc = load_expecting_format_error(dict(base_files, **{fname: bytes(raw)}))
    if any(b < 9 or 13 < b < 32 for b in junk):  # a control byte: always refused as binary
        assert exc is not None and Path(exc.file).name == fname, str(exc)


# --------------------------------------------------------------------------- valid random missions round-trip

def finite_in(limit, width=64):
    lo = -1e6 if limit is None else max(limit.low, -1e6)
    hi = 1e6 if limit is None else min(limit.high, 1e6)
    tiny = np.finfo(np.float64).tiny
    subnormal = lo < tiny and hi > -tiny
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, allow_subnormal=subnormal, width=width)


@st.composite
def valid_missions(draw):
    streams = {}
    for stream in ("imu", "attitude", "depth", "controls", "gps", "dvl"):
        if stream in ("gps", "dvl") and not draw(st.booleans()):
            continue
        n = draw(st.integers(1, 12))
        steps = draw(st.lists(st.floats(1e-3, 10.0), min_size=n, max_size=n))
        t0 = draw(st.floats(-1e3, 2e9))
        t = t0 + np.cumsum(steps)
        if np.any(np.diff(t) <= 0):  # large t0 can swallow a tiny step
            t = t0 + np.arange(1, n + 1) * 1.0
        cols = {"t": t}
        for col in STREAM_COLUMNS[stream][1:]:
            if col == "valid":
                values = draw(st.lists(st.sampled_from([0.0, 1.0]), min_size=n, max_size=n))
            elif stream == "imu" and col == "fz":
                values = draw(st.lists(st.floats(-30.0, -5.0), min_size=n, max_size=n))
            else:
                values = draw(st.lists(finite_in(PLAUSIBLE_LIMITS.get((stream, col))), min_size=n, max_size=n))
            cols[col] = np.array(values, dtype=float)
        if stream == "dvl":
            for col in ("vx", "vy", "vz", "altitude"):
                cols[col] = np.where(cols["valid"] == 0.0, np.nan, cols[col])
        streams[stream] = Table(stream, cols)
    extra = {"segments": [{"name": "all", "t0": 0.0, "t1": draw(st.floats(1.0, 1e6))}]}
    name = draw(st.text(alphabet="abcdefgh-_0123456789 éü", min_size=1, max_size=12))
    return Mission(Manifest(name=name, streams={}, description=draw(st.text(max_size=20)), extra=extra), streams)


@settings(max_examples=100, **SETTINGS)
@given(mission=valid_missions())
def test_valid_missions_round_trip(mission):
    tmp = Path(tempfile.mkdtemp(prefix="auvgraph-prop-"))
    try:
        write_mission(mission, tmp / "a")
        loaded = load_mission(tmp / "a")
        assert loaded.name == mission.name and loaded.manifest.description == mission.manifest.description
        assert loaded.manifest.extra == mission.manifest.extra
        assert set(loaded.streams) == set(mission.streams)
        for stream, table in mission.streams.items():
            for col in table.column_names:
                a, b = table[col], loaded.streams[stream][col]
                nan = np.isnan(a)
                assert np.array_equal(nan, np.isnan(b))
                assert np.array_equal(a[~nan].view(np.uint64), b[~nan].view(np.uint64)), (stream, col)
        write_mission(loaded, tmp / "b")
        for f in (tmp / "a").iterdir():
            assert f.read_bytes() == (tmp / "b" / f.name).read_bytes()
    finally:
        shutil.rmtree(tmp)


@settings(max_examples=150, **SETTINGS)
@given(values=st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
                                min_size=3, max_size=3), min_size=0, max_size=20))
def test_any_float_table_round_trips(values):
    arr = np.array(values, dtype=np.float64).reshape(-1, 3)
    table = Table("x", {"a": arr[:, 0], "b": arr[:, 1], "c": arr[:, 2]})
    tmp = Path(tempfile.mkdtemp(prefix="auvgraph-prop-"))
    try:
        path = tmp / "x.csv"
        path.write_text(format_csv(table))
        back = read_csv_table(path, "x", ("a", "b", "c"), allow_nan=True)
        for col in "abc":
            nan = np.isnan(table[col])
            assert np.array_equal(nan, np.isnan(back[col]))
            assert np.array_equal(table[col][~nan].view(np.uint64), back[col][~nan].view(np.uint64))
        assert format_csv(back) == format_csv(table)
    finally:
        shutil.rmtree(tmp)


def test_manifest_json_is_plain_json(base_files):
    # The generated corruptions above start from this manifest; it must be the documented one.
    manifest = json.loads(base_files["mission.json"])
    assert manifest["format"] == "auvgraph-mission/1" and "imu" in manifest["streams"]
