"""The factor-graph smoother on simulated descents: accuracy targets and honest sigmas.

Truth comes from the simulator (the shipped tamar missions and seeded variants); the
model is the shipped Gavia baseline, which is not the simulated vehicle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from auvgraph.evaluate import solution_metrics
from auvgraph.io.mission import load_mission
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import simulate_scenario

DATASETS = Path(__file__).resolve().parents[1] / "datasets"


@pytest.mark.parametrize("name", ["tamar-m1", "tamar-m5"])
def test_graph_meets_the_descent_targets_on_shipped_missions(name):
    mission = load_mission(DATASETS / name)
    result = method_function("graph")(mission, gavia_baseline(), SmoothOptions())
    graph = solution_metrics(mission, result)
    thesis = solution_metrics(mission, method_function("thesis")(mission, gavia_baseline(), SmoothOptions()))
    assert graph["final_error_pct_distance"] <= 1.0
    assert graph["current_rms_mps"] <= 0.05
    # The thesis pipeline on the same data: the graph must estimate the current better and,
    # wherever the thesis' final error is larger than the graph's own 2-σ (below that both are
    # within how well the surface fixes place the start: one draw cannot rank them), end closer.
    assert graph["current_rms_mps"] < thesis["current_rms_mps"]
    final_sigma = float(np.hypot(result.trajectory["sigma_north"][-1], result.trajectory["sigma_east"][-1]))
    if thesis["final_error_m"] > 2.0 * final_sigma:
        assert graph["final_error_m"] < thesis["final_error_m"]
    else:
        assert graph["final_error_m"] <= 2.0 * final_sigma


def test_final_errors_fall_inside_the_reported_2_sigma_at_the_expected_rate():
    """Over seeded short descents the final error lies inside the reported 2-σ ellipse
    about as often as a Gaussian says (1 − e⁻² ≈ 86.5 %).

    The error along one mission is nearly a single offset (how well the surface fixes
    average), so the check pools missions, not keyframes. With 12 missions and a
    calibrated estimator, 7 or fewer inside happens with probability 0.3 %.
    """
    inside = []
    for seed in range(12):
        mission = simulate_scenario("tamar-m3", seed=100 + seed, surface_run=20.0, level_run=10.0)
        result = method_function("graph")(mission, gavia_baseline(), SmoothOptions())
        traj, truth = result.trajectory, mission.truth
        t = traj.t[-1]
        err = np.array([traj["north"][-1] - np.interp(t, truth.t, truth["north"]),
                        traj["east"][-1] - np.interp(t, truth.t, truth["east"])])
        sigma = np.array([traj["sigma_north"][-1], traj["sigma_east"][-1]])
        assert np.all(np.isfinite(sigma)) and np.all(sigma > 0)
        inside.append(float(np.sum((err / sigma) ** 2)) <= 4.0)
    assert sum(inside) >= 8, f"only {sum(inside)} of 12 final errors inside 2 sigma"


def test_online_final_matches_batch_on_a_shipped_mission():
    mission = load_mission(DATASETS / "tamar-m1")
    batch = method_function("graph")(mission, gavia_baseline(), SmoothOptions())
    online = method_function("graph")(mission, gavia_baseline(), SmoothOptions(online=True))
    db = batch.trajectory.as_array("north", "east", "down")
    do = online.trajectory.as_array("north", "east", "down")
    assert db.shape == do.shape
    assert np.max(np.linalg.norm(db - do, axis=1)) <= 0.05
    latency = online.summary["update_latency_ms"]
    assert latency["median"] > 0 and latency["p99"] >= latency["median"]
    assert "causal.csv" in online.extra_tables
