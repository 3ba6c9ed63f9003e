"""Current fields and seabeds of auvgraph.sim.currents."""

import numpy as np
import pytest

from auvgraph.io.tables import Table
from auvgraph.io.validation import check_order
from auvgraph.sim import currents as cur


def test_uniform_current_is_the_same_everywhere():
    c = cur.UniformCurrent((0.3, -0.1, 0.01)).velocity(np.array([0.0, 10.0, 500.0]), 42.0)
    assert c.shape == (3, 3)
    np.testing.assert_allclose(c, np.tile([0.3, -0.1, 0.01], (3, 1)))


def test_power_law_shear_follows_the_one_seventh_law_to_zero_at_the_bed():
    field = cur.PowerLawShear((0.7, 0.0, 0.0), seabed_depth=40.0, exponent=7.0)
    c = field.velocity(np.array([-1.0, 0.0, 20.0, 40.0, 45.0]))
    np.testing.assert_allclose(c[:, 0], [0.7, 0.7, 0.7 * 0.5 ** (1 / 7), 0.0, 0.0], rtol=1e-12)
    speed = field.velocity(np.linspace(0, 40, 41))[:, 0]
    assert np.all(np.diff(speed) < 0)


def test_layered_current_switches_smoothly_at_the_interface():
    field = cur.LayeredCurrent(upper=(0.4, 0.0, 0.0), lower=(0.0, 0.2, 0.0), interface_depth=30.0,
                               thickness=2.0)
    c = field.velocity(np.array([0.0, 30.0, 80.0]))
    np.testing.assert_allclose(c[0], [0.4, 0.0, 0.0], atol=1e-10)
    np.testing.assert_allclose(c[1], [0.2, 0.1, 0.0], atol=1e-12)   # the mean at the interface
    np.testing.assert_allclose(c[2], [0.0, 0.2, 0.0], atol=1e-10)
    # smooth: no jump between 1 cm steps anywhere
    z = np.arange(20.0, 40.0, 0.01)
    assert np.max(np.abs(np.diff(field.velocity(z), axis=0))) < 0.4 * 0.01 / 2.0


def test_tabulated_current_interpolates_linearly_and_holds_outside():
    field = cur.TabulatedCurrent((0.0, 10.0), ((0.0, 0.0, 0.0), (1.0, -1.0, 0.0)))
    c = field.velocity(np.array([-5.0, 2.5, 10.0, 20.0]))
    np.testing.assert_allclose(c[:, 0], [0.0, 0.25, 1.0, 1.0])
    np.testing.assert_allclose(c[:, 1], [0.0, -0.25, -1.0, -1.0])
    with pytest.raises(ValueError):
        cur.TabulatedCurrent((0.0, 0.0), ((0, 0, 0), (1, 1, 1)))


def test_linear_tide_scales_in_time_and_sums_add():
    base = cur.UniformCurrent((0.5, 0.0, 0.0))
    tide = cur.LinearTide(base, rate=1e-3, t0=100.0)
    assert tide.time_varying and not base.time_varying
    c = tide.velocity(np.array([5.0, 5.0]), np.array([100.0, 1100.0]))
    np.testing.assert_allclose(c[:, 0], [0.5, 1.0])
    total = tide + cur.UniformCurrent((0.0, 0.2, 0.0)) + cur.UniformCurrent((0.0, 0.0, 0.01))
    assert total.time_varying
    np.testing.assert_allclose(total.velocity(np.array([1.0]), np.array([100.0]))[0], [0.5, 0.2, 0.01])
    assert total.describe()["type"] == "SumCurrent"


def test_current_truth_table_long_form_is_sorted_as_format_md_wants():
    field = cur.LinearTide(cur.PowerLawShear((0.3, 0.1, 0.0), 20.0), rate=1e-4)
    cols = cur.current_truth_table(field, 20.0, times=np.array([0.0, 60.0, 120.0]))
    assert list(cols) == ["t", "depth", "cn", "ce", "cd"]
    assert len(cols["t"]) == 3 * 21
    check_order("current_truth", Table.from_arrays("current_truth", **cols), "current_truth.csv")
    static = cur.current_truth_table(cur.UniformCurrent((0.1, 0, 0)), 5.0, times=np.array([0.0, 10.0]))
    assert "t" not in static and np.array_equal(static["depth"], np.arange(6.0))


def test_seabeds_give_depth_under_a_position():
    plane = cur.Seabed(depth0=30.0, slope_north=0.01, slope_east=-0.02)
    np.testing.assert_allclose(plane.depth_at([100.0, 0.0], [0.0, 100.0]), [31.0, 28.0])
    assert plane.depth_at_float(100.0, 0.0) == pytest.approx(31.0)
    rough = cur.random_rough_seabed(np.random.default_rng(3), depth0=55.0, rms=1.5)
    n, e = np.meshgrid(np.linspace(-2000, 2000, 201), np.linspace(-2000, 2000, 201))
    d = rough.depth_at(n.ravel(), e.ravel())
    assert abs(np.mean(d) - 55.0) < 0.3
    assert abs(np.std(d) - 1.5) < 0.3
    assert rough.depth_at_float(12.0, -7.0) == pytest.approx(float(rough.depth_at(12.0, -7.0)))
