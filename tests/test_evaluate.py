"""auvgraph.evaluate: metrics on hand-made trajectories with known answers, and the CLI path."""

from __future__ import annotations

import json

import numpy as np
import pytest

from auvgraph.baselines.common import empty_currents
from auvgraph.evaluate import (
    current_truth_at,
    evaluate_results,
    markdown_table,
    path_length,
    solution_metrics,
)
from auvgraph.io.results import Result
from auvgraph.io.tables import Manifest, Mission, Table


def _truth(t):
    # 1 m/s north, 0.1 m/s down: 3-D speed sqrt(1.01)
    return Table.from_arrays("truth", t=t, north=t, east=0 * t, down=0.1 * t, vn=0 * t + 1, ve=0 * t,
                             vd=0 * t + 0.1, roll=0 * t, pitch=0 * t, yaw=0 * t)


def _mission(with_truth=True, current_truth=None):
    t = np.linspace(0.0, 100.0, 1001)
    streams = {"imu": Table.from_arrays("imu", t=t, fx=0 * t, fy=0 * t, fz=0 * t - 9.81,
                                        wx=0 * t, wy=0 * t, wz=0 * t)}
    if with_truth:
        streams["truth"] = _truth(t)
    if current_truth is not None:
        streams["current_truth"] = current_truth
    return Mission(Manifest(name="hand", streams={k: f"{k}.csv" for k in streams}), streams)


def _result(t, north, east, down, vn, ve, sigma=np.nan, currents=None):
    n = len(t)
    s = np.broadcast_to(np.asarray(sigma, dtype=float), (n,)).copy()
    traj = Table.from_arrays("trajectory", t=t, north=north, east=east, down=down, vn=vn, ve=ve,
                             vd=np.full(n, 0.1), sigma_north=s, sigma_east=s, sigma_down=s)
    return Result(traj, currents if currents is not None else empty_currents(), {"method": "hand"})


def test_final_error_percentage_and_velocity_rms():
    t = np.linspace(10.0, 60.0, 51)
    # position error growing linearly to (3, 4) m at the end; velocity error (0.06, 0.08)
    frac = (t - t[0]) / (t[-1] - t[0])
    res = _result(t, t + 3 * frac, 4 * frac, 0.1 * t, np.full(51, 1.06), np.full(51, 0.08))
    m = solution_metrics(_mission(), res)
    assert m["final_error_m"] == pytest.approx(5.0, abs=1e-9)
    distance = 50.0 * np.sqrt(1.01)  # truth's 3-D path over [10, 60] s
    assert m["distance_travelled_m"] == pytest.approx(distance, rel=1e-9)
    assert m["distance_source"] == "truth"
    assert m["final_error_pct_distance"] == pytest.approx(100 * 5.0 / distance, rel=1e-9)
    assert m["velocity_rms_mps"] == pytest.approx(0.1, abs=1e-12)
    assert m["coverage_2sigma"] is None  # NaN sigmas
    assert m["current_rms_mps"] is None  # no current layers


def test_coverage_is_the_fraction_inside_the_2_sigma_ellipse():
    t = np.arange(20.0)
    # errors (east) 0, 0.25, ..., 4.75 m with σ = 1 m: Mahalanobis d = err; d ≤ 2 for 9 of 20 rows
    err = 0.25 * np.arange(20)
    res = _result(t, t.copy(), err, 0.1 * t, np.ones(20), np.zeros(20), sigma=1.0)
    m = solution_metrics(_mission(), res)
    assert m["coverage_2sigma"] == pytest.approx(9 / 20)
    # anisotropic: σ_n = 0.5, error (0.8, 0.9) -> (1.6)² + 0.9² = 3.37 ≤ 4: inside
    traj = res.trajectory
    traj.columns["north"] = t + 0.8
    traj.columns["east"] = np.full(20, 0.9)
    traj.columns["sigma_north"] = np.full(20, 0.5)
    assert solution_metrics(_mission(), res)["coverage_2sigma"] == 1.0
    traj.columns["east"] = np.full(20, 1.3)  # 2.56 + 1.69 = 4.25 > 4: outside
    assert solution_metrics(_mission(), res)["coverage_2sigma"] == 0.0


def test_current_rms_over_the_visited_depths_only():
    depth = np.arange(0.0, 30.0, 1.0)
    ct = Table.from_arrays("current_truth", depth=depth, cn=0.5 - 0.01 * depth, ce=0.02 * depth,
                           cd=0 * depth)
    t = np.linspace(0.0, 100.0, 101)  # truth down 0 .. 10 m
    layers = Table.from_arrays("currents", depth=np.array([2.5, 7.5, 25.0]),
                               cn=np.array([0.5 - 0.025 + 0.3, 0.5 - 0.075, 9.0]),
                               ce=np.array([0.05, 0.15 + 0.4, 9.0]),
                               sigma_cn=np.full(3, np.nan), sigma_ce=np.full(3, np.nan))
    res = _result(t, t.copy(), 0 * t, 0.1 * t, np.ones(101), 0 * t, currents=layers)
    m = solution_metrics(_mission(current_truth=ct), res)
    # layer at 25 m was never visited (truth reaches 10 m): errors 0.3 and 0.4 -> RMS sqrt(0.125)
    assert m["current_rms_mps"] == pytest.approx(np.sqrt((0.3 ** 2 + 0.4 ** 2) / 2), abs=1e-12)


def test_time_varying_current_is_taken_when_the_vehicle_was_there():
    # profile 0.1 m/s at t = 0 and 0.5 m/s at t = 100, uniform in depth, long form sorted by t
    depth = np.array([0.0, 20.0])
    ct = Table.from_arrays("current_truth", t=np.array([0.0, 0.0, 100.0, 100.0]),
                           depth=np.tile(depth, 2), cn=np.array([0.1, 0.1, 0.5, 0.5]),
                           ce=np.zeros(4), cd=np.zeros(4))
    np.testing.assert_allclose(current_truth_at(ct, np.array([5.0, 5.0]), np.array([25.0, 75.0]))[:, 0],
                               [0.2, 0.4])
    t = np.linspace(0.0, 100.0, 101)
    layers = Table.from_arrays("currents", depth=np.array([5.0]), cn=np.array([0.3]), ce=np.zeros(1),
                               sigma_cn=np.full(1, np.nan), sigma_ce=np.full(1, np.nan))
    res = _result(t, t.copy(), 0 * t, 0.1 * t, np.ones(101), 0 * t, currents=layers)
    # the truth reaches 5 m depth at t = 50 s, when the current was 0.3: no error
    assert solution_metrics(_mission(current_truth=ct), res)["current_rms_mps"] == pytest.approx(0.0, abs=1e-12)


def test_without_truth_only_the_estimated_distance():
    t = np.linspace(0.0, 10.0, 11)
    res = _result(t, 3 * t, 4 * t, 0 * t, 3 + 0 * t, 4 + 0 * t)
    m = solution_metrics(_mission(with_truth=False), res)
    assert m == {"distance_travelled_m": pytest.approx(50.0), "distance_source": "estimate"}
    assert path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12]])) == pytest.approx(17.0)


def test_rows_and_markdown_table():
    t = np.linspace(10.0, 60.0, 51)
    good = _result(t, t.copy(), 0 * t, 0.1 * t, np.ones(51), 0 * t, sigma=1.0)
    good.summary["runtime_s"] = 0.5
    bad = _result(t, t + 10.0, 0 * t, 0.1 * t, np.ones(51), 0 * t)
    rows = evaluate_results(_mission(), [good, bad], ["good", "bad"])
    assert [r["label"] for r in rows] == ["good", "bad"]
    assert rows[0]["final_error_m"] == pytest.approx(0.0) and rows[1]["final_error_m"] == pytest.approx(10.0)
    text = markdown_table(rows)
    lines = text.strip().splitlines()
    assert len(lines) == 4 and lines[0].startswith("| result |")
    assert "| good | 0.00 | 0.00 |" in lines[2]
    assert "| bad | 10.00 |" in lines[3] and "–" in lines[3]  # no coverage without sigmas
    json.dumps(rows)  # JSON-serialisable


def test_cli_simulate_smooth_evaluate(tmp_path, capsys):
    from auvgraph.cli.main import main

    mission = tmp_path / "m1"
    assert main(["--quiet", "simulate", "tamar-m1", "--out", str(mission)]) == 0
    methods = ("thesis", "model-aided", "unaided")
    for method in methods:
        out = tmp_path / method
        assert main(["--quiet", "smooth", str(mission), "--out", str(out), "--method", method]) == 0
        assert {p.name for p in out.iterdir()} >= {"trajectory.csv", "currents.csv", "summary.json"}
        summary = json.loads((out / "summary.json").read_text())
        assert summary["method"] == method and summary["distance_travelled_m"] > 50
        assert summary["final_error_m"] >= 0.0
    capsys.readouterr()
    rows_file = tmp_path / "rows.json"
    args = ["evaluate", str(mission), *(str(tmp_path / m) for m in methods), "--json", str(rows_file)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert sum(line.startswith(f"| {m} |") for line in text.splitlines() for m in methods) == 3
    rows = json.loads(rows_file.read_text())
    assert [r["label"] for r in rows] == list(methods)
    # evaluate recomputes what smooth wrote into summary.json
    for row in rows:
        summary = json.loads((tmp_path / row["label"] / "summary.json").read_text())
        assert row["final_error_m"] == pytest.approx(summary["final_error_m"], rel=1e-9)
    by = {r["label"]: r for r in rows}
    assert by["thesis"]["current_rms_mps"] is not None and by["unaided"]["current_rms_mps"] is None
    # slack water (M1, 0.08 m/s): model-aided and the thesis are far better than the raw INS
    assert by["thesis"]["final_error_pct_distance"] < by["unaided"]["final_error_pct_distance"]
    assert by["model-aided"]["final_error_pct_distance"] < by["unaided"]["final_error_pct_distance"]
    pytest.importorskip("auvgraph.viz.plots")
    plots = tmp_path / "plots"
    assert main(["evaluate", str(mission), str(tmp_path / "thesis"), "--plot", str(plots)]) == 0
    assert any(p.suffix == ".png" for p in plots.iterdir())
    capsys.readouterr()
    # bad input: a result directory that does not exist is exit status 2, one line
    assert main(["evaluate", str(mission), str(tmp_path / "nope")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_experiments_table_survives_a_failing_method(tmp_path, monkeypatch, capsys):
    from auvgraph import experiments
    from auvgraph.sim.scenarios import simulate_scenario

    mission = simulate_scenario("tamar-m1", level_run=5.0)
    real = experiments.method_function

    def patched(name):
        if name == "unaided":
            def broken(*_):
                raise RuntimeError("deliberately broken")
            return broken
        return real(name)

    monkeypatch.setattr(experiments, "method_function", patched)
    monkeypatch.setattr(experiments, "load_or_simulate", lambda spec: mission)
    out = tmp_path / "table"
    assert experiments.main(["--missions", "tamar-m1", "--methods", "thesis", "unaided", "--out", str(out)]) == 0
    rows = json.loads((out / "table.json").read_text())
    by = {r["method"]: r for r in rows}
    assert "deliberately broken" in by["unaided"]["error"]
    assert np.isfinite(by["thesis"]["final_error_pct_distance"]) and "error" not in by["thesis"]
    text = (out / "table.md").read_text()
    assert "| unaided | error |" in text and "| thesis | " in text


def test_final_nees_and_the_counts_behind_coverage():
    t = np.arange(20.0)
    err = 0.25 * np.arange(20)  # east errors with σ = 1: d² = err², inside for 9 of 20 rows
    res = _result(t, t.copy(), err, 0.1 * t, np.ones(20), np.zeros(20), sigma=1.0)
    m = solution_metrics(_mission(), res)
    assert (m["coverage_rows"], m["coverage_inside"]) == (20, 9)
    assert m["final_nees"] == pytest.approx(4.75 ** 2)
    assert m["final_inside_2sigma"] is False
    res.trajectory.columns["east"] = np.full(20, 1.5)  # d² = 2.25 everywhere
    m = solution_metrics(_mission(), res)
    assert m["final_nees"] == pytest.approx(2.25) and m["final_inside_2sigma"] is True
    nan = solution_metrics(_mission(), _result(t, t.copy(), err, 0.1 * t, np.ones(20), np.zeros(20)))
    assert nan["coverage_rows"] is None and nan["final_nees"] is None and nan["final_inside_2sigma"] is None


def _row(rows, inside, nees, **extra):
    return {"coverage_rows": rows, "coverage_inside": inside, "coverage_2sigma": inside / rows,
            "final_nees": nees, "final_inside_2sigma": nees <= 4.0, **extra}


def test_pooled_coverage_sums_rows_and_counts_missions():
    from auvgraph.evaluate import pooled_coverage

    rows = [_row(100, 100, 1.0), _row(300, 0, 9.0), _row(100, 50, 3.0),
            {"coverage_rows": None, "coverage_inside": None, "final_nees": None},   # a method without sigmas
            {"error": "RuntimeError: broken"}]
    p = pooled_coverage(rows)
    assert p["missions"] == 3 and p["rows"] == 500 and p["rows_inside"] == 150
    assert p["coverage"] == pytest.approx(0.3)          # not the mean of the fractions (0.5)
    assert (p["final_inside"], p["final_missions"]) == (2, 3)
    assert p["final_rate"] == pytest.approx(2 / 3)
    assert p["mean_final_nees"] == pytest.approx(13 / 3)
    # cluster standard error: residuals 100-30, 0-90, 50-30 -> sqrt((70²+90²+20²)/6)/(500/3)
    assert p["coverage_se"] == pytest.approx(np.sqrt((70 ** 2 + 90 ** 2 + 20 ** 2) / 6) / (500 / 3))
    empty = pooled_coverage(rows[3:])
    assert empty["missions"] == 0 and empty["coverage"] is None and empty["final_inside"] is None


def test_calibration_intervals_have_their_textbook_values():
    import math

    from auvgraph.evaluate import GAUSSIAN_2SIGMA_2D, binomial_acceptance, binomial_interval, nees_interval

    assert GAUSSIAN_2SIGMA_2D == pytest.approx(1 - math.exp(-2))
    # Clopper–Pearson at the edges has a closed form: k = 0 -> [0, 1 − (α/2)^(1/n)], k = n -> [(α/2)^(1/n), 1]
    assert binomial_interval(0, 10) == pytest.approx((0.0, 1 - 0.025 ** 0.1))
    assert binomial_interval(10, 10) == pytest.approx((0.025 ** 0.1, 1.0))
    lo, hi = binomial_interval(15, 18)
    assert lo < 15 / 18 < hi
    # the acceptance range against the binomial law summed by hand
    for n in (12, 18, 60):
        a, b = binomial_acceptance(n)
        pmf = [math.comb(n, k) * GAUSSIAN_2SIGMA_2D ** k * (1 - GAUSSIAN_2SIGMA_2D) ** (n - k) for k in range(n + 1)]
        assert sum(pmf[:a]) <= 0.025 < sum(pmf[:a + 1])
        assert sum(pmf[b + 1:]) <= 0.025 < sum(pmf[b:])
    # one χ²(2) value: quantile −2 ln(1 − p)
    assert nees_interval(1) == pytest.approx((-2 * math.log(0.975), -2 * math.log(0.025)))
    lo, hi = nees_interval(60)
    assert lo < 2.0 < hi and hi - lo < 1.1
