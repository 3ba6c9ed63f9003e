"""Tests of factors.current_layers: layer indexing and the smoothness/time/prior factors."""

import gtsam
import numpy as np
import pytest

from factors.current_layers import (
    common_current_start_factor,
    common_current_transition_factor,
    current_prior_factor,
    current_time_walk_factor,
    layer_centre_depth,
    layer_of_depth,
    layer_smoothness_factor,
    linear_sum_factor,
)
from factors.keys import C, T, V, W
from factors.linear import linear_factor


def test_layer_of_depth_boundaries_and_clipping():
    depth = np.array([-0.3, 0.0, 0.999, 1.0, 2.5, 10.0])
    np.testing.assert_array_equal(layer_of_depth(depth, 1.0), [0, 0, 0, 1, 2, 10])
    np.testing.assert_array_equal(layer_of_depth(depth, 0.5, top=1.0), [0, 0, 0, 0, 3, 18])
    assert layer_of_depth(depth, 1.0).dtype.kind == "i"
    with pytest.raises(ValueError):
        layer_of_depth(depth, 0.0)


def test_layer_centre_is_inside_its_layer():
    j = np.arange(20)
    centre = layer_centre_depth(j, 0.7, top=0.2)
    np.testing.assert_array_equal(layer_of_depth(centre, 0.7, top=0.2), j)
    np.testing.assert_allclose(centre[0], 0.2 + 0.35)


def values(c0, c1):
    vals = gtsam.Values()
    vals.insert(C(0), np.asarray(c0, dtype=float))
    vals.insert(C(1), np.asarray(c1, dtype=float))
    return vals


def test_smoothness_zero_for_uniform_current_and_sigma_per_sqrt_metre():
    sigma, dz = 0.02, 4.0
    factor = layer_smoothness_factor(C(0), C(1), sigma, dz)
    assert factor.error(values([0.5, -0.2, 0.0], [0.5, -0.2, 0.0])) < 1e-20
    step = sigma * np.sqrt(dz)  # one sigma over a 4 m layer: 0.04 m/s
    err = factor.unwhitenedError(values([0.5, -0.2, 0.0], [0.5 + step, -0.2, 0.0]))
    np.testing.assert_allclose(err, [step, 0, 0], atol=1e-15)  # e = C_{j+1} − C_j
    np.testing.assert_allclose(factor.error(values([0, 0, 0], [0, step, 0])), 0.5, rtol=1e-9)


def test_smoothness_vertical_sigma_is_absolute():
    factor = layer_smoothness_factor(C(0), C(1), 0.02, 4.0, vertical_sigma=0.005)
    np.testing.assert_allclose(factor.error(values([0, 0, 0], [0, 0, 0.005])), 0.5, rtol=1e-9)


def test_time_walk_sigma_scales_with_sqrt_dt():
    factor = current_time_walk_factor(C(0), C(1), [0.001, 0.001, 0.0001], 100.0)
    np.testing.assert_allclose(factor.error(values([0, 0, 0], [0.01, 0, 0])), 0.5, rtol=1e-9)
    np.testing.assert_allclose(factor.error(values([0, 0, 0], [0, 0, 0.001])), 0.5, rtol=1e-9)
    np.testing.assert_allclose(factor.unwhitenedError(values([1, 0, 0], [0, 0, 0])), [-1, 0, 0])


def test_prior_mean_and_sigma():
    factor = current_prior_factor(C(0), [0.3, 0.1, 0.0], [2.0, 2.0, 0.01])
    vals = gtsam.Values()
    vals.insert(C(0), np.array([0.3, 0.1, 0.02]))
    np.testing.assert_allclose(factor.unwhitenedError(vals), [0, 0, 0.02], atol=1e-15)
    np.testing.assert_allclose(factor.error(vals), 0.5 * 4.0, rtol=1e-9)


def _vectors(**named):
    vals = gtsam.Values()
    for key, x in named.items():
        vals.insert(_KEYS[key], np.asarray(x, dtype=float))
    return vals


_KEYS = {"v": V(3), "w": W(3), "t": T(0), "t1": T(1)}


def test_velocity_split_error_is_v_minus_w_minus_t_whitened():
    f = linear_sum_factor(V(3), [W(3), T(0)], sigma=0.01, in_dims=(3, 6))
    vals = _vectors(v=[1.0, 0.5, 0.1], w=[0.7, 0.6, 0.1], t=[0.2, -0.3, 0.0, 1e-4, 0.0, 0.0])
    e = np.array([1.0 - 0.7 - 0.2, 0.5 - 0.6 + 0.3, 0.0])   # the rate half of T does not enter
    assert f.error(vals) == pytest.approx(0.5 * np.sum((e / 0.01) ** 2), rel=1e-9)
    # the linear factor is the relation at any estimate: error exactly quadratic, Jacobian constant
    J = f.linearize(vals)
    A = np.asarray(J.jacobian()[0], dtype=float)
    b = np.asarray(J.jacobian()[1], dtype=float)
    assert A.shape == (3, 12)
    np.testing.assert_allclose(A, np.hstack([np.eye(3), -np.eye(3), -np.eye(3, 6)]) / 0.01, atol=1e-9)
    np.testing.assert_allclose(-b, e / 0.01, atol=1e-9)   # A δ − b with δ measured from the estimate
    assert list(f.keys()) == [V(3), W(3), T(0)]


def test_linear_factor_rejects_bad_arguments():
    with pytest.raises(ValueError):
        linear_factor([(V(0), np.eye(3))], sigma=0.1)
    with pytest.raises(ValueError):
        linear_factor([(V(0), np.eye(3)), (W(0), np.eye(2))], sigma=0.1)
    with pytest.raises(ValueError):
        linear_factor([(V(0), np.eye(3)), (W(0), -np.eye(3))], sigma=0.0)
    from factors.linear import linear_factors

    keys = np.array([[V(0), W(0)], [V(1), W(1)]], dtype=np.uint64)
    with pytest.raises(ValueError, match="one entry per relation"):   # three blocks for two relations
        linear_factors(keys, [np.eye(3), -np.tile(np.eye(3), (3, 1, 1))], np.eye(3))
    with pytest.raises(ValueError, match="one entry per relation"):
        linear_factors(keys, [np.eye(3), -np.eye(3)], np.eye(3), rhs=np.zeros((3, 3)))
    assert len(linear_factors(keys, [np.eye(3), -np.eye(3)], np.eye(3), rhs=np.zeros((2, 3)))) == 2


def _transition_error(f, s0, s1):
    vals = gtsam.Values()
    vals.insert(T(0), np.asarray(s0, dtype=float))
    vals.insert(T(1), np.asarray(s1, dtype=float))
    return f.error(vals)


def test_transition_is_free_for_a_steady_rate_and_has_the_integrated_walk_covariance():
    dt, sr = 10.0, 2e-6
    f = common_current_transition_factor(T(0), T(1), dt, sr)
    rate = np.array([6e-4, -2e-4, 0.0])
    s0 = np.concatenate([[0.1, 0.2, 0.0], rate])
    s1 = np.concatenate([[0.1, 0.2, 0.0] + rate * dt, rate])
    assert _transition_error(f, s0, s1) == pytest.approx(0.0, abs=1e-12)
    # error = ½ eᵀ Q⁻¹ e with Q = σ² [[dt³/3, dt²/2], [dt²/2, dt]] per axis (checked on north)
    Q = sr ** 2 * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    rng = np.random.default_rng(3)
    for _ in range(3):
        e = rng.normal(size=2) * np.sqrt(np.diag(Q))
        moved = s1.copy()
        moved[0] += e[0]
        moved[3] += e[1]
        assert _transition_error(f, s0, moved) == pytest.approx(0.5 * e @ np.linalg.solve(Q, e), rel=1e-6)
    with pytest.raises(ValueError):
        common_current_transition_factor(T(0), T(1), 0.0, sr)


def test_start_prior_sigmas_for_current_and_rate():
    f = common_current_start_factor(T(0), 1e-3, [1e-4, 1e-4, 1e-6])
    vals = gtsam.Values()
    vals.insert(T(0), np.array([1e-3, 0.0, 0.0, 0.0, 1e-4, 1e-6]))
    assert f.error(vals) == pytest.approx(0.5 * 3.0, rel=1e-9)
