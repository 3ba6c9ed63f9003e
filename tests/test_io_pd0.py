"""Teledyne RDI PD0 files to dvl, water_track and adcp (auvgraph.io.pd0; docs/import.md).

The PD0 files are written here from the documented ensemble layout (Workhorse
firmware 16.30: header with data-type offsets, fixed leader 59 bytes, variable leader
65, velocity, correlation, echo intensity, percent good, bottom track 85, checksum).
Beam velocities are made from the geometry of a four-beam convex Janus head (beam 3
toward the instrument's x, beam 2 toward its y, 20° from the look axis; positive
toward the transducer), and the expected body velocities are the least-squares
solution of the encoded integers in that geometry, not the package's or dolfyn's
matrices, so a sign or axis error in the conversion or the mounting fails the tests.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mhkit")

from auvgraph.cli.main import main  # noqa: E402
from auvgraph.io import load_mission  # noqa: E402
from auvgraph.io.bagmap import BagImportError, MapError  # noqa: E402
from auvgraph.io.pd0 import check_framing, parse_pd0_map, pd0_streams, read_pd0  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BEAM_ANGLE = math.radians(20.0)
N_CELLS, CELL, BIN1 = 6, 0.5, 1.19
BAD = -32768


def beam_directions(mounting_rpy_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 3) unit vectors of beams 1-4 in the body (FRD), pointing from the transducer into the water."""
    from scipy.spatial.transform import Rotation

    s, c = math.sin(BEAM_ANGLE), math.cos(BEAM_ANGLE)
    inst = np.array([[0, -s, c], [0, s, c], [s, 0, c], [-s, 0, c]])  # beams 1, 2, 3, 4
    R = Rotation.from_euler("ZYX", mounting_rpy_deg[::-1], degrees=True).as_matrix()
    return inst @ R.T


def beam_mm(velocity_toward_water, directions) -> np.ndarray:
    """Beam velocities (mm/s, int) of a velocity whose beam components count positive toward the transducer."""
    return np.round(-(directions @ np.asarray(velocity_toward_water)) * 1000).astype(int)


def rdi_axes_mm(v_body, mounting_rpy_deg) -> np.ndarray:
    """RDI instrument axes (mm/s): X toward beam 2, Y toward beam 3, Z against the look direction."""
    from scipy.spatial.transform import Rotation

    w = Rotation.from_euler("ZYX", mounting_rpy_deg[::-1], degrees=True).as_matrix().T @ v_body
    return np.round(np.array([w[1], w[0], -w[2]]) * 1000).astype(int)


def solve(beams_mm, directions) -> np.ndarray:
    """The velocity (m/s) the encoded beam values state, by least squares in the test's own geometry."""
    return -np.linalg.lstsq(directions, np.asarray(beams_mm) / 1000.0, rcond=None)[0]


# --------------------------------------------------------------------------- the writer

def ensemble(number, when, *, profile_mm, bt_mm, bt_range_cm, ref_mm=(0, 0, 0, 0), coordinates=0x00, up=False,
             bt_percent_good=100, sound_speed=1500) -> bytes:
    """One PD0 ensemble. ``profile_mm`` (cells, 4), ``bt_mm`` and ``ref_mm`` (4,) are the stored values."""
    fixed = bytearray(59)
    struct.pack_into("<H", fixed, 0, 0x0000)
    fixed[2], fixed[3] = 16, 30                               # CPU firmware 16.30 (Workhorse)
    fixed[4] = 0x4B | (0x80 if up else 0)                     # 600 kHz, convex, head attached, up / down
    fixed[5] = 0x41                                           # 20°, four-beam Janus
    fixed[8], fixed[9] = 4, N_CELLS
    struct.pack_into("<HHH", fixed, 10, 1, round(CELL * 100), 88)
    fixed[16], fixed[17], fixed[18], fixed[19] = 1, 64, 5, 0
    struct.pack_into("<H", fixed, 20, 2000)
    fixed[22:25] = bytes([0, 1, 0])                           # one second between ping groups
    fixed[25] = coordinates                                   # EX: bits 4-3 (00 beam, 01 instrument, 11 earth)
    struct.pack_into("<HH", fixed, 32, round(BIN1 * 100), 100)
    fixed[36], fixed[37], fixed[38] = 1, 5, 50
    fixed[52] = 255
    struct.pack_into("<I", fixed, 54, 4242)
    fixed[58] = 20
    rtc = (when[0] % 100, *when[1:])
    var = bytearray(65)
    struct.pack_into("<HH", var, 0, 0x0080, number)
    var[4:11] = bytes(rtc)
    struct.pack_into("<HHHhhhh", var, 14, sound_speed, 123, 9000, 0, 0, 35, 1000)
    var[57] = when[0] // 100
    var[58:65] = bytes(rtc)
    profile = np.asarray(profile_mm, dtype="<i2").reshape(N_CELLS, 4)
    vel = struct.pack("<H", 0x0100) + profile.tobytes()
    corr = struct.pack("<H", 0x0200) + bytes([120] * 4 * N_CELLS)
    echo = struct.pack("<H", 0x0300) + bytes([90] * 4 * N_CELLS)
    good = struct.pack("<H", 0x0400) + bytes([100] * 4 * N_CELLS)
    bt = bytearray(85)
    struct.pack_into("<H", bt, 0, 0x0600)
    struct.pack_into("<4H", bt, 16, *bt_range_cm)
    struct.pack_into("<4h", bt, 24, *bt_mm)
    bt[32:36] = bytes([200] * 4)
    bt[36:40] = bytes([150] * 4)
    bt[40:44] = bytes([bt_percent_good] * 4)
    struct.pack_into("<3H", bt, 44, 10, 20, 60)               # reference layer: min 1 m, 2 … 6 m
    struct.pack_into("<4h", bt, 50, *ref_mm)                  # its velocity per beam (or axis)
    bt[58:62], bt[62:66], bt[66:70] = bytes([110] * 4), bytes([80] * 4), bytes([100] * 4)
    blocks = [bytes(fixed), bytes(var), vel, corr, echo, good, bytes(bt)]
    offsets, pos = [], 6 + 2 * len(blocks)
    for b in blocks:
        offsets.append(pos)
        pos += len(b)
    head = b"\x7f\x7f" + struct.pack("<HBB", pos, 0, len(blocks)) + struct.pack(f"<{len(blocks)}H", *offsets)
    body = head + b"".join(blocks)
    return body + struct.pack("<H", sum(body) & 0xFFFF)


START = (2026, 3, 1, 10, 0, 0, 50)  # 10:00:00.50 UTC
#: The vehicle over ground (body FRD) and the water relative to the vehicle per cell.
V_GROUND = np.array([1.5, 0.1, 0.05])
U_WATER = np.array([[-1.4 - 0.02 * k, 0.2, -0.03] for k in range(N_CELLS)])
U_LAYER = np.array([-1.3, 0.25, -0.02])  # the bottom-track block's water-mass (reference) layer


def survey(n=8, mounting=(0.0, 0.0, 45.0), coordinates="beam", up=False, damage=None):
    """(bytes of a PD0 file, dict of what it encodes) for ``n`` one-second ensembles."""
    d = beam_directions(mounting)
    blobs, truth = [], {"bt": [], "profile": [], "ref": []}
    for k in range(n):
        v = V_GROUND + [0.01 * k, 0, 0]
        bt = beam_mm(-v, d)                                   # the sea floor relative to the instrument
        prof = np.array([beam_mm(u, d) for u in U_WATER])
        ref = beam_mm(U_LAYER, d)                             # the water-mass layer relative to the instrument
        ranges = [1000, 1010, 990, 1005]
        if coordinates == "inst":                             # store X, Y, Z, error (mm/s) instead of beams
            bt = np.r_[rdi_axes_mm(-v, mounting), 0]
            prof = np.array([np.r_[rdi_axes_mm(u, mounting), 0] for u in U_WATER])
            ref = np.r_[rdi_axes_mm(U_LAYER, mounting), 0]
        if damage:
            bt, prof, ranges, ref = damage(k, bt.copy(), prof.copy(), list(ranges), ref.copy())
        truth["bt"].append(bt)
        truth["profile"].append(prof)
        truth["ref"].append(ref)
        blobs.append(ensemble(k + 1, (*START[:5], k, START[6]), profile_mm=prof, bt_mm=bt, bt_range_cm=ranges, ref_mm=ref,
                              coordinates={"beam": 0x00, "inst": 0x08, "earth": 0x18}[coordinates], up=up))
    return b"".join(blobs), truth


def pd0_map(mounting=(0.0, 0.0, 45.0), **streams):
    streams = streams or {"dvl": {}, "water_track": {"cells": [2, 4]}, "adcp": {}}
    return parse_pd0_map({"pd0": {"mounting_rpy_deg": list(mounting), "time_zero": "first_ensemble"},
                          "streams": streams}, "test.toml")


@pytest.fixture(scope="module")
def beam_file(tmp_path_factory):
    data, truth = survey()
    path = tmp_path_factory.mktemp("pd0") / "survey.000"
    path.write_bytes(data)
    return path, truth


@pytest.fixture(scope="module")
def dataset(beam_file):
    return read_pd0(beam_file[0])


# --------------------------------------------------------------------------- velocities and frames

def test_every_ensemble_is_read_with_its_clock(dataset, beam_file):
    _, starts = check_framing(beam_file[0])
    assert len(starts) == 8 and dataset.sizes["time"] == 8    # the last ensemble too
    got = pd0_streams(dataset, pd0_map(), None)
    assert got.coordinates == "beam"
    assert np.array_equal(got.columns["dvl"]["t"], np.arange(8.0))   # 10:00:00.50 + k s, exact to 10 ms


def test_bottom_track_is_the_vehicle_over_ground_in_body_axes(dataset, beam_file):
    _, truth = beam_file
    dvl = pd0_streams(dataset, pd0_map(), None).columns["dvl"]
    d = beam_directions((0.0, 0.0, 45.0))
    for k, bt in enumerate(truth["bt"]):
        # The floor moves toward the transducer as the vehicle moves along a beam: v = −(floor velocity).
        expected = -solve(bt, d)
        got = np.array([dvl["vx"][k], dvl["vy"][k], dvl["vz"][k]])
        assert got == pytest.approx(expected, abs=2e-6)      # float32 inside the reader
        assert got == pytest.approx(V_GROUND + [0.01 * k, 0, 0], abs=2e-3)  # 1 mm/s beam rounding
    assert dvl["valid"].tolist() == [1.0] * 8
    assert dvl["altitude"] == pytest.approx(np.full(8, 10.0125))          # mean of the four beam ranges


def test_profile_and_water_track(dataset, beam_file):
    _, truth = beam_file
    cols = pd0_streams(dataset, pd0_map(), None).columns
    d = beam_directions((0.0, 0.0, 45.0))
    adcp, wt = cols["adcp"], cols["water_track"]
    assert len(adcp["t"]) == 8 * N_CELLS
    expected = np.array([solve(b, d) for b in truth["profile"][3]])          # ensemble 4, every cell
    rows = slice(3 * N_CELLS, 4 * N_CELLS)
    got = np.column_stack([adcp["ux"][rows], adcp["uy"][rows], adcp["uz"][rows]])
    assert got == pytest.approx(expected, abs=2e-6)
    assert got == pytest.approx(U_WATER, abs=2e-3)
    ranges = BIN1 + CELL * np.arange(N_CELLS)
    assert adcp["bin"][rows].tolist() == list(range(1, N_CELLS + 1))
    assert adcp["range"][rows] == pytest.approx(ranges, abs=1e-6)             # down-looking: positive
    assert adcp["t"][rows] == pytest.approx(3.0 + 2 * ranges / 1500.0, abs=1e-9)  # each bin at its echo time
    layer = -expected[1:4].mean(axis=0)                                        # cells 2-4, the vehicle rel. water
    assert [wt["vx"][3], wt["vy"][3], wt["vz"][3]] == pytest.approx(layer, abs=2e-6)


def test_water_track_from_the_reference_layer(dataset, beam_file):
    _, truth = beam_file
    wt = pd0_streams(dataset, pd0_map(water_track={"reference_layer": True}), None).columns["water_track"]
    d = beam_directions((0.0, 0.0, 45.0))
    expected = -solve(truth["ref"][5], d)                                     # the vehicle relative to the layer
    assert [wt["vx"][5], wt["vy"][5], wt["vz"][5]] == pytest.approx(expected, abs=2e-6)       # float32 matrix
    assert expected == pytest.approx(-U_LAYER, abs=2e-3)
    assert wt["valid"].tolist() == [1.0] * 8


@pytest.mark.parametrize("mounting", [(0.0, 0.0, -45.0), (0.0, 0.0, 135.0), (180.0, 0.0, 45.0)])
def test_a_wrong_mounting_gives_a_wrong_velocity(dataset, mounting):
    # The same file read with another mounting is off by far more than the tolerance above:
    # the tests would catch a sign or axis error in the mounting rotation.
    if mounting[0] == 180.0:
        with pytest.raises(BagImportError, match="faces down, but pd0.mounting_rpy_deg"):
            pd0_streams(dataset, pd0_map(mounting), None)
        return
    dvl = pd0_streams(dataset, pd0_map(mounting), None).columns["dvl"]
    assert np.hypot(dvl["vx"][0] - V_GROUND[0], dvl["vy"][0] - V_GROUND[1]) > 1.0


def test_up_looking_adcp_with_a_pitched_mounting(tmp_path):
    mounting = (180.0, 5.0, 0.0)                              # looking up, nose 5° up, beam 3 forward
    data, truth = survey(n=3, mounting=mounting, up=True)
    path = tmp_path / "up.pd0"
    path.write_bytes(data)
    cols = pd0_streams(read_pd0(path), pd0_map(mounting), None).columns
    d = beam_directions(mounting)
    assert [cols["dvl"]["vx"][1], cols["dvl"]["vy"][1], cols["dvl"]["vz"][1]] == pytest.approx(
        -solve(truth["bt"][1], d), abs=2e-6)
    adcp = cols["adcp"]
    got = np.column_stack([adcp["ux"][:N_CELLS], adcp["uy"][:N_CELLS], adcp["uz"][:N_CELLS]])
    assert got == pytest.approx(U_WATER, abs=2e-3)
    look_z = -math.cos(math.radians(5.0))                     # the look axis points up, tilted 5°
    assert adcp["range"][:N_CELLS] == pytest.approx((BIN1 + CELL * np.arange(N_CELLS)) * look_z, abs=1e-6)


def test_instrument_coordinates(tmp_path):
    data, _ = survey(n=3, coordinates="inst")
    path = tmp_path / "inst.pd0"
    path.write_bytes(data)
    got = pd0_streams(read_pd0(path), pd0_map(), None)
    assert got.coordinates == "inst"
    dvl = got.columns["dvl"]
    assert [dvl["vx"][2], dvl["vy"][2], dvl["vz"][2]] == pytest.approx(V_GROUND + [0.02, 0, 0], abs=6e-4)
    adcp = got.columns["adcp"]
    assert [adcp["ux"][0], adcp["uy"][0], adcp["uz"][0]] == pytest.approx(U_WATER[0], abs=6e-4)


def test_validity_comes_from_the_files_flags(tmp_path):
    def damage(k, bt, prof, ranges, ref):
        if k == 1:
            bt[2] = BAD                                       # one beam without bottom lock
        if k == 2:
            ranges[0] = 0                                     # one beam found no bottom
        if k == 3:
            prof[2, 0] = BAD                                  # cell 3 lost on beam 1
        if k == 4:
            prof[5, :] = BAD                                  # cell 6 lost entirely
            ref[1] = BAD                                      # and the reference layer on beam 2
        return bt, prof, ranges, ref

    data, _ = survey(n=6, damage=damage)
    path = tmp_path / "flags.pd0"
    path.write_bytes(data)
    cols = pd0_streams(read_pd0(path), pd0_map(), None).columns
    assert cols["dvl"]["valid"].tolist() == [1, 0, 0, 1, 1, 1]
    assert np.isnan(cols["dvl"]["vx"][1]) and np.isnan(cols["dvl"]["altitude"][2])
    assert cols["water_track"]["valid"].tolist() == [1, 1, 1, 0, 1, 1]   # cell 3 is in the layer 2-4
    valid = cols["adcp"]["valid"].reshape(6, N_CELLS)
    assert valid[3].tolist() == [1, 1, 0, 1, 1, 1] and valid[4].tolist() == [1, 1, 1, 1, 1, 0]
    assert np.isnan(cols["adcp"]["ux"].reshape(6, N_CELLS)[3, 2])
    layer = pd0_streams(read_pd0(path), pd0_map(water_track={"reference_layer": True}), None).columns
    assert layer["water_track"]["valid"].tolist() == [1, 1, 1, 1, 0, 1]


# --------------------------------------------------------------------------- the command

def _base(tmp_path, t0_ns=None) -> Path:
    """tamar-m1 without its DVL streams, as a base mission (optionally with a log clock)."""
    base = tmp_path / "base"
    shutil.copytree(REPO / "datasets" / "tamar-m1", base)
    manifest = json.loads((base / "mission.json").read_text())
    for s in ("dvl", "water_track", "adcp"):
        del manifest["streams"][s]
        (base / f"{s}.csv").unlink()
    if t0_ns is not None:
        manifest["import"] = {"time_zero_ns": t0_ns}
    (base / "mission.json").write_text(json.dumps(manifest))
    return base


def _map_file(tmp_path, time_zero='"2026-03-01T10:00:00Z"', extra="") -> Path:
    path = tmp_path / "rdi.toml"
    path.write_text(f"""[pd0]
mounting_rpy_deg = [0.0, 0.0, 45.0]
time_zero = {time_zero}
clock_offset_s = 0.0
[streams.dvl]
[streams.water_track]
cells = [2, 4]
[streams.adcp]
[sensors.dvl]
sigma = 0.004
{extra}""")
    return path


UNIX_10H = 1772359200 * 10**9  # 2026-03-01T10:00:00Z


def test_cli_adds_the_pd0_streams_to_a_base_mission(tmp_path, beam_file, capsys):
    base = _base(tmp_path, t0_ns=UNIX_10H)
    out = tmp_path / "merged"
    code = main(["import", "pd0", str(beam_file[0]), "--map", str(_map_file(tmp_path, '"base"')),
                 "--mission", str(base), "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    mission, original = load_mission(out), load_mission(base)
    assert np.array_equal(mission.dvl.t, np.arange(8.0) + 0.5)            # 10:00:00.50 on the log clock
    assert mission.dvl["vx"][0] == pytest.approx(V_GROUND[0], abs=2e-3)
    assert len(mission.adcp) == 8 * N_CELLS and len(mission.water_track) == 8
    for name, table in original.streams.items():                          # the base's streams, unchanged
        for col in table.column_names:
            assert np.array_equal(mission.streams[name][col], table[col]), (name, col)
    manifest = json.loads((out / "mission.json").read_text())
    assert manifest["import_pd0"]["coordinates"] == "beam" and manifest["import_pd0"]["ensembles"] == 8
    assert manifest["sensors"]["dvl"] == {"sigma": 0.004}
    assert "wrote" in capsys.readouterr().out


def test_cli_refuses_to_replace_streams_and_clocks_that_miss(tmp_path, beam_file, capsys):
    full = REPO / "datasets" / "tamar-m1"
    out = tmp_path / "out"
    args = ["import", "pd0", str(beam_file[0]), "--mission", str(full), "--out", str(out)]
    assert main([*args, "--map", str(_map_file(tmp_path))]) == 2
    assert "already has adcp, dvl, water_track; pass --replace" in capsys.readouterr().err
    assert main([*args, "--map", str(_map_file(tmp_path)), "--replace"]) == 0
    assert load_mission(out).dvl.t[0] == 0.5
    capsys.readouterr()
    # A clock a day off: no ensemble within the mission's IMU times.
    out2 = tmp_path / "out2"
    late = _map_file(tmp_path, '"2026-02-28T10:00:00Z"')
    assert main(["import", "pd0", str(beam_file[0]), "--map", str(late), "--mission", str(full),
                 "--out", str(out2), "--replace"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no dvl row falls within the base mission's IMU times" in err[0]
    assert not out2.exists()
    # "base" needs a base mission that knows its log clock.
    assert main(["import", "pd0", str(beam_file[0]), "--map", str(_map_file(tmp_path, '"base"')),
                 "--mission", str(full), "--out", str(out2), "--replace"]) == 2
    assert "has no import.time_zero_ns" in capsys.readouterr().err


def _truncated(data):
    return data[:-7]


def _bad_checksum(data):
    flipped = bytearray(data)
    flipped[700] ^= 0x01
    return bytes(flipped)


@pytest.mark.parametrize("spoil, expected", [
    (_truncated, r"is truncated: ensemble 8 at byte \d+ needs \d+ bytes, \d+ remain"),
    (_bad_checksum, r"ensemble \d at byte \d+ fails its checksum"),
    (lambda d: b"$GPGGA,123519,4807.038,N\r\n" + d, r"is not a PD0 file"),
    (lambda d: d + b"\x00\x00", r"ensemble 9 at byte \d+ does not start with 7F 7F"),
])
def test_bad_files_are_one_line_and_write_nothing(tmp_path, beam_file, capsys, spoil, expected):
    import re

    bad = tmp_path / "bad.000"
    bad.write_bytes(spoil(beam_file[0].read_bytes()))
    out = tmp_path / "out"
    assert main(["import", "pd0", str(bad), "--map", str(_map_file(tmp_path)),
                 "--mission", str(_base(tmp_path)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.000" in err[0] and re.search(expected, err[0]), err
    assert not out.exists() and not list(tmp_path.glob(".out*"))


def test_clocks_that_run_backward_or_are_not_dates(tmp_path):
    data, _ = survey(n=3)
    size = len(data) // 3
    path = tmp_path / "backward.pd0"
    path.write_bytes(data[2 * size:] + data[:2 * size])                  # ensembles 3, 1, 2
    with pytest.raises(BagImportError, match=r"the clock runs backward at ensemble 2 \("):
        pd0_streams(read_pd0(path), pd0_map(), None, path)
    data, _ = survey(n=61)                                               # the 61st ensemble says 10:00:60
    path.write_bytes(data)
    with pytest.raises(BagImportError, match="ensemble 61 has an invalid real-time clock"):
        pd0_streams(read_pd0(path), pd0_map(), None, path)


def test_earth_coordinates_are_refused(tmp_path):
    data, _ = survey(n=2, coordinates="earth")
    path = tmp_path / "earth.pd0"
    path.write_bytes(data)
    with pytest.raises(BagImportError, match="'earth' coordinates; record the DVL in beam or instrument"):
        pd0_streams(read_pd0(path), pd0_map(), None)


@pytest.mark.parametrize("obj, expected", [
    ({"streams": {"dvl": {}}}, "pd0.mounting_rpy_deg is missing"),
    ({"pd0": {"mounting_rpy_deg": [0, 0]}, "streams": {"dvl": {}}}, "must be \\[roll, pitch, yaw\\]"),
    ({"pd0": {"mounting_rpy_deg": [0, 0, 0]}, "streams": {"water_track": {}}}, "needs exactly one of reference_layer"),
    ({"pd0": {"mounting_rpy_deg": [0, 0, 0]}, "streams": {"gps": {}}}, "unknown stream"),
    ({"pd0": {"mounting_rpy_deg": [0, 0, 0], "time_zero": "yesterday"}, "streams": {"dvl": {}}}, "ISO 8601"),
])
def test_bad_maps(obj, expected):
    with pytest.raises(MapError, match=expected):
        parse_pd0_map(obj, "m.toml")


def test_shipped_pd0_map_loads():
    from auvgraph.io.pd0 import load_pd0_map

    m = load_pd0_map(REPO / "auvgraph" / "io" / "maps" / "rdi-pd0.toml")
    assert set(m.streams) == {"dvl", "water_track", "adcp"} and m.time_zero == "base"
