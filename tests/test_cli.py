"""The command line: every sub-command documents itself; errors map to exit status 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

from auvgraph.cli.main import SUBCOMMANDS, build_parser, main


@pytest.mark.parametrize("command", [*SUBCOMMANDS, "smooth-archive"])
def test_every_subcommand_has_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert f"auvgraph {command}" in text
    assert len(text.splitlines()) > 4


def test_smooth_offers_the_format_methods():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    smooth = sub.choices["smooth"]
    method = next(a for a in smooth._actions if a.dest == "method")
    assert set(method.choices) >= {"graph", "thesis", "model-aided", "water-track", "unaided", "dvl"}
    assert method.default == "graph"


def test_missing_mission_is_bad_input(tmp_path, capsys):
    out = tmp_path / "res"
    status = main(["smooth", str(tmp_path / "no-such-mission"), "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert len(err.strip().splitlines()) == 1
    assert "no-such-mission" in err
    assert not out.exists()


def test_console_script_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "auvgraph", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0
    assert proc.stdout.startswith("auvgraph ")


def test_smooth_in_windows_writes_one_stitched_result_or_refuses_bad_options(tmp_path, capsys):
    """``auvgraph smooth --window S --overlap S``: windows joined at a surface GPS run, their
    positions there within the verdict's JOIN_SUSPECT_SIGMAS combined sigma (status ok);
    bad window options are bad input (exit 2, one line, nothing written)."""
    import json

    import numpy as np

    from auvgraph.io.mission import write_mission
    from auvgraph.io.results import load_result
    from auvgraph.sim.scenarios import simulate_scenario
    from auvgraph.windows import JOIN_SUSPECT_SIGMAS

    day = simulate_scenario("survey-8h", duration=800.0, dive_duration=400.0, seabed_depth=40.0, lane_s=80.0,
                            cross_s=20.0, surface_s=60.0)
    mission = write_mission(day, tmp_path / "day")
    for bad in (["--overlap", "100"], ["--window", "300", "--overlap", "200"], ["--window", "500", "--online"]):
        out = tmp_path / "bad"
        assert main(["smooth", str(mission), "--out", str(out), *bad]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
        assert not out.exists()
    out = tmp_path / "windowed"
    assert main(["smooth", str(mission), "--out", str(out), "--window", "500", "--overlap", "150"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "graph-windowed" and summary["status"] == "ok"
    assert len(summary["windows"]) == 2 and len(summary["joins"]) == 1
    join = summary["joins"][0]
    diff = np.abs(np.subtract(join["position_before_ned_m"], join["position_after_ned_m"]))
    combined = np.hypot(join["sigma_before_ned_m"], join["sigma_after_ned_m"])
    assert np.all(diff <= JOIN_SUSPECT_SIGMAS * combined)
    assert np.all(diff[:2] < 1.0)   # metres: the join is under GPS (σ 0.3 m here), not a drifted dead reckoning
    t = load_result(out).trajectory.columns["t"]
    assert np.all(np.diff(t) > 0)
    assert t[0] == day.imu.columns["t"][0] and abs(t[-1] - day.imu.columns["t"][-1]) < 1.0
