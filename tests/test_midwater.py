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
    assert abs(surge["estimate"] - truth) <= 2.0 * surge["sigma"]
    assert surge["estimate"] < 1.0 - surge["sigma"]


def test_a_calibration_the_data_do_not_show_is_held_at_the_identified_model():
    """The L without water track or ADCP, flown by the unchanged vehicle: the surge scale and the
    sway offset are within 2 σ of the identified model, so they are held there and the track
    re-solved; the heave offset (the baseline is 3.7 cm/s off in heave) is kept. The worst error
    between the fixes is then within 5 % of the fixed model's (measured 0.351 against 0.356 %)
    where the free estimate lost 30 % (0.465 %)."""
    import dataclasses

    from auvgraph.evaluate import between_fix_error
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import build_and_gate, solve_problem

    m = simulate_scenario("midwater-lshape")
    m = Mission(m.manifest, {k: v for k, v in m.streams.items() if k not in ("water_track", "adcp")}, m.root)
    model, options = gavia_baseline(), SmoothOptions()
    base = GraphConfig.from_mission(m, options, model)

    def worst(**change):
        problem, _ = build_and_gate(m, model, dataclasses.replace(base, **change))
        r = solve_problem(m, problem, options)
        assert r.summary["status"] == "ok"
        return between_fix_error(m, r)["pct"], r.summary

    tested, summary = worst()
    fixed, _ = worst(model_calibration=False)
    free, free_summary = worst(model_calibration_min_z=None)
    cal = summary["model_calibration"]
    assert [name for name, c in cal.items() if c["held"]] == ["surge_scale", "sway_offset_mps"]
    for name in ("surge_scale", "sway_offset_mps"):
        assert abs(cal[name]["z"]) < 2.0
        assert cal[name]["value"] == pytest.approx(1.0 if name == "surge_scale" else 0.0, abs=1e-6)
        assert cal[name]["estimate"] == pytest.approx(free_summary["model_calibration"][name]["estimate"], abs=1e-9)
    assert abs(cal["heave_offset_mps"]["z"]) > 2.0 and cal["heave_offset_mps"]["value"] < -0.02
    assert any("held at the identified model" in n for n in summary["notes"])
    assert not any(c["held"] for c in free_summary["model_calibration"].values())
    assert tested <= 1.05 * fixed
    assert tested < 0.9 * free
