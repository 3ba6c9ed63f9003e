"""The comparison methods (dvl, water-track, model-aided, unaided) on simulated Tamar descents."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from auvgraph.baselines import comparison
from auvgraph.baselines.common import rotation_body_to_ned
from auvgraph.errors import InsufficientDataError
from auvgraph.evaluate import solution_metrics
from auvgraph.io.tables import CURRENT_COLUMNS, Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import simulate_scenario

MODEL = gavia_baseline()
OPTIONS = SmoothOptions()


@pytest.fixture(scope="module")
def m5():
    """Tamar M5 (mean flow 0.71 m/s), DVL lock only in the last metres; short level run."""
    return simulate_scenario("tamar-m5", level_run=10.0)


@pytest.fixture(scope="module")
def m5_locked():
    """The same descent with a DVL that bottom-locks from the surface (range 100 m)."""
    return simulate_scenario("tamar-m5", level_run=10.0, dvl={"max_range": 100.0})


def _without(mission: Mission, *streams: str) -> Mission:
    keep = {k: v for k, v in mission.streams.items() if k not in streams}
    manifest = dataclasses.replace(mission.manifest, streams={k: f"{k}.csv" for k in keep})
    return Mission(manifest, keep, mission.root)


def _current_drift(mission: Mission, t0: float, t1: float) -> float:
    """|∫ c dt| (m) of the true current along the true track between t0 and t1."""
    tr, ct = mission.truth, mission.current_truth
    sel = (tr.t >= t0) & (tr.t <= t1)
    c = np.column_stack([np.interp(tr["down"][sel], ct["depth"], ct[k]) for k in ("cn", "ce")])
    return float(np.linalg.norm(np.trapezoid(c, tr.t[sel], axis=0)))


def test_rotation_and_gravity_conventions():
    R = rotation_body_to_ned(np.array([0.0]), np.array([np.radians(30)]), np.array([np.pi / 2]))[0]
    # nose 30° up, heading east: body x points east and up (negative down)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, np.cos(np.radians(30)), -0.5], atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_dvl_locked_throughout_is_accurate(m5_locked):
    res = comparison.solve_dvl(m5_locked, MODEL, OPTIONS)
    m = solution_metrics(m5_locked, res)
    # Only the GPS start error remains: 2 m fixes, ~20 in the window -> ≈0.5 m per axis;
    # the bottom track (σ 0.004 m/s) adds centimetres.
    assert m["final_error_m"] < 3.0
    assert m["velocity_rms_mps"] < 0.05
    assert res.summary["aided_fraction"] > 0.95
    assert np.isnan(res.trajectory["sigma_north"]).all()


def test_model_aided_ignores_the_current(m5):
    res = comparison.solve_model_aided(m5, MODEL, OPTIONS)
    m = solution_metrics(m5, res)
    t_d, t_lock = res.summary["descent_start_s"], res.summary["bottom_lock_s"]
    assert t_lock is not None and t_lock > t_d + 20
    drift = _current_drift(m5, t_d, t_lock)
    # the final error is the current's drift over the descent, give or take the model's
    # 0.13 m/s over the descent and the start error
    assert abs(m["final_error_m"] - drift) < 0.13 * (t_lock - t_d) + 3.0
    assert res.summary["imu_rejected_fraction"] > 0.05  # the OR gate is on by default
    assert len(res.currents) == 0 and set(res.currents.column_names) == set(CURRENT_COLUMNS)


def test_water_track_does_not_recover_the_current(m5):
    res = comparison.solve_water_track(m5, MODEL, OPTIONS)
    m = solution_metrics(m5, res)
    drift = _current_drift(m5, res.summary["descent_start_s"], res.summary["bottom_lock_s"])
    assert m["final_error_m"] > 0.3 * drift
    assert 0.8 < res.summary["aided_fraction"] < 1.0  # the simulated water track drops out
    assert len(res.currents) == 0


def test_ordering_on_a_strong_current_descent(m5):
    pct = {name: solution_metrics(m5, solve(m5, MODEL, OPTIONS))["final_error_pct_distance"]
           for name, solve in (("model-aided", comparison.solve_model_aided),
                               ("water-track", comparison.solve_water_track),
                               ("unaided", comparison.solve_unaided))}
    assert pct["model-aided"] < pct["unaided"]
    assert pct["water-track"] < pct["unaided"]


def test_unaided_uses_neither_dvl_nor_model(m5):
    a = comparison.solve_unaided(m5, MODEL, OPTIONS)
    b = comparison.solve_unaided(_without(m5, "dvl", "water_track", "controls"), None, OPTIONS)
    np.testing.assert_array_equal(a.trajectory["north"], b.trajectory["north"])


def test_every_method_starts_from_the_same_gps_state(m5):
    starts = [solve(m5, MODEL, OPTIONS).trajectory for solve in
              (comparison.solve_dvl, comparison.solve_water_track, comparison.solve_model_aided,
               comparison.solve_unaided)]
    for traj in starts[1:]:
        assert traj.t[0] == starts[0].t[0]
        assert traj["north"][0] == starts[0]["north"][0] and traj["vn"][0] == starts[0]["vn"][0]
    # and that state is the truth's within the GPS fit's uncertainty
    tr = m5.truth
    t0 = starts[0].t[0]
    err = np.hypot(starts[0]["north"][0] - np.interp(t0, tr.t, tr["north"]),
                   starts[0]["east"][0] - np.interp(t0, tr.t, tr["east"]))
    assert err < 3.0


def test_imu_gate_option(m5):
    off = comparison.solve_model_aided(m5, MODEL, SmoothOptions(imu_gate="none"))
    assert off.summary["imu_rejected_fraction"] == 0.0
    raw = solution_metrics(m5, comparison.solve_unaided(m5, MODEL, OPTIONS))
    gated = solution_metrics(m5, comparison.solve_unaided(m5, MODEL, SmoothOptions(imu_gate="thesis")))
    # the simulated IMU has outliers: the OR gate helps the free-inertial solution
    assert gated["velocity_rms_mps"] < raw["velocity_rms_mps"]


def test_missing_streams_are_input_errors(m5):
    with pytest.raises(InsufficientDataError, match="water_track"):
        comparison.solve_water_track(_without(m5, "water_track"), MODEL, OPTIONS)
    with pytest.raises(InsufficientDataError, match="dvl"):
        comparison.solve_dvl(_without(m5, "dvl"), MODEL, OPTIONS)
    with pytest.raises(InsufficientDataError, match="gps"):
        comparison.solve_unaided(_without(m5, "gps"), MODEL, OPTIONS)


def test_one_hour_of_100_hz_data_takes_seconds():
    # the preparation and filter are vectorised / tight loops: time a synthetic hour
    import time

    from auvgraph.io.tables import Manifest, Table

    t = np.arange(0.0, 3600.0, 0.01)
    z = np.zeros_like(t)
    streams = {
        "imu": Table.from_arrays("imu", t=t, fx=z, fy=z, fz=z - 9.81, wx=z, wy=z, wz=z),
        "attitude": Table.from_arrays("attitude", t=t[::4], roll=z[::4], pitch=z[::4], yaw=z[::4]),
        "depth": Table.from_arrays("depth", t=t[::100], depth=np.minimum(t[::100] - 30.0, 200.0).clip(0)),
        "gps": Table.from_arrays("gps", t=t[:3000:100], north=t[:3000:100], east=z[:3000:100],
                                 sigma=z[:3000:100] + 2.0),
    }
    mission = Mission(Manifest("hour", {k: f"{k}.csv" for k in streams}), streams)
    start = time.perf_counter()
    res = comparison.solve_unaided(mission, None, OPTIONS)
    assert time.perf_counter() - start < 10.0
    assert len(res.trajectory) > 5 * 3500
    # a vehicle at rest after the surface run at 1 m/s: free inertial keeps 1 m/s north
    assert res.trajectory["vn"][-1] == pytest.approx(1.0, abs=0.05)


def test_start_state_ignores_gps_outliers(m5):
    gps = m5.gps
    t_d = comparison.solve_unaided(m5, MODEL, OPTIONS).trajectory.t[0]
    rows = np.flatnonzero(gps.t <= t_d)[-8:-6]  # two fixes inside the surface window
    north = gps["north"].copy()
    north[rows] += 30.0
    bad_gps = type(gps)("gps", {**gps.columns, "north": north})
    bad = Mission(m5.manifest, {**m5.streams, "gps": bad_gps})
    clean = comparison.solve_unaided(m5, MODEL, OPTIONS).trajectory
    spoilt = comparison.solve_unaided(bad, MODEL, OPTIONS).trajectory
    # with the two fixes dropped the start moves by much less than 2/20 of 30 m
    assert abs(spoilt["north"][0] - clean["north"][0]) < 1.0
    assert abs(spoilt["vn"][0] - clean["vn"][0]) < 0.1
