"""Progress reporting: live on a terminal, silent otherwise or with --quiet."""

from __future__ import annotations

import io
import time

from auvgraph import progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_stages_draw_on_a_terminal_and_tick_during_a_long_stage(monkeypatch):
    err = _Tty()
    monkeypatch.setattr(progress.sys, "stderr", err)
    progress.set_quiet(False)
    with progress.Stages("smooth", ("load", "solve", "write")) as stages:
        stages.start("load")
        stages.start("solve")
        time.sleep(0.5)  # the ticker redraws while the stage runs
    text = err.getvalue()
    assert "[1/3 load" in text and "[2/3 solve" in text
    assert text.count("[2/3 solve") >= 2
    assert text.endswith("\n")


def test_silent_when_not_a_terminal_or_quiet(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr(progress.sys, "stderr", err)
    with progress.Stages("smooth", ("load",)) as stages:
        stages.start("load")
    with progress.Progress("archive", total=3) as bar:
        bar.advance()
    assert err.getvalue() == ""
    tty = _Tty()
    monkeypatch.setattr(progress.sys, "stderr", tty)
    progress.set_quiet(True)
    try:
        with progress.Stages("smooth", ("load",)) as stages:
            stages.start("load")
    finally:
        progress.set_quiet(False)
    assert tty.getvalue() == ""
