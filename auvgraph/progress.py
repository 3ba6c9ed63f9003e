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
    """A one-line progress bar on stderr, redrawn at most 10 times a second.

    Without a ``total``, a count of ``unit`` and the elapsed time, and the ``detail`` of
    the last :meth:`update`; :meth:`note` prints a whole line above the bar."""

    def __init__(self, label: str, total: int | None = None, unit: str = "done"):
        self.label = label
        self.total = total
        self.unit = unit
        self.detail = ""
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

    def update(self, done: int, detail: str | None = None) -> None:
        self.done = done
        if detail is not None:
            self.detail = detail
        self._draw()

    def note(self, message: str) -> None:
        """``message`` on its own line of stderr, the bar (when on) redrawn below it."""
        if self._on:
            sys.stderr.write("\r\x1b[K")   # the bar's line cleared first
        sys.stderr.write(message + "\n")
        sys.stderr.flush()
        self._draw(force=True)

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
            text = f"\r{self.label:<14} {self.done} {self.unit}  {elapsed:6.1f}s"
            if self.detail:
                text += f"  {self.detail}\x1b[K"
        sys.stderr.write(text)
        sys.stderr.flush()

    def __exit__(self, *exc) -> None:
        if self._on:
            self._draw(force=True)
            sys.stderr.write("\n")
            sys.stderr.flush()


class Stages:
    """Progress through the named stages of one command, with a live elapsed time.

    A background thread redraws the line every 0.2 s, so a long stage spent inside
    C++ (a GTSAM solve) still shows that work is going on. Silent, and no thread
    started, when progress is disabled (``--quiet`` or stderr not a terminal)::

        with Stages("smooth", ("load", "solve", "write")) as stages:
            stages.start("load"); ...
            stages.start("solve"); ...
    """

    def __init__(self, label: str, names: tuple[str, ...]):
        import threading

        self.label = label
        self.names = tuple(names)
        self.current = ""
        self._on = enabled()
        self._start = time.perf_counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, daemon=True) if self._on else None

    def __enter__(self) -> "Stages":
        if self._thread is not None:
            import contextlib
            import io

            # What the command prints while the bar is live is held back and shown
            # after the bar's last line, so the two never interleave on a terminal.
            self._held = io.StringIO()
            self._redirect = contextlib.redirect_stdout(self._held)
            self._redirect.__enter__()
            self._thread.start()
        return self

    def start(self, name: str) -> None:
        self.current = name
        self._draw()

    def _tick(self) -> None:
        while not self._stop.wait(0.2):
            self._draw()

    def _draw(self) -> None:
        if not self._on:
            return
        i = self.names.index(self.current) + 1 if self.current in self.names else 0
        elapsed = time.perf_counter() - self._start
        sys.stderr.write(f"\r{self.label:<10} [{i}/{len(self.names)} {self.current:<10}] {elapsed:7.1f} s ")
        sys.stderr.flush()

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._draw()
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._redirect.__exit__(*exc)
            sys.stdout.write(self._held.getvalue())
            sys.stdout.flush()
