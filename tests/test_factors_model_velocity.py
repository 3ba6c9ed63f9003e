"""Tests of factors.model_velocity: V − C − R v_model at truth, signs, noise, correlation."""

import gtsam
import numpy as np
import pytest

from factors import custom
from factors.keys import A, C, V
from factors.model_velocity import (
    BASELINE_MODEL_RMS,
    calibrated_model_velocity_factor,
    calibration_hold_factor,
    calibration_matrix,
    correlated_sigma,
    model_sigma,
    model_velocity_factor,
)

R_NB = gtsam.Rot3.Ypr(1.2, -0.44, 0.03).matrix()  # heading 69°, pitch −25° (nose down), roll 2°
V_MODEL = np.array([2.0, 0.05, 0.1])               # body axes, relative to water
CURRENT = np.array([0.6, -0.5, 0.0])
SIGMA = np.array([0.13, 0.03, 0.02])


def truth_values():
    vals = gtsam.Values()
    vals.insert(V(0), CURRENT + R_NB @ V_MODEL)
    vals.insert(C(0), CURRENT)
    return vals


def test_zero_error_at_truth():
    factor = model_velocity_factor(V(0), C(0), R_NB, V_MODEL, SIGMA)
    assert np.max(np.abs(factor.unwhitenedError(truth_values()))) < 1e-12


def test_error_sign_and_units():
    factor = model_velocity_factor(V(0), C(0), R_NB, V_MODEL, SIGMA)
    delta = np.array([0.1, -0.2, 0.05])
    vals = truth_values()
    vals.update(V(0), vals.atVector(V(0)) + delta)
    np.testing.assert_allclose(factor.unwhitenedError(vals), delta, atol=1e-12)  # +δ in V → +δ
    vals = truth_values()
    vals.update(C(0), CURRENT + delta)
    np.testing.assert_allclose(factor.unwhitenedError(vals), -delta, atol=1e-12)  # +δ in C → −δ


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_noise_is_body_axes_sigma(axis):
    # A one-sigma error along body axis i (rotated to NED) whitens to norm 1.
    factor = model_velocity_factor(V(0), C(0), R_NB, V_MODEL, SIGMA)
    vals = truth_values()
    vals.update(V(0), vals.atVector(V(0)) + R_NB[:, axis] * SIGMA[axis])
    np.testing.assert_allclose(factor.error(vals), 0.5, rtol=1e-9)


def test_robust_kernel_option():
    factor = model_velocity_factor(V(0), C(0), R_NB, V_MODEL, SIGMA, robust_kernel="huber")
    vals = truth_values()
    vals.update(V(0), vals.atVector(V(0)) + R_NB[:, 0] * 10 * SIGMA[0])
    # Huber on the 3-vector's norm, k = 2.2155 (1.345 mapped to χ₃, factors.robust.vector_threshold):
    # cost k(|e| − k/2) instead of ½e² for |e| = 10.
    k = 2.2155
    np.testing.assert_allclose(factor.error(vals), k * (10 - k / 2), rtol=1e-4)


def test_known_attitude_error_bound():
    # Treating the INS attitude as known: 0.01° of attitude error at 2 m/s.
    dtheta = np.deg2rad(0.01)
    R_err = R_NB @ gtsam.Rot3.Expmap(np.array([0.0, 0.0, dtheta])).matrix()
    v_err = np.linalg.norm((R_err - R_NB) @ np.array([2.0, 0.0, 0.0]))
    assert v_err < 0.36e-3
    np.testing.assert_allclose(v_err, dtheta * 2.0, rtol=1e-6)


def test_model_sigma():
    np.testing.assert_allclose(model_sigma(), BASELINE_MODEL_RMS)
    np.testing.assert_allclose(model_sigma((0.03, 0.04, 0.0), speed=2.0, speed_fraction=0.02),
                               [0.05, np.hypot(0.04, 0.04), 0.04])


def test_correlated_sigma_limits():
    sigma = np.array([0.1, 0.02, 0.02])
    np.testing.assert_allclose(correlated_sigma(sigma, 0.0, 0.1), sigma)
    np.testing.assert_allclose(correlated_sigma(sigma, 1e-3, 0.1), sigma, rtol=1e-12)  # τ ≪ Δt
    np.testing.assert_allclose(correlated_sigma(sigma, 100.0, 0.1), sigma * np.sqrt(2000.0), rtol=1e-3)
    np.testing.assert_allclose(correlated_sigma(sigma, 10.0, 0.1, form="simple"), sigma * 10.0)
    np.testing.assert_allclose(correlated_sigma(sigma, 0.05, 0.1, form="simple"), sigma)


def test_correlated_sigma_matches_variance_of_the_mean_of_an_ar1_process():
    # Empirical check of the claim in the docstring: with σ_eff the mean of N correlated
    # samples has the variance σ_eff²/N that N independent factors would imply.
    rng = np.random.default_rng(11)
    tau, dt, n, trials = 2.0, 0.1, 2000, 400
    rho = np.exp(-dt / tau)
    e = np.empty((trials, n))
    e[:, 0] = rng.standard_normal(trials)
    shocks = rng.standard_normal((trials, n)) * np.sqrt(1 - rho ** 2)
    for i in range(1, n):  # 2000 steps over 400 trials at once
        e[:, i] = rho * e[:, i - 1] + shocks[:, i]
    empirical = np.var(e.mean(axis=1))
    predicted = correlated_sigma(1.0, tau, dt) ** 2 / n
    # 400 trials: the sample variance has a relative SD of √(2/400) ≈ 7 %.
    assert abs(empirical / predicted - 1.0) < 0.25, (empirical, predicted)


def test_custom_version_matches_builtin_and_its_jacobians():
    builtin = model_velocity_factor(V(0), C(0), R_NB, V_MODEL, SIGMA)
    cf = custom.model_velocity_factor(V(0), C(0), R_NB, V_MODEL, SIGMA)
    vals = truth_values()
    vals.update(V(0), vals.atVector(V(0)) + np.array([0.3, 0.1, -0.2]))
    np.testing.assert_allclose(cf.unwhitenedError(vals), builtin.unwhitenedError(vals), atol=1e-12)
    np.testing.assert_allclose(cf.error(vals), builtin.error(vals), rtol=1e-12)
    A_cf, b_cf = cf.linearize(vals).jacobian()
    A_bi, b_bi = builtin.linearize(vals).jacobian()
    # Same keys in a different order: compare per key.
    cols_cf = dict(zip(cf.keys(), np.split(A_cf, 2, axis=1)))
    cols_bi = dict(zip(builtin.keys(), np.split(A_bi, 2, axis=1)))
    for key in (V(0), C(0)):
        np.testing.assert_allclose(cols_cf[key], cols_bi[key], atol=1e-9)
    np.testing.assert_allclose(b_cf, b_bi, atol=1e-9)


# --- the model calibrated in the graph: A(0) = (k_u, b_v, b_w) ---------------------------

def _with_calibration(vals, a):
    vals.insert(A(0), np.asarray(a, dtype=float))
    return vals


def test_calibrated_factor_at_zero_calibration_is_the_plain_prior():
    plain = model_velocity_factor(V(0), C(0), R_NB, V_MODEL, SIGMA)
    cal = calibrated_model_velocity_factor(V(0), C(0), A(0), R_NB, V_MODEL, SIGMA)
    rng = np.random.default_rng(5)
    for _ in range(3):
        vals = truth_values()
        vals.update(V(0), vals.atVector(V(0)) + rng.normal(scale=0.1, size=3))
        assert cal.error(_with_calibration(gtsam.Values(vals), np.zeros(3))) == pytest.approx(plain.error(vals),
                                                                                            rel=1e-9)


def test_calibration_scales_surge_and_offsets_sway_and_heave():
    """At V = C + R((1 + k_u) u, v + b_v, w + b_w) the calibrated factor is zero; and its
    Jacobian in a is −Σ^{-1/2} R M(v_model) (numerically, by central differences)."""
    a = np.array([-0.08, 0.03, -0.02])
    cal = calibrated_model_velocity_factor(V(0), C(0), A(0), R_NB, V_MODEL, SIGMA)
    vals = gtsam.Values()
    vals.insert(C(0), CURRENT)
    vals.insert(V(0), CURRENT + R_NB @ (V_MODEL + calibration_matrix(V_MODEL) @ a))
    vals.insert(A(0), a)
    assert cal.error(vals) == pytest.approx(0.0, abs=1e-18)
    J = np.asarray(cal.linearize(vals).jacobian()[0], dtype=float)[:, 6:9]
    eps = 1e-6
    num = np.zeros((3, 3))
    for i in range(3):
        cols = []
        for sgn in (1.0, -1.0):
            moved = gtsam.Values(vals)
            moved.update(A(0), a + sgn * eps * np.eye(3)[i])
            cols.append(-np.asarray(cal.linearize(moved).jacobian()[1], dtype=float))  # whitened error
        num[:, i] = (cols[0] - cols[1]) / (2 * eps)
    np.testing.assert_allclose(J, num, rtol=1e-6, atol=1e-6)
    expected = -np.diag(1.0 / SIGMA) @ R_NB.T @ R_NB @ calibration_matrix(V_MODEL)
    np.testing.assert_allclose(J, expected, rtol=1e-9, atol=1e-9)
    # surge scale multiplies u, the offsets add to v and w
    np.testing.assert_allclose(calibration_matrix(V_MODEL) @ a, [a[0] * V_MODEL[0], a[1], a[2]])


def test_the_hold_factor_holds_only_its_parameters():
    """e = S a / σ for the held rows S: the free parameters get no information, the held ones are
    pulled to the identified model (zero) with weight 1/σ², and the Jacobian is S / σ."""
    f = calibration_hold_factor(A(0), [0, 2], sigma=1e-3)
    a = np.array([0.02, -0.3, 0.004])
    vals = _with_calibration(gtsam.Values(), a)
    assert f.error(vals) == pytest.approx(0.5 * ((0.02 / 1e-3) ** 2 + (0.004 / 1e-3) ** 2), rel=1e-12)
    moved = _with_calibration(gtsam.Values(), a + np.array([0.0, 5.0, 0.0]))   # the free sway
    assert f.error(moved) == pytest.approx(f.error(vals), rel=1e-12)
    jac = f.linearize(vals).jacobian()[0]
    np.testing.assert_allclose(jac, np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) / 1e-3)
    with pytest.raises(ValueError, match="at least one"):
        calibration_hold_factor(A(0), [])
