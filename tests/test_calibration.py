"""benchmarks.calibration on two short descents: seeds, rows and pooled figures agree (not timed)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

# benchmarks/ is not an installed package: load the module from its file
_spec = importlib.util.spec_from_file_location(
    "benchmarks_calibration", Path(__file__).resolve().parents[1] / "benchmarks" / "calibration.py")
calibration = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(calibration)


def test_each_scenario_gets_seeds_of_its_own():
    blocks = [set(calibration.seeds_of(i, 10)) for i in range(6)]
    assert all(len(b) == 10 for b in blocks)
    assert len(set().union(*blocks)) == 60


def test_same_seed_draws_the_same_gps_noise_across_scenarios():
    """Why seeds_of exists: the error is mostly the mean GPS error, which the seed alone sets."""
    from auvgraph.sim.scenarios import simulate_scenario

    def gps_error_mean(name, seed):
        m = simulate_scenario(name, seed=seed, surface_run=20.0, level_run=5.0)
        g, tr = m.gps, m.truth
        return np.array([np.mean(g["north"] - np.interp(g.t, tr.t, tr["north"])),
                         np.mean(g["east"] - np.interp(g.t, tr.t, tr["east"]))])

    a, b = gps_error_mean("tamar-m1", 7), gps_error_mean("tamar-m3", 7)
    c = gps_error_mean("tamar-m3", 8)
    assert np.allclose(a, b, atol=0.02)          # rounding of the fixes to 1 cm aside
    assert np.linalg.norm(c - b) > 0.02          # another seed, another draw (σ of the mean ≈ 0.4 m)


def test_study_rows_and_figures_agree():
    rows = calibration.study(("tamar-m1", "tamar-m3"), n_seeds=1, surface_run=20.0, level_run=5.0)
    assert [r["seed"] for r in rows] == [calibration.FIRST_SEED, calibration.FIRST_SEED + 1]
    assert all(r["coverage_rows"] > 0 and r["final_nees"] >= 0 for r in rows)
    f = calibration.figures(rows)
    assert f["missions"] == f["final_missions"] == 2
    assert f["rows"] == sum(r["coverage_rows"] for r in rows)
    assert f["pooled_coverage"] == pytest.approx(sum(r["coverage_inside"] for r in rows) / f["rows"])
    assert f["final_inside"] == sum(r["final_nees"] <= 4.0 for r in rows)
    assert f["mean_final_nees"] == pytest.approx(np.mean([r["final_nees"] for r in rows]))
    lo, hi = f["final_rate_interval"]
    assert 0.0 <= lo <= f["final_rate"] <= hi <= 1.0
    assert f["by_scenario"].keys() == {"tamar-m1", "tamar-m3"}


def test_causal_study_finds_the_bottom_lock_of_every_mission_and_counts_it():
    c = calibration.causal_study(("tamar-m3",), n_seeds=2, surface_run=20.0, level_run=5.0)
    assert c["missions"] == c["lock_missions"] == 2
    assert 0.0 <= c["pooled_coverage"] <= 1.0
    assert 0 <= c["lock_inside"] <= 2 and np.isfinite(c["mean_lock_nees"]) and c["mean_lock_nees"] >= 0.0
    lo, hi = c["mean_lock_nees_expected_range"]
    assert 0.0 < lo < 2.0 < hi
