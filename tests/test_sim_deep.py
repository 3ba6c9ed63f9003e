"""Deep, outlier-heavy descents (auvgraph.sim.deep_scenarios): registry, depth, spike fraction,
currents, determinism, and one smoothed end to end."""

import numpy as np
import pytest

from auvgraph.sim.deep_scenarios import DEEP_DESCENTS, DeepDescent, deep_current
from auvgraph.sim.scenarios import SCENARIOS, simulate_scenario

SPEC = {d.name: d for d in DEEP_DESCENTS}


@pytest.fixture(scope="module")
def opposed():
    return simulate_scenario("gavia-deep-opposed")


@pytest.fixture(scope="module")
def opposed_clean():
    """The same mission without the IMU spikes (the same seed: every other draw is shared)."""
    return simulate_scenario("gavia-deep-opposed", imu={"outlier_fraction": 0.0})


@pytest.fixture(scope="module")
def npsauv_tide():
    return simulate_scenario("npsauv-deep-tide", level_run=10.0)


def test_registry_covers_gavia_and_a_sixdof_class():
    assert set(SPEC) <= set(SCENARIOS)
    assert {d.vehicle for d in DEEP_DESCENTS} >= {"gavia", "npsauv"}
    assert all(200.0 <= d.seabed_depth <= 500.0 for d in DEEP_DESCENTS)
    assert max(d.imu_spike_fraction for d in DEEP_DESCENTS) == pytest.approx(0.3)
    kinds = {c["kind"] for d in DEEP_DESCENTS for c in d.current}
    assert {"opposed", "shear"} <= kinds and any(d.tide_rate_per_s > 0 for d in DEEP_DESCENTS)
    with pytest.raises(ValueError, match="unknown deep-descent current"):
        deep_current(({"kind": "eddy"},), 0.0, np.random.default_rng(0), 100.0)


def _check_depth(mission, spec: DeepDescent, lam: float = 1.0):
    bed = spec.seabed_depth * lam
    assert mission.manifest.extra["simulation"]["deep_descent"]["seabed_depth_m"] == pytest.approx(bed)
    level = bed - spec.level_altitude * lam
    assert mission.truth["down"].max() == pytest.approx(level, abs=0.5)
    # DVL: no lock until the last dvl_max_range metres, then locked through the level run
    valid = mission.dvl["valid"] > 0.5
    depth_at_ping = np.interp(mission.dvl.t, mission.truth.t, mission.truth["down"])
    assert np.all(depth_at_ping[valid] >= bed - spec.dvl_max_range * lam - 0.5)
    seg = {s["name"]: s for s in mission.manifest.extra["segments"]}
    assert np.all(valid[mission.dvl.t > seg["level"]["t0"] + 1.0])
    assert mission.gps.t.max() <= seg["descent"]["t0"] + 5.0   # fixes until the antenna is 0.5 m down


def _spike_fraction(mission, clean) -> float:
    """Share of IMU samples that differ from the same seed without spikes (the draws are shared)."""
    f = mission.imu.as_array("fx", "fy", "fz")
    assert np.array_equal(mission.imu.t, clean.imu.t)
    assert np.array_equal(mission.imu.as_array("wx", "wy", "wz"), clean.imu.as_array("wx", "wy", "wz"))
    return float(np.mean(np.any(f != clean.imu.as_array("fx", "fy", "fz"), axis=1)))


def test_gavia_opposed_depth_spikes_and_layers(opposed, opposed_clean):
    spec = SPEC["gavia-deep-opposed"]
    _check_depth(opposed, spec)
    n = len(opposed.imu)
    # binomial: 4 σ of the fraction over n samples
    tol = 4.0 * np.sqrt(spec.imu_spike_fraction * (1 - spec.imu_spike_fraction) / n)
    assert _spike_fraction(opposed, opposed_clean) == pytest.approx(spec.imu_spike_fraction, abs=tol)
    ct = opposed.current_truth
    c = spec.current[0]
    above = ct["depth"] < c["interface_depth"] - 3 * c["thickness"]
    below = ct["depth"] > c["interface_depth"] + 3 * c["thickness"]
    up = np.column_stack([ct["cn"][above], ct["ce"][above]]).mean(axis=0)
    down = np.column_stack([ct["cn"][below], ct["ce"][below]]).mean(axis=0)
    assert np.hypot(*up) == pytest.approx(c["speed"], rel=0.01)
    np.testing.assert_allclose(down, -up, atol=0.005)


def test_npsauv_tide_depth_spikes_and_growth(npsauv_tide):
    from auvgraph.sim.sixdof import load_vehicle

    spec = SPEC["npsauv-deep-tide"]
    _check_depth(npsauv_tide, spec, load_vehicle("npsauv").scale.length)
    # the spikes are the IMU model's (the fraction is checked on the Gavia descent above)
    imu = npsauv_tide.manifest.extra["sensors"]["imu"]
    assert (imu["outlier_fraction"], imu["outlier_sigma"]) == (spec.imu_spike_fraction, spec.imu_spike_sigma)
    ct = npsauv_tide.current_truth
    assert "t" in ct
    shallow = ct["depth"] == 0.0
    speed = np.hypot(ct["cn"][shallow], ct["ce"][shallow])
    t = ct["t"][shallow]
    np.testing.assert_allclose(speed / speed[0], 1.0 + spec.tide_rate_per_s * (t - t[0]), rtol=1e-3)


def test_deep_scenario_is_deterministic(opposed):
    again = simulate_scenario("gavia-deep-opposed")
    for name, table in opposed.streams.items():
        other = again.streams[name]
        assert set(table.columns) == set(other.columns), name
        for col, values in table.columns.items():
            np.testing.assert_array_equal(values, other.columns[col], err_msg=f"{name}.{col}")
    other_seed = simulate_scenario("gavia-deep-opposed", seed=7)
    assert not np.array_equal(other_seed.imu["fx"], opposed.imu["fx"])


def test_graph_gate_restores_the_spike_free_record(opposed, opposed_clean):
    """The graph's IMU gate in its heavy-spike setting (lower-quartile scale,
    interpolating fill) on 30 % spikes of σ 4 m/s²: every 10 s mean of the gated
    specific force within 0.002 m/s² of the spike-free record (measured 0.0009)."""
    import dataclasses

    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.streams import imu as imu_stream

    config = dataclasses.replace(GraphConfig.from_mission(opposed), imu_gate_scale_quantile=0.25,
                                 imu_gate_fill="interpolate")
    clean, rejected = imu_stream.gate(opposed.imu.as_array("fx", "fy", "fz"), 100.0, config)
    error = clean - opposed_clean.imu.as_array("fx", "fy", "fz")
    n = len(error) // 1000 * 1000
    assert np.abs(error[:n].reshape(-1, 1000, 3).mean(axis=1)).max() < 0.002
    assert rejected.mean() == pytest.approx(SPEC["gavia-deep-opposed"].imu_spike_fraction, abs=0.01)


#: The issue-16 target, ≤ 1.0 % of the distance travelled; measured 0.87 % on
#: gavia-deep-opposed (default seed) with the tree of 17 December (docs/reliability.md,
#: "Deep descents"). The graph's own 2-D NEES there is 3.3: the error lies inside its
#: reported 3-σ, which is asserted too (a graph that is right by luck but claims
#: centimetres would fail).
OPPOSED_GRAPH_PCT_MAX = 1.0
OPPOSED_FINAL_NEES_MAX = 9.0


def test_graph_on_a_deep_opposed_descent_with_30_percent_spikes(opposed):
    from auvgraph.evaluate import solution_metrics
    from auvgraph.methods import SmoothOptions, method_function
    from auvgraph.model.modelfile import gavia_baseline

    result = method_function("graph")(opposed, gavia_baseline(), SmoothOptions())
    metrics = solution_metrics(opposed, result)
    assert metrics["final_error_pct_distance"] <= OPPOSED_GRAPH_PCT_MAX, metrics
    assert metrics["final_nees"] <= OPPOSED_FINAL_NEES_MAX, metrics
    assert result.summary["status"] == "ok", result.summary["reasons"]
