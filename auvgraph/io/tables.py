"""Typed, numpy-backed containers for missions and results (FORMAT.md, version 1).

A :class:`Table` is one CSV file: named float64 columns of equal length, in file
order. A :class:`Mission` is the manifest plus one table per stream. Nothing here
reads or writes files; see :mod:`auvgraph.io.mission` and :mod:`auvgraph.io.results`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MISSION_FORMAT = "auvgraph-mission/1"
RESULT_FORMAT = "auvgraph-result/1"

#: Required (in this order) and optional stream names of a mission.
STREAM_NAMES = (
    "imu", "attitude", "controls", "depth", "gps", "dvl",
    "water_track", "adcp", "truth", "current_truth",
)
REQUIRED_STREAMS = ("imu", "attitude", "depth")  # controls: required for model aiding

#: The columns each stream must have, in FORMAT.md order. Extra columns are kept
#: (FORMAT.md allows more command columns in controls.csv).
STREAM_COLUMNS: dict[str, tuple[str, ...]] = {
    "imu": ("t", "fx", "fy", "fz", "wx", "wy", "wz"),
    "attitude": ("t", "roll", "pitch", "yaw"),
    "controls": ("t", "rpm"),
    "depth": ("t", "depth"),
    "gps": ("t", "north", "east", "sigma"),
    "dvl": ("t", "vx", "vy", "vz", "altitude", "valid"),
    "water_track": ("t", "vx", "vy", "vz", "valid"),
    "adcp": ("t", "bin", "range", "ux", "uy", "uz", "valid"),
    "truth": ("t", "north", "east", "down", "vn", "ve", "vd", "roll", "pitch", "yaw"),
    "current_truth": ("depth", "cn", "ce", "cd"),
}

TRAJECTORY_COLUMNS = ("t", "north", "east", "down", "vn", "ve", "vd",
                      "sigma_north", "sigma_east", "sigma_down")
CURRENT_COLUMNS = ("depth", "cn", "ce", "sigma_cn", "sigma_ce")


@dataclass
class Table:
    """Named float64 columns of equal length, in file order.

    ``table["t"]`` returns a column; ``table.t`` is shorthand for the time column.
    """

    name: str
    columns: dict[str, np.ndarray]
    source: Path | None = None

    def __post_init__(self) -> None:
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise ValueError(f"table {self.name}: columns differ in length {sorted(lengths)}")

    def __getitem__(self, column: str) -> np.ndarray:
        return self.columns[column]

    def __repr__(self) -> str:
        # Short: the default dataclass repr would print every array in full.
        return f"Table({self.name!r}, {len(self)} rows: {', '.join(self.columns)})"

    def __contains__(self, column: str) -> bool:
        return column in self.columns

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    @property
    def t(self) -> np.ndarray:
        return self.columns["t"]

    @property
    def column_names(self) -> tuple[str, ...]:
        return tuple(self.columns)

    def as_array(self, *names: str) -> np.ndarray:
        """Stack the named columns into an (N, len(names)) array."""
        return np.column_stack([self.columns[n] for n in names])

    def select(self, mask: np.ndarray) -> "Table":
        """A new table with the rows where ``mask`` is true."""
        return Table(self.name, {k: v[mask] for k, v in self.columns.items()}, self.source)

    @classmethod
    def from_arrays(cls, name: str, **columns: np.ndarray) -> "Table":
        return cls(name, {k: np.asarray(v, dtype=float) for k, v in columns.items()})


@dataclass(frozen=True)
class Origin:
    """WGS-84 latitude and longitude (degrees) of north = east = 0."""

    lat: float
    lon: float


@dataclass
class Manifest:
    """The contents of ``mission.json``."""

    name: str
    streams: dict[str, str]
    description: str = ""
    origin: Origin | None = None
    format: str = MISSION_FORMAT
    extra: dict = field(default_factory=dict)  # optional documented additions (e.g. "sensors")


@dataclass
class Mission:
    """A loaded mission: the manifest and one :class:`Table` per stream present."""

    manifest: Manifest
    streams: dict[str, Table]
    root: Path | None = None
    #: What the loader repaired, as ``{"stream", "t0", "t1", "reason", ...}`` records
    #: (e.g. exactly duplicated rows dropped); the smoothers copy them into the
    #: result's ``rejected`` list. Empty for a mission built in memory.
    load_notes: list[dict] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.manifest.name

    def has(self, stream: str) -> bool:
        return stream in self.streams

    def __getattr__(self, stream: str) -> Table:
        # mission.imu, mission.dvl, ...; only for stream names, so typos still fail.
        if stream in STREAM_NAMES:
            try:
                return self.__dict__["streams"][stream]
            except KeyError:
                raise AttributeError(f"mission has no {stream} stream") from None
        raise AttributeError(stream)
