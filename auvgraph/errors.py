"""The error types auvgraph raises on purpose.

Every error a user can cause with their input derives from :class:`AuvgraphError`;
the command line turns these into exit status 2 and one line on stderr.
"""

from __future__ import annotations

from pathlib import Path


class AuvgraphError(Exception):
    """Base of every error caused by input rather than by a bug."""


class MissionFormatError(AuvgraphError):
    """A mission (or result) directory does not follow FORMAT.md.

    The message names the file, the line (for row problems; 1-based, the header
    is line 1) and the problem in one sentence.
    """

    def __init__(self, file: str | Path, problem: str, line: int | None = None):
        self.file = str(file)
        self.line = line
        self.problem = problem
        where = self.file if line is None else f"{self.file}, line {line}"
        super().__init__(f"{where}: {problem}")


class ModelFileError(AuvgraphError):
    """A model JSON file (format auvgraph-model/1) is missing or malformed."""

    def __init__(self, file: str | Path, problem: str):
        self.file = str(file)
        self.problem = problem
        super().__init__(f"{self.file}: {problem}")


class InsufficientDataError(AuvgraphError):
    """The mission cannot support the requested solution (no anchor, no depth, ...)."""
