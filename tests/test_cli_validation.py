"""Every loader defect again, end to end through the command line (FORMAT.md "Command line").

For each corruption of the valid ``tiny_mission`` (the same defects
tests/test_io_validation.py checks on ``load_mission``), ``auvgraph smooth`` must
exit with status 2, print exactly one line on stderr that names the file, the line
(when the defect has one) and the problem, write nothing (no RESULT, no temporary
directory beside it) and leave the mission directory byte for byte as it was.
A few defects also go through ``identify`` and ``evaluate``, which load missions too.

The corruption helpers are imported from tests/test_io_validation.py, not copied.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from test_io_validation import edit_manifest, lines_of, set_cell, write_lines

from auvgraph.cli.main import EXIT_BAD_INPUT, main

# --------------------------------------------------------------------------- corruptions

def _set_stream(root: Path, stream: str, rel: str) -> None:
    manifest = json.loads((root / "mission.json").read_text())
    manifest["streams"][stream] = rel
    (root / "mission.json").write_text(json.dumps(manifest))


def _drop_stream(root: Path, stream: str) -> None:
    manifest = json.loads((root / "mission.json").read_text())
    del manifest["streams"][stream]
    (root / "mission.json").write_text(json.dumps(manifest))


def _edit_lines(root: Path, file: str, edit) -> None:
    lines = lines_of(root / file)
    edit(lines)
    write_lines(root / file, lines)


def _repeat_time_other_values(lines: list[str]) -> None:
    cells = lines[20].split(",")
    cells[0] = lines[19].split(",")[0]      # line 21 takes line 20's t, keeps its own values
    lines[20] = ",".join(cells)


def _swap(i: int, j: int):
    def edit(lines: list[str]) -> None:
        lines[i], lines[j] = lines[j], lines[i]
    return edit


def _scale_imu(root: Path, columns: tuple[str, ...], factor: float) -> None:
    lines = lines_of(root / "imu.csv")
    header = lines[0].split(",")
    cols = [header.index(c) for c in columns]
    out = [lines[0]]
    for line in lines[1:]:
        cells = line.split(",")
        for j in cols:
            cells[j] = repr(float(cells[j]) * factor)
        out.append(",".join(cells))
    write_lines(root / "imu.csv", out)


def _symlink_outside(root: Path) -> None:
    outside = root.parent / "elsewhere.csv"
    outside.write_bytes((root / "imu.csv").read_bytes())
    (root / "imu.csv").unlink()
    os.symlink(outside, root / "imu.csv")


def _symlink_loop(root: Path) -> None:
    (root / "imu.csv").unlink()
    os.symlink(root / "loop_b.csv", root / "loop_a.csv")
    os.symlink(root / "loop_a.csv", root / "loop_b.csv")
    _set_stream(root, "imu", "loop_a.csv")


def _bare_cr(root: Path) -> None:
    text = (root / "depth.csv").read_text()
    head, second, rest = text.split("\n", 2)
    (root / "depth.csv").write_text(head + "\n" + second + "\r" + rest)


#: id -> (corrupt(root), file named, line named or None, fragment of the problem)
DEFECTS = {
    # the manifest
    "format-version": (lambda r: edit_manifest(r, format="auvgraph-mission/2"),
                       "mission.json", None, "unknown format version"),
    "manifest-missing": (lambda r: (r / "mission.json").unlink(), "mission.json", None, "is missing"),
    "manifest-not-json": (lambda r: (r / "mission.json").write_text('{\n  "format": "auvgraph-mission/1",\n  "name": oops\n}\n'),
                          "mission.json", 3, "not valid JSON"),
    "manifest-not-object": (lambda r: (r / "mission.json").write_text("[1, 2]\n"), "mission.json", None, "JSON object"),
    "manifest-no-name": (lambda r: edit_manifest(r, name=None), "mission.json", None, "missing the key"),
    "manifest-no-streams": (lambda r: edit_manifest(r, streams=None), "mission.json", None, "missing the key"),
    "manifest-no-format": (lambda r: edit_manifest(r, format=None), "mission.json", None, '"format"'),
    "unknown-stream": (lambda r: _set_stream(r, "sonar", "imu.csv"), "mission.json", None, "unknown stream name 'sonar'"),
    "no-imu-stream": (lambda r: _drop_stream(r, "imu"), "mission.json", None, "required stream 'imu' is missing"),
    "no-attitude-stream": (lambda r: _drop_stream(r, "attitude"), "mission.json", None, "required stream 'attitude'"),
    "no-depth-stream": (lambda r: _drop_stream(r, "depth"), "mission.json", None, "required stream 'depth'"),
    "stream-file-missing": (lambda r: (r / "gps.csv").unlink(), "gps.csv", None, "is missing"),
    "path-dotdot": (lambda r: _set_stream(r, "imu", "../imu.csv"), "mission.json", None, "leaves the mission directory"),
    "path-absolute": (lambda r: _set_stream(r, "imu", str((r / "imu.csv").resolve())), "mission.json", None, "absolute path"),
    "symlink-outside": (_symlink_outside, "mission.json", None, "points outside the mission directory"),
    "symlink-loop": (_symlink_loop, "mission.json", None, "cannot be resolved"),
    "bad-origin": (lambda r: edit_manifest(r, origin={"lat": 95.0, "lon": 0.0}), "mission.json", None, "lat 95.0 is impossible"),
    "bad-segments": (lambda r: edit_manifest(r, segments=[{"name": "a", "t0": 2.0, "t1": 1.0}]),
                     "mission.json", None, "t0 >= t1"),
    "bad-sensors": (lambda r: edit_manifest(r, sensors=[1, 2]), "mission.json", None, '"sensors" must map'),
    # columns and cells
    "missing-column": (lambda r: write_lines(r / "depth.csv", ["t,x"] + [ln.split(",")[0] + ",1" for ln in lines_of(r / "depth.csv")[1:]]),
                       "depth.csv", 1, "missing the column depth"),
    "duplicated-column": (lambda r: write_lines(r / "depth.csv", [lines_of(r / "depth.csv")[0] + ",depth"]
                                                + [ln + ",1.0" for ln in lines_of(r / "depth.csv")[1:]]),
                          "depth.csv", 1, "'depth' appears twice"),
    "no-header": (lambda r: write_lines(r / "depth.csv", lines_of(r / "depth.csv")[1:]), "depth.csv", 1, "no header row"),
    "non-numeric": (lambda r: set_cell(r / "imu.csv", 17, "wy", "abc"), "imu.csv", 17, "is not a number"),
    "ragged-row": (lambda r: _edit_lines(r, "attitude.csv", lambda ls: ls.__setitem__(9, ls[9] + ",0.5")),
                   "attitude.csv", 10, "ragged row"),
    "nan": (lambda r: set_cell(r / "imu.csv", 30, "fx", "nan"), "imu.csv", 30, "fx is NaN"),
    "nan-in-valid-dvl": (lambda r: set_cell(r / "dvl.csv", 4, "vy", "nan"), "dvl.csv", 4, "vy is NaN outside a valid = 0 row"),
    "inf": (lambda r: set_cell(r / "controls.csv", 5, "fin", "inf"), "controls.csv", 5, "fin is inf"),
    "valid-flag": (lambda r: set_cell(r / "dvl.csv", 4, "valid", "2"), "dvl.csv", 4, "must be 0 or 1"),
    # rows and order
    "repeated-time-other-values": (lambda r: _edit_lines(r, "imu.csv", _repeat_time_other_values),
                                   "imu.csv", 21, "duplicated timestamp"),
    "time-goes-back": (lambda r: _edit_lines(r, "depth.csv", _swap(2, 3)), "depth.csv", 4, "goes back in time"),
    "profile-depth-order": (lambda r: _edit_lines(r, "current_truth.csv", _swap(3, 4)),
                            "current_truth.csv", 5, "does not increase"),
    "no-rows": (lambda r: write_lines(r / "gps.csv", lines_of(r / "gps.csv")[:1]), "gps.csv", None, "has no rows"),
    "empty-file": (lambda r: (r / "gps.csv").write_text(""), "gps.csv", 1, "is empty"),
    "empty-line": (lambda r: _edit_lines(r, "imu.csv", lambda ls: ls.insert(39, "")), "imu.csv", 40, "empty line"),
    "comment-line": (lambda r: _edit_lines(r, "imu.csv", lambda ls: ls.insert(49, "# logged")), "imu.csv", 50, "comment line"),
    # impossible values (unit mistakes)
    "depth-sign": (lambda r: set_cell(r / "depth.csv", 3, "depth", "-50"), "depth.csv", 3, "depth -50 m is impossible"),
    "rate-deg": (lambda r: set_cell(r / "imu.csv", 3, "wz", "57.3"), "imu.csv", 3, "deg/s"),
    "force": (lambda r: set_cell(r / "imu.csv", 3, "fx", "-250"), "imu.csv", 3, "fx -250 m/s² is impossible"),
    "roll-deg": (lambda r: set_cell(r / "attitude.csv", 3, "roll", "4"), "attitude.csv", 3, "roll 4 rad is impossible"),
    "pitch-deg": (lambda r: set_cell(r / "attitude.csv", 3, "pitch", "1.7"), "attitude.csv", 3, "pitch 1.7 rad"),
    "yaw-garbage": (lambda r: set_cell(r / "attitude.csv", 3, "yaw", "1e5"), "attitude.csv", 3, "yaw 100000 rad"),
    "rpm": (lambda r: set_cell(r / "controls.csv", 3, "rpm", "6000"), "controls.csv", 3, "rpm 6000 rpm is impossible"),
    "dvl-knots": (lambda r: set_cell(r / "dvl.csv", 4, "vx", "150"), "dvl.csv", 4, "knots, cm/s"),
    "altitude": (lambda r: set_cell(r / "dvl.csv", 4, "altitude", "-32768"), "dvl.csv", 4, "altitude -32768 m"),
    "gps-sigma": (lambda r: set_cell(r / "gps.csv", 3, "sigma", "0"), "gps.csv", 3, "sigma 0 m is impossible"),
    "gps-latlon": (lambda r: set_cell(r / "gps.csv", 3, "north", "-41.2e8"), "gps.csv", 3, "latitude/longitude"),
    "adcp-bin": (lambda r: set_cell(r / "adcp.csv", 3, "bin", "1.5"), "adcp.csv", 3, "not a whole bin index"),
    "water-track": (lambda r: set_cell(r / "water_track.csv", 3, "vy", "-20"), "water_track.csv", 3, "vy -20 m/s"),
    "current-truth": (lambda r: set_cell(r / "current_truth.csv", 3, "cn", "20"), "current_truth.csv", 3, "cn 20 m/s"),
    "truth-down": (lambda r: set_cell(r / "truth.csv", 3, "down", "-20"), "truth.csv", 3, "down -20 m"),
    "imu-in-g": (lambda r: _scale_imu(r, ("fx", "fy", "fz"), 1 / 9.81), "imu.csv", None, "g units"),
    "imu-z-up": (lambda r: _scale_imu(r, ("fz",), -1.0), "imu.csv", None, "z axis seems to point up"),
    # not a log at all
    "binary": (lambda r: (r / "depth.csv").write_bytes(b"t,depth\n0.0,1.0\n\x89PNG\x00\x01\x02"), "depth.csv", 3, "binary file"),
    "not-utf8": (lambda r: (r / "depth.csv").write_bytes(b"t,depth\n0.0,1.0\n1.0,\xff\xfe\n"), "depth.csv", 3, "not UTF-8"),
    "bare-cr": (_bare_cr, "depth.csv", 2, "bare carriage return"),
}


# --------------------------------------------------------------------------- checks

def snapshot(root: Path) -> dict[str, bytes | str]:
    """Every entry under ``root``: file bytes, or the target of a symbolic link."""
    out: dict[str, bytes | str] = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = "-> " + os.readlink(p)
        elif p.is_file():
            out[rel] = p.read_bytes()
    return out


def assert_one_line_error(err: str, command: str, file: str, line: int | None, fragment: str) -> None:
    lines = err.splitlines()
    assert len(lines) == 1, err
    message = lines[0]
    assert message.startswith(f"auvgraph {command}: error: "), message
    assert file in message, message
    if line is None:
        assert ", line " not in message, message
    else:
        assert f"{file}, line {line}: " in message, message
    assert fragment in message, message
    assert "Traceback" not in err


def run_cli_expecting_bad_input(argv: list[str], out: Path, capsys) -> str:
    before = sorted(p.name for p in out.parent.iterdir())
    status = main(argv)
    captured = capsys.readouterr()
    assert status == EXIT_BAD_INPUT, captured
    assert not os.path.lexists(out), f"{out} was written"
    assert sorted(p.name for p in out.parent.iterdir()) == before, "something was left beside the output"
    return captured.err


@pytest.mark.parametrize("defect", list(DEFECTS))
def test_smooth_refuses_every_defect_with_one_line(tiny_mission, tmp_path, capsys, defect):
    corrupt, file, line, fragment = DEFECTS[defect]
    corrupt(tiny_mission)
    files_before = snapshot(tiny_mission)
    out_dir = tmp_path / "results"
    out_dir.mkdir()
    out = out_dir / "res"
    err = run_cli_expecting_bad_input(["--quiet", "smooth", str(tiny_mission), "--out", str(out)], out, capsys)
    assert_one_line_error(err, "smooth", file, line, fragment)
    assert snapshot(tiny_mission) == files_before, "the mission directory was changed"


@pytest.mark.parametrize("defect", ["nan", "repeated-time-other-values", "rate-deg", "format-version", "binary"])
def test_identify_refuses_defects_with_one_line(tiny_mission, tmp_path, capsys, defect):
    corrupt, file, line, fragment = DEFECTS[defect]
    corrupt(tiny_mission)
    out_dir = tmp_path / "models"
    out_dir.mkdir()
    out = out_dir / "model.json"
    err = run_cli_expecting_bad_input(["--quiet", "identify", str(tiny_mission), "--out", str(out)], out, capsys)
    assert_one_line_error(err, "identify", file, line, fragment)


def test_identify_refuses_a_poor_fit_with_one_line(tmp_path, capsys):
    """A run whose RPM log does not drive its speed (reversed): the identified model
    fails its validation, so identify exits 2 with one line and writes nothing;
    --accept-poor-fit writes it with the failed figures."""
    from auvgraph.io.mission import write_mission
    from auvgraph.model.modelfile import gavia_baseline, load_model
    from auvgraph.model.synthetic import synthetic_id_mission

    mission = synthetic_id_mission(gavia_baseline(), duration=120.0, seed=2)
    mission.controls.columns["rpm"] = mission.controls["rpm"][::-1].copy()
    path = write_mission(mission, tmp_path / "m")
    out_dir = tmp_path / "models"
    out_dir.mkdir()
    out = out_dir / "model.json"
    argv = ["--quiet", "identify", str(path), "--out", str(out), "--method", "ls"]
    err = run_cli_expecting_bad_input(argv, out, capsys).strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("auvgraph identify: error: model refused:")
    assert "surge RMS" in err[0] and "--accept-poor-fit" in err[0]
    assert main(argv + ["--accept-poor-fit"]) == 0
    assert "written anyway" in capsys.readouterr().err
    v = load_model(out).validation
    assert v["accepted_poor_fit"] and not v["passed"] and v["reasons"]
    assert v["in_sample_rms"][0] > v["thresholds"]["surge_rms_limit"]
    assert v["thresholds"]["surge_rms_limit"] == pytest.approx(0.05 * v["speed_scale"])


@pytest.mark.parametrize("defect", ["nan", "time-goes-back", "depth-sign"])
def test_evaluate_refuses_defects_with_one_line(tiny_mission, tmp_path, capsys, defect):
    corrupt, file, line, fragment = DEFECTS[defect]
    corrupt(tiny_mission)
    out_dir = tmp_path / "eval"
    out_dir.mkdir()
    out = out_dir / "rows.json"
    err = run_cli_expecting_bad_input(["--quiet", "evaluate", str(tiny_mission), str(tmp_path / "some-result"),
                                       "--json", str(out)], out, capsys)
    assert_one_line_error(err, "evaluate", file, line, fragment)


def test_every_documented_defect_has_a_case():
    """The table above covers each group of rules in tests/test_io_validation.py."""
    import test_io_validation as io_tests

    groups = {"unknown_format_version": "format-version", "mission_json_missing": "manifest-missing",
              "mission_json_not_json": "manifest-not-json", "unknown_stream_name": "unknown-stream",
              "required_stream_missing": "no-depth-stream", "stream_path_leaving": "path-dotdot",
              "absolute_stream_path": "path-absolute", "symlink_pointing_outside": "symlink-outside",
              "bad_origin": "bad-origin", "bad_segments": "bad-segments", "sensors_must": "bad-sensors",
              "missing_required_column": "missing-column", "duplicated_column": "duplicated-column",
              "no_header_row": "no-header", "non_numeric_cell": "non-numeric", "ragged_row": "ragged-row",
              "nan_where_forbidden": "nan", "infinite_value": "inf", "valid_flag": "valid-flag",
              "duplicated_timestamp": "repeated-time-other-values", "time_going_back": "time-goes-back",
              "stream_with_no_rows": "no-rows", "empty_file": "empty-file", "empty_line": "empty-line",
              "comment_line": "comment-line", "impossible_value": "depth-sign", "imu_in_g": "imu-in-g",
              "imu_with_z_up": "imu-z-up", "binary_file": "binary", "not_utf8": "not-utf8",
              "bare_carriage_return": "bare-cr", "symlink_loop": "symlink-loop",
              "current_profile_depth": "profile-depth-order"}
    refused = [name for name in dir(io_tests) if name.startswith("test_")]
    for rule, case in groups.items():
        assert any(rule in name for name in refused), f"tests/test_io_validation.py has no test for {rule}"
        assert case in DEFECTS


def test_an_exact_duplicate_row_is_dropped_not_refused(tiny_mission, tmp_path, capsys):
    """A row that repeats the previous one exactly is a logger artifact: the run goes on
    (docs/conventions.md, "Time"); its line is reported by the loader."""
    from auvgraph.io.mission import load_mission

    _edit_lines(tiny_mission, "imu.csv", lambda ls: ls.insert(21, ls[20]))  # line 22 repeats line 21
    mission = load_mission(tiny_mission)
    assert len(mission.imu) == 400
    (note,) = mission.load_notes
    assert note["stream"] == "imu" and note["lines"] == [22] and note["rows"] == 1
    assert note["t0"] == note["t1"] == mission.imu.t[19]
