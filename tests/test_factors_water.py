"""Tests of factors.water: DVL water track and ADCP bin relations, signs and noise."""

import gtsam
import numpy as np
import pytest

from factors.keys import C, V
from factors.robust import gaussian_ned
from factors.water import (
    adcp_bin_depth,
    adcp_bin_factor,
    adcp_bin_factors,
    water_track_factor,
    water_track_factors,
)

R_NB = gtsam.Rot3.Ypr(-2.0, -0.4, 0.05).matrix()
VELOCITY = np.array([-0.8, -1.2, 0.8])      # NED, over ground
CURRENT_HERE = np.array([0.5, 0.2, 0.0])   # layer at the vehicle
CURRENT_BIN = np.array([0.7, -0.1, 0.01])  # layer of the ADCP bin
SIGMA = np.array([0.3, 0.3, 0.3])


def values():
    vals = gtsam.Values()
    vals.insert(V(0), VELOCITY)
    vals.insert(C(0), CURRENT_HERE)
    vals.insert(C(1), CURRENT_BIN)
    return vals


def test_water_track_zero_at_truth_and_signs():
    v_wt = R_NB.T @ (VELOCITY - CURRENT_HERE)  # vehicle relative to water, body axes
    factor = water_track_factor(V(0), C(0), R_NB, v_wt, SIGMA)
    assert factor.error(values()) < 1e-20
    delta = np.array([0.0, 0.3, 0.0])
    vals = values()
    vals.update(V(0), VELOCITY + delta)
    np.testing.assert_allclose(factor.unwhitenedError(vals), delta, atol=1e-12)
    np.testing.assert_allclose(factor.error(vals), 0.5, rtol=1e-9)  # isotropic 0.3 m/s
    vals = values()
    vals.update(C(0), CURRENT_HERE + delta)
    np.testing.assert_allclose(factor.unwhitenedError(vals), -delta, atol=1e-12)


def test_adcp_bin_zero_at_truth_and_signs():
    u_rel = R_NB.T @ (CURRENT_BIN - VELOCITY)  # water of the bin relative to the vehicle, body axes
    sigma = np.array([0.1, 0.1, 0.05])
    factor = adcp_bin_factor(V(0), C(1), R_NB, u_rel, sigma)
    assert factor.error(values()) < 1e-20
    delta = np.array([0.05, -0.02, 0.01])
    vals = values()
    vals.update(C(1), CURRENT_BIN + delta)
    np.testing.assert_allclose(factor.unwhitenedError(vals), delta, atol=1e-12)   # e = C − V − R u
    vals = values()
    vals.update(V(0), VELOCITY + delta)
    np.testing.assert_allclose(factor.unwhitenedError(vals), -delta, atol=1e-12)
    vals = values()
    vals.update(C(1), CURRENT_BIN + R_NB[:, 2] * sigma[2])  # one sigma along body z
    np.testing.assert_allclose(factor.error(vals), 0.5, rtol=1e-9)


def test_adcp_bin_depth_follows_pitch_and_roll():
    level = np.eye(3)
    np.testing.assert_allclose(adcp_bin_depth(20.0, level, 3.0), 23.0)
    np.testing.assert_allclose(adcp_bin_depth(20.0, level, -3.0), 17.0)
    R = gtsam.Rot3.Ypr(0.3, np.deg2rad(-25.0), 0.0).matrix()
    np.testing.assert_allclose(adcp_bin_depth(20.0, R, 3.0), 20.0 + 3.0 * np.cos(np.deg2rad(25.0)))
    stack = np.stack([level, R])
    np.testing.assert_allclose(adcp_bin_depth(np.array([1.0, 2.0]), stack, 1.0), [2.0, 2.0 + np.cos(np.deg2rad(25.0))])


def test_batched_factors_equal_the_single_ones_and_isotropic_sigma_is_rotation_free():
    """The batch builders make the single-factor relation for every row; an isotropic body σ
    is σ² I in NED (the same whitened error as R diag(σ²) Rᵀ), an anisotropic one is rotated."""
    rng = np.random.default_rng(2)
    n = 12
    R = np.stack([gtsam.Rot3.Ypr(*rng.uniform(-1.0, 1.0, 3)).matrix() for _ in range(n)])
    x = rng.normal(size=(n, 3))
    sigma = np.repeat(rng.uniform(0.05, 0.3, (n, 1)), 3, axis=1)
    sigma[::3] = [0.1, 0.1, 0.05]                               # anisotropic rows
    vals = gtsam.Values()
    for j in range(n + 1):
        vals.insert(C(j), rng.normal(size=3))
    vals.insert(V(0), VELOCITY)
    v_keys, c_keys = [V(0)] * n, [C(j + 1) for j in range(n)]
    for kernel in (None, "huber"):
        batched = {"adcp": adcp_bin_factors(v_keys, c_keys, R, x, sigma, robust_kernel=kernel),
                   "water_track": water_track_factors(v_keys, c_keys, R, x, sigma, robust_kernel=kernel)}
        for i in range(n):
            single = {"adcp": adcp_bin_factor(V(0), C(i + 1), R[i], x[i], sigma[i], robust_kernel=kernel),
                      "water_track": water_track_factor(V(0), C(i + 1), R[i], x[i], sigma[i], robust_kernel=kernel)}
            for kind in single:
                f, g = batched[kind][i], single[kind]
                assert list(f.keys()) == list(g.keys())
                np.testing.assert_allclose(f.unwhitenedError(vals), g.unwhitenedError(vals), rtol=0, atol=1e-14)
                np.testing.assert_allclose(f.error(vals), g.error(vals), rtol=1e-13)
                e = g.unwhitenedError(vals)
                rotated = gaussian_ned(R[i], sigma[i]).whiten(e)     # the body-axes σ rotated to NED
                expected = 0.5 * float(rotated @ rotated)
                if kernel is None:
                    np.testing.assert_allclose(g.error(vals), expected, rtol=1e-12)
    with pytest.raises(ValueError):
        adcp_bin_factor(V(0), C(1), R_NB, np.zeros(3), np.zeros(3))
