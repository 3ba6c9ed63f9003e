"""Mid-water surveys (auvgraph.sim.midwater_scenarios): deterministic, no bottom lock, and the
calibration state recovers a thrust change from the surface fixes and the turns alone."""

import numpy as np
import pytest

from auvgraph.graph.smoother import solve
from auvgraph.graph.streams.controls import velocity_at
from auvgraph.io.mission import Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.midwater_scenarios import MIDWATER_SURVEYS
from auvgraph.sim.scenarios import SCENARIOS, changed_vehicle, simulate_scenario, true_vehicle

SHORT = {"leg_scale": 0.5}     # the L with legs of 210 s and 150 s: a 10-minute mission


def _gaps(mission, gap_s=10.0):
    t = np.asarray(mission.gps.t, dtype=float)
    return [(t[i], t[i + 1]) for i in np.flatnonzero(np.diff(t) > gap_s)]


def test_every_midwater_survey_is_a_registered_scenario():
    for spec in MIDWATER_SURVEYS:
        assert SCENARIOS[spec.name].default_seed == spec.seed


def test_the_short_l_is_simulated_deterministically():
    a = simulate_scenario("midwater-lshape", **SHORT)
    b = simulate_scenario("midwater-lshape", **SHORT)
    assert set(a.streams) == set(b.streams)
    for name in a.streams:
        for column, values in a.streams[name].columns.items():
            np.testing.assert_array_equal(values, b.streams[name][column], err_msg=f"{name}.{column}")
    c = simulate_scenario("midwater-lshape", seed=2, **SHORT)
    assert not np.array_equal(a.truth["north"], c.truth["north"])     # the seed matters


def test_the_survey_never_sees_the_bed_and_surfaces_between_dives():
    m = simulate_scenario("midwater-survey", leg_scale=0.3)
    assert not np.any(np.asarray(m.dvl["valid"]) > 0)                 # 240 m above the bed: no lock
    depth = np.asarray(m.truth["down"])
    assert depth.max() == pytest.approx(60.0, abs=1.5)
    assert len(_gaps(m)) == 3                                          # three dives between fixes
    yaw = np.asarray(m.truth["yaw"])
    assert np.ptp(np.unwrap(yaw)) > np.radians(170.0)                  # it turns


def _level_surge_ratio(mission, vehicle) -> float:
    """u of the true vehicle ÷ u of the identified model on the mission's level legs (same inputs)."""
    t = np.asarray(mission.truth.t, dtype=float)
    level = np.asarray(mission.truth["down"]) > 55.0
    u_true = velocity_at(mission, vehicle, t)[level, 0]
    u_model = velocity_at(mission, gavia_baseline(), t)[level, 0]
    return float(np.mean(u_true) / np.mean(u_model))


def test_the_calibration_recovers_a_thrust_change_on_a_short_l_without_water_track():
    """Thrust −10 %: the level surge drops to ≈ 0.96 of the identified model's (the baseline is
    itself 1 % slow). No DVL lock, no water track, no ADCP: the surface fixes and the turn are
    all the mission has. The estimate must be within its own 2 σ of the truth, its σ well
    inside the prior (the data, not the prior, set it), and far enough from 1 to see the change."""
    vehicle = changed_vehicle(true_vehicle(), thrust_scale=0.9)
    m = simulate_scenario("midwater-lshape", vehicle=vehicle, **SHORT)
    m = Mission(m.manifest, {k: v for k, v in m.streams.items() if k not in ("water_track", "adcp")}, m.root)
    r = solve(m, gavia_baseline(), SmoothOptions())
    assert r.summary["status"] == "ok"
    surge = r.summary["model_calibration"]["surge_scale"]
    truth = _level_surge_ratio(m, vehicle)
    assert 0.95 < truth < 0.97
    assert surge["observed"]
    assert surge["sigma"] < 0.35 * surge["prior_sigma"]
    assert abs(surge["value"] - truth) <= 2.0 * surge["sigma"]
    assert surge["value"] < 1.0 - surge["sigma"]
