"""The verdict on every solution and the mission's check of the model (auvgraph.graph.verdict, .model_check).

"A wrong model never passes silently": the Gavia model on another vehicle, a model
with half the thrust and a model that diverges open loop each end either with a
corrected σ and an error within 2× of the right model's, or "suspect" / "failed".
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from auvgraph.evaluate import solution_metrics
from auvgraph.graph import verdict
from auvgraph.graph.model_check import window_rms
from auvgraph.graph.testing import synthetic_descent
from auvgraph.io.mission import load_mission
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import own_model
from factors.keys import V

DATASETS = Path(__file__).resolve().parents[1] / "datasets"


def diverging(model):
    """Positive linear damping on every axis: the open-loop velocity grows without bound."""
    return model.with_parameters(alpha6=30.0, beta4=0.5, gamma3=0.5)


def _graph(mission, model, online=False):
    result = method_function("graph")(mission, model, SmoothOptions(online=online))
    return result, solution_metrics(mission, result)["final_error_m"]


def _codes(result):
    return {r["code"]: r["level"] for r in result.summary["reasons"]}


@pytest.fixture(scope="module")
def m1():
    return load_mission(DATASETS / "tamar-m1")


@pytest.fixture(scope="module")
def right_m1(m1):
    return _graph(m1, own_model(m1))


# --- the verdict's pieces ---------------------------------------------------------------------

def test_status_is_the_worst_level_and_the_headline_names_it():
    rs = [verdict.reason("a", "ok", "fine"), verdict.reason("b", "suspect", "odd", 2.0, 1.0)]
    summary = verdict.apply({}, rs)
    assert summary["status"] == "suspect" and summary["reasons"][0]["code"] == "b"
    assert verdict.headline(summary) == "suspect: odd"
    assert verdict.apply({}, [])["status"] == "ok"
    assert verdict.status_of(rs + [verdict.reason("c", "failed", "bad")]) == "failed"
    with pytest.raises(ValueError):
        verdict.reason("d", "fine", "no such level")


def test_window_rms_removes_white_noise_and_keeps_a_bias():
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 200.0, 1.0)
    sigma = 0.3
    noise = rng.normal(0.0, sigma, (t.size, 1))
    rms, floor, windows, resolved = window_rms(t, noise, np.full(t.size, sigma), 10.0)
    assert windows == 20
    assert not resolved[0]              # pure noise is not resolved as a model error
    rms, floor, _, resolved = window_rms(t, noise + 0.5, np.full(t.size, sigma), 10.0)
    # window means have σ 0.3/√10 ≈ 0.095; over 20 windows the RMS is good to about ±0.05
    assert abs(rms[0] - 0.5) < 0.06 and resolved[0] and rms[0] > floor[0]


def test_window_rms_false_alarms_stay_rare_with_unequal_windows():
    """A surface run of 2 m GPS fixes: six 10 s windows and a short last one of 4 fixes.
    The short window's slope is ~4× noisier; the test weighs each window by its own noise,
    so white noise alone resolves a "model error" at about RESOLVE_P (1e-3) per draw."""
    from auvgraph.graph.model_check import RESOLVE_P

    rng = np.random.default_rng(11)
    sizes = [10] * 6 + [4]
    sxx = np.array([np.sum((np.arange(n) - (n - 1) / 2) ** 2) for n in sizes])
    s = 2.0 / np.sqrt(sxx) * np.sqrt(2.0)           # the 2-D slope error's σ, both axes together
    draws, alarms = 2000, 0
    for _ in range(draws):
        h = np.hypot(*(rng.normal(0.0, 1.0, (2, len(sizes))) * s / np.sqrt(2.0)))[:, None]
        alarms += bool(window_rms(np.arange(len(sizes), dtype=float), h, s, 1.0, dof_per_sample=2)[3][0])
    assert alarms <= 5 * RESOLVE_P * draws + 3      # 2 expected; the old 'above the floor' rule gave ~3 %
    h = np.full((len(sizes), 1), 1.0)               # a 1 m/s error in every window is resolved
    assert window_rms(np.arange(len(sizes), dtype=float), h, s, 1.0, dof_per_sample=2)[3][0]


def test_a_good_synthetic_solution_is_ok():
    mission, model_velocity, _ = synthetic_descent()
    from auvgraph.graph.assembly import build_graph
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import solve_problem

    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=model_velocity)
    result = solve_problem(mission, problem)
    assert result.summary["status"] == "ok", result.summary["reasons"]
    costs = result.summary["factor_costs"]
    assert costs["gps"]["chi2_per_dof"] < verdict.DEFAULT.chi2_dof_suspect
    assert costs["dvl"]["fraction_over_95"] < verdict.DEFAULT.gate_fraction_suspect


def test_a_diverging_model_velocity_is_dropped_and_the_start_stays_bounded():
    mission, model_velocity, truth = synthetic_descent()
    from auvgraph.graph.assembly import build_graph
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import solve_problem

    def exploding(t):
        return model_velocity(t) * np.exp(np.asarray(t, dtype=float))[:, None]  # 1e26 m/s after 60 s

    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=exploding)
    assert "model_velocity" not in problem.factor_type
    v0 = np.array([problem.initial.atVector(V(k)) for k in range(problem.n_keyframes)])
    assert np.all(np.isfinite(v0)) and np.max(np.hypot(v0[:, 0], v0[:, 1])) < 2 * 3.0
    result = solve_problem(mission, problem)
    assert _codes(result).get("model_diverges") == "suspect"
    err = np.hypot(*(result.trajectory.as_array("north", "east")[-1] - truth["position"][-1, :2]))
    assert err < 5.0  # GPS (σ 1.5 m) at the surface, DVL at the bottom: a few metres at most


# --- a wrong model never passes silently ---------------------------------------------------------

def test_shipped_missions_with_the_baseline_model_are_ok():
    for k in range(1, 7):
        mission = load_mission(DATASETS / f"tamar-m{k}")
        result, _ = _graph(mission, gavia_baseline())
        assert result.summary["status"] == "ok", (k, result.summary["reasons"])
        check = result.summary["model_check"]
        assert check["prior"] == "kept" and check["measured_rms"][0] < 0.13


def test_half_thrust_is_measured_inflated_and_suspect(m1, right_m1):
    base = gavia_baseline()
    half = base.replace(thrust_coefficient=0.5 * base.thrust_coefficient)
    result, err = _graph(m1, half)
    check = result.summary["model_check"]
    # half the thrust settles near 1.43 m/s instead of 2.04: the water track measures ~0.6 m/s of surge error
    assert 0.4 < check["measured_rms"][0] < 0.8
    assert check["sigma_used"][0] == pytest.approx(check["measured_rms"][0])
    assert _codes(result)["model_error_above_stated"] == "suspect"
    assert result.summary["status"] == "suspect"
    assert err <= 2.0 * max(right_m1[1], 0.1)


def test_a_model_that_diverges_open_loop_is_dropped_and_suspect(m1, right_m1):
    for online in (False, True):
        result, err = _graph(m1, diverging(gavia_baseline()), online=online)
        assert _codes(result)["model_diverges"] == "suspect"
        assert result.summary["model_check"]["prior"] == "dropped"
        assert result.summary["factors"].get("model_velocity", 0) == 0
        assert result.summary["initial_chi2_per_dof"] < verdict.DEFAULT.initial_chi2_dof_suspect
        assert err <= 2.0 * max(right_m1[1], 0.1)


def test_the_gavia_model_on_another_vehicle_is_caught():
    from auvgraph.sim.scenarios import simulate_scenario

    # a vehicle with 2.2× the Gavia's thrust: about 2.9 m/s at 700 rpm
    other = simulate_scenario("tamar-m1", seed=11, thrust_coefficient=2.2 * gavia_baseline().thrust_coefficient)
    right, err_right = _graph(other, own_model(other))
    assert right.summary["status"] == "ok", right.summary["reasons"]
    wrong, err = _graph(other, gavia_baseline())
    corrected = wrong.summary["model_check"]["sigma_used"][0] > 0.13 and err <= 2.0 * max(err_right, 0.1)
    assert wrong.summary["status"] in ("suspect", "failed") or corrected
    assert _codes(wrong).get("model_error_above_stated") == "suspect"


def test_the_gavia_model_on_a_delphin2_is_caught():
    """Another class altogether (6-DOF truth, 100-360 rpm against the Gavia's 450-975): the
    mission's own measurements show the Gavia model's error and the verdict says so."""
    from auvgraph.sim.scenarios import simulate_scenario

    other = simulate_scenario("delphin2-uniform", level_run=60.0)
    wrong, _ = _graph(other, gavia_baseline())
    assert wrong.summary["status"] in ("suspect", "failed"), wrong.summary["reasons"]
    assert wrong.summary["model_check"]["sigma_used"][0] > 2 * 0.13      # σ_u inflated beyond the stated 0.13
    assert solution_metrics(other, wrong)["final_error_pct_distance"] < 1.0   # and the track still holds


def test_a_model_fitted_far_from_the_missions_rpm_gets_no_prior_there(m1):
    model = gavia_baseline().replace(rpm_range=(1500.0, 2000.0))   # the mission runs at 700 rpm
    result, _ = _graph(m1, model)
    assert _codes(result)["rpm_outside_fitted_range"] == "suspect"
    assert result.summary["factors"].get("model_velocity", 0) == 0


def test_a_model_file_without_its_optional_ranges_smooths_and_says_what_it_could_not_check(m1, tmp_path):
    """rpm_range and speed_range are optional in a model file (docs/model.md): without them the
    model check skips the RPM test with a note, the speed envelope comes from the mission, and
    the solution is the one the full file gives."""
    from auvgraph.cli.main import main
    from auvgraph.model.modelfile import save_model

    bare = save_model(gavia_baseline().replace(rpm_range=None, speed_range=None), tmp_path / "bare.json")
    assert "range" not in bare.read_text()
    outs = {}
    for label, args in (("bare", ["--model", str(bare)]), ("full", [])):
        outs[label] = tmp_path / label
        assert main(["smooth", str(DATASETS / "tamar-m1"), "--out", str(outs[label]), *args]) == 0
    summary = json.loads((outs["bare"] / "summary.json").read_text())
    codes = {r["code"]: r["level"] for r in summary["reasons"]}
    assert codes["rpm_range_unknown"] == "ok" and "rpm_outside_fitted_range" not in codes
    assert summary["status"] == "ok"
    track = {k: np.loadtxt(v / "trajectory.csv", delimiter=",", skiprows=1, usecols=(1, 2)) for k, v in outs.items()}
    np.testing.assert_allclose(track["bare"], track["full"], atol=0.01)


# --- the baselines get a verdict too ---------------------------------------------------------------

def test_baselines_with_a_diverging_model_fail_and_the_dvl_reference_is_ok(m1):
    bad = diverging(gavia_baseline())
    for method in ("thesis", "model-aided"):
        result = method_function(method)(m1, bad, SmoothOptions())
        assert result.summary["status"] == "failed", method
    for method in ("dvl", "water-track"):
        result = method_function(method)(m1, gavia_baseline(), SmoothOptions())
        assert result.summary["status"] == "ok", (method, result.summary["reasons"])


# --- the command line ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def diverging_model_file(tmp_path_factory):
    from auvgraph.model.modelfile import save_model

    path = tmp_path_factory.mktemp("models") / "diverging.json"
    save_model(diverging(gavia_baseline()), path)
    return path


def test_cli_failed_exits_3_with_one_line_and_writes_nothing(tmp_path, capsys, diverging_model_file):
    from auvgraph.cli.main import main

    out = tmp_path / "r"
    status = main(["--quiet", "smooth", str(DATASETS / "tamar-m1"), "--out", str(out), "--method", "thesis",
                   "--model", str(diverging_model_file)])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 3
    assert len(err) == 1 and err[0].startswith("auvgraph smooth: failed: ") and "nothing written" in err[0]
    assert not out.exists() and not list(tmp_path.iterdir())
    status = main(["--quiet", "smooth", str(DATASETS / "tamar-m1"), "--out", str(out), "--method", "thesis",
                   "--model", str(diverging_model_file), "--keep-failed"])
    assert status == 3 and len(capsys.readouterr().err.strip().splitlines()) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["reasons"][0]["level"] == "failed"


def test_cli_suspect_is_written_announced_evaluated_and_recorded(tmp_path, capsys, diverging_model_file):
    from rerun.chunk import RrdReader

    from auvgraph.cli.main import main

    out = tmp_path / "r"
    status = main(["--quiet", "smooth", str(DATASETS / "tamar-m1"), "--out", str(out),
                   "--model", str(diverging_model_file), "--rrd"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 0
    assert len(err) == 1 and err[0].startswith("auvgraph smooth: suspect: ") and "open-loop" in err[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "suspect" and summary["model_check"]["prior"] == "dropped"
    texts = {}
    for chunk in RrdReader(out / "recording.rrd").stream().to_chunks():
        if str(chunk.entity_path).startswith("/status/"):
            batch = chunk.to_record_batch()
            texts[str(chunk.entity_path)] = (batch.column("TextLog:text").to_pylist()[0][0],
                                             batch.column("TextLog:level").to_pylist()[0][0])
    (text, level), = texts.values()
    assert "suspect" in text and "model_diverges" in text and level == "WARN"
    assert main(["--quiet", "evaluate", str(DATASETS / "tamar-m1"), str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].endswith("| status |") and lines[3].endswith("| suspect |")
    assert any(line.startswith("r: suspect: ") for line in lines)


def test_a_type_of_few_factors_is_suspect_only_when_improbable():
    """One 6-dof bias prior at 3.7 per dof is p ≈ 1e-3 (not suspect); at 7 per dof it is; a
    thousand GPS residuals at 3.5 per dof are suspect (the plain limit of 3 holds for many)."""
    t1 = np.array([0.0])
    codes = lambda res: [r["code"] for r in verdict.factor_checks(res, None, None)[0]]  # noqa: E731
    assert codes({"bias_prior": (t1, np.sqrt([22.0]))}) == []
    assert codes({"bias_prior": (t1, np.sqrt([42.0]))}) == ["cost_bias_prior"]
    many = np.full(1000, np.sqrt(7.0))
    assert "cost_gps" in codes({"gps": (np.arange(1000.0), many)})
    assert verdict.chi2_quantile(6) == pytest.approx(22.458, rel=0.01)


def test_a_prior_the_data_override_is_reported_not_suspect():
    """The tidal-rate prior of the depth-uniform current at 42 per 6 dof (a current growing
    faster than a tide, npsauv-growing) is reported at level ok; the IMU bias prior at the
    same cost is suspect (a sensor's specification, not a statement of what is usual)."""
    t1 = np.array([0.0])
    reasons, table = verdict.factor_checks({"common_current_prior": (t1, np.sqrt([42.0])),
                                            "bias_prior": (t1, np.sqrt([42.0]))}, None, None)
    by_code = {r["code"]: r for r in reasons}
    assert by_code["prior_overridden_common_current_prior"]["level"] == "ok"
    assert by_code["cost_bias_prior"]["level"] == "suspect"
    assert verdict.status_of([by_code["prior_overridden_common_current_prior"]]) == "ok"
    assert table["factor_costs"]["common_current_prior"]["chi2_per_dof"] == pytest.approx(7.0)
