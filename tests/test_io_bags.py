"""ROS bags in and out (auvgraph.io.bags, bagmap, bagexport, rosframes; docs/import.md).

Round trip: every shipped mission written to a ROS 2 MCAP bag and a ROS 1 bag in ENU /
FLU (tamar-m1 also to sqlite3 bags without stored definitions, one with the custom DVL
message), imported back, equals the original within the messages' rounding (float64
everywhere; GPS through latitude / longitude, a few nanometres): the precondition of
identical smoothing. ``smooth`` itself is compared on tamar-m1 (MCAP) and tamar-m6
(ROS 1): the same trajectory within 1 mm.
Frame tests build messages by hand from the geometry (scipy's rotations, not the
package's) so that a sign error in the conversion fails them.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from auvgraph.cli.main import main  # noqa: E402
from auvgraph.io import load_mission  # noqa: E402
from auvgraph.io.bagmap import BagImportError, MapError, load_map, parse_map  # noqa: E402
from auvgraph.io.bags import bag_writer, read_bag, write_mission_bag  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "datasets" / "tamar-m1"
MAP = REPO / "auvgraph" / "io" / "maps" / "auvgraph-bag.toml"
EPOCH = 1_700_000_000 * 10**9


SHIPPED = sorted(p.name for p in (REPO / "datasets").iterdir() if (p / "mission.json").exists())
#: The streams a bag carries (no standard message holds an ADCP profile or the truth).
BAG_STREAMS = ("imu", "attitude", "controls", "depth", "gps", "dvl", "water_track")


def _map_for(mission, **mission_keys) -> dict:
    """The shipped map with the mission's origin and sensors (so smooth sees the same noise)."""
    obj = tomllib.loads(MAP.read_text())
    origin = mission.manifest.origin
    obj["mission"]["origin"] = {"lat": origin.lat, "lon": origin.lon}
    obj["mission"]["name"] = mission.name
    obj["mission"].update(mission_keys)
    obj["sensors"] = mission.manifest.extra["sensors"]
    if not mission.has("gps"):
        del obj["streams"]["gps"]
    return obj


def _custom_dvl_map(mission) -> dict:
    """The map of a bag whose DVL tracks are the custom message, definitions from .msg text."""
    from auvgraph.io.bags import CUSTOM_DVL_MSG_DEFINITION, CUSTOM_DVL_MSG_TYPE

    obj = _map_for(mission)
    obj["streams"]["dvl"] = {"topic": "/dvl/bottom", "type": CUSTOM_DVL_MSG_TYPE, "track": "bottom",
                             "velocity": "velocity", "altitude": "altitude", "valid": "valid"}
    obj["streams"]["water_track"] = {"topic": "/dvl/water", "type": CUSTOM_DVL_MSG_TYPE,
                                     "velocity": "velocity", "valid": "valid"}
    obj["types"][CUSTOM_DVL_MSG_TYPE] = CUSTOM_DVL_MSG_DEFINITION
    return obj


@pytest.fixture(scope="module")
def original():
    return load_mission(MISSION)


@pytest.fixture(scope="module")
def bags(original, tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    return {"mcap": write_mission_bag(original, root / "m_mcap", "mcap"),
            "sqlite3": write_mission_bag(original, root / "m_sqlite", "sqlite3", store_definitions=False),
            "ros1": write_mission_bag(original, root / "m.bag", "ros1"),
            "custom": write_mission_bag(original, root / "m_custom", "sqlite3", store_definitions=False,
                                        dvl_message="custom")}


@pytest.fixture(scope="module")
def imported(original, bags):
    maps = {kind: parse_map(_map_for(original), "round-trip.toml") for kind in ("mcap", "sqlite3", "ros1")}
    maps["custom"] = parse_map(_custom_dvl_map(original), "custom.toml")
    return {kind: read_bag(path, maps[kind])[0] for kind, path in bags.items()}


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory):
    """(original, imported) of a shipped mission through a bag of ``storage``, each made once."""
    cache = {}
    root = tmp_path_factory.mktemp("shipped")

    def get(name, storage):
        if (name, storage) not in cache:
            mission = load_mission(REPO / "datasets" / name)
            path = root / (f"{name}.bag" if storage == "ros1" else f"{name}-{storage}")
            write_mission_bag(mission, path, storage)
            cache[name, storage] = (mission, read_bag(path, parse_map(_map_for(mission), f"{name}.toml"))[0])
        return cache[name, storage]
    return get


# Largest |imported − original| allowed per column: float64 messages carry the values
# exactly; attitude goes through a quaternion and depth through pressure (a few ulp);
# GPS through latitude / longitude and the tangent-plane iteration (nanometres).
TOLERANCE = {"roll": 1e-12, "pitch": 1e-12, "yaw": 1e-12, "depth": 1e-12, "north": 1e-6, "east": 1e-6}


def _largest_differences(got, original) -> dict:
    """{(stream, column): max |imported − original|}; asserts equal shapes and NaN patterns."""
    sensor_streams = {s for s in BAG_STREAMS if original.has(s)}
    assert set(got.streams) == sensor_streams
    out = {}
    for name in sensor_streams:
        a, b = got.streams[name], original.streams[name]
        assert len(a) == len(b), name
        assert a.column_names == b.column_names, name
        for col in b.column_names:
            x, y = a[col], b[col]
            assert np.array_equal(np.isnan(x), np.isnan(y)), (name, col)
            ok = ~np.isnan(y)
            diff = x[ok] - y[ok]
            if col == "yaw":
                diff = (diff + np.pi) % (2 * np.pi) - np.pi
            out[name, col] = float(np.max(np.abs(diff), initial=0.0))
    return out


def _assert_same(got, original):
    for (name, col), diff in _largest_differences(got, original).items():
        assert diff <= TOLERANCE.get(col, 0.0), (name, col, diff)


@pytest.mark.parametrize("kind", ["mcap", "sqlite3", "ros1", "custom"])
def test_round_trip_equals_the_mission(kind, original, imported):
    # "sqlite3" and "custom" store no definitions: the custom RPM (and in "custom" the
    # custom DVL message of both tracks) come from the map's .msg text.
    _assert_same(imported[kind], original)


LONG = {"ohau-lawnmower", "trevallyn-id", "trevallyn-val"}  # 10-19 min logs: ~3-4 s of CPU per bag


@pytest.mark.parametrize("storage", ["mcap", "ros1"])
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in LONG else n
                                  for n in SHIPPED if n != "tamar-m1"])  # tamar-m1: the test above
def test_every_shipped_mission_round_trips(name, storage, round_trip):
    original, got = round_trip(name, storage)
    _assert_same(got, original)
    assert got.manifest.origin == original.manifest.origin


def _smooth_both(original, got):
    from auvgraph.io import Mission
    from auvgraph.methods import SmoothOptions, method_function
    from auvgraph.model.modelfile import gavia_baseline

    # A bag carries no ADCP (no standard message): compare with the mission without it.
    same_streams = Mission(original.manifest, {k: original.streams[k] for k in got.streams})
    solve = method_function("graph")
    return solve(same_streams, gavia_baseline(), SmoothOptions()), solve(got, gavia_baseline(), SmoothOptions())


@pytest.mark.parametrize("case", ["tamar-m1 mcap", "tamar-m6 ros1"])
def test_round_trip_smooths_to_the_same_trajectory(case, original, imported, round_trip):
    # tamar-m1 from MCAP; tamar-m6 (the deepest descent, the strongest current) from ROS 1.
    name, storage = case.split()
    pair = (original, imported["mcap"]) if name == "tamar-m1" else round_trip(name, storage)
    a, b = _smooth_both(*pair)
    assert np.array_equal(a.trajectory.t, b.trajectory.t)
    for col in ("north", "east", "down"):
        assert np.max(np.abs(a.trajectory[col] - b.trajectory[col])) < 1e-3, col
    assert np.max(np.abs(a.currents["ce"] - b.currents["ce"])) < 1e-3


def test_cli_import_writes_a_loadable_mission(original, bags, tmp_path, capsys):
    map_file = tmp_path / "map.toml"
    map_file.write_text(MAP.read_text())  # origin: the first fix
    out = tmp_path / "mission"
    assert main(["import", "bag", str(bags["ros1"]), "--map", str(map_file), "--out", str(out)]) == 0
    mission = load_mission(out)
    first = original.gps
    # The first fix becomes north = east = 0: every fix moves by the first one's offset.
    assert np.allclose(mission.gps["north"], first["north"] - first["north"][0], atol=1e-3)
    assert np.allclose(mission.gps["east"], first["east"] - first["east"][0], atol=1e-3)
    assert mission.manifest.extra["import"]["time_zero_ns"] == EPOCH
    assert "origin: the first accepted fix" in capsys.readouterr().err


def test_a_bag_without_definitions_needs_the_msg_text(original, bags, tmp_path, capsys):
    obj = _map_for(original)
    del obj["types"]
    with pytest.raises(BagImportError, match=r"topic /rpm: message type auvgraph_msgs/msg/PropellerRpm is unknown"):
        read_bag(bags["sqlite3"], parse_map(obj, "m.toml"))
    # The MCAP bag stores its definitions: no [types] needed.
    mission, _ = read_bag(bags["mcap"], parse_map(obj, "m.toml"))
    assert np.array_equal(mission.controls["rpm"], original.controls["rpm"])


# --------------------------------------------------------------------------- hand-made bags

def _write(path: Path, messages, storage="mcap", extra_types=None, store_definitions=True):
    """Write (topic, msgtype, ns, build(T, header)) records to a bag."""
    from rosbags.typesys import get_types_from_msg

    writer, store, serialize = bag_writer(path, storage)
    for name, text in (extra_types or {}).items():
        store.register(get_types_from_msg(text, name))
    from auvgraph.io.bags import _drop_definitions, _header

    with writer:
        conns = {}
        for topic, msgtype, ns, build in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            msg = build(store.types, _header(store, ns, "frame"))
            writer.write(conns[topic], ns, serialize(msg, msgtype))
    if not store_definitions:
        _drop_definitions(path)
    return path


def _v3(T, x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _imu_msg(f_flu, w_flu, q=(0.0, 0.0, 0.0, 1.0), has_orientation=True):
    def build(T, h):
        cov = np.zeros(9)
        if not has_orientation:
            cov[0] = -1.0
        return T["sensor_msgs/msg/Imu"](
            header=h, orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
            orientation_covariance=cov, angular_velocity=_v3(T, *w_flu), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=_v3(T, *f_flu), linear_acceleration_covariance=np.zeros(9))
    return build


def _pressure_msg(p):
    return lambda T, h: T["sensor_msgs/msg/FluidPressure"](header=h, fluid_pressure=float(p), variance=0.0)


def _fix_msg(lat, lon, status=0, sigma=2.0):
    def build(T, h):
        return T["sensor_msgs/msg/NavSatFix"](
            header=h, status=T["sensor_msgs/msg/NavSatStatus"](status=status, service=1), latitude=lat,
            longitude=lon, altitude=0.0, position_covariance=np.diag([sigma**2, sigma**2, 9.0]).ravel(),
            position_covariance_type=2)
    return build


ORIGIN = (-41.2, 146.9)
R_EARTH = 6371000.0


def _latlon(north, east):
    lat = ORIGIN[0] + math.degrees(north / R_EARTH)
    lon = ORIGIN[1] + math.degrees(east / (R_EARTH * math.cos(math.radians(ORIGIN[0]))))
    return lat, lon


def _small_map(**streams_extra) -> dict:
    obj = {"mission": {"name": "hand-made", "origin": {"lat": ORIGIN[0], "lon": ORIGIN[1]}},
           "frames": {"world": "ENU", "body": "FLU"},
           "streams": {"imu": {"topic": "/imu", "type": "sensor_msgs/msg/Imu"},
                       "attitude": {"topic": "/imu", "type": "sensor_msgs/msg/Imu"},
                       "depth": {"topic": "/pressure", "type": "sensor_msgs/msg/FluidPressure"}}}
    for name, table in streams_extra.items():
        obj["streams"][name] = table
    return obj


# A vehicle heading east, nose down 20°, rolled 15° to starboard, built in ENU / FLU
# from the geometry: forward = east tilted down, left wing raised by the roll.
ROLL, PITCH, YAW = math.radians(15.0), math.radians(-20.0), math.radians(90.0)


def _enu_flu_quaternion():
    from scipy.spatial.transform import Rotation

    down = math.radians(20.0)
    forward = np.array([math.cos(down), 0.0, -math.sin(down)])   # east, tilted nose down
    left0 = np.array([0.0, 1.0, 0.0])                              # north is on the left
    up0 = np.cross(forward, left0)
    left = math.cos(ROLL) * left0 + math.sin(ROLL) * up0            # starboard down: left wing up
    up = np.cross(forward, left)
    return Rotation.from_matrix(np.column_stack([forward, left, up])).as_quat()  # x, y, z, w


def _frame_bag(tmp_path, n=5):
    q = _enu_flu_quaternion()
    msgs = []
    for k in range(n):
        ns = EPOCH + k * 10**8
        msgs.append(("/imu", "sensor_msgs/msg/Imu", ns, _imu_msg((0.1, 0.2, 9.81), (0.01, 0.02, 0.1), q)))
        msgs.append(("/pressure", "sensor_msgs/msg/FluidPressure", ns, _pressure_msg(101325.0 + 10.0 * 1025.0 * 9.80665)))
        msgs.append(("/fix", "sensor_msgs/msg/NavSatFix", ns, _fix_msg(*_latlon(100.0, 50.0))))
        msgs.append(("/twist", "geometry_msgs/msg/TwistWithCovarianceStamped", ns, lambda T, h: T[
            "geometry_msgs/msg/TwistWithCovarianceStamped"](header=h, twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=_v3(T, 1.0, 0.1, -0.05), angular=_v3(T, 0, 0, 0)),
                covariance=np.eye(6).ravel() * 1e-4))))
    return _write(tmp_path / "frames", msgs)


def test_enu_flu_messages_land_in_ned_frd(tmp_path):
    bag = _frame_bag(tmp_path)
    obj = _small_map(gps={"topic": "/fix", "type": "sensor_msgs/msg/NavSatFix"},
                     water_track={"topic": "/twist", "type": "geometry_msgs/msg/TwistWithCovarianceStamped"})
    mission, _ = read_bag(bag, parse_map(obj))
    att = mission.attitude
    assert att["roll"] == pytest.approx(ROLL, abs=1e-9)    # starboard down: positive roll
    assert att["pitch"] == pytest.approx(PITCH, abs=1e-9)  # nose down: negative pitch
    assert att["yaw"] == pytest.approx(YAW, abs=1e-9)      # east: +π/2
    imu = mission.imu
    assert imu["fx"][0] == pytest.approx(0.1) and imu["fy"][0] == pytest.approx(-0.2)
    assert imu["fz"][0] == pytest.approx(-9.81)            # FRD: level at rest reads −g
    assert imu["wz"][0] == pytest.approx(-0.1)             # turning left: negative yaw rate in FRD
    wt = mission.water_track
    assert (wt["vx"][0], wt["vy"][0], wt["vz"][0]) == pytest.approx((1.0, -0.1, 0.05))
    assert mission.depth["depth"][0] == pytest.approx(10.0, abs=1e-9)
    # 100 m north, 50 m east of the origin (spherical earth in the test: ~0.5 % scale).
    assert mission.gps["north"][0] == pytest.approx(100.0, rel=0.01)
    assert mission.gps["east"][0] == pytest.approx(50.0, rel=0.01)
    assert np.allclose(mission.imu.t, np.arange(5) * 0.1)


def test_a_wrongly_declared_frame_is_caught_or_visible(tmp_path, capsys):
    bag = _frame_bag(tmp_path, n=30)
    # Body declared FRD for FLU data: the IMU reads +g on z, which load_mission refuses.
    obj = _small_map()
    obj["frames"]["body"] = "FRD"
    map_file = tmp_path / "wrong.toml"
    map_file.write_text(_toml(obj))
    out = tmp_path / "out"
    assert main(["import", "bag", str(bag), "--map", str(map_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "imu.csv" in err[0] and "fz" in err[0]
    assert not out.exists() and not list(tmp_path.glob(".out*"))
    # World declared NED for ENU data: the heading comes out north-ish, not east.
    obj = _small_map()
    obj["frames"]["world"] = "NED"
    mission, _ = read_bag(bag, parse_map(obj))
    assert abs(mission.attitude["yaw"][0] - YAW) > 1.0


def test_frames_are_never_guessed(tmp_path):
    bag = _frame_bag(tmp_path)
    obj = _small_map()
    del obj["frames"]
    with pytest.raises(MapError, match=r"streams.imu carries body-axis vectors; declare its frame"):
        read_bag(bag, parse_map(obj))


def test_bad_status_fixes_are_rejected_and_reported(tmp_path, capsys):
    msgs = []
    status = [-1, -1, 0, 0, -1, 2, 0]
    for k, s in enumerate(status):
        ns = EPOCH + k * 10**9
        msgs.append(("/fix", "sensor_msgs/msg/NavSatFix", ns, _fix_msg(*_latlon(10.0 * k, 0.0), status=s)))
    for k in range(70):
        ns = EPOCH + k * 10**8
        msgs.append(("/imu", "sensor_msgs/msg/Imu", ns, _imu_msg((0, 0, 9.81), (0, 0, 0))))
        msgs.append(("/pressure", "sensor_msgs/msg/FluidPressure", ns, _pressure_msg(101325.0)))
    bag = _write(tmp_path / "gps.bag", sorted(msgs, key=lambda m: m[2]), storage="ros1")
    map_file = tmp_path / "m.toml"
    obj = _small_map(gps={"topic": "/fix", "type": "sensor_msgs/msg/NavSatFix"})
    del obj["mission"]["origin"]  # the first accepted fix: the third message
    map_file.write_text(_toml(obj))
    out = tmp_path / "mission"
    assert main(["import", "bag", str(bag), "--map", str(map_file), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "rejected 3 gps message(s) on /fix: fix status below 0" in err
    mission = load_mission(out)
    assert np.allclose(mission.gps.t, [2.0, 3.0, 5.0, 6.0])
    assert mission.gps["north"] == pytest.approx([0.0, 10.0, 30.0, 40.0], abs=0.2)
    rejected = json.loads((out / "mission.json").read_text())["import"]["rejected"]
    assert rejected[0]["rows"] == 3 and rejected[0]["stream"] == "gps"


# --------------------------------------------------------------------------- custom messages

CUSTOM_TYPES = {
    "acme_msgs/msg/DopplerLog": "std_msgs/Header header\ngeometry_msgs/Vector3 vel\nfloat32 alt\nbool ok\n",
    "acme_msgs/msg/Thruster": "std_msgs/Header header\nint32 speed_rpm\nfloat64 voltage\n",
}


def _custom_bag(tmp_path, rpm_stamps=None):
    msgs = []
    for k in range(40):
        ns = EPOCH + k * 10**8
        msgs.append(("/imu", "sensor_msgs/msg/Imu", ns, _imu_msg((0, 0, 9.81), (0, 0, 0))))
        msgs.append(("/pressure", "sensor_msgs/msg/FluidPressure", ns, _pressure_msg(101325.0 + 5e4)))
    for k in range(4):
        ns = EPOCH + k * 10**9
        msgs.append(("/doppler", "acme_msgs/msg/DopplerLog", ns, lambda T, h, k=k: T["acme_msgs/msg/DopplerLog"](
            header=h, vel=_v3(T, 1.5, 0.2, 0.1), alt=np.float32(3.0), ok=k != 2)))
    stamps = rpm_stamps if rpm_stamps is not None else [EPOCH + k * 2 * 10**8 for k in range(20)]
    for k, stamp in enumerate(stamps):  # received in order, stamped with ``stamps``
        def build(T, h, k=k, stamp=stamp):
            h.stamp = T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
            return T["acme_msgs/msg/Thruster"](header=h, speed_rpm=700 + k, voltage=24.0)
        msgs.append(("/thruster", "acme_msgs/msg/Thruster", EPOCH + k * 2 * 10**8, build))
    return _write(tmp_path / "custom", sorted(msgs, key=lambda m: m[2]), "sqlite3", CUSTOM_TYPES,
                  store_definitions=False)


def _custom_map(**overrides):
    obj = _small_map(
        dvl={"topic": "/doppler", "type": "acme_msgs/msg/DopplerLog", "velocity": "vel", "altitude": "alt",
             "valid": "ok", "track": "bottom"},
        controls={"topic": "/thruster", "type": "acme_msgs/msg/Thruster", "field": "speed_rpm"})
    obj["types"] = dict(CUSTOM_TYPES)
    for key, value in overrides.items():
        stream, _, field = key.partition("__")
        obj["streams"][stream][field] = value
    return obj


def test_custom_dvl_and_rpm_messages_from_msg_text(tmp_path):
    bag = _custom_bag(tmp_path)
    mission, report = read_bag(bag, parse_map(_custom_map()))
    dvl = mission.dvl
    assert dvl["valid"].tolist() == [1.0, 1.0, 0.0, 1.0]
    assert dvl["vx"][0] == 1.5 and dvl["vy"][0] == pytest.approx(-0.2) and dvl["vz"][0] == pytest.approx(-0.1)
    assert np.isnan(dvl["vx"][2]) and dvl["altitude"][0] == 3.0
    assert mission.controls["rpm"].tolist() == [700.0 + k for k in range(20)]
    assert mission.depth["depth"][0] == pytest.approx(5e4 / (1025.0 * 9.80665))


def _toml(obj: dict) -> str:
    """A tiny TOML writer for the maps of these tests (tables of scalars, lists and strings)."""
    lines = []

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    def table(prefix, d):
        scalars = {k: v for k, v in d.items() if not (isinstance(v, dict) and k in TABLES.get(prefix, ()))}
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{json.dumps(k) if '/' in k else k} = {value(v)}")
        for k, v in d.items():
            if k not in scalars:
                table(f"{prefix}.{k}" if prefix else k, v)

    TABLES = {"": ("mission", "frames", "streams", "types", "sensors"), "streams": tuple(obj.get("streams", {}))}
    table("", obj)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("change, expected", [
    (dict(controls__topic="/rpm"), r"topic /rpm: is not in the bag"),
    (dict(dvl__type="marine_acoustic_msgs/msg/Dvl"), r"topic /doppler: holds acme_msgs/msg/DopplerLog, but the map says marine_acoustic_msgs/msg/Dvl"),
    (dict(controls__field="speed.rpm"), r"topic /thruster: field path 'speed.rpm' does not exist in acme_msgs/msg/Thruster"),
    ("no-types", r"topic /doppler: message type acme_msgs/msg/DopplerLog is unknown"),
    ("backward", r"topic /thruster: time runs backward at message 3"),
    ("repeats", r"topic /thruster: time repeats at message 3"),
])
def test_bad_bags_give_one_line_naming_the_topic(tmp_path, capsys, change, expected):
    stamps = None
    if change == "backward":
        stamps = [EPOCH, EPOCH + 10**8, EPOCH + 5 * 10**7, EPOCH + 2 * 10**8]
    elif change == "repeats":
        stamps = [EPOCH, EPOCH + 10**8, EPOCH + 10**8, EPOCH + 2 * 10**8]
    bag = _custom_bag(tmp_path, stamps)
    obj = _custom_map(**change) if isinstance(change, dict) else _custom_map()
    if change == "no-types":
        del obj["types"]
    map_file = tmp_path / "m.toml"
    map_file.write_text(_toml(obj))
    assert load_map(map_file).streams["imu"].topic == "/imu"  # the test's TOML writer round-trips
    out = tmp_path / "out"
    assert main(["import", "bag", str(bag), "--map", str(map_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    import re

    assert re.search(expected, err[0]), err[0]
    assert not out.exists() and not list(tmp_path.glob(".out*"))  # no temporary directory left either


def test_bad_maps_are_one_line(tmp_path, capsys):
    bag = _custom_bag(tmp_path)
    for text, expected in (("[mission\n", "is not valid TOML"),
                           ("[streams.imu]\ntopic = \"/imu\"\n", "streams.imu.type is missing"),
                           ("[frames]\nworld = \"NWU\"\n", "frames.world must be one of ENU, NED")):
        map_file = tmp_path / "bad.toml"
        map_file.write_text(text)
        assert main(["import", "bag", str(bag), "--map", str(map_file), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], err


def test_standard_dvl_messages_use_their_own_validity(tmp_path):
    from auvgraph.io.bags import KNOWN_MSG_DEFINITIONS  # noqa: F401  (registered by bag_writer)

    msgs = []
    for k in range(40):
        ns = EPOCH + k * 10**8
        msgs.append(("/imu", "sensor_msgs/msg/Imu", ns, _imu_msg((0, 0, 9.81), (0, 0, 0))))
        msgs.append(("/pressure", "sensor_msgs/msg/FluidPressure", ns, _pressure_msg(101325.0)))
    for k in range(3):
        ns = EPOCH + k * 10**9
        msgs.append(("/wl", "dvl_msgs/msg/DVL", ns, lambda T, h, k=k: T["dvl_msgs/msg/DVL"](
            header=h, time=0.0, velocity=_v3(T, 0.5, 0.0, 0.0), fom=0.01, covariance=np.zeros(9), altitude=4.0,
            beams=[], velocity_valid=k != 1, status=0, form="json_v3")))
        cov = np.eye(6).ravel() * (1e-4 if k != 0 else -1.0)
        msgs.append(("/tw", "geometry_msgs/msg/TwistWithCovarianceStamped", ns, lambda T, h, cov=cov: T[
            "geometry_msgs/msg/TwistWithCovarianceStamped"](header=h, twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=_v3(T, 1.0, 0, 0), angular=_v3(T, 0, 0, 0)), covariance=cov))))
    bag = _write(tmp_path / "std", sorted(msgs, key=lambda m: m[2]))
    obj = _small_map(dvl={"topic": "/wl", "type": "dvl_msgs/msg/DVL", "body": "FRD"},
                     water_track={"topic": "/tw", "type": "geometry_msgs/msg/TwistWithCovarianceStamped"})
    mission, _ = read_bag(bag, parse_map(obj))
    assert mission.dvl["valid"].tolist() == [1.0, 0.0, 1.0]
    assert mission.dvl["vx"][0] == 0.5 and mission.dvl["altitude"][0] == 4.0
    assert mission.water_track["valid"].tolist() == [0.0, 1.0, 1.0]   # a negative variance marks no measurement


# --------------------------------------------------------------------------- export

def test_export_writes_the_result_in_enu(tmp_path, capsys):
    from rosbags.highlevel import AnyReader

    from auvgraph.io import load_result

    result_dir = tmp_path / "result"
    assert main(["--quiet", "smooth", str(MISSION), "--out", str(result_dir), "--method", "dvl"]) == 0
    out = tmp_path / "r.mcap"
    assert main(["export", "bag", str(result_dir), "--out", str(out), "--mission", str(MISSION)]) == 0
    result = load_result(result_dir)
    traj = result.trajectory
    odom, profile = [], None
    with AnyReader([out]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/auvgraph/odometry":
                odom.append(msg)
            elif conn.topic == "/auvgraph/current_profile":
                profile = msg
    assert len(odom) == len(traj)
    east = np.array([m.pose.pose.position.x for m in odom])
    up = np.array([m.pose.pose.position.z for m in odom])
    assert np.array_equal(east, traj["east"]) and np.array_equal(up, -traj["down"])
    assert odom[0].header.frame_id == "map" and odom[0].child_frame_id == "base_link"
    # Twist in base_link (FLU): rotated back to NED with the attitude it equals the trajectory velocity.
    from auvgraph.frames import interpolate_euler, rotation_nb_from_euler
    from auvgraph.io.rosframes import attitude_from_ros

    q = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
                   m.pose.pose.orientation.w] for m in odom])
    att = load_mission(MISSION).attitude
    expected = interpolate_euler(att.t, att["roll"], att["pitch"], att["yaw"], traj.t)
    euler = attitude_from_ros(q, "ENU", "FLU")
    assert np.allclose(np.cos(euler - expected), 1.0, atol=1e-12)
    v_flu = np.array([[m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z] for m in odom])
    v_ned = np.einsum("nij,nj->ni", rotation_nb_from_euler(euler), v_flu * [1, -1, -1])
    assert np.allclose(v_ned, traj.as_array("vn", "ve", "vd"), atol=1e-9)
    rows = np.asarray(profile.data).reshape(-1, 5)
    assert np.array_equal(rows, result.currents.as_array("depth", "cn", "ce", "sigma_cn", "sigma_ce"), equal_nan=True)
    assert main(["export", "bag", str(result_dir), "--out", str(out)]) == 2  # exists: nothing replaced


def test_receive_time_is_an_option(tmp_path):
    stamps = [EPOCH, EPOCH + 10**8, EPOCH + 5 * 10**7, EPOCH + 2 * 10**8]  # header stamps run backward
    bag = _custom_bag(tmp_path, stamps)
    with pytest.raises(BagImportError, match="time runs backward"):
        read_bag(bag, parse_map(_custom_map()))
    obj = _custom_map()
    obj["streams"]["controls"]["time"] = "receive"
    mission, _ = read_bag(bag, parse_map(obj))
    assert mission.controls.t == pytest.approx([0.0, 0.2, 0.4, 0.6])


BAG_MAPS = sorted(p for p in (REPO / "auvgraph" / "io" / "maps").glob("*.toml") if "pd0" not in tomllib.loads(p.read_text()))


@pytest.mark.parametrize("map_file", BAG_MAPS, ids=lambda p: p.name)
def test_shipped_maps_load_and_their_types_parse(map_file):
    from auvgraph.io.bags import _typestore

    bagmap = load_map(map_file)
    store = _typestore(bagmap, map_file)
    for stream in bagmap.streams.values():
        assert stream.msgtype in store.fielddefs, stream.msgtype
        assert stream.body in ("FLU", "FRD") and stream.world in ("ENU", "NED")


def test_twist_bottom_track_takes_its_altitude_from_a_range_topic(tmp_path):
    msgs = []
    for k in range(40):
        ns = EPOCH + k * 10**8
        msgs.append(("/imu", "sensor_msgs/msg/Imu", ns, _imu_msg((0, 0, 9.81), (0, 0, 0))))
        msgs.append(("/pressure", "sensor_msgs/msg/FluidPressure", ns, _pressure_msg(101325.0)))
    for k in range(4):
        ns = EPOCH + k * 10**9
        msgs.append(("/tw", "geometry_msgs/msg/TwistWithCovarianceStamped", ns, lambda T, h: T[
            "geometry_msgs/msg/TwistWithCovarianceStamped"](header=h, twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=_v3(T, 1.0, 0, 0), angular=_v3(T, 0, 0, 0)),
                covariance=np.eye(6).ravel() * 1e-4))))
    for k in range(5):  # ranges half a second before each ping, and one after the last
        ns = EPOCH + k * 10**9 - 5 * 10**8
        msgs.append(("/alt", "sensor_msgs/msg/Range", ns, lambda T, h, k=k: T["sensor_msgs/msg/Range"](
            header=h, radiation_type=1, field_of_view=0.1, min_range=0.3, max_range=50.0, range=np.float32(10.0 + k))))
    bag = _write(tmp_path / "tw", sorted(msgs, key=lambda m: m[2]))
    table = {"topic": "/tw", "type": "geometry_msgs/msg/TwistWithCovarianceStamped", "track": "bottom",
             "altitude_topic": "/alt", "altitude_type": "sensor_msgs/msg/Range"}
    mission, _ = read_bag(bag, parse_map(_small_map(dvl=table)))
    # Ranges of 10 … 14 m at −0.5 … 3.5 s, interpolated to the pings at 0 … 3 s.
    assert mission.dvl["valid"].tolist() == [1.0, 1.0, 1.0, 1.0]
    assert mission.dvl["altitude"] == pytest.approx([10.5, 11.5, 12.5, 13.5])
    del table["track"]
    with pytest.raises(MapError, match="does not say which track"):
        read_bag(bag, parse_map(_small_map(dvl=table)))
