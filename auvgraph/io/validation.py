"""Checks that a mission follows FORMAT.md, version 1, and is physically possible.

Every check raises :class:`~auvgraph.errors.MissionFormatError` with the file, the
line (1-based, the header is line 1, so data row ``i`` is line ``i + 2``) and the
problem in one sentence. The checks here work on arrays that are already parsed;
reading the text is :mod:`auvgraph.io.mission`'s job.

What is checked (see docs/conventions.md, "Validation"):

- the manifest: format version, required keys, stream names, file paths that stay
  inside the mission directory, the optional additions (``sensors``, ``segments``,
  ``simulation``);
- per stream: time strictly increasing, except rows that repeat the previous row
  exactly (a logger artifact: the loader drops and reports them) (``current_truth`` in long form: sorted by
  ``t`` and then ``depth``; without ``t``: ``depth`` strictly increasing), at least
  one row, ``valid`` is 0 or 1, no NaN and no infinite value, every value within
  :data:`PLAUSIBLE_LIMITS`, and two sign/unit conventions of the IMU. The rows of
  ``dvl``, ``water_track`` and ``adcp`` marked ``valid = 0`` are exempt from the
  value checks except in ``t`` and ``valid`` (NaN there means "no measurement").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from auvgraph.errors import MissionFormatError
from auvgraph.io.tables import MISSION_FORMAT, REQUIRED_STREAMS, STREAM_COLUMNS, STREAM_NAMES, Table

#: A CSV file larger than this is not a log of one mission (one hour of 100 Hz IMU
#: is about 45 MB of text; 2 GiB is days of 100 Hz data).
MAX_FILE_BYTES = 2 * 1024**3
#: Rows per stream: 50 million rows is almost six days at 100 Hz.
MAX_ROWS = 50_000_000

#: Streams whose rows carry a ``valid`` flag; in rows with ``valid = 0`` every
#: column except ``t`` and ``valid`` may be NaN (the sensor gave no measurement).
STREAMS_WITH_VALIDITY = ("dvl", "water_track", "adcp")

#: Top-level keys of ``mission.json`` (FORMAT.md order), the required ones, and the
#: optional additions documented in docs/conventions.md.
MANIFEST_KEYS = ("format", "name", "description", "origin", "streams")
MANIFEST_REQUIRED_KEYS = ("format", "name", "streams")
MANIFEST_ADDITIONS = ("sensors", "segments", "simulation")


@dataclass(frozen=True)
class Limit:
    """The physically possible range ``low <= value <= high`` of one column.

    ``unit`` is the FORMAT.md unit; ``mistake`` names the likely cause when a value
    falls outside (a unit or sign mistake), for the error message.
    """

    low: float
    high: float
    unit: str
    mistake: str


_DEPTH = Limit(-10.0, 11_000.0, "m", "is it in the wrong units or sign? depth is metres, positive down")
_SPEED = Limit(-15.0, 15.0, "m/s", "is it in knots, cm/s or mm/s?")
_FORCE = Limit(-200.0, 200.0, "m/s²", "is it in the wrong units? specific force is m/s²")
_RATE = Limit(-20.0, 20.0, "rad/s", "is it in deg/s?")
_ROLL = Limit(-math.pi - 1e-9, math.pi + 1e-9, "rad", "is it in degrees?")
# Z-Y-X Euler pitch lies in [-π/2, π/2] by construction.
_PITCH = Limit(-math.pi / 2 - 1e-9, math.pi / 2 + 1e-9, "rad", "is it in degrees, or not Z-Y-X Euler?")
# Yaw may be wrapped or unwrapped (a spiral descent turns many times); only values
# beyond a thousand turns are rejected.
_YAW = Limit(-2000.0 * math.pi, 2000.0 * math.pi, "rad", "is it in degrees or garbage?")
_HORIZONTAL = Limit(-2.0e7, 2.0e7, "m", "is it latitude/longitude or another frame? north/east are metres from the origin")

#: Physically possible values, per ``(stream, column)``. A value outside means a unit
#: mistake or a corrupt file. Columns not listed (``t``, extra command columns) need
#: only be finite.
#:
#: ======================== ==================== =================================
#: column                   accepted range       why
#: ======================== ==================== =================================
#: depth, down              -10 … 11 000 m        deepest ocean; waves/offset at surface
#: fx, fy, fz               ±200 m/s²             ~20 g, beyond any AUV manoeuvre
#: wx, wy, wz               ±20 rad/s             ~1150 °/s
#: velocities, currents     ±15 m/s               ~29 kn, beyond any AUV or current
#: roll                     ±π rad
#: pitch                    ±π/2 rad              Z-Y-X Euler range
#: yaw                      ±2000π rad            wrapped or unwrapped (≤ 1000 turns)
#: north, east              ±2·10⁷ m              half the Earth's circumference
#: rpm                      -3000 … 5000
#: gps sigma                (0, 10⁵] m            a 1-σ must be positive
#: dvl altitude             0 … 10 000 m
#: adcp range               ±1000 m               bins are metres from the vehicle
#: adcp bin                 0 … 10⁶, integer
#: ======================== ==================== =================================
PLAUSIBLE_LIMITS: dict[tuple[str, str], Limit] = {
    ("imu", "fx"): _FORCE, ("imu", "fy"): _FORCE, ("imu", "fz"): _FORCE,
    ("imu", "wx"): _RATE, ("imu", "wy"): _RATE, ("imu", "wz"): _RATE,
    ("attitude", "roll"): _ROLL, ("attitude", "pitch"): _PITCH, ("attitude", "yaw"): _YAW,
    ("controls", "rpm"): Limit(-3000.0, 5000.0, "rpm", "is it in other units? propeller speed is revolutions per minute"),
    ("depth", "depth"): _DEPTH,
    ("gps", "north"): _HORIZONTAL, ("gps", "east"): _HORIZONTAL,
    ("gps", "sigma"): Limit(math.ulp(0.0), 1e5, "m", "a 1-σ standard deviation must be positive"),
    ("dvl", "vx"): _SPEED, ("dvl", "vy"): _SPEED, ("dvl", "vz"): _SPEED,
    ("dvl", "altitude"): Limit(0.0, 10_000.0, "m", "altitude above the seabed is positive metres"),
    ("water_track", "vx"): _SPEED, ("water_track", "vy"): _SPEED, ("water_track", "vz"): _SPEED,
    ("adcp", "bin"): Limit(0.0, 1e6, "", "bin is a non-negative bin index"),
    ("adcp", "range"): Limit(-1000.0, 1000.0, "m", "range is metres from the vehicle along body z"),
    ("adcp", "ux"): _SPEED, ("adcp", "uy"): _SPEED, ("adcp", "uz"): _SPEED,
    ("truth", "north"): _HORIZONTAL, ("truth", "east"): _HORIZONTAL, ("truth", "down"): _DEPTH,
    ("truth", "vn"): _SPEED, ("truth", "ve"): _SPEED, ("truth", "vd"): _SPEED,
    ("truth", "roll"): _ROLL, ("truth", "pitch"): _PITCH, ("truth", "yaw"): _YAW,
    ("current_truth", "depth"): _DEPTH,
    ("current_truth", "cn"): _SPEED, ("current_truth", "ce"): _SPEED, ("current_truth", "cd"): _SPEED,
}

STANDARD_GRAVITY = 9.80665


def row_line(row: int) -> int:
    """File line of data row ``row`` (0-based): the header is line 1."""
    return int(row) + 2


def _first(mask: np.ndarray) -> int | None:
    """Index of the first true element of ``mask``, or None."""
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _fmt(value: float) -> str:
    return f"{value:.6g}"


# --------------------------------------------------------------------------- manifest

def check_manifest(obj: object, file: str | Path) -> None:
    """Check the parsed ``mission.json`` against FORMAT.md; raise on the first problem."""
    if not isinstance(obj, dict):
        raise MissionFormatError(file, "must hold a JSON object, not " + type(obj).__name__)
    if "format" not in obj:
        raise MissionFormatError(file, f"has no \"format\" key (expected {MISSION_FORMAT!r})")
    if obj["format"] != MISSION_FORMAT:
        raise MissionFormatError(file, f"unknown format version {obj['format']!r}; this auvgraph reads {MISSION_FORMAT!r}")
    missing = [k for k in MANIFEST_REQUIRED_KEYS if k not in obj]
    if missing:
        raise MissionFormatError(file, "is missing the key" + ("s " if len(missing) > 1 else " ") + ", ".join(f'"{k}"' for k in missing))
    if not isinstance(obj["name"], str) or not obj["name"]:
        raise MissionFormatError(file, '"name" must be a non-empty string')
    if "description" in obj and not isinstance(obj["description"], str):
        raise MissionFormatError(file, '"description" must be a string')
    _check_origin(obj.get("origin"), file)
    streams = obj["streams"]
    if not isinstance(streams, dict):
        raise MissionFormatError(file, '"streams" must map stream names to file names')
    unknown = [s for s in streams if s not in STREAM_NAMES]
    if unknown:
        raise MissionFormatError(file, f"unknown stream name {unknown[0]!r} in \"streams\" (known: {', '.join(STREAM_NAMES)})")
    for stream, rel in streams.items():
        if not isinstance(rel, str) or not rel:
            raise MissionFormatError(file, f'"streams": the file of {stream!r} must be a non-empty string')
    absent = [s for s in REQUIRED_STREAMS if s not in streams]
    if absent:
        raise MissionFormatError(file, f"required stream {absent[0]!r} is missing from \"streams\" (required: {', '.join(REQUIRED_STREAMS)})")
    _check_additions(obj, file)


def _check_origin(origin: object, file: str | Path) -> None:
    if origin is None:
        return
    if not isinstance(origin, dict) or set(origin) != {"lat", "lon"}:
        raise MissionFormatError(file, '"origin" must be {"lat": degrees, "lon": degrees}')
    lat, lon = origin["lat"], origin["lon"]
    for key, value in (("lat", lat), ("lon", lon)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise MissionFormatError(file, f'"origin" {key} must be a number of degrees')
    if not -90.0 <= lat <= 90.0:
        raise MissionFormatError(file, f'"origin" lat {lat} is impossible (degrees must lie in -90 … 90)')
    if not -180.0 <= lon <= 360.0:
        raise MissionFormatError(file, f'"origin" lon {lon} is impossible (degrees must lie in -180 … 360)')


def _check_additions(obj: dict, file: str | Path) -> None:
    """The optional documented additions: ``sensors``, ``segments``, ``simulation``."""
    if "sensors" in obj and not isinstance(obj["sensors"], dict):
        raise MissionFormatError(file, '"sensors" must map stream names to their noise parameters')
    if "simulation" in obj and not isinstance(obj["simulation"], dict):
        raise MissionFormatError(file, '"simulation" must be a JSON object')
    if "segments" in obj:
        segments = obj["segments"]
        if not isinstance(segments, list):
            raise MissionFormatError(file, '"segments" must be a list of {"name", "t0", "t1"}')
        for i, seg in enumerate(segments):
            ok = (isinstance(seg, dict) and isinstance(seg.get("name"), str)
                  and all(isinstance(seg.get(k), (int, float)) and not isinstance(seg.get(k), bool) for k in ("t0", "t1")))
            if not ok:
                raise MissionFormatError(file, f'"segments"[{i}] must be {{"name": str, "t0": seconds, "t1": seconds}}')
            if not seg["t0"] < seg["t1"]:
                raise MissionFormatError(file, f'"segments"[{i}] ({seg["name"]!r}) has t0 >= t1')


def check_stream_path(root: Path, rel: str, stream: str, manifest_file: str | Path) -> Path:
    """The file of ``stream``: ``root / rel``, which must exist and stay inside ``root``.

    Absolute paths, ``..`` components and symbolic links that lead out of the
    mission directory are refused; the loader never reads outside it.
    """
    if "\x00" in rel:
        raise MissionFormatError(manifest_file, f"stream {stream!r}: file name {rel!r} holds a NUL character")
    rel_path = Path(rel)
    if rel_path.is_absolute() or rel.startswith(("/", "\\")) or (len(rel) > 1 and rel[1] == ":"):
        raise MissionFormatError(manifest_file, f"stream {stream!r}: file {rel!r} is an absolute path; it must be relative to the mission directory")
    if ".." in rel_path.parts or ".." in rel.split("\\"):
        raise MissionFormatError(manifest_file, f"stream {stream!r}: file {rel!r} leaves the mission directory (paths may not use '..')")
    path = root / rel_path
    try:
        try:
            resolved = path.resolve(strict=True)
        except FileNotFoundError:  # missing, or a dangling link: still refuse one that leads out
            resolved = path.resolve()
        inside = resolved.is_relative_to(root.resolve())
    except (OSError, RuntimeError, ValueError):  # a symlink loop: RuntimeError up to 3.12, ELOOP from 3.13
        raise MissionFormatError(manifest_file, f"stream {stream!r}: file {rel!r} cannot be resolved (a symbolic link loop?)") from None
    if not inside:
        raise MissionFormatError(manifest_file, f"stream {stream!r}: file {rel!r} points outside the mission directory")
    if not path.exists():
        raise MissionFormatError(path, f"is missing (named for stream {stream!r} in mission.json)")
    if not path.is_file():
        raise MissionFormatError(path, f"is not a regular file (named for stream {stream!r} in mission.json)")
    return path


# --------------------------------------------------------------------------- streams

def check_stream(stream: str, table: Table, file: str | Path, *,
                 allow_exact_duplicates: bool = False) -> None:
    """All row checks of one loaded stream (FORMAT.md conventions and plausibility).

    With ``allow_exact_duplicates`` a row that repeats the previous row in every
    column (:func:`exact_duplicate_rows`) passes the time-order check; the loader
    then drops it (docs/conventions.md, "Time").
    """
    if len(table) == 0:
        raise MissionFormatError(file, f"stream {stream!r} has no rows")
    check_values(stream, table, file)
    check_order(stream, table, file, allow_exact_duplicates=allow_exact_duplicates)
    if stream == "imu":
        check_imu_conventions(table, file)


def check_values(stream: str, table: Table, file: str | Path) -> None:
    """NaN, ±inf, ``valid`` flags and :data:`PLAUSIBLE_LIMITS`, reporting the first bad line.

    In the rows of ``dvl``, ``water_track`` and ``adcp`` marked ``valid = 0`` the
    measurement columns (all but ``t`` and ``valid``) are not checked: the sensor
    gave nothing there, so NaN or a converter's sentinel value is accepted.
    """
    measured = np.ones(len(table), dtype=bool)  # rows whose measurement columns count
    problems: list[tuple[int, str]] = []
    if "valid" in table and stream in STREAMS_WITH_VALIDITY:
        valid = table["valid"]
        row = _first(~((valid == 0.0) | (valid == 1.0)))
        if row is not None:
            problems.append((row, f"valid is {_fmt(valid[row])}; it must be 0 or 1"))
        measured = valid != 0.0
    # Collect the earliest problem of every column, then report the earliest line.
    for name in table.column_names:
        col = table[name]
        rows = None if name in ("t", "valid") else measured
        row = _first(np.isnan(col) if rows is None else np.isnan(col) & rows)
        if row is not None:
            where = " outside a valid = 0 row" if stream in STREAMS_WITH_VALIDITY and rows is not None else ""
            problems.append((row, f"{name} is NaN{where}; missing values are not allowed here"))
        row = _first(np.isinf(col) if rows is None else np.isinf(col) & rows)
        if row is not None:
            problems.append((row, f"{name} is {_fmt(col[row])}; values must be finite"))
        limit = PLAUSIBLE_LIMITS.get((stream, name))
        if limit is not None:
            with np.errstate(invalid="ignore"):
                bad = ((col < limit.low) | (col > limit.high)) & measured
            row = _first(bad)
            if row is not None:
                unit = f" {limit.unit}" if limit.unit else ""
                problems.append((row, f"{name} {_fmt(col[row])}{unit} is impossible ({limit.mistake})"))
    if stream == "adcp" and "bin" in table:
        b = table["bin"]
        row = _first(np.isfinite(b) & (b != np.round(b)) & measured)
        if row is not None:
            problems.append((row, f"bin {_fmt(b[row])} is not a whole bin index"))
    if problems:
        row, problem = min(problems, key=lambda p: p[0])
        raise MissionFormatError(file, problem, row_line(row))


def exact_duplicate_rows(table: Table) -> np.ndarray:
    """(N,) bool: row i repeats row i − 1 in every column, ``t`` included (NaN equals NaN).

    A logger that writes one sample twice produces such rows; a repeated ``t`` with
    any other value different is not one of them.
    """
    n = len(table)
    dup = np.zeros(n, dtype=bool)
    if n < 2 or "t" not in table:
        return dup
    same = np.ones(n - 1, dtype=bool)
    for col in table.columns.values():
        a, b = col[1:], col[:-1]
        same &= (a == b) | (np.isnan(a) & np.isnan(b))
    dup[1:] = same
    return dup


def check_order(stream: str, table: Table, file: str | Path, *,
                allow_exact_duplicates: bool = False) -> None:
    """Time strictly increasing; ``current_truth`` sorted by (``t``, ``depth``) or by depth.

    With ``allow_exact_duplicates``, a row identical to the previous one in every
    column is exempt (the loader drops it); a repeated ``t`` with different values
    stays an error naming its line.
    """
    if stream == "current_truth":
        depth = table["depth"]
        if "t" in table:
            dt, dd = np.diff(table["t"]), np.diff(depth)
            row = _first((dt < 0) | ((dt == 0) & (dd <= 0)))
            if row is not None:
                raise MissionFormatError(file, "rows must be sorted by t and then by strictly increasing depth (long form)", row_line(row + 1))
        else:
            row = _first(np.diff(depth) <= 0)
            if row is not None:
                raise MissionFormatError(file, f"depth {_fmt(depth[row + 1])} m does not increase; a profile lists depths in strictly increasing order", row_line(row + 1))
        return
    if "t" not in table:
        return
    t = table["t"]
    dt = np.diff(t)
    bad = dt <= 0
    if allow_exact_duplicates:
        bad &= ~exact_duplicate_rows(table)[1:]
    row = _first(bad)
    if row is not None:
        what = "repeats the previous time (duplicated timestamp)" if dt[row] == 0 else f"goes back in time from {_fmt(t[row])} s"
        raise MissionFormatError(file, f"time t {_fmt(t[row + 1])} s {what}; t must be strictly increasing", row_line(row + 1))


def check_imu_conventions(table: Table, file: str | Path) -> None:
    """Catch an IMU in g or with z up: FRD specific force reads fz ≈ -9.81 m/s² at rest.

    Over a whole mission gravity dominates the specific force, so the median
    ``|f|`` near 1 means the file is in g, and a median ``fz`` above +g/2 means
    the z axis points up (FLU or NWU instead of FRD).
    """
    f = table.as_array("fx", "fy", "fz")
    norm = float(np.median(np.linalg.norm(f, axis=1)))
    if 0.5 < norm < 1.5:
        raise MissionFormatError(file, f"the median specific force is {norm:.3g}, about 1: it looks like g units; FORMAT.md wants m/s² (a level vehicle reads fz = -9.81)")
    fz = float(np.median(table["fz"]))
    if fz > STANDARD_GRAVITY / 2:
        raise MissionFormatError(file, f"the median fz is {fz:+.3g} m/s²: the z axis seems to point up; body axes are FRD (a level vehicle reads fz = -9.81)")


def required_columns(stream: str) -> tuple[str, ...]:
    """The columns ``stream`` must have (FORMAT.md)."""
    return STREAM_COLUMNS[stream]
