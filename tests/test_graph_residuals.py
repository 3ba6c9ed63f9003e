"""The graph's noise models against the data they weigh: at the solution of a simulated
descent, the velocity streams' whitened residual norms follow χ₃ (median 1.538); the
streams of a few dozen rows (GPS, depth, whose fit also takes a share of their
residual) are too few for a median to tell a quarter.

A noise model that is optimistic by a quarter shows as a median ~25 % high: the DVL's
σ taken as max(0.004 m/s, 0.2 % of the speed) where the sensor draws
√(0.004² + (0.2 %·|v|)²) gave medians of 1.93–1.98."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATASETS = Path(__file__).resolve().parents[1] / "datasets"
CHI3_MEDIAN = 1.538


@pytest.mark.parametrize("name", ["tamar-m4", "tamar-m6"])
def test_the_velocity_residuals_at_the_solution_follow_chi3(name):
    from auvgraph.graph import batch
    from auvgraph.graph.assembly import build_graph
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import residual_report
    from auvgraph.io.mission import load_mission
    from auvgraph.methods import SmoothOptions
    from auvgraph.model.modelfile import gavia_baseline

    mission = load_mission(DATASETS / name)
    model = gavia_baseline()
    problem = build_graph(mission, model, GraphConfig.from_mission(mission, SmoothOptions(), model))
    solution = batch.solve_batch(problem.graph, problem.initial)
    residuals, _ = residual_report(problem, solution.values)
    for kind in ("dvl", "adcp", "water_track"):
        norms = np.asarray(residuals[kind][1], dtype=float)
        assert norms.size >= 20, kind
        # within ±20 % of χ₃'s median: a σ a quarter too small (or large) falls outside
        assert 0.8 * CHI3_MEDIAN < np.median(norms) < 1.2 * CHI3_MEDIAN, (kind, np.median(norms))
