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


def test_a_count_with_its_detail_and_a_note_above_the_bar(monkeypatch):
    err = _Tty()
    monkeypatch.setattr(progress.sys, "stderr", err)
    progress.set_quiet(False)
    with progress.Progress("follow", unit="keyframes") as bar:
        bar.update(12, "t = 6.0 s, status ok")
        bar.note("auvgraph follow: t = 6.0 s: live status suspect")
    text = err.getvalue()
    assert "12 keyframes" in text and "t = 6.0 s, status ok" in text
    # the note is a line of its own: the bar's line cleared before it, the bar redrawn after it
    assert "\r\x1b[Kauvgraph follow: t = 6.0 s: live status suspect\n\rfollow" in text
    plain = io.StringIO()   # not a terminal: the note alone, no bar
    monkeypatch.setattr(progress.sys, "stderr", plain)
    with progress.Progress("follow", unit="keyframes") as bar:
        bar.update(3, "t = 1.0 s, status ok")
        bar.note("a note")
    assert plain.getvalue() == "a note\n"
