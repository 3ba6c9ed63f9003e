"""The deep-descent benchmark's reading of the graph's own σ (benchmarks.deep_descents.chance_beyond)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.deep_descents import chance_beyond


@pytest.mark.parametrize("radius", [0.3, 1.0, 2.5])
def test_chance_beyond_matches_draws_of_a_circular_gaussian(radius):
    sigma_axis = 0.63                              # per axis; the 1-σ radius is √2 × that
    e = np.random.default_rng(7).normal(0.0, sigma_axis, size=(400_000, 2))
    drawn = float(np.mean(np.hypot(e[:, 0], e[:, 1]) > radius))
    assert chance_beyond(radius, np.sqrt(2) * sigma_axis) == pytest.approx(drawn, abs=3e-3)


def test_chance_beyond_without_a_sigma_is_certain_or_impossible():
    assert chance_beyond(1.0, 0.0) == 0.0
    assert chance_beyond(-1.0, 0.0) == 1.0
