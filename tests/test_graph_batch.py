"""Batch smoother (LM with QR) on small synthetic descents: errors against the reported sigmas."""

from __future__ import annotations

import numpy as np
import pytest

from auvgraph.graph.assembly import build_graph
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.smoother import solve_problem
from auvgraph.graph.testing import SyntheticDescent, synthetic_descent
from auvgraph.io.tables import CURRENT_COLUMNS, TRAJECTORY_COLUMNS, Mission, Table

SHORT = SyntheticDescent(duration_s=50.0, surface_s=15.0, level_at_s=40.0, bottom_depth_m=19.0)


def _solve(params=SHORT, seed=0, mission_edit=None):
    mission, model_velocity, truth = synthetic_descent(params, seed=seed)
    if mission_edit is not None:
        mission = mission_edit(mission)
    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=model_velocity)
    return mission, truth, problem, solve_problem(mission, problem)


def _truth_at(truth, t):
    return np.column_stack([np.interp(t, truth["t"], truth["position"][:, i]) for i in range(3)])


@pytest.fixture(scope="module")
def runs():
    return [_solve(seed=s) for s in (0, 1, 2)]


def test_result_tables_follow_the_format(runs):
    mission, _, problem, result = runs[0]
    assert result.trajectory.column_names[:len(TRAJECTORY_COLUMNS)] == TRAJECTORY_COLUMNS
    assert result.currents.column_names == CURRENT_COLUMNS
    assert len(result.trajectory) == problem.n_keyframes
    assert np.all(np.diff(result.currents["depth"]) > 0)
    assert result.summary["method"] == "graph"
    assert result.summary["keyframes"] == problem.n_keyframes
    assert result.summary["final_graph_error"] < result.summary["initial_graph_error"]
    assert result.diagnostics["position_cov"].shape == (problem.n_keyframes, 3, 3)
    assert {"imu", "gps", "depth", "dvl", "model_velocity"} <= set(result.diagnostics["residuals"])
    sig = np.column_stack([result.trajectory[c] for c in ("sigma_north", "sigma_east", "sigma_down")])
    assert np.all(np.isfinite(sig)) and np.all(sig > 0)


def test_position_errors_lie_inside_the_reported_sigmas(runs):
    """|error| ≤ 3σ per axis at ≥ 95 % of keyframes (pooled over three seeds), and the
    final horizontal Mahalanobis distance below 3 in every run."""
    inside, total = 0, 0
    for _, truth, problem, result in runs:
        tr = result.trajectory
        est = np.column_stack([tr["north"], tr["east"], tr["down"]])
        sig = np.column_stack([tr["sigma_north"], tr["sigma_east"], tr["sigma_down"]])
        err = est - _truth_at(truth, tr["t"])
        inside += np.sum(np.all(np.abs(err) <= 3 * sig, axis=1))
        total += len(err)
        assert np.hypot(*(err[-1, :2] / sig[-1, :2])) < 3.0
    assert inside / total >= 0.95


def test_sigmas_are_not_inflated_to_pass(runs):
    """The reported sigma must mean something: the final 1-σ is well below the error an
    unaided descent would make, and at bottom lock the DVL makes the velocity sharp."""
    for _, truth, problem, result in runs:
        tr = result.trajectory
        assert tr["sigma_north"][-1] < 2.0 * SHORT.gps_sigma
        assert tr["sigma_down"][-1] < 5 * SHORT.depth_sigma


def test_current_profile_within_its_sigma_when_the_model_is_unbiased():
    params = SyntheticDescent(**{**SHORT.__dict__, "model_bias_body": (0.0, 0.0, 0.0)})
    _, truth, problem, result = _solve(params, seed=4)
    cur = result.currents
    true = truth["current"](cur["depth"])
    err = np.column_stack([cur["cn"], cur["ce"]]) - true
    sig = np.column_stack([cur["sigma_cn"], cur["sigma_ce"]])
    assert np.mean(np.all(np.abs(err) <= 3 * sig, axis=1)) >= 0.9
    assert np.sqrt(np.mean(err ** 2)) < 0.1


def test_a_gps_outlier_is_down_weighted_and_reported():
    def corrupt(mission):
        g = dict(mission.gps.columns)
        north = g["north"].copy()
        north[3] += 40.0
        g["north"] = north
        return Mission(mission.manifest, {**mission.streams, "gps": Table("gps", g)})

    mission, truth, problem, result = _solve(seed=5, mission_edit=corrupt)
    bad_t = mission.gps.t[3]
    flagged = [r for r in result.summary["rejected"] if r["stream"] == "gps"]
    assert any(r["t0"] <= bad_t <= r["t1"] for r in flagged)
    tr = result.trajectory
    err = tr["north"][-1] - np.interp(tr["t"][-1], truth["t"], truth["position"][:, 0])
    assert abs(err) <= 3 * tr["sigma_north"][-1]
