"""Every validation rule of load_mission: one case each, with file, line and problem.

Each test corrupts the valid ``tiny_mission`` in one way and checks that the error
names the file, the line (header = line 1) and the problem.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from auvgraph.errors import MissionFormatError
from auvgraph.io import validation
from auvgraph.io.mission import load_mission, read_csv_table

# --------------------------------------------------------------------------- helpers

def lines_of(path: Path) -> list[str]:
    return path.read_text().split("\n")[:-1]


def write_lines(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines) + "\n")


def set_cell(path: Path, line: int, column: str, value: str) -> None:
    """Replace one cell (``line`` is 1-based, the header is line 1)."""
    lines = lines_of(path)
    col = lines[0].split(",").index(column)
    cells = lines[line - 1].split(",")
    cells[col] = value
    lines[line - 1] = ",".join(cells)
    write_lines(path, lines)


def edit_manifest(root: Path, **changes) -> None:
    manifest = json.loads((root / "mission.json").read_text())
    for key, value in changes.items():
        if value is None:
            manifest.pop(key, None)
        else:
            manifest[key] = value
    (root / "mission.json").write_text(json.dumps(manifest, indent=2))


def expect_error(root: Path, file: str, line: int | None, *fragments: str) -> MissionFormatError:
    """load_mission(root) must fail naming ``file`` and ``line``, with every fragment."""
    with pytest.raises(MissionFormatError) as info:
        load_mission(root)
    exc = info.value
    message = str(exc)
    assert Path(exc.file).name == file, message
    assert exc.line == line, message
    where = file if line is None else f"{file}, line {line}:"
    assert where in message, message
    for fragment in fragments:
        assert fragment in exc.problem, message
    return exc


def test_the_fixture_mission_is_valid(tiny_mission):
    mission = load_mission(tiny_mission)
    assert set(mission.streams) == set(validation.STREAM_NAMES)
    assert np.isnan(mission.dvl["vx"][1]) and mission.dvl["valid"][1] == 0.0


# --------------------------------------------------------------------------- manifest

def test_unknown_format_version(tiny_mission):
    edit_manifest(tiny_mission, format="auvgraph-mission/2")
    expect_error(tiny_mission, "mission.json", None, "unknown format version", "auvgraph-mission/2")


def test_mission_json_missing(tiny_mission):
    (tiny_mission / "mission.json").unlink()
    expect_error(tiny_mission, "mission.json", None, "is missing")


def test_mission_json_not_json(tiny_mission):
    (tiny_mission / "mission.json").write_text('{\n  "format": "auvgraph-mission/1",\n  "name": oops\n}\n')
    expect_error(tiny_mission, "mission.json", 3, "not valid JSON")


def test_mission_json_not_an_object(tiny_mission):
    (tiny_mission / "mission.json").write_text("[1, 2]\n")
    expect_error(tiny_mission, "mission.json", None, "JSON object")


@pytest.mark.parametrize("key", ["name", "streams"])
def test_mission_json_missing_key(tiny_mission, key):
    edit_manifest(tiny_mission, **{key: None})
    expect_error(tiny_mission, "mission.json", None, "missing the key", f'"{key}"')


def test_missing_format_key(tiny_mission):
    edit_manifest(tiny_mission, format=None)
    expect_error(tiny_mission, "mission.json", None, '"format"')


def test_unknown_stream_name(tiny_mission):
    manifest = json.loads((tiny_mission / "mission.json").read_text())
    manifest["streams"]["sonar"] = "imu.csv"
    (tiny_mission / "mission.json").write_text(json.dumps(manifest))
    expect_error(tiny_mission, "mission.json", None, "unknown stream name 'sonar'")


@pytest.mark.parametrize("stream", ["imu", "attitude", "depth"])
def test_required_stream_missing(tiny_mission, stream):
    manifest = json.loads((tiny_mission / "mission.json").read_text())
    del manifest["streams"][stream]
    (tiny_mission / "mission.json").write_text(json.dumps(manifest))
    expect_error(tiny_mission, "mission.json", None, f"required stream {stream!r} is missing")


def test_controls_may_be_absent(tiny_mission):
    manifest = json.loads((tiny_mission / "mission.json").read_text())
    del manifest["streams"]["controls"]
    (tiny_mission / "mission.json").write_text(json.dumps(manifest))
    mission = load_mission(tiny_mission)
    assert not mission.has("controls") and mission.has("imu")


def test_stream_file_missing(tiny_mission):
    (tiny_mission / "gps.csv").unlink()
    expect_error(tiny_mission, "gps.csv", None, "is missing", "'gps'")


@pytest.mark.parametrize("path", ["../imu.csv", "sub/../../imu.csv"])
def test_stream_path_leaving_the_directory(tiny_mission, path):
    manifest = json.loads((tiny_mission / "mission.json").read_text())
    manifest["streams"]["imu"] = path
    (tiny_mission / "mission.json").write_text(json.dumps(manifest))
    expect_error(tiny_mission, "mission.json", None, "leaves the mission directory", path)


def test_absolute_stream_path(tiny_mission):
    manifest = json.loads((tiny_mission / "mission.json").read_text())
    manifest["streams"]["imu"] = str((tiny_mission / "imu.csv").resolve())
    (tiny_mission / "mission.json").write_text(json.dumps(manifest))
    expect_error(tiny_mission, "mission.json", None, "absolute path")


def test_symlink_pointing_outside(tiny_mission, tmp_path):
    outside = tmp_path / "elsewhere.csv"
    outside.write_bytes((tiny_mission / "imu.csv").read_bytes())
    (tiny_mission / "imu.csv").unlink()
    os.symlink(outside, tiny_mission / "imu.csv")
    expect_error(tiny_mission, "mission.json", None, "points outside the mission directory", "'imu'")


def test_symlink_inside_is_accepted(tiny_mission):
    (tiny_mission / "data").mkdir()
    os.replace(tiny_mission / "imu.csv", tiny_mission / "data" / "imu.csv")
    os.symlink(tiny_mission / "data" / "imu.csv", tiny_mission / "imu.csv")
    assert len(load_mission(tiny_mission).imu) == 400


def test_mission_directory_missing(tmp_path):
    with pytest.raises(MissionFormatError, match="does not exist"):
        load_mission(tmp_path / "nowhere")


@pytest.mark.parametrize("origin, fragment", [
    ({"lat": 95.0, "lon": 0.0}, "lat 95.0 is impossible"),
    ({"lat": "north", "lon": 0.0}, "lat must be a number"),
    ({"lat": 1.0}, '"origin" must be'),
])
def test_bad_origin(tiny_mission, origin, fragment):
    edit_manifest(tiny_mission, origin=origin)
    expect_error(tiny_mission, "mission.json", None, fragment)


@pytest.mark.parametrize("segments, fragment", [
    ({"name": "a"}, "must be a list"),
    ([{"name": "a", "t0": 2.0, "t1": 1.0}], "t0 >= t1"),
    ([{"name": "a", "t0": "x", "t1": 1.0}], '"segments"[0] must be'),
])
def test_bad_segments(tiny_mission, segments, fragment):
    edit_manifest(tiny_mission, segments=segments)
    expect_error(tiny_mission, "mission.json", None, fragment)


def test_sensors_must_be_an_object(tiny_mission):
    edit_manifest(tiny_mission, sensors=[1, 2])
    expect_error(tiny_mission, "mission.json", None, '"sensors" must map')


# --------------------------------------------------------------------------- columns and cells

def test_missing_required_column(tiny_mission):
    lines = lines_of(tiny_mission / "depth.csv")
    write_lines(tiny_mission / "depth.csv", [line.split(",")[0] + ",x" for line in lines[:1]]
                + [line.split(",")[0] + ",1" for line in lines[1:]])
    expect_error(tiny_mission, "depth.csv", 1, "missing the column depth")


def test_duplicated_column(tiny_mission):
    lines = lines_of(tiny_mission / "depth.csv")
    write_lines(tiny_mission / "depth.csv", [lines[0] + ",depth"] + [ln + ",1.0" for ln in lines[1:]])
    expect_error(tiny_mission, "depth.csv", 1, "'depth' appears twice")


def test_no_header_row(tiny_mission):
    lines = lines_of(tiny_mission / "depth.csv")
    write_lines(tiny_mission / "depth.csv", lines[1:])
    expect_error(tiny_mission, "depth.csv", 1, "no header row")


@pytest.mark.parametrize("cell", ["abc", "", "1_0", "0x10", "1.2.3"])
def test_non_numeric_cell(tiny_mission, cell):
    set_cell(tiny_mission / "imu.csv", 17, "wy", cell)
    expect_error(tiny_mission, "imu.csv", 17, "column wy", "is not a number")


@pytest.mark.parametrize("change", ["short", "long"])
def test_ragged_row(tiny_mission, change):
    lines = lines_of(tiny_mission / "attitude.csv")
    lines[9] = lines[9].rsplit(",", 1)[0] if change == "short" else lines[9] + ",0.5"
    write_lines(tiny_mission / "attitude.csv", lines)
    expect_error(tiny_mission, "attitude.csv", 10, "ragged row", "the header has 4 columns")


def test_every_row_one_short(tiny_mission):
    lines = lines_of(tiny_mission / "attitude.csv")
    write_lines(tiny_mission / "attitude.csv", [lines[0]] + [ln.rsplit(",", 1)[0] for ln in lines[1:]])
    expect_error(tiny_mission, "attitude.csv", 2, "ragged row")


def test_nan_where_forbidden(tiny_mission):
    set_cell(tiny_mission / "imu.csv", 30, "fx", "nan")
    expect_error(tiny_mission, "imu.csv", 30, "fx is NaN")


def test_nan_in_a_valid_dvl_row(tiny_mission):
    set_cell(tiny_mission / "dvl.csv", 4, "vy", "nan")
    expect_error(tiny_mission, "dvl.csv", 4, "vy is NaN outside a valid = 0 row")


def test_nan_time_in_an_invalid_dvl_row(tiny_mission):
    set_cell(tiny_mission / "dvl.csv", 3, "t", "nan")  # line 3 is the valid = 0 ping
    expect_error(tiny_mission, "dvl.csv", 3, "t is NaN")


def test_nan_allowed_in_invalid_water_track_row(tiny_mission):
    set_cell(tiny_mission / "water_track.csv", 3, "valid", "0")
    set_cell(tiny_mission / "water_track.csv", 3, "vx", "nan")
    assert np.isnan(load_mission(tiny_mission).water_track["vx"][1])


def test_infinite_value(tiny_mission):
    set_cell(tiny_mission / "controls.csv", 5, "fin", "inf")
    expect_error(tiny_mission, "controls.csv", 5, "fin is inf", "finite")


@pytest.mark.parametrize("value", ["2", "0.5", "-1", "nan"])
def test_valid_flag_not_zero_or_one(tiny_mission, value):
    set_cell(tiny_mission / "dvl.csv", 4, "valid", value)
    expect_error(tiny_mission, "dvl.csv", 4, "must be 0 or 1")


# --------------------------------------------------------------------------- rows and order

def test_duplicated_timestamp(tiny_mission):
    lines = lines_of(tiny_mission / "imu.csv")
    cells = lines[20].split(",")
    cells[0] = lines[19].split(",")[0]
    lines[20] = ",".join(cells)
    write_lines(tiny_mission / "imu.csv", lines)
    expect_error(tiny_mission, "imu.csv", 21, "duplicated timestamp", "strictly increasing")


def test_time_going_back(tiny_mission):
    lines = lines_of(tiny_mission / "depth.csv")
    lines[2], lines[3] = lines[3], lines[2]
    write_lines(tiny_mission / "depth.csv", lines)
    expect_error(tiny_mission, "depth.csv", 4, "goes back in time", "strictly increasing")


def test_current_truth_long_form_accepted_and_misordered_rejected(tiny_mission):
    path = tiny_mission / "current_truth.csv"
    rows = ["t,depth,cn,ce,cd"] + [f"{t!r},{d!r},0.1,0.0,0.0" for t in (0.0, 10.0) for d in (0.0, 5.0, 10.0)]
    write_lines(path, rows)
    table = load_mission(tiny_mission).current_truth
    assert list(table["t"]) == [0.0] * 3 + [10.0] * 3
    rows[5], rows[6] = rows[6], rows[5]  # depth 10 before 5 within t = 10
    write_lines(path, rows)
    expect_error(tiny_mission, "current_truth.csv", 7, "sorted by t and then by strictly increasing depth")


def test_current_profile_depth_must_increase(tiny_mission):
    path = tiny_mission / "current_truth.csv"
    lines = lines_of(path)
    lines[3], lines[4] = lines[4], lines[3]
    write_lines(path, lines)
    expect_error(tiny_mission, "current_truth.csv", 5, "does not increase")


def test_stream_with_no_rows(tiny_mission):
    write_lines(tiny_mission / "gps.csv", lines_of(tiny_mission / "gps.csv")[:1])
    expect_error(tiny_mission, "gps.csv", None, "has no rows")


def test_empty_file(tiny_mission):
    (tiny_mission / "gps.csv").write_text("")
    expect_error(tiny_mission, "gps.csv", 1, "is empty")


@pytest.mark.parametrize("where", [2, 40, "end"])
def test_empty_line(tiny_mission, where):
    lines = lines_of(tiny_mission / "imu.csv")
    index = len(lines) if where == "end" else where - 1
    lines.insert(index, "")
    write_lines(tiny_mission / "imu.csv", lines)
    expect_error(tiny_mission, "imu.csv", index + 1, "empty line")


@pytest.mark.parametrize("where", [1, 2, 50])
def test_comment_line(tiny_mission, where):
    lines = lines_of(tiny_mission / "imu.csv")
    lines.insert(where - 1, "# logged by the vehicle")
    write_lines(tiny_mission / "imu.csv", lines)
    expect_error(tiny_mission, "imu.csv", where, "comment line")


# --------------------------------------------------------------------------- impossible values

@pytest.mark.parametrize("file, column, value, fragments", [
    ("depth", "depth", "-50", ("depth -50 m is impossible", "wrong units or sign")),
    ("depth", "depth", "12000", ("depth 12000 m is impossible",)),
    ("truth", "down", "-20", ("down -20 m is impossible",)),
    ("imu", "wz", "57.3", ("wz 57.3 rad/s is impossible", "deg/s")),
    ("imu", "fx", "-250", ("fx -250 m/s² is impossible",)),
    ("attitude", "roll", "4", ("roll 4 rad is impossible", "degrees")),
    ("attitude", "pitch", "1.7", ("pitch 1.7 rad is impossible", "degrees")),
    ("attitude", "yaw", "1e5", ("yaw 100000 rad is impossible",)),
    ("controls", "rpm", "-3500", ("rpm -3500 rpm is impossible",)),
    ("controls", "rpm", "6000", ("rpm 6000 rpm is impossible",)),
    ("dvl", "vx", "150", ("vx 150 m/s is impossible", "knots, cm/s")),
    ("water_track", "vy", "-20", ("vy -20 m/s is impossible",)),
    ("truth", "vn", "16", ("vn 16 m/s is impossible",)),
    ("dvl", "altitude", "-1", ("altitude -1 m is impossible",)),
    ("gps", "sigma", "0", ("sigma 0 m is impossible", "positive")),
    ("gps", "sigma", "-2", ("sigma -2 m is impossible",)),
    ("gps", "north", "-41.2e8", ("north -4.12e+09 m is impossible", "latitude/longitude")),
    ("adcp", "ux", "99", ("ux 99 m/s is impossible",)),
    ("adcp", "bin", "1.5", ("bin 1.5 is not a whole bin index",)),
    ("current_truth", "cn", "20", ("cn 20 m/s is impossible",)),
])
def test_impossible_value(tiny_mission, file, column, value, fragments):
    line = 4 if file == "dvl" else 3  # dvl line 3 is the valid = 0 ping, exempt
    set_cell(tiny_mission / f"{file}.csv", line, column, value)
    expect_error(tiny_mission, f"{file}.csv", line, *fragments)


def test_the_limits_are_the_documented_ones():
    limits = validation.PLAUSIBLE_LIMITS
    assert limits[("depth", "depth")].low == -10.0 and limits[("depth", "depth")].high == 11_000.0
    assert limits[("imu", "wx")].high == 20.0 and limits[("imu", "fz")].high == 200.0
    assert limits[("dvl", "vx")].high == 15.0 and limits[("truth", "vd")].low == -15.0
    assert limits[("attitude", "roll")].high == pytest.approx(math.pi)
    assert limits[("attitude", "pitch")].high == pytest.approx(math.pi / 2)
    assert limits[("controls", "rpm")].low == -3000.0 and limits[("controls", "rpm")].high == 5000.0


def test_unwrapped_yaw_is_accepted(tiny_mission):
    set_cell(tiny_mission / "attitude.csv", 3, "yaw", "400.0")  # 64 turns of a spiral descent
    set_cell(tiny_mission / "truth.csv", 3, "yaw", "-400.0")
    assert load_mission(tiny_mission).attitude["yaw"][1] == 400.0


def test_first_offending_line_is_reported(tiny_mission):
    set_cell(tiny_mission / "imu.csv", 50, "fx", "nan")
    set_cell(tiny_mission / "imu.csv", 20, "wz", "99")
    expect_error(tiny_mission, "imu.csv", 20, "wz 99 rad/s")


def _scale_imu_column(root: Path, column: str, factor: float) -> None:
    path = root / "imu.csv"
    table = read_csv_table(path, "imu")
    cols = {n: table[n] * (factor if n == column or column == "f" and n in ("fx", "fy", "fz") else 1.0)
            for n in table.column_names}
    lines = [",".join(cols)] + [",".join(map(repr, row)) for row in np.column_stack(list(cols.values())).tolist()]
    write_lines(path, lines)


def test_imu_in_g_units(tiny_mission):
    _scale_imu_column(tiny_mission, "f", 1 / 9.81)
    expect_error(tiny_mission, "imu.csv", None, "g units")


def test_imu_with_z_up(tiny_mission):
    _scale_imu_column(tiny_mission, "fz", -1.0)
    expect_error(tiny_mission, "imu.csv", None, "z axis seems to point up", "FRD")


# --------------------------------------------------------------------------- not a log

def test_binary_file(tiny_mission):
    (tiny_mission / "depth.csv").write_bytes(b"t,depth\n0.0,1.0\n\x89PNG\x00\x01\x02")
    expect_error(tiny_mission, "depth.csv", 3, "binary file")


def test_not_utf8(tiny_mission):
    (tiny_mission / "depth.csv").write_bytes(b"t,depth\n0.0,1.0\n1.0,\xff\xfe\n")
    expect_error(tiny_mission, "depth.csv", 3, "not UTF-8")


def test_file_larger_than_the_limit(tiny_mission, monkeypatch):
    monkeypatch.setattr(validation, "MAX_FILE_BYTES", 10_000)  # imu.csv is ~50 kB
    expect_error(tiny_mission, "imu.csv", None, "larger than", "not a mission log")


def test_too_many_rows(tiny_mission, monkeypatch):
    monkeypatch.setattr(validation, "MAX_ROWS", 399)  # imu.csv has 400 rows
    expect_error(tiny_mission, "imu.csv", None, "has 400 rows, more than the 399")


def test_bare_carriage_return(tiny_mission):
    text = (tiny_mission / "depth.csv").read_text()
    head, rest = text.split("\n", 2)[:2], text.split("\n", 2)[2]
    (tiny_mission / "depth.csv").write_text(head[0] + "\n" + head[1] + "\r" + rest)
    expect_error(tiny_mission, "depth.csv", 2, "bare carriage return")


def test_crlf_line_endings_are_accepted(tiny_mission):
    before = load_mission(tiny_mission).depth["depth"]
    text = (tiny_mission / "depth.csv").read_text()
    (tiny_mission / "depth.csv").write_bytes(text.replace("\n", "\r\n").encode())
    np.testing.assert_array_equal(load_mission(tiny_mission).depth["depth"], before)


def test_read_csv_table_rejects_nan_unless_allowed(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("t,a\n0.0,1.0\n1.0,nan\n")
    with pytest.raises(MissionFormatError, match=r"x.csv, line 3: a is NaN"):
        read_csv_table(path, "x", ("t", "a"))
    assert np.isnan(read_csv_table(path, "x", ("t", "a"), allow_nan=True)["a"][1])


def test_symlink_loop(tiny_mission):
    (tiny_mission / "imu.csv").unlink()
    os.symlink(tiny_mission / "loop_b.csv", tiny_mission / "loop_a.csv")
    os.symlink(tiny_mission / "loop_a.csv", tiny_mission / "loop_b.csv")
    manifest = json.loads((tiny_mission / "mission.json").read_text())
    manifest["streams"]["imu"] = "loop_a.csv"
    (tiny_mission / "mission.json").write_text(json.dumps(manifest))
    expect_error(tiny_mission, "mission.json", None, "'loop_a.csv' cannot be resolved")


def test_invalid_rows_may_hold_sentinels(tiny_mission):
    set_cell(tiny_mission / "dvl.csv", 3, "altitude", "-32768")  # line 3: the valid = 0 ping
    set_cell(tiny_mission / "dvl.csv", 3, "vx", "-inf")
    dvl = load_mission(tiny_mission).dvl
    assert dvl["altitude"][1] == -32768.0 and dvl["valid"][1] == 0.0
    set_cell(tiny_mission / "dvl.csv", 4, "altitude", "-32768")  # a valid ping: refused
    expect_error(tiny_mission, "dvl.csv", 4, "altitude -32768 m is impossible")
