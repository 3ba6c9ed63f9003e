"""Fault injection: pure functions ``Mission -> Mission``, composable with every scenario.

Each function returns a new :class:`~auvgraph.io.tables.Mission` (the input is not
changed) and appends what it did to ``manifest.extra["simulation"]["faults"]`` as
``{"fault": name, ...parameters, ...what was affected}``. Some faults produce files
that break the format on purpose (duplicated IMU rows): they test that the loader
and the estimators' input handling catch them. Randomness comes only
from the ``numpy.random.Generator`` passed in.

    from auvgraph.sim import faults
    m = faults.gps_outliers(faults.imu_gaps(mission, [(60.0, 3.0)]), count=3, rng=rng)
"""

from __future__ import annotations

import copy
import math

import numpy as np

from auvgraph.io.tables import Mission, Table
from auvgraph.sim.vehicle import rotation_nb


def _require(mission: Mission, *streams: str) -> None:
    missing = [s for s in streams if not mission.has(s)]
    if missing:
        raise ValueError(f"mission {mission.name!r} has no {', '.join(missing)} stream for this fault")


def _with(mission: Mission, record: dict, **tables: Table) -> Mission:
    """A copy of ``mission`` with some streams replaced and ``record`` appended."""
    manifest = copy.deepcopy(mission.manifest)
    manifest.extra.setdefault("simulation", {}).setdefault("faults", []).append(record)
    streams = dict(mission.streams)
    streams.update(tables)
    return Mission(manifest, streams, mission.root)


def _copy(table: Table) -> Table:
    return Table(table.name, {k: v.copy() for k, v in table.columns.items()}, table.source)


def _in(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    return (t >= t0) & (t < t1)


def dvl_false_lock(mission: Mission, t0: float, t1: float, rng: np.random.Generator,
                   layer_altitude: float = 12.0, current=None) -> Mission:
    """Between ``t0`` and ``t1`` the DVL "bottom-locks" on a water layer: valid = 1 with
    a velocity close to the water-relative one, R_nbᵀ (v_ground − c(d)) + noise, and an
    altitude of about ``layer_altitude`` m. Needs dvl and truth; ``current(t, depth)`` →
    (N, 3) NED gives c (default: current_truth's profile at its first time, which a slow
    tide barely moves)."""
    _require(mission, "dvl", "truth", *(() if current is not None else ("current_truth",)))
    dvl, tr = _copy(mission.dvl), mission.truth
    sel = _in(dvl.t, t0, t1)
    t = dvl.t[sel]
    interp = lambda name: np.interp(t, tr.t, tr[name])  # noqa: E731
    euler = np.column_stack([interp("roll"), interp("pitch"), interp("yaw")])
    v = np.column_stack([interp("vn"), interp("ve"), interp("vd")])
    depth = interp("down")
    if current is not None:
        c = np.asarray(current(t, depth), dtype=float).reshape(-1, 3)
    else:
        ct = mission.current_truth
        if "t" in ct:   # long form: the profile at the first time
            first = ct["t"] == ct["t"][0]
            prof = {k: ct[k][first] for k in ("depth", "cn", "ce", "cd")}
        else:
            prof = {k: ct[k] for k in ("depth", "cn", "ce", "cd")}
        c = np.column_stack([np.interp(depth, prof["depth"], prof[k]) for k in ("cn", "ce", "cd")])
    rel = np.einsum("kji,kj->ki", rotation_nb(euler), v - c)
    sigma = float(mission.manifest.extra.get("sensors", {}).get("dvl", {}).get("sigma", 0.004))
    rel = np.round(rel + rng.standard_normal(rel.shape) * sigma, 4)
    for k, name in enumerate(("vx", "vy", "vz")):
        dvl.columns[name][sel] = rel[:, k]
    dvl.columns["altitude"][sel] = np.round(layer_altitude + 0.3 * rng.standard_normal(t.size), 3)
    dvl.columns["valid"][sel] = 1.0
    return _with(mission, {"fault": "dvl_false_lock", "t0": t0, "t1": t1, "rows": int(sel.sum()),
                           "layer_altitude": layer_altitude}, dvl=dvl)


def gps_outliers(mission: Mission, count: int, rng: np.random.Generator,
                 magnitude: float = 30.0) -> Mission:
    """``count`` random GPS fixes jump by ``magnitude`` m (a random direction, ±30 %)."""
    _require(mission, "gps")
    gps = _copy(mission.gps)
    rows = np.sort(rng.choice(len(gps), size=min(count, len(gps)), replace=False))
    angle = rng.uniform(0, 2 * math.pi, rows.size)
    size = magnitude * rng.uniform(0.7, 1.3, rows.size)
    gps.columns["north"][rows] = np.round(gps["north"][rows] + size * np.cos(angle), 2)
    gps.columns["east"][rows] = np.round(gps["east"][rows] + size * np.sin(angle), 2)
    return _with(mission, {"fault": "gps_outliers", "magnitude": magnitude,
                           "t": gps.t[rows].tolist()}, gps=gps)


def imu_gaps(mission: Mission, gaps: list[tuple[float, float]]) -> Mission:
    """Remove the IMU samples in each ``(t_start, duration)`` gap (a few seconds)."""
    _require(mission, "imu")
    keep = np.ones(len(mission.imu), bool)
    for start, duration in gaps:
        keep &= ~_in(mission.imu.t, start, start + duration)
    return _with(mission, {"fault": "imu_gaps", "gaps": [list(g) for g in gaps],
                           "removed": int((~keep).sum())}, imu=mission.imu.select(keep))


def duplicate_imu_timestamps(mission: Mission, count: int, rng: np.random.Generator) -> Mission:
    """Repeat ``count`` random IMU rows (same t, same values), as a logger that writes a
    sample twice. The loader drops such exact repeats and lists them in
    ``Mission.load_notes`` (docs/conventions.md, "Units and time")."""
    _require(mission, "imu")
    imu = mission.imu
    rows = np.sort(rng.choice(np.arange(1, len(imu)), size=min(count, len(imu) - 1), replace=False))
    order = np.sort(np.concatenate([np.arange(len(imu)), rows]), kind="stable")
    dup = Table(imu.name, {k: v[order] for k, v in imu.columns.items()}, imu.source)
    return _with(mission, {"fault": "duplicate_imu_timestamps", "t": imu.t[rows].tolist()}, imu=dup)


def stuck_depth(mission: Mission, t0: float, duration: float) -> Mission:
    """The depth sensor repeats its reading at ``t0`` for ``duration`` s."""
    _require(mission, "depth")
    depth = _copy(mission.depth)
    sel = _in(depth.t, t0, t0 + duration)
    if sel.any():
        depth.columns["depth"][sel] = depth["depth"][np.argmax(sel)]
    return _with(mission, {"fault": "stuck_depth", "t0": t0, "duration": duration,
                           "rows": int(sel.sum())}, depth=depth)


def rpm_dropout(mission: Mission, t0: float, duration: float) -> Mission:
    """The RPM log stops for ``duration`` s from ``t0`` (rows removed)."""
    _require(mission, "controls")
    keep = ~_in(mission.controls.t, t0, t0 + duration)
    return _with(mission, {"fault": "rpm_dropout", "t0": t0, "duration": duration,
                           "removed": int((~keep).sum())}, controls=mission.controls.select(keep))


def heading_jumps(mission: Mission, times: list[float]) -> Mission:
    """The attitude's yaw jumps by 2π at each time (alternately +2π and −2π, so the
    heading itself never changes): a wrapping logger or a careless unwrap."""
    _require(mission, "attitude")
    att = _copy(mission.attitude)
    for k, t in enumerate(sorted(times)):
        att.columns["yaw"][att.t >= t] += (2 * math.pi) * (1 if k % 2 == 0 else -1)
    return _with(mission, {"fault": "heading_jumps", "t": sorted(float(t) for t in times)},
                 attitude=att)


FAULTS = {f.__name__: f for f in (dvl_false_lock, gps_outliers, imu_gaps, duplicate_imu_timestamps,
                                  stuck_depth, rpm_dropout, heading_jumps)}
