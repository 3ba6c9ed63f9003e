"""The compiled loops of the model's integration (auvgraph.model.integrator) give NumPy's numbers.

simulate_water_velocity rests on them, and the navigator's estimates were identical to the
digit before and after they replaced the vectorised code; these tests hold the pieces that
re-implement a NumPy function to that function, bit for bit, on random and edge inputs.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from auvgraph.model import integrator

times = st.lists(st.floats(1e-4, 10.0), min_size=1, max_size=60).map(lambda d: np.cumsum([0.0] + d))


@settings(max_examples=200, deadline=None)
@given(t=times, data=st.data())
def test_interp_is_numpys(t, data):
    f = np.array(data.draw(st.lists(st.floats(-1e6, 1e6), min_size=len(t), max_size=len(t))))
    x = np.array(data.draw(st.lists(st.floats(t[0] - 5.0, t[-1] + 5.0), min_size=1, max_size=40)))
    x = np.concatenate([x, t, [np.nan]])   # the nodes themselves, and NaN
    got = integrator.interp(x, t, f)
    want = np.interp(x, t, f)
    assert np.array_equal(got, want, equal_nan=True)


@settings(max_examples=200, deadline=None)
@given(t=times.filter(lambda t: len(t) >= 2), repeat=st.booleans())
def test_median_step_is_numpys(t, repeat):
    if repeat:   # equal steps (a uniform log), the common case
        t = np.arange(len(t)) * 0.01
    assert integrator.median_step(t) == float(np.median(np.diff(t)))


def test_phi1_limits():
    assert integrator.phi1(0.0) == 1.0
    assert abs(integrator.phi1(1e-3) - np.expm1(1e-3) / 1e-3) < 1e-15
    assert integrator.phi1(1e4) == np.expm1(50.0) / 50.0   # capped: finite for an unstable fit
