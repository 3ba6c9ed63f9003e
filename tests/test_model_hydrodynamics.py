"""auvgraph.model.hydrodynamics, parameters and modelfile: the equations, the
integrator against a fine reference, the thrust decision and the model file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from auvgraph.errors import InsufficientDataError, ModelFileError
from auvgraph.io.tables import Table
from auvgraph.model.hydrodynamics import (
    ModelInputs,
    accelerations,
    inputs_from_mission,
    model_velocity,
    reference_water_velocity,
    regressors,
    simulate_water_velocity,
    steady_surge,
    step_water_velocity,
    thrust_acceleration,
)
from auvgraph.model.modelfile import (
    PUBLISHED_THRUST_COEFFICIENT,
    gavia_baseline,
    load_model,
    model_to_dict,
    ohau_calibrated,
    save_model,
)
from auvgraph.model.synthetic import synthetic_id_mission


@pytest.fixture(scope="module")
def baseline():
    return gavia_baseline()


def manoeuvring_inputs(duration=6.0, rate=100.0, rpm_step_at=3.005):
    """Rates, pitch, yaw and an RPM step: every term of eqs 2.9–2.11 is active."""
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    return ModelInputs.constant(
        t, rpm=np.where(t < rpm_step_at, 700.0, 825.0), pitch=0.3 * np.sin(t),
        yaw=3.0 * np.sin(t / 5.0), r=0.2 * np.sin(t), q=0.1 * np.cos(2 * t), p=0.05 * np.sin(3 * t),
        r_dot=0.2 * np.cos(t), q_dot=-0.2 * np.sin(2 * t), p_dot=0.15 * np.cos(3 * t))


# --- the thrust decision ------------------------------------------------------------------
def test_baseline_reaches_the_thesis_speeds(baseline):
    # §4.3.2: ≈ 2.04 m/s at 700 RPM, 1.43–2.46 m/s over 525–825 RPM.
    u = steady_surge(baseline, [525.0, 700.0, 825.0])
    assert u[1] == pytest.approx(2.04, abs=1e-9)
    assert 1.43 <= u[0] <= 2.46 and 1.43 <= u[2] <= 2.46
    assert u[0] == pytest.approx(1.516, abs=2e-3) and u[2] == pytest.approx(2.390, abs=2e-3)
    assert baseline.thrust_coefficient == pytest.approx(4.746e-4, rel=1e-3)
    assert "95e-6" in baseline.description


def test_published_thrust_coefficient_is_too_slow(baseline):
    # The caveat the thrust decision rests on: X_n = 95e-6 settles at 0.82 m/s at 700 RPM.
    literal = baseline.replace(thrust_coefficient=PUBLISHED_THRUST_COEFFICIENT)
    assert steady_surge(literal, 700.0) == pytest.approx(0.82, abs=0.005)


def test_steady_surge_is_an_equilibrium(baseline):
    rpm = np.array([450.0, 600.0, 975.0])
    pitch = np.array([0.0, -0.4, 0.3])
    u = steady_surge(baseline, rpm, pitch)
    inputs = {"rpm": rpm, "pitch": pitch, "yaw": 0.0, "p": 0.0, "q": 0.0, "r": 0.0,
              "p_dot": 0.0, "q_dot": 0.0, "r_dot": 0.0}
    acc = accelerations(baseline, np.column_stack([u, 0 * u, 0 * u]), inputs)
    assert np.abs(acc[:, 0]).max() < 1e-9
    # Nose up (θ > 0) with α3 < 0 slows the vehicle.
    assert u[2] < steady_surge(baseline, 975.0)


# --- equations ----------------------------------------------------------------------------
def test_accelerations_equal_regressors_times_parameters():
    rng = np.random.default_rng(3)
    model = ohau_calibrated()  # every α, β, γ non-zero
    n = 50
    uvw = np.column_stack([rng.uniform(0.5, 2.5, n), rng.uniform(-0.4, 0.4, n),
                           rng.uniform(-0.4, 0.4, n)])
    inputs = ModelInputs(t=np.arange(n), rpm=rng.uniform(450, 975, n), roll=rng.normal(0, .1, n),
                         pitch=rng.normal(0, .3, n), yaw=rng.uniform(-3, 3, n),
                         p=rng.normal(0, .1, n), q=rng.normal(0, .1, n), r=rng.normal(0, .1, n),
                         p_dot=rng.normal(0, .1, n), q_dot=rng.normal(0, .1, n),
                         r_dot=rng.normal(0, .1, n))
    h_u, h_v, h_w = regressors(uvw, inputs)
    assert h_u.shape == (n, 11) and h_v.shape == (n, 10) and h_w.shape == (n, 6)
    acc = accelerations(model, uvw, inputs)
    np.testing.assert_allclose(acc[:, 0], h_u @ model.alpha_array
                               + thrust_acceleration(model, inputs.rpm), rtol=1e-12)
    np.testing.assert_allclose(acc[:, 1], h_v @ model.beta_array, atol=1e-12)
    np.testing.assert_allclose(acc[:, 2], h_w @ model.gamma_array, atol=1e-12)


def test_quadratic_lateral_terms_saturate_beyond_the_fitted_range(baseline):
    # β3 > 0, β4 < 0: plain v|v| would make v̇ > 0 for v > 0.82 m/s (unstable).
    inputs = {k: 0.0 for k in ("rpm", "pitch", "yaw", "p", "q", "r", "p_dot", "q_dot", "r_dot")}
    v = np.array([0.3, 0.9, 2.0, 5.0])
    acc = accelerations(baseline, np.column_stack([0 * v, v, 0 * v]), inputs)[:, 1]
    assert np.all(acc < 0)
    lim = baseline.lateral_limit
    np.testing.assert_allclose(acc[1:], baseline.beta[2] * lim ** 2 + baseline.beta[3] * v[1:])


def test_sway_beyond_instability_speed_decays(baseline):
    t = np.arange(0.0, 120.0, 0.01)
    v = simulate_water_velocity(baseline, ModelInputs.constant(t), v0=(2.04, 1.5, -1.0))
    assert np.all(np.isfinite(v))
    assert abs(v[-1, 1]) < 0.1 * 1.5 and np.all(np.diff(np.abs(v[:, 1])) <= 1e-12)


# --- integration ----------------------------------------------------------------------------
def test_simulation_converges_to_fine_rk4_reference(baseline):
    inputs = manoeuvring_inputs()
    v0 = (2.04, 0.1, 0.05)
    ref = reference_water_velocity(baseline, inputs, dt=1e-4, v0=v0)
    sim = simulate_water_velocity(baseline, inputs, v0=v0)
    err = np.abs(sim - ref)
    away = np.abs(inputs.t - 3.01) > 0.1  # the step transient lasts ~4 ms
    assert err[away, 0].max() < 2e-4          # 0.02 s surge step
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 1e-2
    fine = simulate_water_velocity(baseline, inputs, v0=v0, surge_step=0.01)
    assert np.abs(fine - ref)[away, 0].max() < 2e-5  # converges as the step shrinks
    assert err[:, 1:].max() < 1e-7
    # The surge did respond to the step (the comparison is not trivially flat).
    assert sim[-1, 0] - sim[0, 0] > 0.3


def test_strongly_nonlinear_sway_both_lateral_paths_converge(baseline):
    # β3, γ2 large: the vectorised fixed-point path and the exponential-Euler loop (its
    # fallback when the iteration does not contract) agree with the RK4 reference.
    from auvgraph.model import hydrodynamics, integrator

    model = baseline.with_parameters(beta3=-0.5, gamma2=-0.8)
    inputs = manoeuvring_inputs(duration=4.0)
    v0 = (2.04, 0.45, -0.4)
    ref = reference_water_velocity(model, inputs, dt=1e-4, v0=v0)
    sim = simulate_water_velocity(model, inputs, v0=v0)
    assert np.abs(sim - ref)[:, 1:].max() < 1e-6
    f = hydrodynamics.sway_forcing(model, inputs)
    limit = np.inf if model.lateral_limit is None else float(model.lateral_limit)
    loop = integrator._lateral_loop(model.beta[3], model.beta[2], f, 0.01, 0.45, limit)
    assert np.abs(loop - ref[:, 1]).max() < 1e-4
    assert ref[-1, 1] < 0.3  # the quadratic damping acted


def test_step_function_matches_reference(baseline):
    inputs = manoeuvring_inputs(duration=2.0, rpm_step_at=1.0)
    ref = reference_water_velocity(baseline, inputs, dt=1e-4, v0=(2.0, 0.05, 0.02))
    state = (2.0, 0.05, 0.02)
    out = [state]
    for k in range(len(inputs) - 1):
        kw = {name: float(getattr(inputs, name)[k]) for name in
              ("rpm", "pitch", "yaw", "p", "q", "r", "p_dot", "q_dot", "r_dot")}
        state = step_water_velocity(baseline, state, dt=0.01, **kw)
        out.append(state)
    out = np.array(out)
    # Inputs are held over each step (the reference interpolates them): small lag
    # errors, larger only at the sample of the RPM step (a 4 ms transient).
    err = np.abs(out - ref)
    away = np.abs(inputs.t - 1.0) > 0.05
    assert err[away, 0].max() < 1e-3
    assert err[:, 0].max() < 0.05
    assert err[:, 1:].max() < 1e-4
    assert all(isinstance(x, float) for x in state)


def test_one_hour_at_100_hz_reaches_the_steady_speeds(baseline):
    """An hour at 100 Hz in one vectorised pass (its time: python -m benchmarks model)."""
    t = np.arange(0.0, 3600.0, 0.01)
    inputs = ModelInputs.constant(t, rpm=np.where((t // 60) % 2 == 0, 700.0, 825.0),
                                  pitch=0.3 * np.sin(t / 20), yaw=3 * np.sin(t / 50),
                                  r=0.1 * np.sin(t / 10), q=0.05 * np.cos(t / 7))
    v = simulate_water_velocity(baseline, inputs)
    assert v.shape == (len(t), 3) and np.all(np.isfinite(v))
    # The RPM steps reach the steady speeds.
    assert v[5999, 0] == pytest.approx(steady_surge(baseline, 700.0, 0.3 * np.sin(59.99 / 20)), abs=0.02)


def test_t_out_interpolates(baseline):
    inputs = manoeuvring_inputs()
    full = simulate_water_velocity(baseline, inputs)
    t_out = np.array([0.5, 1.234, 5.5])
    part = simulate_water_velocity(baseline, inputs, t_out=t_out)
    for j in range(3):
        np.testing.assert_allclose(part[:, j], np.interp(t_out, inputs.t, full[:, j]), atol=1e-12)


# --- inputs from a mission --------------------------------------------------------------------
def test_inputs_from_mission_rates_and_derivatives(baseline):
    mission = synthetic_id_mission(baseline, duration=60.0, seed=4, gyro_noise=2e-4)
    inputs = inputs_from_mission(mission)
    np.testing.assert_array_equal(inputs.t, mission.imu.t)
    from auvgraph.model.synthetic import _body_rates, manoeuvre_inputs

    t, euler, rate, acc, _ = manoeuvre_inputs(60.0, 100.0, seed=4)
    _, omega_dot = _body_rates(euler, rate, acc)
    inner = slice(50, -50)
    err = inputs.r_dot[inner] - omega_dot[inner, 2]
    # Savitzky–Golay over 0.25 s: noise 2e-4 rad/s per sample gives ≈ 2e-3 rad/s² noise.
    assert np.sqrt(np.mean(err ** 2)) < 5e-3
    assert np.sqrt(np.mean(omega_dot[inner, 2] ** 2)) > 5 * np.sqrt(np.mean(err ** 2))
    # A plain difference would amplify the noise well past that.
    naive = np.gradient(mission.imu["wz"], mission.imu.t)[inner] - omega_dot[inner, 2]
    assert np.sqrt(np.mean(naive ** 2)) > 3 * np.sqrt(np.mean(err ** 2))


@pytest.mark.parametrize("n", [3, 4, 5, 24, 25, 26, 400])
def test_smoothed_derivative_is_scipys_savitzky_golay(n):
    """The derivative without scipy.signal: the weights and the "interp" edges of
    ``savgol_filter(x, window, 2, deriv=1, mode="interp")`` to rounding, on windows cut by
    short records; a quadratic's slope exactly, edges included."""
    from scipy.signal import savgol_coeffs, savgol_filter

    from auvgraph.model.hydrodynamics import savgol_derivative_weights, smoothed_derivative

    t = 3.0 + 0.01 * np.arange(n)
    x = np.cumsum(np.random.default_rng(n).normal(size=n))
    window = min(25, n if n % 2 else n - 1)
    want = savgol_filter(x, window, 2, deriv=1, delta=0.01, mode="interp")
    np.testing.assert_allclose(smoothed_derivative(t, x), want, rtol=0, atol=1e-12 * np.abs(want).max())
    for w, order, dt in ((window, 2, 0.01), (7, 3, 0.05), (25, 4, 0.002)):
        coeffs = savgol_coeffs(w, order, deriv=1, delta=dt, use="dot")
        np.testing.assert_allclose(savgol_derivative_weights(w, order, dt), coeffs, rtol=0,
                                   atol=1e-12 * np.abs(coeffs).max())
    quadratic = 0.7 - 2.0 * (t - 3.1) + 5.0 * (t - 3.1) ** 2
    np.testing.assert_allclose(smoothed_derivative(t, quadratic), -2.0 + 10.0 * (t - 3.1), atol=1e-9)


def test_smoothing_path_does_not_import_scipy_signal(tmp_path):
    """The model's inputs (the smoothing path's one Savitzky–Golay use) leave scipy.signal
    unimported (about 1 s of start-up on the command line, docs/performance.md)."""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from auvgraph.model.hydrodynamics import smoothed_derivative\n"
            "import auvgraph.graph.smoother, auvgraph.graph.navigator\n"
            "smoothed_derivative(0.01 * np.arange(300), np.sin(np.arange(300)))\n"
            "print('scipy.signal' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_inputs_from_mission_unwraps_yaw_and_holds_rpm(baseline):
    mission = synthetic_id_mission(baseline, duration=20.0, seed=1)
    t = mission.attitude.t
    yaw = np.pi - np.mod(np.pi - (np.pi - 0.2 + 0.02 * t), 2 * np.pi)  # crosses +π → −π
    mission.streams["attitude"] = Table.from_arrays("attitude", t=t, roll=0 * t, pitch=0 * t, yaw=yaw)
    mission.streams["controls"] = Table.from_arrays("controls", t=np.array([0.0, 10.0]),
                                                    rpm=np.array([600.0, 900.0]))
    inputs = inputs_from_mission(mission, rate_hz=7.0)
    unwrapped = np.unwrap(inputs.yaw)
    np.testing.assert_allclose(unwrapped, np.pi - 0.2 + 0.02 * inputs.t, atol=1e-9)
    assert np.all(inputs.rpm[inputs.t < 10.0] == 600.0) and np.all(inputs.rpm[inputs.t >= 10.0] == 900.0)


def test_model_velocity_needs_controls(baseline):
    mission = synthetic_id_mission(baseline, duration=10.0)
    v = model_velocity(baseline, mission, t_out=np.array([1.0, 5.0]))
    assert v.shape == (2, 3)
    del mission.streams["controls"]
    with pytest.raises(InsufficientDataError, match="controls"):
        model_velocity(baseline, mission)


# --- model files ------------------------------------------------------------------------------
def test_model_file_round_trip_is_exact_and_deterministic(tmp_path, baseline):
    model = baseline.replace(standard_errors={"alpha1": 0.01}, velocity_rms=(0.1, 0.02, 0.03))
    a = save_model(model, tmp_path / "a.json")
    b = save_model(model, tmp_path / "b.json")
    assert a.read_bytes() == b.read_bytes()
    back = load_model(a)
    assert back == model
    data = json.loads(a.read_text())
    assert data["format"] == "auvgraph-model/1" and len(data["alpha"]) == 11


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(format="auvgraph-model/2"), "format"),
    (lambda d: d.update(alpha=d["alpha"][:8]), "alpha"),
    (lambda d: d.update(gamma=d["gamma"] + [0.0]), "gamma"),
    (lambda d: d["beta"].__setitem__(2, float("nan")), "non-finite"),
    (lambda d: d.update(thrust_coefficient="fast"), "thrust_coefficient"),
])
def test_bad_model_files_raise_one_clear_error(tmp_path, baseline, mutate, message):
    data = model_to_dict(baseline)
    mutate(data)
    path = tmp_path / "m.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match=message) as info:
        load_model(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_and_invalid_json(tmp_path):
    with pytest.raises(ModelFileError, match="not found"):
        load_model(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{\"format\": ")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load_model(bad)
