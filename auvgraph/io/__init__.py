"""auvgraph.io: the mission and result format (FORMAT.md, version 1) and its validation.

``load_mission`` / ``write_mission`` read and write mission directories,
``load_result`` / ``write_result`` result directories; ``read_csv_table`` is the
one CSV reader. Conventions (frames, units, columns) are in docs/conventions.md.
"""

from auvgraph.io.mission import load_mission, read_csv_table, write_mission
from auvgraph.io.results import Result, load_result, write_result
from auvgraph.io.tables import (
    CURRENT_COLUMNS,
    MISSION_FORMAT,
    RESULT_FORMAT,
    STREAM_COLUMNS,
    STREAM_NAMES,
    TRAJECTORY_COLUMNS,
    Manifest,
    Mission,
    Origin,
    Table,
)

__all__ = [
    "CURRENT_COLUMNS", "MISSION_FORMAT", "RESULT_FORMAT", "STREAM_COLUMNS", "STREAM_NAMES",
    "TRAJECTORY_COLUMNS", "Manifest", "Mission", "Origin", "Result", "Table",
    "load_mission", "load_result", "read_csv_table", "write_mission", "write_result",
]
