"""The model calibrated in the graph (GraphConfig.model_calibration): A(0) = surge scale and
sway/heave offsets, estimated with the track and the currents, reported with its σ."""

import numpy as np
import pytest

from auvgraph.graph.smoother import solve
from auvgraph.io.mission import Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import changed_vehicle, simulate_scenario, true_vehicle

HEAVE_OFFSET = 0.05   # m/s: a trim change since identification (steady w offset −γ6/γ3)


def _calibration(vehicle, drop=()):
    m = simulate_scenario("tamar-m3", vehicle=vehicle)
    if drop:
        m = Mission(m.manifest, {k: v for k, v in m.streams.items() if k not in drop}, m.root)
    r = solve(m, gavia_baseline(), SmoothOptions())
    assert r.summary["status"] == "ok"
    return r.summary["model_calibration"], r.summary


@pytest.fixture(scope="module")
def nominal_run():
    return _calibration(true_vehicle())


@pytest.fixture(scope="module")
def nominal(nominal_run):
    return nominal_run[0]


@pytest.fixture(scope="module")
def nominal_summary(nominal_run):
    return nominal_run[1]


def test_a_weaker_thrust_shows_as_a_smaller_surge_scale(nominal):
    """Thrust −10 %: with quadratic drag the steady surge falls by √0.9 ≈ 0.949 (the
    identified model is the same in both runs, so the ratio of the two estimates is
    what the change did)."""
    weak, _ = _calibration(changed_vehicle(true_vehicle(), thrust_scale=0.9))
    ratio = weak["surge_scale"]["value"] / nominal["surge_scale"]["value"]
    sigma = np.hypot(weak["surge_scale"]["sigma"], nominal["surge_scale"]["sigma"]) / nominal["surge_scale"]["value"]
    assert abs(ratio - np.sqrt(0.9)) < 3 * sigma + 0.01
    assert ratio < 0.98   # the change is seen, not left to the prior
    assert weak["surge_scale"]["observed"]


def test_a_trim_change_shows_as_a_heave_offset(nominal):
    trimmed, _ = _calibration(changed_vehicle(true_vehicle(), heave_offset=HEAVE_OFFSET))
    diff = trimmed["heave_offset_mps"]["value"] - nominal["heave_offset_mps"]["value"]
    sigma = np.hypot(trimmed["heave_offset_mps"]["sigma"], nominal["heave_offset_mps"]["sigma"])
    assert abs(diff - HEAVE_OFFSET) < 3 * sigma + 0.005
    assert trimmed["heave_offset_mps"]["observed"]


def test_without_water_track_the_sway_offset_is_left_to_its_prior():
    """No water track, no ADCP, a straight descent: nothing separates a sway offset from
    the cross-track current, and the summary says so."""
    cal, summary = _calibration(true_vehicle(), drop=("water_track", "adcp"))
    assert not cal["sway_offset_mps"]["observed"]
    assert cal["sway_offset_mps"]["sigma"] == pytest.approx(cal["sway_offset_mps"]["prior_sigma"], rel=0.1)
    assert any("sway_offset_mps not observed" in n for n in summary["notes"])


def test_a_static_current_leaves_the_depth_uniform_part_flat(nominal_summary):
    """tamar-m3's current does not change in time: the summary's depth-uniform part T
    stays near zero and its rate inside the prior's 1 σ, 1e-4 m/s² (measured 5e-5: the
    model error at the ends; npsauv-growing's tide grows 6e-4 m/s²)."""
    common = nominal_summary["common_current"]
    assert common["blocks"] >= 5
    assert common["max_speed_mps"] < 0.05
    for rate in common["rate_mps2"].values():
        assert np.hypot(*rate) < 1e-4
