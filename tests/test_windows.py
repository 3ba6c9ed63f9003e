"""Windowed smoothing (auvgraph.windows): windows anchored at fixes, joins that agree with the batch."""

from __future__ import annotations

import json

import numpy as np
import pytest

from auvgraph.errors import AuvgraphError
from auvgraph.io.mission import write_mission
from auvgraph.io.results import Result
from auvgraph.io.tables import CURRENT_COLUMNS, TRAJECTORY_COLUMNS, Mission, Table
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import simulate_scenario
from auvgraph.windows import (
    JOIN_SUSPECT_SIGMAS,
    absolute_fix_times,
    gps_runs,
    main,
    plan_windows,
    position_at,
    smooth_windowed,
    sub_mission,
)

#: three short dives over a 40 m bed, 1200 s (the survey-day scenario, small)
SHORT = {"duration": 1200.0, "dive_duration": 400.0, "seabed_depth": 40.0, "lane_s": 80.0,
         "cross_s": 20.0, "surface_s": 60.0}
WINDOW_S, OVERLAP_S = 600.0, 150.0


@pytest.fixture(scope="module")
def mission():
    return simulate_scenario("survey-8h", **SHORT)


@pytest.fixture(scope="module")
def batch(mission):
    return method_function("graph")(mission, gavia_baseline(), SmoothOptions())


@pytest.fixture(scope="module")
def windowed(mission):
    return smooth_windowed(mission, gavia_baseline(), SmoothOptions(), WINDOW_S, OVERLAP_S)


def test_windows_overlap_around_a_gps_run_and_end_at_absolute_fixes(mission):
    windows = plan_windows(mission, WINDOW_S, OVERLAP_S)
    assert len(windows) == 3
    t = mission.imu.columns["t"]
    assert windows[0].t0 == t[0] and windows[-1].t1 == t[-1]
    fixes = set(absolute_fix_times(mission).tolist())
    runs = gps_runs(mission)
    for before, after in zip(windows, windows[1:]):
        assert before.join_after == after.join_before
        join = before.join_after
        # the join is inside a surface GPS run, and both windows hold the whole run
        run = runs[(runs[:, 0] <= join) & (runs[:, 1] >= join)]
        assert len(run) == 1
        assert after.t0 <= run[0, 0] and before.t1 >= run[0, 1]
        # the overlap covers overlap_s around the join, and is cut at absolute fixes
        assert after.t0 <= join - OVERLAP_S / 2 and before.t1 >= join + OVERLAP_S / 2
        assert after.t0 in fixes and before.t1 in fixes


def test_a_short_mission_is_one_window(mission):
    (only,) = plan_windows(mission, 5000.0, 600.0)
    assert only.join_before is None and only.join_after is None


def test_bad_options_and_missions_without_gps_are_refused(mission):
    with pytest.raises(AuvgraphError, match="overlap < window / 2"):
        plan_windows(mission, 600.0, 400.0)
    no_gps = Mission(mission.manifest, {k: v for k, v in mission.streams.items() if k != "gps"})
    with pytest.raises(AuvgraphError, match="needs surface GPS fixes"):
        plan_windows(no_gps, WINDOW_S, OVERLAP_S)


def test_sub_mission_keeps_the_span_of_every_timed_stream(mission):
    part = sub_mission(mission, 300.0, 700.0, name="part")
    for key, table in part.streams.items():
        t = table.columns["t"] if "t" in table.columns else None
        if key == "current_truth":
            assert len(table) == len(mission.streams[key])     # truth kept whole
        elif t is not None and len(t):
            assert t.min() >= 300.0 and t.max() <= 700.0
            full = mission.streams[key].columns["t"]
            assert len(t) == np.count_nonzero((full >= 300.0) & (full <= 700.0))
    assert part.name == "part"
    assert all(300.0 <= s["t0"] < s["t1"] <= 700.0 for s in part.manifest.extra["segments"])
    # the bias prior at the part's start: the turn-on prior plus 300 s of random walk
    imu = mission.manifest.extra["sensors"]["imu"]
    part_imu = part.manifest.extra["sensors"]["imu"]
    assert part_imu["accel_bias_sigma"] == pytest.approx(
        np.sqrt(imu["accel_bias_sigma"] ** 2 + imu["accel_bias_rw"] ** 2 * 300.0))
    assert part_imu["gyro_bias_sigma"] == pytest.approx(
        np.sqrt(imu["gyro_bias_sigma"] ** 2 + imu["gyro_bias_rw"] ** 2 * 300.0))
    assert part_imu["accel_noise_density"] == imu["accel_noise_density"]
    first = sub_mission(mission, 0.0, 700.0)
    assert first.manifest.extra["sensors"]["imu"] == imu
    assert mission.manifest.extra["sensors"]["imu"] is not part_imu      # the mission is untouched


def test_windowed_agrees_with_the_batch_within_the_reported_sigma_at_every_join(windowed, batch):
    joins = windowed.diagnostics["join_reports"]
    results = windowed.diagnostics["window_results"]
    assert len(joins) == 2
    for join in joins:
        p_batch, _ = position_at(batch, join.t)
        for k in join.windows:   # both sides of the join
            p, sigma = position_at(results[k], join.t)
            assert np.all(np.abs(p - p_batch) <= sigma), (join.t, k, p - p_batch, sigma)
    # and along the whole stitched trajectory within 2 sigma (measured: 0.7 sigma at most)
    tb, tw = batch.trajectory.columns, windowed.trajectory.columns
    for axis in ("north", "east", "down"):
        diff = np.interp(tb["t"], tw["t"], tw[axis]) - tb[axis]
        sigma = np.interp(tb["t"], tw["t"], tw[f"sigma_{axis}"])
        assert np.all(np.abs(diff) <= 2.0 * sigma), axis


def test_the_stitched_result_is_one_trajectory_with_its_report(windowed, batch):
    tw = windowed.trajectory.columns
    assert tuple(tw) == TRAJECTORY_COLUMNS and tuple(windowed.currents.columns) == CURRENT_COLUMNS
    assert np.all(np.diff(tw["t"]) > 0)
    tb = batch.trajectory.columns["t"]
    assert tw["t"][0] == pytest.approx(tb[0]) and tw["t"][-1] == pytest.approx(tb[-1])
    assert windowed.diagnostics["position_cov"].shape == (len(tw["t"]), 3, 3)
    summary = windowed.summary
    assert summary["status"] == "ok" and summary["method"] == "graph-windowed"
    assert [w["status"] for w in summary["windows"]] == ["ok"] * 3
    for join in summary["joins"]:
        assert join["max_difference_over_combined_sigma"] < 1.0
    json.dumps(summary)   # summary.json-ready


def _fake_solve(offset_per_window: float):
    """A stand-in method: truth-like straight track, each window shifted north by k × offset."""
    calls = []

    def solve(mission, model, options):
        t = np.asarray(mission.imu.columns["t"][::50])
        k = len(calls)
        calls.append(k)
        cols = {c: np.zeros_like(t) for c in TRAJECTORY_COLUMNS}
        cols["t"] = t
        cols["north"] = t * 1.0 + k * offset_per_window
        for c in ("sigma_north", "sigma_east", "sigma_down"):
            cols[c] = np.full_like(t, 0.5)
        currents = Table("currents", {c: np.array([1.0]) for c in CURRENT_COLUMNS})
        return Result(trajectory=Table("trajectory", cols), currents=currents,
                      summary={"status": "ok", "reasons": []}, diagnostics={})

    return solve


def test_a_join_that_disagrees_makes_the_solution_suspect(mission):
    agree = smooth_windowed(mission, None, None, WINDOW_S, OVERLAP_S, solve=_fake_solve(0.0))
    assert agree.summary["status"] == "ok"
    # 3 m between windows whose sigma is 0.5 m: 4.2 combined sigma
    shifted = smooth_windowed(mission, None, None, WINDOW_S, OVERLAP_S, solve=_fake_solve(3.0))
    assert shifted.summary["status"] == "suspect"
    codes = [r["code"] for r in shifted.summary["reasons"]]
    assert codes == ["window-join", "window-join"]
    assert shifted.summary["joins"][0]["max_difference_over_combined_sigma"] > JOIN_SUSPECT_SIGMAS
    # stitched: each window's rows between its joins, so the shift shows as steps of 3 m
    tw = shifted.trajectory.columns
    steps = np.diff(tw["north"]) - np.diff(tw["t"])
    assert np.count_nonzero(np.abs(steps - 3.0) < 1e-9) == 2


def test_command_line_writes_the_result_or_refuses_with_one_line(mission, tmp_path, capsys):
    no_gps = Mission(mission.manifest, {k: v for k, v in mission.streams.items() if k != "gps"})
    write_mission(no_gps, tmp_path / "no-gps")
    assert main([str(tmp_path / "no-gps"), "--out", str(tmp_path / "r0")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs surface GPS fixes" in err[0]
    assert not (tmp_path / "r0").exists()
    assert main([str(tmp_path / "no-gps"), "--out", str(tmp_path / "r0"), "--window", "100",
                 "--overlap", "60"]) == 2
    assert not (tmp_path / "r0").exists()
