"""Online smoother: iSAM2 keyframe by keyframe ends where the batch smoother does; causal
estimates are consistent with their sigmas; the fixed-lag variant stays bounded."""

from __future__ import annotations

import numpy as np
import pytest

from auvgraph.graph.assembly import build_graph
from auvgraph.graph.batch import solve_batch
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.online import solve_online
from auvgraph.graph.smoother import solve_problem
from auvgraph.graph.testing import SyntheticDescent, synthetic_descent
from auvgraph.methods import SmoothOptions
from factors.keys import X

PARAMS = SyntheticDescent(duration_s=50.0, surface_s=25.0, level_at_s=40.0, bottom_depth_m=17.0)


@pytest.fixture(scope="module")
def problem_and_truth():
    mission, model_velocity, truth = synthetic_descent(PARAMS, seed=7)
    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=model_velocity)
    return mission, problem, truth


@pytest.fixture(scope="module")
def online(problem_and_truth):
    _, problem, _ = problem_and_truth
    return solve_online(problem)


def test_online_final_matches_batch_within_5_cm(problem_and_truth, online):
    _, problem, _ = problem_and_truth
    batch = solve_batch(problem.graph, problem.initial)
    p_batch = np.array([batch.values.atPose3(X(k)).translation() for k in range(problem.n_keyframes)])
    assert np.max(np.linalg.norm(online.final_position - p_batch, axis=1)) < 0.05


def test_causal_estimate_is_consistent_with_its_sigma(problem_and_truth, online):
    _, problem, truth = problem_and_truth
    tp = np.column_stack([np.interp(problem.t_kf, truth["t"], truth["position"][:, i]) for i in range(3)])
    err = online.causal_position - tp
    sig = online.causal_sigma
    assert np.all(np.isfinite(sig))
    inside = np.all(np.abs(err[:, :2]) <= 3 * sig[:, :2], axis=1)
    assert inside.mean() >= 0.95
    # causal is not smoothed: before bottom lock its sigma grows with the descent
    lock = np.flatnonzero(np.isin(problem.t_kf, problem_and_truth[0].dvl.t[problem_and_truth[0].dvl["valid"] > 0.5]))[0]
    surface_end = np.searchsorted(problem.t_kf, PARAMS.surface_s)
    assert sig[lock - 1, 0] > 1.5 * sig[surface_end, 0]
    # and the DVL lock shrinks it at once
    assert sig[lock + 2, 0] < sig[lock - 1, 0]


def test_latency_recorded_per_keyframe(online, problem_and_truth):
    _, problem, _ = problem_and_truth
    assert online.latency_ms.shape == (problem.n_keyframes,)
    assert np.all(online.latency_ms > 0)


def test_fixed_lag_runs_with_a_bounded_window(problem_and_truth):
    _, problem, truth = problem_and_truth
    lag = 5.0
    fl = solve_online(problem, lag_s=lag)
    # only the window remains in the smoother
    n_poses = sum(1 for k in range(problem.n_keyframes) if fl.final_values.exists(X(k)))
    assert n_poses <= lag * GraphConfig().keyframe_rate_hz + 3
    assert np.all(np.isfinite(fl.final_position))
    # causal estimate of the fixed-lag smoother equals the full iSAM2's while nothing has left the window
    full = solve_online(problem, sigma_every=0)
    early = problem.t_kf < problem.t_kf[0] + lag
    assert np.allclose(fl.causal_position[early], full.causal_position[early], atol=1e-3)


def test_online_result_has_causal_table_and_latency_summary(problem_and_truth):
    mission, problem, _ = problem_and_truth
    result = solve_problem(mission, problem, SmoothOptions(online=True))
    assert result.summary["method"] == "graph-online"
    lat = result.summary["update_latency_ms"]
    assert lat["median"] <= lat["p99"] <= lat["max"]
    causal = result.extra_tables["causal.csv"]
    assert len(causal) == problem.n_keyframes
    assert "causal_error_at_bottom_lock_m" in result.summary
    # the causal error at bottom lock is within 3 of its own sigma
    assert result.summary["causal_error_at_bottom_lock_m"] <= 3 * result.summary["causal_sigma_at_bottom_lock_m"]
