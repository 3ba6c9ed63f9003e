"""The thesis pipeline: Algorithm 1 (flow-profile smoother) and blocks 1–5 on a simulated descent."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auvgraph.baselines import comparison, thesis
from auvgraph.baselines.common import BaselineConfig
from auvgraph.baselines.thesis import flow_profile_smoother, rate_limit_backward, rate_limit_forward
from auvgraph.evaluate import solution_metrics
from auvgraph.io.tables import Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import simulate_scenario

THR = 0.001  # m/s per step (thesis §5.3.5)


def test_forward_pass_limits_every_step_and_follows_a_slow_profile():
    n = 400
    truth = 0.2 + 0.0005 * np.arange(n + 1)  # changes by half the limit per step
    raw = np.column_stack([truth, -truth])
    spikes = [50, 51, 200, 333]
    raw[spikes] += 0.5  # outliers in the raw water velocity
    c, triggered = rate_limit_forward(raw, raw[0] * 0 + [0.2, -0.2], THR)
    steps = np.abs(np.diff(c, axis=0))
    assert steps.max() <= THR + 1e-15
    # During a spike of m samples the estimate moves by at most m·(THR + slope) from the
    # truth (here m = 2), and it is back on the truth once it has closed that gap at
    # (THR − slope) per step: 2·0.0015 / 0.0005 = 6 steps.
    dev = np.abs(c - np.column_stack([truth, -truth]))
    assert dev.max() <= 2 * (THR + 0.0005) + 1e-12
    for k in (51, 200, 333):
        assert dev[k + 7:k + 20].max() <= 1e-12
    assert triggered[spikes].all()
    assert not triggered[:50].any()


def test_step_down_is_clamped_down_not_up():
    # Algorithm 1 as printed adds the threshold after a fall; the clamp subtracts it.
    c, _ = rate_limit_forward(np.array([[0.0], [-0.5]]), np.array([0.0]), THR)
    assert c[1, 0] == pytest.approx(-THR)
    b, _ = rate_limit_backward(np.array([[0.0], [0.3]]), np.array([0.3]), THR, stop=0)
    assert b[0, 0] == pytest.approx(0.3 - THR)


def test_passes_meet_in_the_middle_and_correct_the_end():
    n = 400
    truth = np.full((n + 1, 2), [0.30, -0.10])
    raw = truth.copy()
    raw[n // 2 + 40:] += [0.05, 0.02]  # the block-3 current drifts late in the descent
    profile = flow_profile_smoother(raw, truth[0], truth[n], THR)
    assert profile.valid and profile.mode == "forward-backward"
    assert profile.mismatch <= THR
    # the back correction pulls the end to the DVL value with slope ≤ THR per step
    np.testing.assert_allclose(profile.current[n], truth[n], atol=1e-12)
    assert np.abs(np.diff(profile.current, axis=0)).max() <= THR + 1e-12
    # 0.05 m/s needs 50 steps at 0.001 m/s per step: the last 50 steps are corrected
    assert np.max(np.abs(profile.current[: n - 50] - profile.forward[: n - 50])) <= 1e-12
    assert np.max(np.abs(profile.current[n - 50 + 1:] - truth[n - 50 + 1:])) < np.max(
        np.abs(profile.forward[n - 50 + 1:] - truth[n - 50 + 1:]))
    # before n/2 the profile is the forward pass
    np.testing.assert_array_equal(profile.current[: n // 2], profile.forward[: n // 2])


def test_falls_back_when_the_passes_do_not_meet():
    n = 400
    raw = np.full((n + 1, 2), 0.1)
    lock = np.array([1.1, 0.1])  # 1 m/s off: 1000 steps at the limit, more than n/2 = 200
    profile = flow_profile_smoother(raw, raw[0], lock, THR)
    assert not profile.valid
    assert profile.mode == "fallback-block3"
    assert profile.mismatch == pytest.approx(1.0 - (n - n // 2) * THR, abs=1e-9)


def test_forward_only_without_bottom_lock():
    raw = np.linspace(0.0, 0.05, 101)[:, None]
    profile = flow_profile_smoother(raw, np.array([0.0]), None, THR)
    assert profile.mode == "forward-only" and profile.valid
    np.testing.assert_array_equal(profile.current, profile.forward)


def _v_profile(c_surface: float, c_lock: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1 by hand when the raw (block-3) current is 0 all the way down.

    Forward: from c_surface towards 0 at THR per step. Backward from c_lock at step n,
    towards the forward pass at THR per step, down to n/2 (it meets it where both are 0).
    """
    k = np.arange(n + 1)
    forward = np.sign(c_surface) * np.maximum(abs(c_surface) - k * THR, 0.0)
    backward = np.sign(c_lock) * np.maximum(abs(c_lock) - (n - k) * THR, 0.0)
    half = n // 2
    # where the backward pass has reached 0 it follows the forward pass (also 0 there, or
    # it would have met it earlier); that holds when the forward pass is 0 from n/2 on
    assert abs(c_surface) <= half * THR
    return forward, np.where(k < half, forward, backward)


@pytest.mark.parametrize("n", [600, 601])
def test_v_shaped_profile_between_the_anchors_is_known(n):
    # block 3 has converged to the model: the raw current is 0; anchors of opposite sign
    raw = np.zeros((n + 1, 2))
    surface, lock = np.array([0.30, -0.10]), np.array([0.25, -0.20])
    profile = flow_profile_smoother(raw, surface, lock, THR)
    for axis in (0, 1):
        forward, expected = _v_profile(surface[axis], lock[axis], n)
        np.testing.assert_allclose(profile.forward[:, axis], forward, atol=1e-12)
        np.testing.assert_allclose(profile.current[:, axis], expected, atol=1e-12)
    assert profile.valid and profile.mismatch <= 1e-12


@pytest.mark.parametrize("extra_steps, valid", [(0, True), (1, True), (2, False), (100, False)])
def test_validity_is_the_gap_at_half_way_against_the_threshold(extra_steps, valid):
    # forward reaches 0 exactly at n/2; the backward pass from c_lock has n − n/2 steps:
    # it arrives at n/2 with c_lock − (n − n/2)·THR = extra_steps·THR still to go
    n = 600
    raw = np.zeros((n + 1, 1))
    surface = np.array([(n // 2) * THR])
    lock = np.array([(n - n // 2 + extra_steps) * THR])
    profile = flow_profile_smoother(raw, surface, lock, THR)
    assert profile.mismatch == pytest.approx(extra_steps * THR, abs=1e-12)
    assert profile.valid is valid
    assert profile.mode == ("forward-backward" if valid else "fallback-block3")


# --- the whole pipeline on a simulated strong-current descent ----------------------------
MODEL = gavia_baseline()


@pytest.fixture(scope="module")
def m5():
    return simulate_scenario("tamar-m5", level_run=10.0)


def test_thesis_beats_model_aided_in_a_strong_current(m5):
    res = thesis.solve(m5, MODEL, SmoothOptions())
    ref = comparison.solve_model_aided(m5, MODEL, SmoothOptions())
    mt, mr = solution_metrics(m5, res), solution_metrics(m5, ref)
    assert res.summary["flow_profile"] == "forward-backward"
    assert mt["final_error_pct_distance"] < 0.6 * mr["final_error_pct_distance"]
    assert mt["velocity_rms_mps"] < mr["velocity_rms_mps"]
    # Algorithm 1's profile is bounded by the true current's magnitude (mean flow 0.71 m/s):
    # a profile of zeros would score ≈ 0.7
    assert mt["current_rms_mps"] < 0.5
    # the surface current from GPS − model is the true surface current within the GPS
    # velocity's uncertainty (≈ 0.07 m/s per axis) plus the model's error
    ct = m5.current_truth
    c_surface = np.array([ct["cn"][0], ct["ce"][0]])
    assert np.linalg.norm(np.array(res.summary["surface_current_ne"]) - c_surface) < 0.3
    assert np.linalg.norm(np.array(res.summary["lock_current_ne"]) -
                          [np.interp(26.0, ct["depth"], ct["cn"]), np.interp(26.0, ct["depth"], ct["ce"])]) < 0.1


def test_currents_table_is_one_metre_bins_of_the_descent(m5):
    res = thesis.solve(m5, MODEL, SmoothOptions())
    cur = res.currents
    depth = cur["depth"]
    assert len(cur) >= 20  # a 27 m descent
    np.testing.assert_allclose(np.diff(depth), 1.0)
    np.testing.assert_allclose(depth % 1.0, 0.5)
    assert np.isnan(cur["sigma_cn"]).all() and np.isnan(cur["sigma_ce"]).all()
    assert depth.max() < m5.truth["down"].max() + 1.0


def test_falls_back_to_block_3_when_the_passes_cannot_meet(m5):
    config = BaselineConfig(flow_threshold=1e-6)  # the back correction can hardly move
    res = thesis.solve(m5, MODEL, SmoothOptions(), config)
    assert res.summary["flow_profile"] == "fallback-block3"
    ref = comparison.solve_model_aided(m5, MODEL, SmoothOptions(), config)
    np.testing.assert_array_equal(res.trajectory["north"], ref.trajectory["north"])


def test_without_dvl_only_the_forward_pass(m5):
    keep = {k: v for k, v in m5.streams.items() if k != "dvl"}
    mission = Mission(dataclasses.replace(m5.manifest, streams={k: f"{k}.csv" for k in keep}), keep)
    res = thesis.solve(mission, MODEL, SmoothOptions())
    assert res.summary["flow_profile"] == "forward-only"
    assert res.summary["bottom_lock_s"] is None
    assert np.isfinite(res.trajectory["north"]).all()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 300), offset=st.floats(-0.5, 0.5))
def test_profile_steps_are_limited_for_any_input(seed, n, offset):
    rng = np.random.default_rng(seed)
    raw = np.cumsum(rng.normal(0.0, 0.003, (n + 1, 2)), axis=0)
    profile = flow_profile_smoother(raw, raw[0], raw[-1] + offset, THR)
    steps = np.abs(np.diff(profile.current, axis=0))
    half = n // 2
    away = np.delete(steps, half - 1, axis=0)  # the step into n/2 joins the two passes
    assert away.max() <= THR * (1 + 1e-9)
    if profile.valid:
        assert steps[half - 1].max() <= 2 * THR * (1 + 1e-9)
        np.testing.assert_allclose(profile.current[-1], raw[-1] + offset)
    assert profile.valid == (profile.mismatch <= THR * (1 + 1e-9))


def test_sigma_ins_from_the_sensors_block(m5):
    from auvgraph.baselines.common import config_for_mission, ins_sigma_from_sensors

    sensors = m5.manifest.extra["sensors"]
    tilt = max(sensors["attitude"]["sigma_roll"], sensors["attitude"]["sigma_pitch"])
    expected = ins_sigma_from_sensors(sensors["imu"]["accel_noise_density"], 25.0, tilt)
    assert config_for_mission(m5).sigma_ins == pytest.approx(expected)  # the default
    assert config_for_mission(m5).sigma_ins_source == "sensors"
    # off on request: the §5.3.3 step fluctuation
    assert config_for_mission(m5, BaselineConfig(sigma_ins_from_sensors=False)).sigma_ins == 0.025
    # without a sensors block: the same fallback, and the result says so
    bare = Mission(dataclasses.replace(m5.manifest, extra={}), m5.streams)
    assert config_for_mission(bare).sigma_ins == 0.025
    assert config_for_mission(bare).sigma_ins_source == "fallback"
    summary = comparison.solve_unaided(bare, MODEL, SmoothOptions()).summary
    assert summary["sigma_ins_mps2"] == 0.025 and summary["sigma_ins_source"] == "fallback"
    assert any("fallback" in note and "accel_noise_density" in note for note in summary["notes"])
    summary = thesis.solve(m5, MODEL, SmoothOptions()).summary
    assert summary["sigma_ins_mps2"] == pytest.approx(expected) and "notes" not in summary
