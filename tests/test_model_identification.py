"""auvgraph.model.identification: LS (2.13), RLS (2.14), PEM (2.15), on synthetic data
built from the model and on the simulator's Trevallyn missions."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from auvgraph.errors import InsufficientDataError, ModelFileError
from auvgraph.model.identification import (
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
    report = identify(noiseless, method="ls")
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
    reports = {m: identify(noisy, method=m, data=data) for m in ("ls", "rls", "pem")}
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


def test_cli_identify_writes_the_model(tmp_path, baseline, capsys):
    from auvgraph.io.mission import write_mission

    path = write_mission(synthetic_id_mission(baseline, duration=60.0, seed=2), tmp_path / "m")
    out = tmp_path / "model.json"
    args = argparse.Namespace(mission=path, out=out, method="ls", forgetting=1.0, calibrate=None,
                              thrust=False, force=False)
    assert run_identify(args) == 0
    printed = capsys.readouterr().out
    assert "surge: fit RMS" in printed and "gamma6" in printed
    model = load_model(out)
    assert model.velocity_rms is not None and model.standard_errors["alpha4"] > 0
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
        report = identify(id_run, method=method, data=data)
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
    free = identify(id_run, method="ls", identify_thrust=True, data=data)
    right = identify(id_run, method="ls", start=baseline.replace(thrust_coefficient=x_n), data=data)
    assert free.fit_rms[0] <= 1.1 * right.fit_rms[0] + 1e-3
    assert free.fit_rms[0] < 0.02
    # With the baseline's stiffness the thrust scale is not in the data: it is reported.
    if not free.identifiable["thrust_coefficient"]:
        assert free.notes and "not identifiable" in free.notes[0]
