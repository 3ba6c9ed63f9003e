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
