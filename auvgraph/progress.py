"""Progress reporting for long work, silent when stderr is not a terminal.

Usage::

    with Progress("smoothing", total=n) as bar:
        for k in ...:
            bar.advance()

``Progress.enabled`` is decided once per process: ``set_quiet(True)`` (the
``--quiet`` flag) or a non-terminal stderr turns every bar off.
"""

from __future__ import annotations

import sys
import time

_quiet = False


def set_quiet(quiet: bool) -> None:
    global _quiet
    _quiet = bool(quiet)


def enabled() -> bool:
    return not _quiet and sys.stderr.isatty()


class Progress:
    """A one-line progress bar on stderr, redrawn at most 10 times a second."""

    def __init__(self, label: str, total: int | None = None):
        self.label = label
        self.total = total
        self.done = 0
        self._last = 0.0
        self._start = time.perf_counter()
        self._on = enabled()

    def __enter__(self) -> "Progress":
        self._draw(force=True)
        return self

    def advance(self, n: int = 1) -> None:
        self.done += n
        self._draw()

    def update(self, done: int) -> None:
        self.done = done
        self._draw()

    def _draw(self, force: bool = False) -> None:
        if not self._on:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.1:
            return
        self._last = now
        elapsed = now - self._start
        if self.total:
            frac = min(1.0, self.done / self.total)
            bar = "#" * int(30 * frac)
            text = f"\r{self.label:<14} [{bar:<30}] {100 * frac:5.1f}%  {elapsed:6.1f}s"
        else:
            text = f"\r{self.label:<14} {self.done} done  {elapsed:6.1f}s"
        sys.stderr.write(text)
        sys.stderr.flush()

    def __exit__(self, *exc) -> None:
        if self._on:
            self._draw(force=True)
            sys.stderr.write("\n")
            sys.stderr.flush()
