"""Teledyne RDI PD0 files (DVL / ADCP) to a mission's dvl, water_track and adcp streams.

A PD0 file holds no IMU, so it cannot be a mission by itself: :func:`import_pd0`
adds its streams to a base mission (typically one ``auvgraph import bag`` wrote)
and writes the result as a new mission directory, atomically, only after
``load_mission`` accepts it (docs/import.md, "Vendor DVL / ADCP files").

Decoding is MHKiT's maintained copy of dolfyn (``mhkit.dolfyn.io.rdi.read_rdi``),
imported inside the functions. Before it runs, :func:`check_framing` walks the
ensembles and checks every header and checksum, because that reader skips a bad
ensemble silently and always drops the last one of a file (it looks for the next
header before it accepts an ensemble); here a bad file is an error and every
ensemble is read.

Frames. dolfyn's beam-to-instrument matrix (from the fixed leader's beam angle and
convex / concave pattern) gives RDI instrument axes X, Y, Z, in which the beams
look along −Z and, on a convex head, beam 2 lies toward +X and beam 3 toward +Y.
The *instrument frame* of the map file is the forward-right-down frame of the
transducer:

    x = Y_rdi (toward beam 3),  y = X_rdi (toward beam 2),  z = −Z_rdi (the look direction)

and ``mounting_rpy_deg`` is its rotation in the body (Z-Y-X degrees, the same key
as a bag DVL's): all zero for a down-looking DVL with beam 3 toward the nose. So

    v_body = R(mounting) · P · v_rdi,  P = [[0, 1, 0], [1, 0, 0], [0, 0, −1]].

Signs. RDI velocities are those of the water (profile) or of the sea floor (bottom
track) relative to the instrument, so dvl.csv gets −v_bottom (the vehicle over
ground), adcp.csv the profile as it is (water relative to the vehicle, FORMAT.md),
and water_track.csv −(the water-mass layer's velocity) (the vehicle relative to the
water): either the bottom-track block's reference layer, which dolfyn skips and
:func:`reference_layer` reads from its documented bytes, or the mean of chosen
profile cells.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from auvgraph.io.bagmap import BagImportError, MapError

HEADER_ID = b"\x7f\x7f"
#: The fixed change of axes from RDI instrument axes (X, Y, Z) to the instrument's
#: forward-right-down frame (x toward beam 3, y toward beam 2, z along the look).
RDI_TO_INSTRUMENT = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: RDI's "no velocity" marker (−32768 mm/s).
BAD_VELOCITY = -32.768
#: Resolution of the PD0 real-time clock (hundredths of a second).
CLOCK_RESOLUTION_NS = 10_000_000
PD0_STREAMS = ("dvl", "water_track", "adcp")
#: Coordinate systems whose velocities can be brought to the instrument axes
#: without the instrument's own compass (EX command bits 4-3: 00 beam, 01 instrument).
SUPPORTED_COORDINATES = ("beam", "inst")


# --------------------------------------------------------------------------- map file

@dataclass
class PD0Map:
    """A checked PD0 map file (docs/import.md)."""

    source: Path
    mounting_rpy_deg: tuple[float, float, float]
    time_zero: str | int          # "base", "first_ensemble", or Unix nanoseconds of t = 0
    clock_offset_s: float
    streams: dict[str, dict]
    sensors: dict = field(default_factory=dict)

    @property
    def mounting(self) -> np.ndarray:
        """R_body←instrument of ``mounting_rpy_deg``."""
        from auvgraph.frames import rotation_nb

        return rotation_nb(*np.radians(self.mounting_rpy_deg))


STREAM_KEYS = {"dvl": set(), "water_track": {"cells", "reference_layer"}, "adcp": {"cells"}}


def load_pd0_map(path: str | Path) -> PD0Map:
    """Read and check a PD0 map file; every problem is a :class:`MapError` naming the key."""
    file = Path(path)
    try:
        obj = tomllib.loads(file.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise MapError(file, "map file is missing") from None
    except UnicodeDecodeError:
        raise MapError(file, "is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise MapError(file, f"is not valid TOML ({exc})") from None
    except OSError as exc:
        raise MapError(file, f"cannot be read ({exc.strerror})") from None
    return parse_pd0_map(obj, file)


def parse_pd0_map(obj: dict, file: str | Path = "<map>") -> PD0Map:
    """Check a parsed PD0 map (a dict as TOML gives it) and build the :class:`PD0Map`."""
    unknown = sorted(set(obj) - {"pd0", "streams", "sensors"})
    if unknown:
        raise MapError(file, f"unknown table [{unknown[0]}] (a PD0 map has [pd0], [streams.*], [sensors])")
    pd0 = obj.get("pd0", {})
    if not isinstance(pd0, dict):
        raise MapError(file, "[pd0] must be a table")
    bad = sorted(set(pd0) - {"mounting_rpy_deg", "time_zero", "clock_offset_s"})
    if bad:
        raise MapError(file, f"unknown key pd0.{bad[0]} (known: mounting_rpy_deg, time_zero, clock_offset_s)")
    if "mounting_rpy_deg" not in pd0:
        raise MapError(file, "pd0.mounting_rpy_deg is missing: the instrument's rotation in the body is never "
                             "guessed ([0, 0, 0] for a down-looking DVL with beam 3 toward the nose)")
    rpy = pd0["mounting_rpy_deg"]
    if not (isinstance(rpy, list) and len(rpy) == 3
            and all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in rpy)):
        raise MapError(file, "pd0.mounting_rpy_deg must be [roll, pitch, yaw] in degrees")
    time_zero = pd0.get("time_zero", "base")
    if time_zero not in ("base", "first_ensemble"):
        time_zero = _iso_ns(file, time_zero)
    offset = pd0.get("clock_offset_s", 0.0)
    if isinstance(offset, bool) or not isinstance(offset, (int, float)) or not math.isfinite(offset):
        raise MapError(file, f"pd0.clock_offset_s must be a number of seconds, not {offset!r}")
    streams_in = obj.get("streams", {})
    if not isinstance(streams_in, dict) or not streams_in:
        raise MapError(file, "[streams.dvl], [streams.water_track] and / or [streams.adcp] must be given")
    streams: dict[str, dict] = {}
    for name, table in streams_in.items():
        if name not in PD0_STREAMS:
            raise MapError(file, f"unknown stream [streams.{name}] (a PD0 file gives {', '.join(PD0_STREAMS)})")
        if not isinstance(table, dict):
            raise MapError(file, f"streams.{name} must be a table")
        bad = sorted(set(table) - STREAM_KEYS[name])
        if bad:
            raise MapError(file, f"unknown key streams.{name}.{bad[0]}")
        cells = table.get("cells")
        if name == "water_track":
            layer = table.get("reference_layer", False)
            if not isinstance(layer, bool):
                raise MapError(file, "streams.water_track.reference_layer must be true or false")
            if (cells is None) == (not layer):
                raise MapError(file, "streams.water_track needs exactly one of reference_layer = true (the "
                                     "bottom-track block's water-mass layer) or cells = [first, last] (profile bins)")
        if cells is not None and not (isinstance(cells, list) and len(cells) == 2
                                      and all(isinstance(c, int) and not isinstance(c, bool) for c in cells)
                                      and 1 <= cells[0] <= cells[1]):
            raise MapError(file, f"streams.{name}.cells must be [first, last] bin numbers from 1, not {cells!r}")
        streams[name] = dict(table)
    sensors = obj.get("sensors", {})
    if not isinstance(sensors, dict) or any(k not in PD0_STREAMS or not isinstance(v, dict) for k, v in sensors.items()):
        raise MapError(file, "[sensors] may hold only [sensors.dvl], [sensors.water_track], [sensors.adcp] tables")
    return PD0Map(Path(str(file)), tuple(float(a) for a in rpy), time_zero, float(offset), streams, dict(sensors))


def _iso_ns(file, value) -> int:
    from datetime import datetime, timezone

    if not isinstance(value, str):
        raise MapError(file, 'pd0.time_zero must be "base", "first_ensemble" or an ISO 8601 time')
    try:
        moment = datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise MapError(file, f'pd0.time_zero {value!r} is not "base", "first_ensemble" or an ISO 8601 time') from None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=timezone.utc)  # the PD0 clock has no zone; documented as UTC
    delta = moment - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (delta.days * 86400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000


# --------------------------------------------------------------------------- reading

def check_framing(path: str | Path) -> tuple[bytes, np.ndarray]:
    """The bytes of the PD0 file ``path`` and the offset of each ensemble, after checking every one.

    An ensemble is the ID 7F 7F, its length n (the bytes before the checksum, little
    endian), n − 4 more bytes, and a 16-bit checksum: the sum of those n bytes modulo
    65536. The file must be whole ensembles end to end. Raises
    :class:`BagImportError` naming the file, the ensemble and its byte offset.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise BagImportError(path, "PD0 file does not exist") from None
    except OSError as exc:
        raise BagImportError(path, f"cannot be read ({exc.strerror})") from None
    if data[:2] != HEADER_ID:
        raise BagImportError(path, "is not a PD0 file (it does not start with the ensemble header 7F 7F)")
    buf = np.frombuffer(data, dtype=np.uint8)
    starts: list[int] = []
    pos, size = 0, len(data)
    while pos < size:  # one step per ensemble (a few per second of log), each vectorised
        k = len(starts) + 1
        if data[pos:pos + 2] != HEADER_ID:
            raise BagImportError(path, f"ensemble {k} at byte {pos} does not start with 7F 7F")
        if pos + 4 > size:
            raise BagImportError(path, f"is truncated: ensemble {k} at byte {pos} has no length")
        n = int.from_bytes(data[pos + 2:pos + 4], "little")
        if n < 6:
            raise BagImportError(path, f"ensemble {k} at byte {pos} states an impossible length {n}")
        if pos + n + 2 > size:
            raise BagImportError(path, f"is truncated: ensemble {k} at byte {pos} needs {n + 2} bytes, "
                                       f"{size - pos} remain")
        stated = int.from_bytes(data[pos + n:pos + n + 2], "little")
        computed = int(buf[pos:pos + n].sum(dtype=np.uint64)) & 0xFFFF
        if stated != computed:
            raise BagImportError(path, f"ensemble {k} at byte {pos} fails its checksum "
                                       f"(stored {stated:#06x}, computed {computed:#06x})")
        starts.append(pos)
        pos += n + 2
    return data, np.asarray(starts, dtype=np.int64)


def read_pd0(path: str | Path):
    """The xarray Dataset dolfyn reads from ``path``: every ensemble, framing checked first."""
    import contextlib
    import io
    import tempfile
    import warnings

    path = Path(path)
    data, starts = check_framing(path)
    from mhkit.dolfyn.io.rdi import read_rdi

    velocity, good = reference_layer(data, starts)
    with tempfile.TemporaryDirectory(prefix="auvgraph-pd0-") as tmp:
        # The reader accepts an ensemble only when another header follows it: give the
        # last one a successor (a copy of itself) and stop it after len(starts).
        copy = Path(tmp) / "ensembles.pd0"
        copy.write_bytes(data + data[int(starts[-1]):])
        try:
            with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
                warnings.simplefilter("ignore")
                ds = read_rdi(str(copy), userdata=False, nens=len(starts))
        except Exception as exc:  # the reader raises many types on a malformed ensemble
            raise BagImportError(path, f"the PD0 reader failed ({type(exc).__name__}: {exc})") from None
    if ds.sizes.get("time", 0) != len(starts):
        raise BagImportError(path, f"the PD0 reader returned {ds.sizes.get('time', 0)} of {len(starts)} ensembles")
    if "vel_bt" in ds:
        dims = ds["vel_bt"].dims
        ds["vel_ref"] = (dims, velocity.astype(np.float32))
        ds["prcnt_gd_ref"] = (dims, good)
    return ds


def reference_layer(data: bytes, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, N) velocity (m/s, NaN for −32768) and (4, N) percent good of the bottom-track block's reference layer.

    dolfyn skips these bytes; the documented bottom-track layout (data type 0600) holds
    the water-mass layer's velocity per beam (or axis) at bytes 51-58 (int16 mm/s) and
    its percent good at bytes 67-70. Ensembles without a bottom-track block get NaN / 0.
    """
    import struct

    n = len(starts)
    velocity = np.full((4, n), np.nan)
    good = np.zeros((4, n), dtype=np.uint8)
    for k, pos in enumerate(starts.tolist()):  # one header per ensemble; a handful of offsets each
        length = int.from_bytes(data[pos + 2:pos + 4], "little")
        count = data[pos + 5]
        if 6 + 2 * count > length:
            continue
        for offset in struct.unpack_from(f"<{count}H", data, pos + 6):
            at = pos + offset
            if data[at:at + 2] == b"\x00\x06" and offset + 70 <= length:
                raw = np.frombuffer(data, dtype="<i2", count=4, offset=at + 50)
                velocity[:, k] = np.where(raw == -32768, np.nan, raw / 1000.0)
                good[:, k] = np.frombuffer(data, dtype=np.uint8, count=4, offset=at + 66)
                break
    return velocity, good


# --------------------------------------------------------------------------- conversion

@dataclass
class PD0Streams:
    """The mission streams of one PD0 file: ``{"dvl": {"t": ..., "vx": ...}, ...}``, its coordinates and size."""

    columns: dict[str, dict[str, np.ndarray]]
    coordinates: str
    ensembles: int


def _instrument_velocity(v4: np.ndarray, coordinates: str, beam_to_inst: np.ndarray) -> np.ndarray:
    """(3, ...) RDI instrument-axis velocities (X, Y, Z) of (4, ...) beam or instrument values.

    Beam values go through dolfyn's 4 × 4 beam-to-instrument matrix (its rows X, Y,
    Z, error velocity); a missing beam makes the result NaN (no three-beam solutions).
    """
    if coordinates == "beam":
        return np.einsum("ij,j...->i...", beam_to_inst[:3].astype(float), v4)
    return v4[:3]


def pd0_streams(ds, pd0map: PD0Map, t0_ns: int | None, file: str | Path = "<pd0>") -> PD0Streams:
    """Convert dolfyn's Dataset ``ds`` to dvl / water_track / adcp columns as ``pd0map`` asks.

    ``t0_ns``: Unix nanoseconds of the mission's t = 0 (None: the first ensemble).
    Validity comes from the file: RDI's −32768 "no velocity" marker on any needed
    beam or axis, a bottom-track beam with range 0 or percent good 0.
    """
    coordinates = str(ds.attrs.get("coord_sys", "")).lower()
    if coordinates not in SUPPORTED_COORDINATES:
        raise BagImportError(file, f"velocities are in {coordinates!r} coordinates; record the DVL in beam or "
                                   "instrument coordinates (EX00xxx or EX01xxx), which need no compass to undo")
    n_beams = int(ds.attrs.get("n_beams", 4))
    if n_beams not in (4, 5):  # a fifth (vertical) beam is read separately and not used here
        raise BagImportError(file, f"the instrument has {n_beams} beams; only four-beam Janus heads are converted")
    M = np.asarray(ds["beam2inst_orientmat"].values, dtype=float)
    R = pd0map.mounting @ RDI_TO_INSTRUMENT          # body ← RDI instrument axes
    look_z = float((pd0map.mounting @ np.array([0.0, 0.0, 1.0]))[2])
    orientation = str(ds.attrs.get("orientation", ""))
    if abs(look_z) > 0.5 and (orientation == "up") != (look_z < 0):
        raise BagImportError(file, f"the file says the transducer faces {orientation}, but pd0.mounting_rpy_deg "
                                   f"{list(pd0map.mounting_rpy_deg)} points it {'down' if look_z > 0 else 'up'}")
    stamps = ds["time"].values.astype("datetime64[ns]")
    if np.isnat(stamps).any():
        k = int(np.flatnonzero(np.isnat(stamps))[0]) + 1
        raise BagImportError(file, f"ensemble {k} has an invalid real-time clock (not a calendar date and time)")
    # The reader goes through float seconds; the clock counts hundredths, so round to them.
    ns = np.round(stamps.astype(np.int64) / CLOCK_RESOLUTION_NS).astype(np.int64) * CLOCK_RESOLUTION_NS
    step = np.diff(ns)
    if (step <= 0).any():
        k = int(np.flatnonzero(step <= 0)[0]) + 1
        raise BagImportError(file, f"the clock {'repeats' if step[k - 1] == 0 else 'runs backward'} at ensemble "
                                   f"{k + 1} ({ns[k - 1] / 1e9:.2f} s then {ns[k] / 1e9:.2f} s)")
    origin_ns = int(ns[0]) if t0_ns is None else int(t0_ns)
    t = (ns - origin_ns) / 1e9 + pd0map.clock_offset_s
    out = PD0Streams({}, coordinates, len(t))

    if "dvl" in pd0map.streams:
        if "vel_bt" not in ds:
            raise BagImportError(file, "has no bottom-track data (data type 0600); remove [streams.dvl] from the map")
        raw = np.asarray(ds["vel_bt"].values, dtype=float)            # (4, N)
        marked = np.isclose(raw, BAD_VELOCITY, atol=5e-4, rtol=0.0) | ~np.isfinite(raw)
        ranges = np.asarray(ds["dist_bt"].values, dtype=float)        # (4, N), 0 = no detection
        if coordinates == "beam":
            ok = ~marked.any(axis=0) & (ranges > 0).all(axis=0)
            if "prcnt_gd_bt" in ds:
                ok &= (np.asarray(ds["prcnt_gd_bt"].values) > 0).all(axis=0)
        else:  # X, Y, Z (the error velocity is absent on three-beam solutions)
            ok = ~marked[:3].any(axis=0)
        v_inst = _instrument_velocity(np.where(marked, np.nan, raw), coordinates, M)
        v_body = -(R @ v_inst)                                        # the vehicle over the sea floor
        with np.errstate(invalid="ignore"):
            hits = ranges > 0
            altitude = np.where(hits.any(axis=0), (ranges * hits).sum(axis=0) / np.maximum(hits.sum(axis=0), 1), np.nan)
        ok &= np.isfinite(v_body).all(axis=0) & np.isfinite(altitude)
        vv = np.where(ok, v_body, np.nan)
        out.columns["dvl"] = dict(t=t, vx=vv[0], vy=vv[1], vz=vv[2], altitude=np.where(ok, altitude, np.nan),
                                  valid=ok.astype(float))

    if pd0map.streams.get("water_track", {}).get("reference_layer"):
        if "vel_ref" not in ds:
            raise BagImportError(file, "has no bottom-track block (data type 0600) with a reference layer; "
                                       "use streams.water_track.cells instead")
        raw = np.asarray(ds["vel_ref"].values, dtype=float)           # (4, N), NaN = −32768
        ok = ~np.isnan(raw).any(axis=0) if coordinates == "beam" else ~np.isnan(raw[:3]).any(axis=0)
        if coordinates == "beam":
            ok &= (np.asarray(ds["prcnt_gd_ref"].values) > 0).all(axis=0)
        v_body = -(R @ _instrument_velocity(raw, coordinates, M))     # the vehicle relative to the layer
        ok &= np.isfinite(v_body).all(axis=0)
        vv = np.where(ok, v_body, np.nan)
        out.columns["water_track"] = dict(t=t, vx=vv[0], vy=vv[1], vz=vv[2], valid=ok.astype(float))

    profile_wanted = "adcp" in pd0map.streams or ("water_track" in pd0map.streams and "water_track" not in out.columns)
    if profile_wanted:
        if "vel" not in ds:
            raise BagImportError(file, "has no water-profile velocities (data type 0100); remove [streams.water_track] "
                                       "and [streams.adcp] from the map")
        raw = np.asarray(ds["vel"].values, dtype=float)               # (4, cells, N), NaN = −32768
        n_cells = raw.shape[1]
        u_body = np.einsum("ij,j...->i...", R, _instrument_velocity(raw, coordinates, M))  # water rel. vehicle
        cell_ok = np.isfinite(u_body).all(axis=0)                     # (cells, N)
        rng = np.asarray(ds["range"].values, dtype=float)

        def bins(name):
            first, last = pd0map.streams[name].get("cells", [1, n_cells])
            if last > n_cells:
                raise BagImportError(file, f"streams.{name}.cells {[first, last]} asks for bin {last}, "
                                           f"but the file has {n_cells} cells")
            return slice(first - 1, last)

        if "water_track" in pd0map.streams and not pd0map.streams["water_track"].get("reference_layer"):
            layer = bins("water_track")
            ok = cell_ok[layer].all(axis=0)
            mean = -u_body[:, layer].mean(axis=1)                      # the vehicle relative to the layer
            vv = np.where(ok, mean, np.nan)
            out.columns["water_track"] = dict(t=t, vx=vv[0], vy=vv[1], vz=vv[2], valid=ok.astype(float))
        if "adcp" in pd0map.streams:
            sel = bins("adcp")
            r = rng[sel]
            c = np.asarray(ds["c_sound"].values, dtype=float)
            if not (np.isfinite(c) & (c > 300)).all():
                raise BagImportError(file, "an ensemble states no speed of sound (needed for the bins' echo times)")
            # One row per (ensemble, bin) at the bin's echo time (docs/conventions.md).
            t_bin = t[None, :] + 2.0 * np.abs(r)[:, None] / c[None, :]   # (bins, N)
            ok = cell_ok[sel]
            u = np.where(ok[None], u_body[:, sel], np.nan)
            number = np.arange(n_cells, dtype=float)[sel] + 1.0
            order = lambda a: np.asarray(a).T.ravel()               # ensemble-major, then bin  # noqa: E731
            shape = t_bin.shape
            out.columns["adcp"] = dict(
                t=order(t_bin), bin=order(np.broadcast_to(number[:, None], shape)),
                range=order(np.broadcast_to((r * look_z)[:, None], shape)),
                ux=order(u[0]), uy=order(u[1]), uz=order(u[2]), valid=order(ok.astype(float)))
            if (np.diff(out.columns["adcp"]["t"]) <= 0).any():
                raise BagImportError(file, "the ensembles come faster than the farthest bin's echo returns; "
                                           "adcp.csv cannot order its rows (limit streams.adcp.cells)")
    return out


# --------------------------------------------------------------------------- import

def import_pd0(pd0_file: str | Path, map_file: str | Path, base: str | Path, out: str | Path,
               overwrite: bool = False, replace: bool = False):
    """Add the streams of ``pd0_file`` (as ``map_file`` says) to the mission ``base``; write ``out``.

    ``base`` is read, never changed (``out`` may name it with ``overwrite``: the
    directory is then replaced atomically). Ensembles outside the base's IMU time
    span are dropped and reported; none inside is an error (check ``time_zero`` and
    ``clock_offset_s``). Streams the base already has are refused unless ``replace``.
    Returns (out, ImportReport); nothing is written on any error.
    """
    import os

    from auvgraph.errors import MissionFormatError
    from auvgraph.io import load_mission
    from auvgraph.io.bags import ImportReport, write_checked_mission
    from auvgraph.io.tables import Manifest, Mission, Table

    pd0_file = Path(pd0_file)
    if os.path.lexists(out) and not overwrite:
        raise FileExistsError(f"{out} exists; choose another --out or pass --force")
    pd0map = load_pd0_map(map_file)
    try:
        mission = load_mission(base)
    except MissionFormatError as exc:
        raise MissionFormatError(exc.file, f"base mission: {exc.problem}", exc.line) from None
    clash = sorted(s for s in pd0map.streams if s in mission.streams)
    if clash and not replace:
        raise BagImportError(pd0_file, f"the base mission already has {', '.join(clash)}; pass --replace to "
                                       "replace it with the PD0 file's")
    if pd0map.time_zero == "base":
        t0 = (mission.manifest.extra.get("import") or {}).get("time_zero_ns")
        if not isinstance(t0, int):
            raise MapError(pd0map.source, f"pd0.time_zero = \"base\", but {base} has no import.time_zero_ns (it was "
                                          "not imported from a log); give an ISO 8601 time or \"first_ensemble\"")
    else:
        t0 = None if pd0map.time_zero == "first_ensemble" else pd0map.time_zero
    ds = read_pd0(pd0_file)
    got = pd0_streams(ds, pd0map, t0, pd0_file)
    report = ImportReport()
    imu_t = mission.imu.t
    streams = dict(mission.streams)
    for name, cols in got.columns.items():
        inside = (cols["t"] >= imu_t[0]) & (cols["t"] <= imu_t[-1])
        if not inside.any():
            raise BagImportError(pd0_file, f"no {name} row falls within the base mission's IMU times "
                                           f"({imu_t[0]:.2f} … {imu_t[-1]:.2f} s; the PD0 rows span "
                                           f"{cols['t'][0]:.2f} … {cols['t'][-1]:.2f} s): check pd0.time_zero "
                                           "and pd0.clock_offset_s")
        if not inside.all():
            report.rejected.append({"stream": name, "topic": pd0_file.name, "rows": int((~inside).sum()),
                                    "reason": "outside the base mission's IMU times"})
        streams[name] = Table(name, {k: np.asarray(v, dtype=float)[inside] for k, v in cols.items()})
        report.counts[name] = int(inside.sum())
    extra = dict(mission.manifest.extra)
    sensors = dict(extra.get("sensors") or {})
    sensors.update(pd0map.sensors)
    if sensors:
        extra["sensors"] = sensors
    extra["import_pd0"] = {"source": pd0_file.name, "map": pd0map.source.name, "coordinates": got.coordinates,
                           "ensembles": got.ensembles, "mounting_rpy_deg": list(pd0map.mounting_rpy_deg),
                           "time_zero_ns": t0, "clock_offset_s": pd0map.clock_offset_s,
                           "instrument": {k: _plain(ds.attrs.get(k)) for k in
                                          ("inst_model", "firmware_ver", "beam_angle", "beam_pattern",
                                           "orientation", "serialnum") if k in ds.attrs},
                           **report.as_dict()}
    manifest = Manifest(mission.manifest.name, {s: f"{s}.csv" for s in streams}, mission.manifest.description,
                        mission.manifest.origin, extra=extra)
    write_checked_mission(Mission(manifest, streams), out, pd0_file, overwrite)
    return Path(out), report


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    return value
