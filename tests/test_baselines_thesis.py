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
