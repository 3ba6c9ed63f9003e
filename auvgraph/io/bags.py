"""ROS bags (ROS 2 MCAP or sqlite3, ROS 1) to missions, and missions to bags (docs/import.md).

:func:`read_bag` reads the topics a map file (:mod:`auvgraph.io.bagmap`) names and
builds a :class:`~auvgraph.io.tables.Mission`; :func:`import_bag` writes it as a
mission directory, atomically, and only after :func:`~auvgraph.io.load_mission`
accepts it. :func:`write_mission_bag` writes a mission to a bag in ENU / FLU with
standard messages (the round-trip tests and the docs' examples use it).

``rosbags`` is imported inside the functions, so ``import auvgraph`` and the
solvers do not load it. Decoding a message is one Python call per message (the
library's deserialiser); the conversions after it are vectorised over the stream.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from auvgraph.errors import MissionFormatError
from auvgraph.io.bagmap import (
    ATMOSPHERIC_PRESSURE,
    SEAWATER_DENSITY,
    STANDARD_GRAVITY,
    BagImportError,
    BagMap,
    MapError,
    StreamMap,
    require_frame,
)
from auvgraph.io.rosframes import BODY_TO_FRD, attitude_from_ros, ros_quaternion
from auvgraph.io.tables import STREAM_COLUMNS, Manifest, Mission, Origin, Table

#: Definitions of the DVL messages that the ROS distributions' type stores lack, in
#: the field order of the published packages (used when a bag stores no definitions;
#: a map's ``[types]`` table overrides them).
KNOWN_MSG_DEFINITIONS = {
    "marine_acoustic_msgs/msg/Dvl": """\
uint8 DVL_MODE_BOTTOM=1
uint8 DVL_MODE_WATER=2
uint8 DVL_TYPE_PISTON=0
uint8 DVL_TYPE_PHASED_ARRAY=1
std_msgs/Header header
uint8 velocity_mode
uint8 dvl_type
geometry_msgs/Vector3 velocity
float64[9] velocity_covar
float64 altitude
float64 course_gnd
float64 speed_gnd
uint8 num_good_beams
float32 sound_speed
bool beam_ranges_valid
bool beam_velocities_valid
geometry_msgs/Vector3[4] beam_unit_vec
float64[4] range
float32[4] range_covar
float32[4] beam_quality
float32[4] beam_velocity
float32[4] beam_velocity_covar
""",
    "dvl_msgs/msg/DVLBeam": """\
int64 id
float64 velocity
float64 distance
float64 rssi
float64 nsd
bool valid
""",
    "dvl_msgs/msg/DVL": """\
std_msgs/Header header
float64 time
geometry_msgs/Vector3 velocity
float64 fom
float64[9] covariance
float64 altitude
dvl_msgs/DVLBeam[] beams
bool velocity_valid
uint8 status
string form
""",
}

#: The propeller-speed message :func:`write_mission_bag` writes (a custom type, as on
#: most vehicles; docs/import.md shows its map).
RPM_MSG_TYPE = "auvgraph_msgs/msg/PropellerRpm"
RPM_MSG_DEFINITION = "std_msgs/Header header\nfloat64 rpm\n"
#: A vehicle-specific DVL message (what ``write_mission_bag(..., dvl_message="custom")``
#: writes on ``/dvl/bottom`` and ``/dvl/water``; docs/import.md shows its map).
CUSTOM_DVL_MSG_TYPE = "auvgraph_msgs/msg/DopplerVelocity"
CUSTOM_DVL_MSG_DEFINITION = "std_msgs/Header header\ngeometry_msgs/Vector3 velocity\nfloat64 altitude\nbool valid\n"

#: Where each known message type keeps its quaternion (attitude streams).
ORIENTATION_FIELDS = {
    "sensor_msgs/msg/Imu": "orientation",
    "geometry_msgs/msg/QuaternionStamped": "quaternion",
    "geometry_msgs/msg/PoseStamped": "pose.orientation",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose.pose.orientation",
    "nav_msgs/msg/Odometry": "pose.pose.orientation",
}
DVL_MODE_BOTTOM, DVL_MODE_WATER = 1, 2


@dataclass
class ImportReport:
    """What an import read, dropped and decided (also stored in mission.json ``import``)."""

    counts: dict = field(default_factory=dict)
    rejected: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"counts": self.counts, "rejected": self.rejected, "notes": self.notes}


# --------------------------------------------------------------------------- field paths

def _compile_path(path: str) -> list:
    steps: list = []
    for part in path.split("."):
        name, _, rest = part.partition("[")
        if not name:
            raise ValueError(path)
        steps.append(name)
        while rest:
            index, _, rest = rest.partition("]")
            steps.append(int(index))
            rest = rest.removeprefix("[")
    return steps


def _getter(path: str, stream: StreamMap, bag: Path):
    try:
        steps = _compile_path(path)
    except ValueError:
        raise BagImportError(bag, f"field path {path!r} of [streams.{stream.name}] is malformed", stream.topic) from None

    def get(msg):
        value = msg
        for step in steps:
            value = value[step] if isinstance(step, int) else getattr(value, step)
        return value

    def checked(msg):
        try:
            return get(msg)
        except (AttributeError, IndexError, TypeError):
            raise BagImportError(bag, f"field path {path!r} does not exist in {stream.msgtype} "
                                      f"([streams.{stream.name}])", stream.topic) from None
    return checked


def _vectors(msgs, path, stream, bag) -> np.ndarray:
    get = _getter(path, stream, bag)
    first = get(msgs[0])
    if not all(hasattr(first, a) for a in ("x", "y", "z")):
        raise BagImportError(bag, f"field {path!r} of {stream.msgtype} is not a vector (x, y, z)", stream.topic)
    return np.array([(v.x, v.y, v.z) for v in map(get, msgs)], dtype=float).reshape(-1, 3)


def _quaternions(msgs, path, stream, bag) -> np.ndarray:
    get = _getter(path, stream, bag)
    first = get(msgs[0])
    if not all(hasattr(first, a) for a in ("x", "y", "z", "w")):
        raise BagImportError(bag, f"field {path!r} of {stream.msgtype} is not a quaternion (x, y, z, w)", stream.topic)
    return np.array([(q.x, q.y, q.z, q.w) for q in map(get, msgs)], dtype=float).reshape(-1, 4)


def _scalars(msgs, path, stream, bag) -> np.ndarray:
    get = _getter(path, stream, bag)
    try:
        return np.array([float(get(m)) for m in msgs], dtype=float)
    except (TypeError, ValueError):
        raise BagImportError(bag, f"field {path!r} of {stream.msgtype} is not a number", stream.topic) from None


# --------------------------------------------------------------------------- reading

@dataclass
class _Messages:
    """The decoded messages of one topic with their header and receive times (ns)."""

    msgs: list
    receive_ns: np.ndarray


def _typestore(bagmap: BagMap, bag: Path):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    try:
        store = get_typestore(Stores(bagmap.typestore))
    except ValueError:
        choices = ", ".join(s.value for s in Stores if s.value != "empty")
        raise MapError(bagmap.source, f"mission.typestore {bagmap.typestore!r} is not one of {choices}") from None
    for typename, text in {**KNOWN_MSG_DEFINITIONS, **bagmap.types}.items():
        try:
            store.register(get_types_from_msg(text, typename))
        except Exception as exc:  # the parser raises several types; all mean a bad .msg text
            raise MapError(bagmap.source, f"types.{typename!r}: the .msg text does not parse ({exc})") from None
    return store


def _read_topics(bag: Path, bagmap: BagMap) -> tuple[dict[str, _Messages], str]:
    from rosbags.highlevel import AnyReader

    if not bag.exists():
        raise BagImportError(bag, "bag does not exist")
    store = _typestore(bagmap, bag)
    wanted = {s.topic: s for s in bagmap.streams.values()}
    for s in bagmap.streams.values():
        alt = s.get("altitude_topic")
        if alt:
            wanted.setdefault(alt, StreamMap(s.name + ".altitude", alt, s.get("altitude_type", ""), s.time))
    out: dict[str, _Messages] = {}
    try:  # a rosbag2 directory, a bare .mcap file, or a ROS 1 .bag file
        reader = AnyReader([bag], default_typestore=store)
        reader.open()
    except Exception as exc:  # rosbags raises its own error types and OSError variants
        raise BagImportError(bag, f"cannot be read as a ROS bag ({exc})") from None
    try:
        connections = {}
        for c in reader.connections:
            connections.setdefault(c.topic, []).append(c)
        for topic, stream in wanted.items():
            if topic not in connections:
                raise BagImportError(bag, f"is not in the bag ([streams.{stream.name.split('.')[0]}]; "
                                          f"the bag has {', '.join(sorted(connections)) or 'no topics'})", topic)
            types = {c.msgtype for c in connections[topic]}
            if stream.msgtype and stream.msgtype not in types:
                raise BagImportError(bag, f"holds {', '.join(sorted(types))}, but the map says {stream.msgtype}", topic)
        msgs: dict[str, list] = {t: [] for t in wanted}
        stamps: dict[str, list] = {t: [] for t in wanted}
        conns = [c for t in wanted for c in connections[t]]
        for conn, timestamp, raw in reader.messages(connections=conns):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                known = conn.msgtype in store.fielddefs
                why = (f"cannot be decoded as {conn.msgtype} ({type(exc).__name__}: {exc})" if known else
                       f"message type {conn.msgtype} is unknown: the bag stores no definition of it; "
                       f"give its .msg text in the map's [types] table")
                raise BagImportError(bag, why, conn.topic) from None
            msgs[conn.topic].append(msg)
            stamps[conn.topic].append(timestamp)
    finally:
        reader.close()
    for topic in wanted:
        if not msgs[topic]:
            raise BagImportError(bag, "has no messages", topic)
        out[topic] = _Messages(msgs[topic], np.asarray(stamps[topic], dtype=np.int64))
    return out, ("ROS 1" if bag.suffix == ".bag" else "ROS 2")


def _times_ns(data: _Messages, stream: StreamMap, bag: Path) -> np.ndarray:
    """Integer nanoseconds of each message: the header stamp, or the bag's receive time."""
    if stream.time == "receive":
        return data.receive_ns.copy()
    first = data.msgs[0]
    if not hasattr(first, "header"):
        raise BagImportError(bag, f"{stream.msgtype} has no header; set time = \"receive\" in "
                                  f"[streams.{stream.name}] to use the bag's receive time", stream.topic)
    return np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in data.msgs], dtype=np.int64)


def _check_increasing(ns: np.ndarray, stream: StreamMap, bag: Path, what: str = "") -> None:
    step = np.diff(ns)
    if (step <= 0).any():
        k = int(np.flatnonzero(step <= 0)[0]) + 1
        verb = "repeats" if step[k - 1] == 0 else "runs backward"
        raise BagImportError(bag, f"{what}time {verb} at message {k + 1} "
                                  f"({ns[k - 1] / 1e9:.9f} s then {ns[k] / 1e9:.9f} s; "
                                  f"time = {stream.time!r})", stream.topic)


def _body(stream, bag, bagmap) -> np.ndarray:
    return BODY_TO_FRD[require_frame(stream, "body", bagmap.source)]


def _mounting(stream: StreamMap, bagmap: BagMap) -> np.ndarray:
    """R_body←instrument of ``mounting_rpy_deg`` (Z-Y-X degrees; identity when absent)."""
    from auvgraph.frames import rotation_nb

    rpy = stream.get("mounting_rpy_deg", [0.0, 0.0, 0.0])
    if not (isinstance(rpy, list) and len(rpy) == 3 and all(isinstance(a, (int, float)) for a in rpy)):
        raise MapError(bagmap.source, f"streams.{stream.name}.mounting_rpy_deg must be [roll, pitch, yaw] in degrees")
    return rotation_nb(*np.radians(rpy))


@dataclass
class _Stamped:
    ns: np.ndarray
    columns: dict


def _imu(data, stream, bag, bagmap):
    C = _body(stream, bag, bagmap)
    f = _vectors(data.msgs, stream.get("linear_acceleration", "linear_acceleration"), stream, bag) @ C.T
    w = _vectors(data.msgs, stream.get("angular_velocity", "angular_velocity"), stream, bag) @ C.T
    return {"imu": _Stamped(_times_ns(data, stream, bag), dict(fx=f[:, 0], fy=f[:, 1], fz=f[:, 2],
                                                             wx=w[:, 0], wy=w[:, 1], wz=w[:, 2]))}


def _attitude(data, stream, bag, bagmap, report):
    world = require_frame(stream, "world", bagmap.source)
    body = require_frame(stream, "body", bagmap.source)
    path = stream.get("field", ORIENTATION_FIELDS.get(stream.msgtype))
    if path is None:
        raise MapError(bagmap.source, f"streams.attitude: {stream.msgtype} is not a known orientation message; "
                                      "name the quaternion with field = \"...\"")
    q = _quaternions(data.msgs, path, stream, bag)
    ns = _times_ns(data, stream, bag)
    keep = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
    if stream.msgtype == "sensor_msgs/msg/Imu":  # REP-145: covariance[0] = -1 says "no orientation"
        keep &= np.array([m.orientation_covariance[0] != -1 for m in data.msgs])
    if not keep.any():
        raise BagImportError(bag, f"no message carries an orientation ({path})", stream.topic)
    if not keep.all():
        report.rejected.append({"stream": "attitude", "topic": stream.topic, "rows": int((~keep).sum()),
                                "reason": "no orientation (non-unit quaternion or covariance[0] = -1)"})
    euler = attitude_from_ros(q[keep], world, body)
    return {"attitude": _Stamped(ns[keep], dict(roll=euler[:, 0], pitch=euler[:, 1], yaw=euler[:, 2]))}


def _depth(data, stream, bag, bagmap):
    ns = _times_ns(data, stream, bag)
    if stream.msgtype == "sensor_msgs/msg/FluidPressure" or stream.get("pressure"):
        p = _scalars(data.msgs, stream.get("field", "fluid_pressure"), stream, bag) * float(stream.get("pressure_scale", 1.0))
        rho = float(stream.get("water_density", SEAWATER_DENSITY))
        g = float(stream.get("gravity", STANDARD_GRAVITY))
        p_atm = 0.0 if stream.get("gauge", False) else float(stream.get("atmospheric_pressure", ATMOSPHERIC_PRESSURE))
        depth = (p - p_atm) / (rho * g)
    else:
        path = stream.get("field")
        if path is None:
            raise MapError(bagmap.source, f"streams.depth: name the depth field of {stream.msgtype} with field = \"...\" "
                                          "(metres, positive down; scale = -1 for a height)")
        depth = _scalars(data.msgs, path, stream, bag) * float(stream.get("scale", 1.0))
    return {"depth": _Stamped(ns, dict(depth=depth))}


def _gps(data, stream, bag, bagmap, report, origin_box):
    from auvgraph.viz.geojson import geodetic_to_ned

    if stream.msgtype != "sensor_msgs/msg/NavSatFix":
        raise MapError(bagmap.source, f"streams.gps must be sensor_msgs/msg/NavSatFix, not {stream.msgtype}")
    ns = _times_ns(data, stream, bag)
    m = data.msgs
    lat = np.array([x.latitude for x in m], dtype=float)
    lon = np.array([x.longitude for x in m], dtype=float)
    alt = np.array([x.altitude for x in m], dtype=float)
    status = np.array([x.status.status for x in m], dtype=int)
    cov = np.array([x.position_covariance[[0, 4]] for x in m], dtype=float).reshape(-1, 2)
    cov_type = np.array([x.position_covariance_type for x in m], dtype=int)
    min_status = int(stream.get("min_status", 0))
    alt = np.where(np.isfinite(alt), alt, 0.0)
    if stream.get("sigma") is not None:
        sigma = np.full(len(m), float(stream.get("sigma")))
    else:
        sigma = np.where(cov_type > 0, np.sqrt(np.abs(cov).mean(axis=1)), np.nan)
    bad_status = status < min_status
    bad_position = ~(np.isfinite(lat) & np.isfinite(lon)) | (np.abs(lat) > 90)
    bad_sigma = ~(np.isfinite(sigma) & (sigma > 0))
    for mask, reason in ((bad_status, f"fix status below {min_status} (STATUS_NO_FIX = -1)"),
                         (bad_position & ~bad_status, "latitude / longitude not finite"),
                         (bad_sigma & ~bad_status & ~bad_position,
                          "no horizontal sigma (covariance type UNKNOWN; set sigma in the map)")):
        if mask.any():
            report.rejected.append({"stream": "gps", "topic": stream.topic, "rows": int(mask.sum()),
                                    "t_ns": ns[mask][:20].tolist(), "reason": reason})
    keep = ~(bad_status | bad_position | bad_sigma)
    if not keep.any():
        raise BagImportError(bag, "no GPS fix passes (status, position, sigma); see the map's min_status and sigma", stream.topic)
    if origin_box[0] is None:
        i = int(np.flatnonzero(keep)[0])
        origin_box[0] = Origin(float(lat[i]), float(lon[i]))
        report.notes.append(f"origin: the first accepted fix ({lat[i]:.8f}, {lon[i]:.8f})")
    ned = geodetic_to_ned(lat[keep], lon[keep], alt[keep], origin_box[0])
    return {"gps": _Stamped(ns[keep], dict(north=ned[:, 0], east=ned[:, 1], sigma=sigma[keep]))}


def _velocity_track(data, stream, bag, bagmap, topics, forced_track=None):
    """Bottom / water track rows of a DVL stream, per the message type (docs/import.md)."""
    C = _mounting(stream, bagmap) @ _body(stream, bag, bagmap)
    ns = _times_ns(data, stream, bag)
    t = stream.msgtype
    m = data.msgs
    if t == "marine_acoustic_msgs/msg/Dvl":
        v = _vectors(m, "velocity", stream, bag)
        altitude = _scalars(m, "altitude", stream, bag)
        good = _scalars(m, "num_good_beams", stream, bag)
        valid = good >= float(stream.get("min_good_beams", 3))
        mode = _scalars(m, "velocity_mode", stream, bag).astype(int)
        track = np.where(mode == DVL_MODE_WATER, "water", "bottom")
    elif t == "dvl_msgs/msg/DVL":
        v = _vectors(m, "velocity", stream, bag)
        altitude = _scalars(m, "altitude", stream, bag)
        valid = _scalars(m, "velocity_valid", stream, bag) > 0
        track = np.full(len(m), "bottom")
    else:
        path = stream.get("velocity", "twist.twist.linear" if t == "geometry_msgs/msg/TwistWithCovarianceStamped" else None)
        if path is None:
            raise MapError(bagmap.source, f"streams.{stream.name}: {t} is not a known DVL message; "
                                          "name its velocity vector with velocity = \"...\"")
        v = _vectors(m, path, stream, bag)
        if stream.get("valid"):
            valid = _scalars(m, stream.get("valid"), stream, bag) > 0
        elif t == "geometry_msgs/msg/TwistWithCovarianceStamped":  # a negative variance marks no measurement
            valid = np.array([min(x.twist.covariance[0], x.twist.covariance[7], x.twist.covariance[14]) >= 0 for x in m])
        else:
            valid = np.ones(len(m), bool)
        kind = forced_track or stream.get("track")
        if kind not in ("bottom", "water"):
            raise MapError(bagmap.source, f"streams.{stream.name}: {t} does not say which track it is; "
                                          "set track = \"bottom\" or \"water\"")
        track = np.full(len(m), kind)
        altitude = np.full(len(m), np.nan)
        if stream.get("altitude"):
            altitude = _scalars(m, stream.get("altitude"), stream, bag)
        elif stream.get("altitude_topic"):
            alt_stream = StreamMap(stream.name, stream.get("altitude_topic"), stream.get("altitude_type", ""), stream.time)
            alt_data = topics[alt_stream.topic]
            alt_ns = _times_ns(alt_data, alt_stream, bag)
            alt_val = _scalars(alt_data.msgs, stream.get("altitude_field", "range"), alt_stream, bag)
            altitude = np.interp(ns.astype(float), alt_ns.astype(float), alt_val, left=np.nan, right=np.nan)
    if forced_track is not None:
        track = np.full(len(m), forced_track)
    v = v @ C.T
    valid &= np.isfinite(v).all(axis=1)
    out = {}
    for kind, name in (("bottom", "dvl"), ("water", "water_track")):
        sel = track == kind
        if not sel.any():
            continue
        ok = valid[sel]
        vv = np.where(ok[:, None], v[sel], np.nan)
        cols = dict(vx=vv[:, 0], vy=vv[:, 1], vz=vv[:, 2])
        if name == "dvl":
            alt = altitude[sel]
            missing = ok & ~np.isfinite(alt)
            if missing.any():
                raise BagImportError(bag, f"{missing.sum()} valid bottom-track messages have no altitude; "
                                          "name it with altitude = \"field\" or altitude_topic", stream.topic)
            cols["altitude"] = np.where(ok, alt, np.nan)
        cols["valid"] = ok.astype(float)
        out[name] = _Stamped(ns[sel], cols)
    return out


def _controls(data, stream, bag, bagmap):
    path = stream.get("field")
    if path is None:
        raise MapError(bagmap.source, "streams.controls: name the propeller-speed field with field = \"...\" (rpm; "
                                      "scale = 9.549296585513721 for rad/s)")
    rpm = _scalars(data.msgs, path, stream, bag) * float(stream.get("scale", 1.0))
    return {"controls": _Stamped(_times_ns(data, stream, bag), dict(rpm=rpm))}


def read_bag(bag: str | Path, bagmap: BagMap) -> tuple[Mission, ImportReport]:
    """The mission held by ``bag`` as ``bagmap`` describes it, and what was dropped.

    Raises :class:`BagImportError` (naming the bag and topic) or :class:`MapError`.
    The result is not yet validated: :func:`import_bag` runs ``load_mission`` on it.
    """
    bag = Path(bag)
    topics, flavour = _read_topics(bag, bagmap)
    report = ImportReport()
    origin_box = [None if bagmap.origin is None else Origin(*bagmap.origin)]
    parts: dict[str, _Stamped] = {}
    order = ("imu", "attitude", "depth", "gps", "dvl", "water_track", "controls")
    for name in order:
        stream = bagmap.streams.get(name)
        if stream is None:
            continue
        data = topics[stream.topic]
        if name == "imu":
            got = _imu(data, stream, bag, bagmap)
        elif name == "attitude":
            got = _attitude(data, stream, bag, bagmap, report)
        elif name == "depth":
            got = _depth(data, stream, bag, bagmap)
        elif name == "gps":
            got = _gps(data, stream, bag, bagmap, report, origin_box)
        elif name == "dvl":
            got = _velocity_track(data, stream, bag, bagmap, topics)
        elif name == "water_track":
            got = _velocity_track(data, stream, bag, bagmap, topics, forced_track="water")
        else:
            got = _controls(data, stream, bag, bagmap)
        for key, part in got.items():
            if key in parts:
                raise MapError(bagmap.source, f"two map streams give the mission's {key} stream")
            _check_increasing(part.ns, stream, bag, "" if key == name else f"{key} ")
            parts[key] = part
    if origin_box[0] is None and "gps" not in parts:
        report.notes.append("no origin: the map gives none and there is no GPS stream")
    t0 = min(int(p.ns[0]) for p in parts.values()) if bagmap.time_zero == "start" else 0
    streams = {}
    for key in STREAM_COLUMNS:
        if key not in parts:
            continue
        p = parts[key]
        t = (p.ns - t0) / 1e9
        streams[key] = Table(key, {"t": t, **{c: np.asarray(v, dtype=float) for c, v in p.columns.items()}})
        report.counts[key] = len(t)
    extra = {"import": {"source": bag.name, "format": flavour, "map": bagmap.source.name,
                        "time_zero_ns": t0, **report.as_dict()}}
    if bagmap.sensors:
        extra["sensors"] = bagmap.sensors
    manifest = Manifest(bagmap.name, {s: f"{s}.csv" for s in streams}, bagmap.description, origin_box[0], extra=extra)
    return Mission(manifest, streams), report


def import_bag(bag: str | Path, map_file: str | Path, out: str | Path, overwrite: bool = False) -> tuple[Path, ImportReport]:
    """Read ``bag`` with the map ``map_file`` and write the mission directory ``out``.

    Nothing is written unless the whole bag converts and the written mission passes
    ``load_mission`` (the files go to a temporary directory renamed into place).
    """
    from auvgraph.io.bagmap import load_map

    bagmap = load_map(map_file)
    mission, report = read_bag(bag, bagmap)
    write_checked_mission(mission, out, Path(bag), overwrite)
    return Path(out), report


def write_checked_mission(mission: Mission, out: str | Path, source: Path, overwrite: bool = False) -> None:
    """Write ``mission`` to ``out`` atomically, refusing it (nothing written) if ``load_mission`` does."""
    import os

    from auvgraph.io.mission import MANIFEST_FILE, atomic_directory, format_csv, load_mission, manifest_json

    if os.path.lexists(out) and not overwrite:
        raise FileExistsError(f"{out} exists; choose another --out or pass --force")
    files = {s: f"{s}.csv" for s in mission.streams}
    with atomic_directory(out, overwrite) as tmp:
        for stream, fname in files.items():
            (tmp / fname).write_text(format_csv(mission.streams[stream], STREAM_COLUMNS[stream]), encoding="utf-8")
        (tmp / MANIFEST_FILE).write_text(manifest_json(mission.manifest, files), encoding="utf-8")
        try:
            load_mission(tmp)
        except MissionFormatError as exc:
            where = Path(exc.file).name + (f" line {exc.line}" if exc.line else "")
            raise BagImportError(source, f"the converted mission is refused ({where}: {exc.problem})") from None


# --------------------------------------------------------------------------- writing

def _header(store, ns: int, frame_id: str):
    Time = store.types["builtin_interfaces/msg/Time"]
    Header = store.types["std_msgs/msg/Header"]
    stamp = Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
    if any(f[0] == "seq" for f in store.fielddefs["std_msgs/msg/Header"][1]):
        return Header(seq=0, stamp=stamp, frame_id=frame_id)
    return Header(stamp=stamp, frame_id=frame_id)


def bag_writer(path: Path, storage: str, store_definitions: bool = True):
    """(writer, typestore, serialize) for ``storage`` "mcap", "sqlite3" or "ros1".

    With ``store_definitions=False`` (sqlite3 only) :func:`write_mission_bag` empties
    the bag's message definitions afterwards, like the bags of ROS 2 Humble and
    before: readers need them from elsewhere (a map's ``[types]``).
    """
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if storage == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        store = get_typestore(Stores.ROS1_NOETIC)
        writer = Writer1(path)
        serialize = store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        store = get_typestore(Stores.ROS2_HUMBLE)
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
        writer = Writer2(path, version=9 if store_definitions else 8, storage_plugin=plugin)
        serialize = store.serialize_cdr
    for typename, text in {**KNOWN_MSG_DEFINITIONS, RPM_MSG_TYPE: RPM_MSG_DEFINITION,
                           CUSTOM_DVL_MSG_TYPE: CUSTOM_DVL_MSG_DEFINITION}.items():
        store.register(get_types_from_msg(text, typename))
    return writer, store, serialize


def write_mission_bag(mission: Mission, path: str | Path, storage: str = "mcap", *,
                      epoch_ns: int = 1_700_000_000 * 1_000_000_000, store_definitions: bool = True,
                      dvl_message: str = "marine_acoustic",
                      water_density: float = SEAWATER_DENSITY, atmospheric_pressure: float = ATMOSPHERIC_PRESSURE) -> Path:
    """Write ``mission``'s sensor streams to a bag in ENU / FLU with standard messages.

    Topics (docs/import.md, "The bag auvgraph writes"): ``/imu`` sensor_msgs/Imu (no
    orientation: covariance[0] = -1), ``/ahrs`` geometry_msgs/QuaternionStamped (base_link
    FLU in ENU), ``/pressure`` sensor_msgs/FluidPressure, ``/fix`` sensor_msgs/NavSatFix
    (about the mission's origin), ``/dvl`` marine_acoustic_msgs/Dvl (bottom and water
    track by ``velocity_mode``), ``/rpm`` auvgraph_msgs/PropellerRpm. Header stamps are
    ``epoch_ns`` + t, and so are the receive times. ``dvl_message="custom"`` writes the
    two tracks instead as :data:`CUSTOM_DVL_MSG_TYPE` on ``/dvl/bottom`` and
    ``/dvl/water`` (a vehicle's own message; with ``store_definitions=False`` a reader
    needs its ``.msg`` text from the map).
    """
    if dvl_message not in ("marine_acoustic", "custom"):
        raise ValueError(f"dvl_message must be 'marine_acoustic' or 'custom', not {dvl_message!r}")
    from auvgraph.frames import rotation_nb
    from auvgraph.viz.geojson import ned_to_geodetic

    path = Path(path)
    if not store_definitions and storage != "sqlite3":
        raise ValueError("only a sqlite3 bag can be written without message definitions")
    writer, store, serialize = bag_writer(path, storage, store_definitions)
    T = store.types
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    C = BODY_TO_FRD["FLU"]  # its own inverse: FRD -> FLU as well
    nan9 = np.zeros(9)
    records: list[tuple[int, str, object]] = []  # (ns, topic, message)

    def ns_of(t):
        return epoch_ns + np.round(np.asarray(t) * 1e9).astype(np.int64)

    imu = mission.streams["imu"]
    f = imu.as_array("fx", "fy", "fz") @ C.T
    w = imu.as_array("wx", "wy", "wz") @ C.T
    no_orientation = np.zeros(9)
    no_orientation[0] = -1.0
    for n, fi, wi in zip(ns_of(imu.t).tolist(), f.tolist(), w.tolist()):
        records.append((n, "/imu", T["sensor_msgs/msg/Imu"](
            header=_header(store, n, "base_link"), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation, angular_velocity=V3(x=wi[0], y=wi[1], z=wi[2]),
            angular_velocity_covariance=nan9, linear_acceleration=V3(x=fi[0], y=fi[1], z=fi[2]),
            linear_acceleration_covariance=nan9)))
    att = mission.streams["attitude"]
    q = ros_quaternion(rotation_nb(att["roll"], att["pitch"], att["yaw"]), "ENU", "FLU")
    for n, qi in zip(ns_of(att.t).tolist(), q.tolist()):
        records.append((n, "/ahrs", T["geometry_msgs/msg/QuaternionStamped"](
            header=_header(store, n, "map"), quaternion=Q(x=qi[0], y=qi[1], z=qi[2], w=qi[3]))))
    dep = mission.streams["depth"]
    p = dep["depth"] * (water_density * STANDARD_GRAVITY) + atmospheric_pressure
    for n, pi in zip(ns_of(dep.t).tolist(), p.tolist()):
        records.append((n, "/pressure", T["sensor_msgs/msg/FluidPressure"](
            header=_header(store, n, "pressure_link"), fluid_pressure=pi, variance=0.0)))
    if "gps" in mission.streams and mission.manifest.origin is not None:
        gps = mission.streams["gps"]
        lat, lon, h = ned_to_geodetic(gps["north"], gps["east"], np.zeros(len(gps)), mission.manifest.origin)
        Status = T["sensor_msgs/msg/NavSatStatus"]
        for n, la, lo, hi, s in zip(ns_of(gps.t).tolist(), lat.tolist(), lon.tolist(), h.tolist(), gps["sigma"].tolist()):
            cov = np.diag([s * s, s * s, (2 * s) ** 2]).ravel()
            records.append((n, "/fix", T["sensor_msgs/msg/NavSatFix"](
                header=_header(store, n, "gps_link"), status=Status(status=0, service=1), latitude=la,
                longitude=lo, altitude=hi, position_covariance=cov, position_covariance_type=2)))
    Dvl = T["marine_acoustic_msgs/msg/Dvl"]
    for stream, mode in (("dvl", DVL_MODE_BOTTOM), ("water_track", DVL_MODE_WATER)):
        if stream not in mission.streams:
            continue
        tab = mission.streams[stream]
        v = tab.as_array("vx", "vy", "vz") @ C.T
        alt = tab["altitude"] if "altitude" in tab else np.full(len(tab), np.nan)
        if dvl_message == "custom":
            Custom, topic = T[CUSTOM_DVL_MSG_TYPE], "/dvl/bottom" if mode == DVL_MODE_BOTTOM else "/dvl/water"
            for n, vi, ai, ok in zip(ns_of(tab.t).tolist(), v.tolist(), alt.tolist(), tab["valid"].tolist()):
                records.append((n, topic, Custom(header=_header(store, n, "dvl_link"),
                                                 velocity=V3(x=vi[0], y=vi[1], z=vi[2]), altitude=ai, valid=ok > 0)))
            continue
        for n, vi, ai, ok in zip(ns_of(tab.t).tolist(), v.tolist(), alt.tolist(), tab["valid"].tolist()):
            records.append((n, "/dvl", Dvl(
                header=_header(store, n, "dvl_link"), velocity_mode=mode, dvl_type=0,
                velocity=V3(x=vi[0], y=vi[1], z=vi[2]), velocity_covar=np.full(9, -1.0), altitude=ai,
                course_gnd=0.0, speed_gnd=0.0, num_good_beams=4 if ok else 0, sound_speed=np.float32(1500.0),
                beam_ranges_valid=False, beam_velocities_valid=False,
                beam_unit_vec=[V3(x=0.0, y=0.0, z=0.0) for _ in range(4)], range=np.zeros(4),
                range_covar=np.zeros(4, np.float32), beam_quality=np.zeros(4, np.float32),
                beam_velocity=np.zeros(4, np.float32), beam_velocity_covar=np.zeros(4, np.float32))))
    if "controls" in mission.streams:
        ctl = mission.streams["controls"]
        for n, r in zip(ns_of(ctl.t).tolist(), ctl["rpm"].tolist()):
            records.append((n, "/rpm", T[RPM_MSG_TYPE](header=_header(store, n, "base_link"), rpm=r)))
    records.sort(key=lambda r: r[0])  # stable: per-topic order kept
    msgtypes = {}
    for _, topic, msg in records:
        msgtypes.setdefault(topic, msg.__msgtype__)
    with writer:
        conns = {}
        for topic, msgtype in msgtypes.items():
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for n, topic, msg in records:
            writer.write(conns[topic], n, serialize(msg, msg.__msgtype__))
    if not store_definitions:
        _drop_definitions(path)
    return path


def _drop_definitions(path: Path) -> None:
    """Empty the message_definitions table of a sqlite3 rosbag2 (as ROS 2 Humble bags have none)."""
    import sqlite3

    for db in path.glob("*.db3"):
        with sqlite3.connect(db) as con:
            con.execute("DELETE FROM message_definitions")
