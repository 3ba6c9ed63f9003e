"""Results of a solution (FORMAT.md "Results of a solution").

A :class:`Result` is what every method returns: the trajectory table, the current
profile table, the summary dictionary, and optionally extra tables (the online
smoother's causal estimate) and a callback that writes the Rerun recording.
:func:`write_result` builds the directory beside the target and renames it into
place only when everything is written, so a failed or interrupted run leaves
nothing at ``out``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from auvgraph.errors import MissionFormatError
from auvgraph.io.mission import atomic_directory, format_csv, jsonable, read_csv_table
from auvgraph.io.tables import CURRENT_COLUMNS, RESULT_FORMAT, TRAJECTORY_COLUMNS, Table

_RESERVED_FILES = ("trajectory.csv", "currents.csv", "summary.json", "recording.rrd")


@dataclass
class Result:
    """One solution of one mission.

    ``trajectory`` has :data:`TRAJECTORY_COLUMNS`, ``currents`` has
    :data:`CURRENT_COLUMNS` (sigmas NaN where a method produces none).
    ``extra_tables`` maps a file name (``"causal.csv"``) to an additional table.
    ``diagnostics`` holds in-memory arrays for the viewer (residuals, outlier
    flags, covariances); it is not written to disk by :func:`write_result`.
    """

    trajectory: Table
    currents: Table
    summary: dict
    extra_tables: dict[str, Table] = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)

    @property
    def method(self) -> str:
        return str(self.summary.get("method", ""))


def format_table_csv(table: Table, columns: tuple[str, ...] = ()) -> str:
    """CSV text of a table with the exact float repr (round-trips bit for bit).

    ``columns`` come first, in order, then the table's other columns.
    """
    return format_csv(table, columns)


def _check_columns(table: Table, required: tuple[str, ...], what: str) -> None:
    missing = [c for c in required if c not in table]
    if missing:
        raise ValueError(f"{what} is missing columns {missing}")


def write_result(
    result: Result,
    out: str | Path,
    *,
    recording: Callable[[Path], None] | None = None,
    overwrite: bool = False,
    copies: dict[str, Path] | None = None,
) -> Path:
    """Write ``result`` to the directory ``out`` atomically.

    The files are written into a temporary directory beside ``out`` and renamed
    into place at the end; on any exception (including KeyboardInterrupt) the
    temporary directory is removed and ``out`` is untouched. ``recording``, if
    given, is called with the path of ``recording.rrd`` to write. ``copies`` maps a
    file name to a file copied into the result byte for byte (``follow``'s live.csv
    as it was written during the run, its status column included). An existing
    ``out`` is replaced only with ``overwrite=True``.
    """
    out = Path(out)
    _check_columns(result.trajectory, TRAJECTORY_COLUMNS, "trajectory")
    _check_columns(result.currents, CURRENT_COLUMNS, "currents")
    copies = dict(copies or {})
    for fname in [*result.extra_tables, *copies]:
        if Path(fname).name != fname or fname in _RESERVED_FILES or not fname.endswith(".csv"):
            raise ValueError(f"extra table file name {fname!r} must be a plain new *.csv name")
    summary = {"format": RESULT_FORMAT, **{k: v for k, v in result.summary.items() if k != "format"}}
    with atomic_directory(out, overwrite) as tmp:
        (tmp / "trajectory.csv").write_text(format_csv(result.trajectory, TRAJECTORY_COLUMNS), encoding="utf-8")
        (tmp / "currents.csv").write_text(format_csv(result.currents, CURRENT_COLUMNS), encoding="utf-8")
        for fname, table in result.extra_tables.items():
            (tmp / fname).write_text(format_csv(table), encoding="utf-8")
        for fname, source in copies.items():
            (tmp / fname).write_bytes(Path(source).read_bytes())
        if recording is not None:
            recording(tmp / "recording.rrd")
        (tmp / "summary.json").write_text(json.dumps(jsonable(summary), indent=2, sort_keys=False) + "\n", encoding="utf-8")
    return out


def _ordered(table: Table, columns: tuple[str, ...]) -> Table:
    """The FORMAT columns first, in order, then any additional ones."""
    rest = [c for c in table.column_names if c not in columns]
    return Table(table.name, {c: table[c] for c in (*columns, *rest)}, table.source)


_jsonable = jsonable  # the old private name


def read_summary(path: str | Path) -> dict:
    """The summary.json of the result directory ``path``, checked (format auvgraph-result/1)."""
    summary_file = Path(path) / "summary.json"
    if not summary_file.is_file():
        raise MissionFormatError(summary_file, "result has no summary.json")
    try:
        summary = json.loads(summary_file.read_bytes().decode("utf-8"))
    except UnicodeDecodeError:
        raise MissionFormatError(summary_file, "is not UTF-8 text (a binary file?)") from None
    except json.JSONDecodeError as exc:
        raise MissionFormatError(summary_file, f"is not valid JSON ({exc.msg})", exc.lineno) from None
    if not isinstance(summary, dict) or summary.get("format") != RESULT_FORMAT:
        found = summary.get("format") if isinstance(summary, dict) else None
        raise MissionFormatError(summary_file, f"unknown result format {found!r}, expected {RESULT_FORMAT!r}")
    return summary


def load_result(path: str | Path) -> Result:
    """Load a result directory written by :func:`write_result`."""
    path = Path(path)
    summary = read_summary(path)
    trajectory = read_csv_table(path / "trajectory.csv", "trajectory", TRAJECTORY_COLUMNS, allow_nan=True)
    currents = read_csv_table(path / "currents.csv", "currents", CURRENT_COLUMNS, allow_nan=True)
    extra = {}
    for f in sorted(path.glob("*.csv")):
        if f.name not in ("trajectory.csv", "currents.csv"):
            extra[f.name] = read_csv_table(f, f.stem, (), allow_nan=True)
    return Result(trajectory, currents, summary, extra)
