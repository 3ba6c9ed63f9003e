"""Tracks as GeoJSON (RFC 7946): WGS-84 longitude / latitude from local NED metres.

Local NED coordinates are read as the tangent plane at the mission origin
(``mission.json`` ``origin``, on the WGS-84 ellipsoid, height 0): a point
p = (north, east, down) is at ECEF

    r = r₀ + R_ne(φ₀, λ₀) · p,   R_ne = [n̂ ê d̂] (the NED axes of the origin in ECEF),
    r₀ = ((N₀ + 0) cos φ₀ cos λ₀, N₀ cos φ₀ sin λ₀, N₀ (1 − e²) sin φ₀),  N₀ = a / √(1 − e² sin² φ₀),

and r is converted back to geodetic latitude, longitude and height by a fixed-point
iteration on the latitude (five passes: below a micrometre near the surface). This
conversion is exact for the tangent-plane reading of NED, so over a few km the only
difference from other readings of "local metres" is the model itself: an
equirectangular approximation with the origin's radii of curvature differs from it by
up to ~3 m at 5 km north and 5 km east (the longitude scale changes with latitude),
which is why it is not used. A point 1000 m north of the origin lies 1000 m / M(φ₀)
north (M the meridian radius): 0.008998° at 45° latitude (0.008993° on a 6371 km sphere).

GeoJSON positions are [longitude, latitude] (in that order); depth is kept in each
feature's ``properties`` (``down_m``), not as a third coordinate, because RFC 7946
heights are above the ellipsoid.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from auvgraph.errors import MissionFormatError
from auvgraph.io.results import Result
from auvgraph.io.tables import Mission, Origin, Table

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

#: Decimal places of the written degrees (1e-8° ≈ 1 mm).
COORDINATE_DECIMALS = 8


def _ned_axes_ecef(lat: float, lon: float) -> np.ndarray:
    """3×3 matrix whose columns are the north, east, down unit vectors at (lat, lon), in ECEF."""
    sp, cp, sl, cl = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    north = [-sp * cl, -sp * sl, cp]
    east = [-sl, cl, 0.0]
    down = [-cp * cl, -cp * sl, -sp]
    return np.column_stack([north, east, down])


def geodetic_to_ecef(lat: np.ndarray, lon: np.ndarray, height: np.ndarray) -> np.ndarray:
    """ECEF (N, 3) metres of geodetic latitude, longitude (radians) and ellipsoidal height."""
    lat, lon, height = np.broadcast_arrays(np.asarray(lat, float), np.asarray(lon, float),
                                           np.asarray(height, float))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.column_stack([(n + height) * np.cos(lat) * np.cos(lon),
                            (n + height) * np.cos(lat) * np.sin(lon),
                            (n * (1.0 - WGS84_E2) + height) * np.sin(lat)])


def ecef_to_geodetic(xyz: np.ndarray, iterations: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude, longitude (radians) and height of ECEF points (fixed point on latitude).

    tan φ = z / (p (1 − e² N/(N + h))), h = p / cos φ − N, p = √(x² + y²).
    """
    xyz = np.atleast_2d(np.asarray(xyz, dtype=float))
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    height = np.zeros_like(p)
    for _ in range(iterations):
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        height = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + height)))
    return lat, lon, height


def ned_to_geodetic(north: np.ndarray, east: np.ndarray, down: np.ndarray,
                    origin: Origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latitude, longitude (degrees) and height (m) of local NED points (module docstring)."""
    lat0, lon0 = np.radians(origin.lat), np.radians(origin.lon)
    r0 = geodetic_to_ecef(lat0, lon0, 0.0)[0]
    ned = np.column_stack([north, east, down]).astype(float)
    ecef = r0 + ned @ _ned_axes_ecef(lat0, lon0).T
    lat, lon, height = ecef_to_geodetic(ecef)
    lon = (np.degrees(lon) + 180.0) % 360.0 - 180.0
    return np.degrees(lat), lon, height


def geodetic_to_ned(lat_deg: np.ndarray, lon_deg: np.ndarray, height: np.ndarray,
                    origin: Origin) -> np.ndarray:
    """(N, 3) local NED metres of geodetic points (degrees, metres): the inverse of the above."""
    lat0, lon0 = np.radians(origin.lat), np.radians(origin.lon)
    r0 = geodetic_to_ecef(lat0, lon0, 0.0)[0]
    ecef = geodetic_to_ecef(np.radians(lat_deg), np.radians(lon_deg), height)
    return (ecef - r0) @ _ned_axes_ecef(lat0, lon0)


def _line_feature(table: Table, origin: Origin, properties: dict) -> dict:
    finite = np.isfinite(table["north"]) & np.isfinite(table["east"]) & np.isfinite(table["down"])
    table = table.select(finite)
    lat, lon, _ = ned_to_geodetic(table["north"], table["east"], table["down"], origin)
    coords = np.column_stack([lon, lat]).round(COORDINATE_DECIMALS).tolist()
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": {**properties, "t": table.t.tolist(),
                       "down_m": np.round(table["down"], 4).tolist()},
    }


def track_geojson(result: Result, origin: Origin) -> dict:
    """A GeoJSON Feature: the result's track as a WGS-84 LineString [lon, lat].

    ``properties`` carry the method, the mission, the time and depth of every vertex.
    """
    if len(result.trajectory) < 2:
        raise ValueError("a LineString needs at least two trajectory rows")
    props = {"method": result.method, "mission": str(result.summary.get("mission", ""))}
    return _line_feature(result.trajectory, origin, props)


def mission_geojson(mission: Mission, results: Sequence[Result],
                    labels: Sequence[str] | None = None) -> dict:
    """A FeatureCollection of every result's track, the truth track and the GPS fixes."""
    origin = mission_origin(mission)
    names = list(labels) if labels is not None else [r.method for r in results]
    features = []
    for name, result in zip(names, results):
        feature = track_geojson(result, origin)
        feature["properties"]["label"] = name
        features.append(feature)
    if mission.has("truth") and len(mission.truth) >= 2:
        features.append(_line_feature(mission.truth, origin, {"label": "truth", "mission": mission.name}))
    if mission.has("gps") and len(mission.gps):
        gps = mission.gps
        lat, lon, _ = ned_to_geodetic(gps["north"], gps["east"], np.zeros(len(gps)), origin)
        features.append({
            "type": "Feature",
            "geometry": {"type": "MultiPoint",
                         "coordinates": np.column_stack([lon, lat]).round(COORDINATE_DECIMALS).tolist()},
            "properties": {"label": "gps", "t": gps.t.tolist()},
        })
    return {"type": "FeatureCollection", "features": features}


def mission_origin(mission: Mission) -> Origin:
    """The mission's WGS-84 origin; GeoJSON cannot be written without it."""
    if mission.manifest.origin is None:
        where = (mission.root / "mission.json") if mission.root is not None else "mission.json"
        raise MissionFormatError(where, "has no \"origin\"; GeoJSON needs the WGS-84 position of north = east = 0")
    return mission.manifest.origin


def write_geojson(path: str | Path, mission: Mission, results: Sequence[Result],
                  labels: Sequence[str] | None = None) -> Path:
    """Write :func:`mission_geojson` to ``path`` (UTF-8 JSON)."""
    path = Path(path)
    collection = mission_geojson(mission, results, labels)
    path.write_text(json.dumps(collection, separators=(",", ":")) + "\n", encoding="utf-8")
    return path
