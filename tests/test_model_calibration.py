"""auvgraph.model.calibration: alteration parameters (eqs 2.16–2.17) and real-time
calibration with forgetting (§2.6)."""

from __future__ import annotations

import numpy as np
import pytest

from auvgraph.model.calibration import (
    ALTERATION,
    RealTimeCalibration,
    alteration_problem,
    apply_alteration,
    calibrate,
)
from auvgraph.model.identification import fit_rms, identification_data
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.model.synthetic import synthetic_id_mission


@pytest.fixture(scope="module")
def baseline():
    return gavia_baseline()


@pytest.fixture(scope="module")
def field_vehicle(baseline):
    """A vehicle whose environment changed: more drag, a static force, a sway offset."""
    return baseline.with_parameters(alpha6=1.15 * baseline.alpha[5], alpha11=-4.0, beta4=-0.05,
                                    beta10=0.003, gamma3=-0.05, gamma6=0.003)


def test_held_parameters_stay_and_alteration_adds(baseline):
    alteration = {axis: np.arange(1, len(idx) + 1) * 0.01 for axis, idx in ALTERATION.items()}
    model = apply_alteration(baseline, alteration)
    for k in (0, 1, 2):
        assert model.alpha[k] == baseline.alpha[k]
    assert model.beta[:2] == baseline.beta[:2] and model.gamma[0] == baseline.gamma[0]
    assert model.alpha[10] == pytest.approx(0.08) and model.beta[9] == pytest.approx(0.08)
    assert model.gamma[5] == pytest.approx(baseline.gamma[5] + 0.05)


def test_alteration_problem_is_zero_for_the_true_model(baseline):
    mission = synthetic_id_mission(baseline, duration=60.0, seed=3, accel_noise=0.0,
                                   gyro_noise=0.0, dvl_noise=0.0)
    data = identification_data(mission, baseline)
    for axis in ("sway", "heave"):
        _, residual = alteration_problem(baseline, data, axis)
        assert np.sqrt(np.mean(residual ** 2)) < 1e-4
    _, residual = alteration_problem(baseline, data, "surge")
    assert np.sqrt(np.mean(residual ** 2)) < 0.3  # stiff surge: 1 mm/s × 226 s⁻¹


def test_calibration_improves_a_held_out_run(baseline, field_vehicle):
    cal = synthetic_id_mission(field_vehicle, duration=240.0, seed=2)
    held_out = identification_data(synthetic_id_mission(field_vehicle, duration=240.0, seed=3),
                                    baseline)
    report = calibrate(baseline, cal)
    before = np.array(fit_rms(baseline, held_out))
    after = np.array(fit_rms(report.model, held_out))
    assert np.all(after < 0.5 * before), (before, after)
    assert np.all(after < [0.02, 0.01, 0.01])
    assert report.model.alpha[:3] == baseline.alpha[:3]
    assert "alpha11" in report.text()


def test_real_time_calibration_tracks_a_parameter_step(baseline):
    """Static forces appear half-way (surge −0.5 m/s², sway +0.005 m/s²: α11 and β10
    steps); thesis Table 2.6 compares predicted and measured accelerations for
    λ = 1, 0.95, 0.90 at ≈ 1 Hz. The DVL is noiseless here: at 1 Hz its noise enters
    y through the pinning slope and would hide a 0.005 m/s² sway step."""
    mission = synthetic_id_mission(baseline, duration=240.0, seed=6, accel_noise=0.005,
                                   dvl_noise=0.0)
    data = identification_data(mission, baseline, rate_hz=1.0)
    t_step = data.t[len(data) // 2]
    late = data.t > t_step
    data.acc[late, 0] += -0.5
    data.acc[late, 1] += 0.005
    errors = {}
    for lam in (1.0, 0.95, 0.90):
        out = RealTimeCalibration(baseline, forgetting=lam).run(data)
        err = np.abs(out["predicted_acceleration"] - data.acc)[data.t > t_step + 40.0]
        errors[lam] = err.mean(axis=0)
    # With forgetting the model follows the step within ~T0 = 10–20 samples; without
    # it the old data keep a large share of the step unexplained.
    for lam in (0.95, 0.90):
        assert errors[lam][0] < 0.5 * errors[1.0][0], errors
        assert errors[lam][1] < 0.2 * errors[1.0][1], errors
        assert errors[lam][1] < 0.001, errors
    assert errors[1.0][1] > 0.3 * 0.005  # λ = 1 really lags (the test can fail)


sim = pytest.importorskip("auvgraph.sim.scenarios")


@pytest.mark.slow
def test_ohau_calibration_on_runs_1_to_4_improves_runs_5_to_8(baseline):
    mission = sim.simulate_scenario("ohau-lawnmower")
    report = calibrate(baseline, mission, segments=["run1", "run2", "run3", "run4"])
    test = identification_data(mission, baseline, segments=["run5", "run6", "run7", "run8"])
    before = np.array(fit_rms(baseline, test))
    after = np.array(fit_rms(report.model, test))
    improvement = 1.0 - after / before
    # Thesis §2.5.3: 73 %, 50 %, 50 % better in u, v, w.
    assert np.all(improvement >= [0.73, 0.50, 0.50]), (before, after)
