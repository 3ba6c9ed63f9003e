"""Tests of factors.current_layers: layer indexing and the smoothness/time/prior factors."""

import gtsam
import numpy as np
import pytest

from factors.current_layers import (
    current_prior_factor,
    current_time_walk_factor,
    layer_centre_depth,
    layer_of_depth,
    layer_smoothness_factor,
)
from factors.keys import C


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
