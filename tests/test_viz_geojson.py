"""GeoJSON tracks (auvgraph.viz.geojson): WGS-84 lon/lat from local NED metres."""

from __future__ import annotations

import json

import numpy as np
import pytest

from auvgraph.errors import MissionFormatError
from auvgraph.io.results import Result
from auvgraph.io.tables import Manifest, Mission, Origin, Table
from auvgraph.viz import geojson as gj

A, E2 = gj.WGS84_A, gj.WGS84_E2


def meridian_radius(lat_deg: float) -> float:
    s = np.sin(np.radians(lat_deg))
    return A * (1 - E2) / (1 - E2 * s * s) ** 1.5


def prime_vertical_radius(lat_deg: float) -> float:
    s = np.sin(np.radians(lat_deg))
    return A / np.sqrt(1 - E2 * s * s)


def one_point(north, east, down=0.0, origin=Origin(45.0, 10.0)):
    lat, lon, h = gj.ned_to_geodetic(np.array([north]), np.array([east]), np.array([down]), origin)
    return lat[0], lon[0], h[0]


def test_1000_m_north_is_0_008993_degrees():
    lat, lon, _ = one_point(1000.0, 0.0)
    assert lat - 45.0 == pytest.approx(0.008993, abs=1e-5)
    # and exactly 1000 m / M(φ) to first order (the arc of 1000 m on the meridian)
    assert np.radians(lat - 45.0) * meridian_radius(45.0) == pytest.approx(1000.0, abs=0.01)
    assert lon == pytest.approx(10.0, abs=1e-12)


def test_east_scale_uses_the_prime_vertical_radius():
    lat0 = -41.2167
    _, lon, _ = one_point(0.0, 1000.0, origin=Origin(lat0, 146.9))
    arc = np.radians(lon - 146.9) * prime_vertical_radius(lat0) * np.cos(np.radians(lat0))
    assert arc == pytest.approx(1000.0, abs=0.01)


def test_round_trip_under_a_millimetre_over_5_km():
    rng = np.random.default_rng(7)
    ned = np.column_stack([rng.uniform(-5000, 5000, 500), rng.uniform(-5000, 5000, 500), rng.uniform(0, 300, 500)])
    origin = Origin(-41.2167, 146.9)
    lat, lon, h = gj.ned_to_geodetic(ned[:, 0], ned[:, 1], ned[:, 2], origin)
    back = gj.geodetic_to_ned(lat, lon, h, origin)
    assert np.abs(back - ned).max() < 1e-3


def test_straight_down_keeps_latitude_and_longitude():
    lat, lon, h = one_point(0.0, 0.0, down=30.0)
    assert lat == pytest.approx(45.0, abs=1e-12) and lon == pytest.approx(10.0, abs=1e-12)
    assert h == pytest.approx(-30.0, abs=1e-6)


def test_longitude_wraps_at_the_antimeridian():
    _, lon, _ = one_point(0.0, 2000.0, origin=Origin(0.0, 179.99))
    assert -180.0 <= lon < -179.99


def _mission(origin=Origin(-41.2167, 146.9)) -> Mission:
    t = np.arange(5.0)
    z = np.zeros(5)
    truth = Table.from_arrays("truth", t=t, north=100 * t, east=z, down=z, vn=z, ve=z, vd=z, roll=z, pitch=z, yaw=z)
    gps = Table.from_arrays("gps", t=[0.0], north=[0.0], east=[0.0], sigma=[2.0])
    return Mission(Manifest(name="geo", streams={}, origin=origin), {"truth": truth, "gps": gps})


def _result() -> Result:
    t = np.arange(5.0)
    z = np.zeros(5)
    traj = Table.from_arrays("trajectory", t=t, north=1000 * t, east=z + 500, down=5 * t, vn=z, ve=z, vd=z,
                             sigma_north=z, sigma_east=z, sigma_down=z)
    cur = Table.from_arrays("currents", depth=[], cn=[], ce=[], sigma_cn=[], sigma_ce=[])
    return Result(traj, cur, {"method": "graph", "mission": "geo"})


def test_track_feature_is_a_lon_lat_linestring():
    origin = Origin(-41.2167, 146.9)
    feature = gj.track_geojson(_result(), origin)
    assert feature["type"] == "Feature" and feature["geometry"]["type"] == "LineString"
    coords = np.array(feature["geometry"]["coordinates"])
    assert coords.shape == (5, 2)
    lat, lon, _ = gj.ned_to_geodetic(1000 * np.arange(5.0), np.full(5, 500.0), 5 * np.arange(5.0), origin)
    np.testing.assert_allclose(coords[:, 0], lon, atol=1e-8)  # [lon, lat] order (RFC 7946)
    np.testing.assert_allclose(coords[:, 1], lat, atol=1e-8)
    assert feature["properties"]["method"] == "graph"
    assert feature["properties"]["down_m"] == [0.0, 5.0, 10.0, 15.0, 20.0]


def test_write_geojson_collection(tmp_path):
    path = gj.write_geojson(tmp_path / "tracks.geojson", _mission(), [_result()])
    data = json.loads(path.read_text())
    assert data["type"] == "FeatureCollection"
    labels = [f["properties"]["label"] for f in data["features"]]
    assert labels == ["graph", "truth", "gps"]
    assert data["features"][2]["geometry"]["coordinates"] == [[146.9, -41.2167]]


def test_missing_origin_is_a_mission_error():
    with pytest.raises(MissionFormatError, match="origin"):
        gj.write_geojson("unused.geojson", _mission(origin=None), [_result()])


def test_smooth_cli_writes_geojson(tiny_mission, tmp_path):
    from auvgraph.cli.main import main

    out = tmp_path / "tracks.geojson"
    status = main(["smooth", str(tiny_mission), "--out", str(tmp_path / "res"), "--method", "unaided",
                   "--geojson", str(out)])
    assert status == 0
    data = json.loads(out.read_text())
    track = data["features"][0]
    assert track["properties"]["method"] == "unaided" and track["geometry"]["type"] == "LineString"
    lonlat = np.array(track["geometry"]["coordinates"])
    assert np.all(np.abs(lonlat) <= [180, 90])
