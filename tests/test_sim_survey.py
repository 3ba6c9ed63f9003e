"""The survey-day scenario (auvgraph.sim.survey): dives, lanes in bottom lock, surface fixes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvgraph.sim.scenarios import SCENARIOS, simulate_scenario
from auvgraph.sim.survey import SURVEY_ALTITUDE_M, survey_plan

#: a short day for tests: three dives over a 40 m bed (the variants differ only in size)
SHORT = {"duration": 1200.0, "dive_duration": 400.0, "seabed_depth": 40.0, "lane_s": 80.0,
         "cross_s": 20.0, "surface_s": 60.0}


@pytest.fixture(scope="module")
def short_day():
    return simulate_scenario("survey-8h", **SHORT)


@pytest.mark.parametrize("hours", [1, 2, 4, 8])
def test_variants_last_their_duration_with_one_dive_per_dive_duration(hours):
    plan, segments = survey_plan(0.3, 300.0, hours * 3600.0, 3600.0, 120.0, 600.0, 40.0)
    assert sum(leg.duration for leg in plan) == pytest.approx(hours * 3600.0, abs=1e-6)
    dives = [s for s in segments if s["name"].startswith("dive")]
    surfaces = [s for s in segments if s["name"].startswith("surface")]
    assert len(dives) == hours and len(surfaces) == hours + 1
    # segments tile the day: surface, dive, surface, ..., surface-end
    names = [s["name"][:4] for s in segments]
    assert names == ["surf", "dive"] * hours + ["surf"]
    assert all(a["t1"] == pytest.approx(b["t0"]) for a, b in zip(segments, segments[1:]))
    lanes = [leg for leg in plan if leg.name.startswith("lane")]
    assert all(leg.altitude == SURVEY_ALTITUDE_M for leg in lanes)
    # a lawn-mower: consecutive lanes of a dive fly opposite headings
    first = [leg.heading for leg in plan[:len(plan) // hours] if leg.name.startswith("lane")]
    assert len(first) >= 3
    assert all(abs(abs(b - a) - math.pi) < 1e-9 for a, b in zip(first, first[1:]))


def test_too_short_a_dive_is_refused_with_the_reason():
    with pytest.raises(ValueError, match="less than one 600 s lane"):
        simulate_scenario("survey-8h", duration=3600.0, dive_duration=600.0)


def test_registered_with_its_options():
    scenario = SCENARIOS["survey-8h"]
    assert {"duration", "dive_duration", "seabed_depth"} <= set(scenario.options)


def test_gps_at_every_surface_interval_and_bottom_lock_on_the_lanes(short_day):
    m = short_day
    segments = m.manifest.extra["segments"]
    assert m.manifest.extra["simulation"]["dives"] == 3
    gps_t = m.streams["gps"].columns["t"]
    truth = m.streams["truth"].columns
    for seg in segments:
        inside = (gps_t >= seg["t0"]) & (gps_t <= seg["t1"])
        if seg["name"].startswith("surface"):
            # 1 Hz fixes for most of the interval (the vehicle sits at 0.2 m; waves aside)
            assert inside.sum() >= 0.5 * (seg["t1"] - seg["t0"]), seg
        else:
            # no fix while the vehicle is deeper than the GPS limit (0.5 m)
            deep = np.interp(gps_t[inside], truth["t"], truth["down"]) > 0.6
            assert not deep.any(), seg
    dvl = m.streams["dvl"].columns
    plan_t = 0.0
    lane_valid = []
    from auvgraph.sim.survey import build_survey  # the plan the mission flew
    rng = np.random.default_rng(SCENARIOS["survey-8h"].default_seed).spawn(3)[0]
    for leg in build_survey(rng, **SHORT).plan:
        if leg.name.startswith("lane"):
            # after the first 10 s of each lane (settled at 15 m altitude)
            sel = (dvl["t"] >= plan_t + 10.0) & (dvl["t"] <= plan_t + leg.duration)
            lane_valid.append(dvl["valid"][sel])
        plan_t += leg.duration
    assert len(lane_valid) == 3 * 3
    assert np.mean(np.concatenate(lane_valid)) > 0.98
    # the vehicle reaches the survey depth of every dive
    assert truth["down"].max() == pytest.approx(40.0 - SURVEY_ALTITUDE_M, abs=1.5)
