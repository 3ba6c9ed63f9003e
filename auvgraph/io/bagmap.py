"""The map file of ``auvgraph import bag`` (TOML; docs/import.md).

A map names, for each mission stream, the topic, the message type, optional field
paths and the frames its vectors are stated in. Frames are never guessed: every
stream that carries a vector or an orientation needs ``world`` and/or ``body`` from
its own table or from ``[frames]``. :func:`load_map` reads and checks the file and
returns a :class:`BagMap`; every problem is a :class:`MapError` naming the file and
the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from auvgraph.errors import AuvgraphError
from auvgraph.io.rosframes import BODY_TO_FRD, WORLD_TO_NED

#: Documented defaults of the depth conversion (docs/import.md).
SEAWATER_DENSITY = 1025.0       # kg/m³
ATMOSPHERIC_PRESSURE = 101325.0  # Pa
STANDARD_GRAVITY = 9.80665       # m/s²

#: Map stream names (tables under ``[streams]``) and the mission streams they feed.
#: ``dvl`` may feed both dvl and water_track when its message says which track it is.
MAP_STREAMS = ("imu", "attitude", "depth", "gps", "dvl", "water_track", "controls")
TIME_SOURCES = ("header", "receive")


class MapError(AuvgraphError):
    """A map file is missing, not TOML, or names something impossible."""

    def __init__(self, file: str | Path, problem: str):
        self.file = str(file)
        super().__init__(f"{self.file}: {problem}")


class BagImportError(AuvgraphError):
    """A bag (or vendor file) does not hold what its map says; names the file and topic."""

    def __init__(self, file: str | Path, problem: str, topic: str | None = None):
        self.file = str(file)
        self.topic = topic
        where = self.file if topic is None else f"{self.file}: topic {topic}"
        super().__init__(f"{where}: {problem}")


@dataclass
class StreamMap:
    """One ``[streams.NAME]`` table."""

    name: str
    topic: str
    msgtype: str
    time: str = "header"
    world: str | None = None
    body: str | None = None
    options: dict = field(default_factory=dict)

    def get(self, key: str, default=None):
        return self.options.get(key, default)


@dataclass
class BagMap:
    """A checked map file."""

    source: Path
    name: str
    description: str
    streams: dict[str, StreamMap]
    types: dict[str, str]
    origin: tuple[float, float] | None  # None: the first accepted GPS fix
    time_zero: str                      # "start" or "none"
    sensors: dict
    #: rosbags type store of the standard messages, for bags that store no definitions.
    typestore: str = "ros2_humble"


def _kind(value) -> str:
    return type(value).__name__


def _number(file, key, value, positive=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MapError(file, f"{key} must be a finite number, not {value!r}")
    if positive and value <= 0:
        raise MapError(file, f"{key} must be positive, not {value!r}")
    return float(value)


def load_map(path: str | Path) -> BagMap:
    """Read and check the map file ``path`` (docs/import.md)."""
    file = Path(path)
    try:
        raw = file.read_bytes()
    except FileNotFoundError:
        raise MapError(file, "map file is missing") from None
    except OSError as exc:
        raise MapError(file, f"cannot be read ({exc.strerror})") from None
    try:
        obj = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise MapError(file, "is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise MapError(file, f"is not valid TOML ({exc})") from None
    return parse_map(obj, file)


def parse_map(obj: dict, file: str | Path = "<map>") -> BagMap:
    """Check a parsed map (a dict as TOML gives it) and build the :class:`BagMap`."""
    known = {"mission", "frames", "streams", "types", "sensors"}
    unknown = sorted(set(obj) - known)
    if unknown:
        raise MapError(file, f"unknown table [{unknown[0]}] (known: {', '.join(sorted(known))})")
    mission = _table(obj, "mission", file)
    frames = _table(obj, "frames", file)
    name = mission.get("name", Path(str(file)).stem)
    if not isinstance(name, str) or not name:
        raise MapError(file, "mission.name must be a non-empty string")
    description = mission.get("description", "")
    if not isinstance(description, str):
        raise MapError(file, "mission.description must be a string")
    default_time = mission.get("time", "header")
    if default_time not in TIME_SOURCES:
        raise MapError(file, f"mission.time must be one of {', '.join(TIME_SOURCES)}, not {default_time!r}")
    time_zero = mission.get("time_zero", "start")
    if time_zero not in ("start", "none"):
        raise MapError(file, f"mission.time_zero must be \"start\" or \"none\", not {time_zero!r}")
    origin = mission.get("origin", "first_fix")
    if origin == "first_fix":
        origin_value = None
    elif isinstance(origin, dict) and set(origin) == {"lat", "lon"}:
        lat = _number(file, "mission.origin.lat", origin["lat"])
        lon = _number(file, "mission.origin.lon", origin["lon"])
        if not -90 <= lat <= 90 or not -180 <= lon <= 360:
            raise MapError(file, f"mission.origin ({lat}, {lon}) is not a latitude / longitude in degrees")
        origin_value = (lat, lon)
    else:
        raise MapError(file, 'mission.origin must be "first_fix" or {lat = degrees, lon = degrees}')
    for key in ("world", "body"):
        if key in frames:
            _frame(file, f"frames.{key}", frames[key], key)
    types = _table(obj, "types", file)
    for typename, text in types.items():
        if not isinstance(text, str) or "/" not in typename:
            raise MapError(file, f"types.{typename!r} must be the .msg text of a type named like pkg/msg/Name")
    streams: dict[str, StreamMap] = {}
    for sname, table in _table(obj, "streams", file).items():
        if sname not in MAP_STREAMS:
            raise MapError(file, f"unknown stream [streams.{sname}] (known: {', '.join(MAP_STREAMS)})")
        if not isinstance(table, dict):
            raise MapError(file, f"streams.{sname} must be a table")
        for key in ("topic", "type"):
            if not isinstance(table.get(key), str) or not table[key]:
                raise MapError(file, f"streams.{sname}.{key} is missing (a non-empty string)")
        time = table.get("time", default_time)
        if time not in TIME_SOURCES:
            raise MapError(file, f"streams.{sname}.time must be one of {', '.join(TIME_SOURCES)}, not {time!r}")
        world = table.get("world", frames.get("world"))
        body = table.get("body", frames.get("body"))
        if world is not None:
            _frame(file, f"streams.{sname}.world", world, "world")
        if body is not None:
            _frame(file, f"streams.{sname}.body", body, "body")
        options = {k: v for k, v in table.items() if k not in ("topic", "type", "time", "world", "body")}
        streams[sname] = StreamMap(sname, table["topic"], table["type"], time, world, body, options)
    for required in ("imu", "attitude", "depth"):
        if required not in streams:
            raise MapError(file, f"[streams.{required}] is missing; a mission needs imu, attitude and depth")
    sensors = _table(obj, "sensors", file)
    typestore = mission.get("typestore", "ros2_humble")
    if not isinstance(typestore, str):
        raise MapError(file, "mission.typestore must be a name such as \"ros2_humble\"")
    return BagMap(Path(str(file)), name, description, streams, dict(types), origin_value,
                  time_zero, sensors, typestore)


def _table(obj: dict, key: str, file) -> dict:
    value = obj.get(key, {})
    if not isinstance(value, dict):
        raise MapError(file, f"[{key}] must be a table, not {_kind(value)}")
    return value


def _frame(file, key: str, value, which: str) -> str:
    allowed = WORLD_TO_NED if which == "world" else BODY_TO_FRD
    if value not in allowed:
        raise MapError(file, f"{key} must be one of {', '.join(allowed)}, not {value!r}")
    return value


def require_frame(stream: StreamMap, which: str, file) -> str:
    """The declared ``world`` or ``body`` frame of a stream, or a MapError: frames are never guessed."""
    value = stream.world if which == "world" else stream.body
    if value is None:
        what = "a world-frame orientation or position" if which == "world" else "body-axis vectors"
        choices = '"ENU" or "NED"' if which == "world" else '"FLU" or "FRD"'
        raise MapError(file, f"streams.{stream.name} carries {what}; declare its frame with "
                             f"{which} = {choices} (in [streams.{stream.name}] or [frames])")
    return value
