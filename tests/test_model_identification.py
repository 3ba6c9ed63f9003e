"""auvgraph.model.identification: LS (2.13), RLS (2.14), PEM (2.15), on synthetic data
built from the model and on the simulator's Trevallyn missions."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from auvgraph.errors import InsufficientDataError, ModelFileError
from auvgraph.model.identification import (
    LEFT_OUT_REASONS,
    RecursiveLeastSquares,
    fit_rms,
    identification_data,
    identify,
    least_squares_fit,
    reject_spikes,
    run_identify,
)
from auvgraph.model.modelfile import gavia_baseline, load_model
from auvgraph.model.synthetic import synthetic_id_mission


@pytest.fixture(scope="module")
def baseline():
    return gavia_baseline()


@pytest.fixture(scope="module")
def noiseless(baseline):
    return synthetic_id_mission(baseline, duration=240.0, seed=1, accel_noise=0.0,
                                gyro_noise=0.0, dvl_noise=0.0)


@pytest.fixture(scope="module")
def noisy(baseline):
    return synthetic_id_mission(baseline, duration=240.0, seed=1)


# --- estimators -----------------------------------------------------------------------------
def test_rls_with_unit_forgetting_equals_batch_least_squares():
    rng = np.random.default_rng(0)
    H = rng.normal(size=(400, 5)) * [1.0, 10.0, 0.1, 3.0, 1.0]
    theta = np.array([0.5, -2.0, 7.0, 0.01, -1.0])
    y = H @ theta + rng.normal(0, 0.01, 400)
    ls, cov, rms, _ = least_squares_fit(H, y)
    rls = RecursiveLeastSquares(5, forgetting=1.0).run(H, y)[-1]
    np.testing.assert_allclose(rls, ls, rtol=1e-6, atol=1e-7)
    # The standard errors match the scatter: |error| within 4σ.
    assert np.all(np.abs(ls - theta) < 4 * np.sqrt(np.diag(cov)))
    assert rms == pytest.approx(0.01, rel=0.1)


def test_rls_forgetting_tracks_a_parameter_step():
    rng = np.random.default_rng(1)
    H = np.column_stack([rng.normal(size=600), np.ones(600)])
    theta = np.where(np.arange(600)[:, None] < 300, [1.0, 0.0], [1.0, 0.5])
    y = np.sum(H * theta, axis=1) + rng.normal(0, 0.01, 600)
    tracked = RecursiveLeastSquares(2, forgetting=0.95).run(H, y)
    frozen = RecursiveLeastSquares(2, forgetting=1.0).run(H, y)
    assert tracked[-1, 1] == pytest.approx(0.5, abs=0.02)   # T0 = 20 samples
    assert frozen[-1, 1] == pytest.approx(0.25, abs=0.05)   # the average of both halves


def test_spike_rejection():
    rng = np.random.default_rng(2)
    f = np.column_stack([np.sin(np.arange(1000) / 50.0), np.zeros(1000), -9.81 + np.zeros(1000)])
    f += rng.normal(0, 0.005, f.shape)
    spikes = rng.random(1000) < 0.08
    dirty = f + spikes[:, None] * rng.normal(0, 3.0, (1000, 3))
    clean, mask = reject_spikes(dirty)
    big = spikes & (np.abs(dirty - f).max(axis=1) > 0.3)
    assert np.all(mask[big])
    assert np.abs(clean - f).max() < 0.3


# --- synthetic data -------------------------------------------------------------------------
def test_noiseless_least_squares_recovers_the_parameters(baseline, noiseless):
    # The Gavia's surge is quasi-static: the thrust scale is not in the data, so the
    # physical α come back only with the true X_n held (the start model's).
    report = identify(noiseless, method="ls", start=baseline)
    m = report.model
    # Sway and heave are linear in inputs the manoeuvre excites well.
    for k in (0, 1, 3, 4, 5, 6):
        assert m.beta[k] == pytest.approx(baseline.beta[k], rel=0.2, abs=2e-5), f"beta{k + 1}"
    np.testing.assert_allclose(m.gamma, baseline.gamma, rtol=0.02, atol=1e-5)
    # The surge drag and pitch terms (the balance that sets the speed).
    np.testing.assert_allclose(m.alpha[2:6], baseline.alpha[2:6], rtol=0.1)
    assert max(report.fit_rms) < 1e-3
    assert report.held == ("alpha9", "alpha10", "alpha11", "beta8", "beta9", "beta10",
                           "thrust_coefficient")


def test_ls_rls_and_pem_agree_on_noisy_data(noisy):
    data = identification_data(noisy)
    reports = {m: identify(noisy, method=m, data=data, validation=False) for m in ("ls", "rls", "pem")}
    fits = np.array([reports[m].fit_rms for m in ("ls", "rls", "pem")])
    # Noise: IMU 0.02 m/s² per sample, DVL 4 mm/s at 1 Hz: fits well below the thesis'
    # 0.13, 0.03, 0.02 m/s, and the three methods within 2 mm/s of each other.
    assert np.all(fits < [0.02, 0.01, 0.01])
    assert np.all(np.ptp(fits, axis=0) < 2e-3)
    np.testing.assert_allclose(reports["rls"].model.alpha[2:6], reports["ls"].model.alpha[2:6],
                               rtol=1e-3)
    assert reports["pem"].fit_rms[0] <= reports["ls"].fit_rms[0] + 1e-4
    assert "alpha4" in reports["ls"].text() and "fit RMS" in reports["ls"].text()


def test_identification_needs_dvl(baseline):
    mission = synthetic_id_mission(baseline, duration=30.0)
    del mission.streams["dvl"]
    with pytest.raises(InsufficientDataError, match="dvl"):
        identify(mission)


def test_negative_rpm_samples_are_dropped(baseline):
    mission = synthetic_id_mission(baseline, duration=60.0, seed=5)
    before = identification_data(mission)
    ctl = mission.controls
    rpm = ctl["rpm"].copy()
    rpm[(ctl.t > 20) & (ctl.t < 30)] = -300.0  # e-brake (the logged command only)
    ctl.columns["rpm"] = rpm
    data = identification_data(mission)
    assert np.any((before.t > 19.5) & (before.t < 30.5))
    assert not np.any((data.t > 19.5) & (data.t < 30.5))
    assert len(data.segments) == len(before.segments) + 1
    # The report counts them: 10 s of 100 Hz IMU samples (the held command covers
    # (20, 30] on the IMU grid), every one under the e-brake reason.
    braked = data.usage.left_out[LEFT_OUT_REASONS[1]]
    assert 995 <= braked <= 1005
    assert data.usage.used + sum(data.usage.left_out.values()) == data.usage.total


def test_dvl_gaps_are_left_out_and_counted(baseline):
    mission = synthetic_id_mission(baseline, duration=60.0, seed=5)
    dvl = mission.dvl
    valid = dvl["valid"].copy()
    valid[(dvl.t > 20) & (dvl.t < 30)] = 0.0   # 10 s without bottom lock
    dvl.columns["valid"] = valid
    data = identification_data(mission)
    gap = data.usage.left_out[LEFT_OUT_REASONS[0]]
    # The bridged interval is from the last fix before (20 s) to the first after (30 s).
    assert 995 <= gap <= 1105
    assert not np.any((data.t > 20.5) & (data.t < 29.5))
    assert "DVL gap" in data.usage.text()


def test_cli_identify_writes_the_model(tmp_path, baseline, capsys):
    from auvgraph.io.mission import write_mission

    path = write_mission(synthetic_id_mission(baseline, duration=60.0, seed=2), tmp_path / "m")
    out = tmp_path / "model.json"
    args = argparse.Namespace(mission=path, out=out, method="ls", forgetting=1.0, calibrate=None,
                              thrust=False, force=False)
    assert run_identify(args) == 0
    printed = capsys.readouterr().out
    assert "surge: fit RMS" in printed and "gamma6" in printed
    assert "samples used" in printed and "verdict: passed" in printed
    model = load_model(out)
    assert model.velocity_rms is not None and model.standard_errors["alpha4"] > 0
    # The validation figures are in the file; the ranges are the run's own.
    v = model.validation
    assert v["passed"] and v["bounded"] and not v["accepted_poor_fit"]
    assert len(v["in_sample_rms"]) == 3 and len(v["held_out_rms"]) == 3
    samples = v["samples"]
    assert samples["used"] + sum(samples["left_out"].values()) == samples["total"]
    # Only the DVL intervals around the RPM steps (3 s at 1 Hz DVL per step) are left out.
    assert {k for k, n in samples["left_out"].items() if n} <= {LEFT_OUT_REASONS[2], LEFT_OUT_REASONS[5]}
    assert samples["used"] > 0.9 * samples["total"]
    assert model.rpm_range[0] >= 449 and model.rpm_range[1] <= 851
    with pytest.raises(ModelFileError, match="--force"):
        run_identify(args)
    args.force = True
    assert run_identify(args) == 0


# --- the simulator's missions ---------------------------------------------------------------
sim = pytest.importorskip("auvgraph.sim.scenarios")


@pytest.fixture(scope="module")
def trevallyn():
    return sim.simulate_scenario("trevallyn-id"), sim.simulate_scenario("trevallyn-val")


@pytest.mark.slow
def test_identified_model_predicts_the_validation_run(trevallyn):
    id_run, val_run = trevallyn
    val = identification_data(val_run)
    data = identification_data(id_run)
    fits = {}
    for method in ("ls", "rls", "pem"):
        report = identify(id_run, method=method, data=data, validation=False)
        fits[method] = np.array(fit_rms(report.model, val))
        # Thesis Table 2.4: 0.13, 0.03, 0.02 m/s against the DVL-aided INS.
        assert np.all(fits[method] <= [0.13, 0.03, 0.02]), (method, fits[method])
    spread = np.ptp(np.array(list(fits.values())), axis=0)
    assert np.all(spread < 5e-3), spread
    # The identified model beats the shipped baseline on this (different) vehicle's surge.
    assert fits["ls"][0] < fit_rms(gavia_baseline(), val)[0]


@pytest.mark.slow
def test_wrong_thrust_coefficient_still_fits(baseline):
    x_n = 1.3 * baseline.thrust_coefficient
    id_run = sim.simulate_scenario("trevallyn-id", thrust_coefficient=x_n)
    data = identification_data(id_run)
    free = identify(id_run, method="ls", identify_thrust=True, data=data, validation=False)
    right = identify(id_run, method="ls", start=baseline.replace(thrust_coefficient=x_n), data=data,
                     validation=False)
    assert free.fit_rms[0] <= 1.1 * right.fit_rms[0] + 1e-3
    assert free.fit_rms[0] < 0.02
    # With the baseline's stiffness the thrust scale is not in the data: it is reported.
    if not free.identifiable["thrust_coefficient"]:
        assert free.notes and "not identifiable" in free.notes[0]


# --- any vehicle: no Gavia window, scale-invariant conditioning, thrust, validation ----------
def _scaled_rpm(mission, factor: float):
    """The same run flown by a vehicle whose propeller turns ``factor`` × faster with
    X_n / factor² (identical thrust, so identical motion): only the RPM log changes."""
    import copy

    out = copy.deepcopy(mission)
    out.controls.columns["rpm"] = mission.controls["rpm"] * factor
    return out


@pytest.fixture(scope="module")
def trevallyn_id():
    return sim.simulate_scenario("trevallyn-id")


def test_scaled_propeller_keeps_its_data_and_conditioning(trevallyn_id):
    """×0.25 (110-245 rpm) and ×3 (1350-2925 rpm): the Gavia window (450-975) kept
    none of the ×0.25 run's samples and none of the ×3 run's; now every vehicle keeps
    the same ≥ 95 %, the scaled regression has the same condition number and the
    model the same fit and the same X_n·RPM² (X_n scales as 1/factor²)."""
    from auvgraph.model.identification import _axis_problem, _free_mask

    reports, raw = {}, {}
    for factor in (0.25, 1.0, 3.0):
        mission = _scaled_rpm(trevallyn_id, factor)
        data = identification_data(mission)
        assert data.usage.used >= 0.95 * data.usage.total, (factor, data.usage.text())
        reports[factor] = identify(mission, method="ls", data=data, validation=False)
        free = _free_mask("surge", False)
        H, _ = _axis_problem(data, "surge", reports[factor].model, True, free)
        raw[factor] = np.linalg.cond(H)
    ref = reports[1.0]
    for factor in (0.25, 3.0):
        r = reports[factor]
        for axis in ("surge", "sway", "heave"):
            assert r.condition[axis] == pytest.approx(ref.condition[axis], rel=1e-6), axis
        np.testing.assert_allclose(r.fit_rms, ref.fit_rms, rtol=1e-3, atol=1e-6)
        assert r.model.thrust_coefficient * factor ** 2 == pytest.approx(
            ref.model.thrust_coefficient, rel=1e-6)
        assert r.model.rpm_range[0] <= 450 * factor and r.model.rpm_range[1] >= 975 * factor - 1
    # Without the column scaling the RPM² column alone moves the condition number by
    # (3 / 0.25)² = 144 (it is the largest column): the scaling is what makes them equal.
    assert raw[3.0] / raw[0.25] == pytest.approx(144.0, rel=0.05)
    assert ref.condition["surge"] < 1e4


def _slow_surge(model, factor):
    """The same vehicle with drag and thrust × ``factor``: same speeds, surge time
    constant / factor (≈ 4 ms / factor)."""
    a = list(model.alpha)
    a[3:6] = [x * factor for x in a[3:6]]
    return model.replace(alpha=tuple(a), thrust_coefficient=model.thrust_coefficient * factor)


def test_thrust_is_identified_where_the_rpm_steps_excite_it(trevallyn_id):
    # A surge time constant ≈ 1.8 s: the speed follows each RPM step visibly.
    truth = _slow_surge(sim.true_vehicle(), 1 / 400)
    mission = sim.simulate_scenario("trevallyn-id", vehicle=truth)
    report = identify(mission, method="ls", validation=False)
    assert report.thrust.identified, report.notes
    assert report.model.thrust_coefficient == pytest.approx(truth.thrust_coefficient, rel=0.03)
    assert report.thrust.vif < 100 and report.identifiable["thrust_coefficient"]
    assert "thrust coefficient identified" in report.text()
    # The Gavia (≈ 4 ms): quasi-static surge, RPM² collinear with the drag columns.
    quasi = identify(trevallyn_id, method="ls", validation=False)
    assert not quasi.thrust.identified
    assert quasi.thrust.vif > 1000 and not quasi.thrust.checks["collinearity (VIF)"]
    assert "thrust coefficient not identifiable" in quasi.text()
    assert quasi.model.provenance["thrust"]["identified"] is False
    # Held from the output-error profile, the fit is as good as with the true X_n.
    true_xn = identify(trevallyn_id, method="ls", validation=False,
                       start=sim.true_vehicle().replace(alpha=(0.0,) * 11))
    assert quasi.fit_rms[0] <= 1.02 * true_xn.fit_rms[0]


def test_validation_catches_a_diverging_model(noisy, baseline):
    from auvgraph.model.identification import validate_model

    data = identification_data(noisy)
    good = validate_model(baseline.replace(lateral_limit=0.5), data)
    assert good.bounded, good.bounded_detail
    unstable = baseline.with_parameters(gamma3=0.2)      # heave damping of the wrong sign
    bad = validate_model(unstable, data)
    assert not bad.bounded and not bad.passed
    assert any("bounded" in r for r in bad.reasons)


def test_old_and_new_model_files_load(tmp_path, baseline):
    import json

    from auvgraph.model.modelfile import (
        BASELINE_ALPHA,
        effective_thrust_coefficient,
        model_to_dict,
        ohau_calibrated,
        save_model,
    )

    # The shipped files hold what the code used to: Table 5.3 and the effective X_n.
    assert baseline.alpha == BASELINE_ALPHA and baseline.rpm_range == (450.0, 975.0)
    assert baseline.thrust_coefficient == effective_thrust_coefficient()
    assert ohau_calibrated().alpha[9] == -1.0225
    # An old file (no validation, with ranges) and a minimal one (no ranges) load.
    old = model_to_dict(baseline)
    assert "validation" not in old
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert load_model(tmp_path / "old.json") == baseline
    for key in ("rpm_range", "speed_range", "lateral_limit", "velocity_rms", "standard_errors",
                "provenance", "description", "name"):
        old.pop(key, None)
    (tmp_path / "minimal.json").write_text(json.dumps(old))
    minimal = load_model(tmp_path / "minimal.json")
    assert minimal.rpm_range is None and minimal.speed_range is None
    # A model without ranges is written without them, with validation it round-trips.
    path = save_model(minimal.replace(validation={"passed": True}), tmp_path / "new.json")
    text = json.loads(path.read_text())
    assert "rpm_range" not in text and text["validation"] == {"passed": True}
    assert load_model(path).validation == {"passed": True}
    (tmp_path / "bad.json").write_text(json.dumps({**text, "validation": [1]}))
    with pytest.raises(ModelFileError, match="validation"):
        load_model(tmp_path / "bad.json")
