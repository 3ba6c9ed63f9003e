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
    ratio = weak["surge_scale"]["estimate"] / nominal["surge_scale"]["estimate"]
    sigma = np.hypot(weak["surge_scale"]["sigma"], nominal["surge_scale"]["sigma"]) / nominal["surge_scale"]["estimate"]
    assert abs(ratio - np.sqrt(0.9)) < 3 * sigma + 0.01
    assert ratio < 0.98   # the change is seen, not left to the prior
    assert weak["surge_scale"]["observed"]


def test_a_trim_change_shows_as_a_heave_offset(nominal):
    trimmed, _ = _calibration(changed_vehicle(true_vehicle(), heave_offset=HEAVE_OFFSET))
    diff = trimmed["heave_offset_mps"]["estimate"] - nominal["heave_offset_mps"]["estimate"]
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


def test_the_calibration_walks_between_blocks_and_each_model_factor_carries_its_own():
    """A(b) per ``model_calibration_block_s``: one prior on A(0), a walk A(b−1) → A(b) of σ walk·√Δt,
    and keyframe k's model-velocity factor on A(block(k)) only (one state for the mission would sit
    in every keyframe's factor, and in every clique an iSAM2 update re-solves)."""
    import dataclasses

    import gtsam

    from auvgraph.graph.assembly import build_graph
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.streams.controls import calibration_blocks
    from factors.keys import A
    from factors.model_velocity import calibration_walk_factor

    m = simulate_scenario("tamar-m3")
    cfg = dataclasses.replace(GraphConfig.from_mission(m, SmoothOptions(), gavia_baseline()),
                              model_calibration_block_s=10.0)
    p = build_graph(m, gavia_baseline(), cfg)
    blocks = calibration_blocks(p.t_kf, cfg)
    assert np.array_equal(p.calibration_of_keyframe, blocks) and blocks[-1] >= 3
    types = np.asarray(p.factor_type)
    assert (types == "model_calibration_prior").sum() == 1
    assert (types == "model_calibration_walk").sum() == len(np.unique(blocks)) - 1
    for i in np.flatnonzero(types == "model_velocity"):
        keys = set(p.graph.at(int(i)).keys())
        k = int(p.factor_step[i])
        assert A(int(blocks[k])) in keys and not any(A(int(b)) in keys for b in np.unique(blocks) if b != blocks[k])
    # the walk's σ: a unit step in each parameter costs (1 / (walk_i √Δt))² / 2
    f = calibration_walk_factor(A(0), A(1), (1e-3, 3e-4, 3e-4), 100.0)
    for i, w in enumerate((1e-3, 3e-4, 3e-4)):
        v = gtsam.Values()
        v.insert(A(0), np.zeros(3))
        v.insert(A(1), 0.01 * np.eye(3)[i])
        assert f.error(v) == pytest.approx(0.5 * (0.01 / (w * 10.0)) ** 2, rel=1e-9)
