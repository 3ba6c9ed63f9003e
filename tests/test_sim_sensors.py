"""Sensor models of auvgraph.sim.sensors: conventions, noise levels, validity."""

import math

import numpy as np
import pytest

from auvgraph.sim import currents as cur
from auvgraph.sim.scenarios import true_vehicle
from auvgraph.sim.sensors import (
    AdcpConfig,
    DepthConfig,
    DvlConfig,
    GpsConfig,
    ImuConfig,
    SensorSuite,
    altitude_at,
    simulate_adcp,
    simulate_depth,
    simulate_dvl,
    simulate_gps,
    simulate_imu,
    simulate_sensors,
)
from auvgraph.sim.vehicle import InitialState, Leg, VehicleTruth, rotation_nb, simulate_vehicle

G = 9.81


def _static_truth(pitch: float = 0.0, duration: float = 10.0) -> VehicleTruth:
    t = np.arange(0.0, duration + 1e-9, 0.02)
    n = t.size
    z = np.zeros((n, 3))
    euler = np.column_stack([np.zeros(n), np.full(n, pitch), np.full(n, 0.7)])
    return VehicleTruth(t=t, position=z + [0, 0, 5.0], water_velocity=z, water_acceleration=z,
                        euler=euler, euler_rate=z, euler_acc=z, rpm=np.zeros(n), rpm_rate=np.zeros(n),
                        current=cur.UniformCurrent(), seabed=cur.flat_seabed(20.0))


@pytest.fixture(scope="module")
def dive():
    """A 60 s dive from the surface to 14 m over a 16 m bed in a sheared current."""
    plan = [Leg(15.0, 700, 0.5, depth=0.2), Leg(30.0, 700, 0.5, depth=14.0, pitch_max=math.radians(20)),
            Leg(15.0, 700, 0.5, depth=14.0)]
    current = cur.PowerLawShear((0.4, -0.2, 0.0), 16.0)
    return simulate_vehicle(true_vehicle(), plan, current=current, seabed=cur.flat_seabed(16.0),
                            initial=InitialState(depth=0.2, heading=0.5), rng=np.random.default_rng(4))


def test_level_vehicle_at_rest_reads_minus_g_and_a_pitched_one_sees_gravity_forward():
    imu = simulate_imu(_static_truth(), ImuConfig().noise_free(), 0.0, 10.0, np.random.default_rng(0))
    np.testing.assert_allclose(imu.as_array("fx", "fy", "fz"), np.tile([0, 0, -G], (len(imu), 1)), atol=1e-9)
    np.testing.assert_allclose(imu.as_array("wx", "wy", "wz"), 0.0, atol=1e-12)
    imu = simulate_imu(_static_truth(pitch=0.2), ImuConfig().noise_free(), 0.0, 10.0, np.random.default_rng(0))
    np.testing.assert_allclose(imu["fx"], G * math.sin(0.2), atol=1e-5)   # nose up: +x
    np.testing.assert_allclose(imu["fz"], -G * math.cos(0.2), atol=1e-5)


def test_noise_free_imu_strapdown_reproduces_truth_velocity(dive):
    imu = simulate_imu(dive, ImuConfig().noise_free(), 0.0, 60.0, np.random.default_rng(0))
    f = imu.as_array("fx", "fy", "fz")
    a = np.einsum("kij,kj->ki", rotation_nb(dive.euler_at(imu.t)), f) + [0, 0, G]
    dt = np.diff(imu.t)[:, None]
    v = dive.velocity_at(imu.t[:1]) + np.vstack([np.zeros(3), np.cumsum(0.5 * (a[1:] + a[:-1]) * dt, axis=0)])
    assert np.abs(v - dive.velocity_at(imu.t)).max() < 1e-3      # 1e-5 m/s² quantisation, trapezoid
    # and the gyro is the body rate of the attitude history
    np.testing.assert_allclose(imu.as_array("wx", "wy", "wz"), dive.body_rates_at(imu.t), atol=1e-6)


def test_imu_noise_levels_and_spikes_the_or_gate_catches():
    cfg = ImuConfig()
    imu = simulate_imu(_static_truth(duration=200.0), cfg, 0.0, 200.0, np.random.default_rng(11))
    f = imu.as_array("fx", "fy", "fz") - [0, 0, -G]
    n = len(imu)
    # spikes: |f| far beyond the white noise; their fraction matches within 4 binomial sigmas
    spike = np.any(np.abs(f) > 0.2, axis=1)
    frac = cfg.outlier_fraction
    assert abs(spike.mean() - frac) < 4 * math.sqrt(frac * (1 - frac) / n) + 0.01
    # white noise: the std of the clean samples' first differences is √2 σ
    clean = ~spike[1:] & ~spike[:-1]
    sigma = cfg.accel_noise_density * math.sqrt(cfg.rate_hz)
    d = np.diff(f[:, 0])[clean]
    assert np.std(d) == pytest.approx(math.sqrt(2) * sigma, rel=0.05)
    # the thesis OR gate (x or y differ by > 0.25 m/s² from the previous sample) catches most spikes
    gate = np.zeros(n, bool)
    gate[1:] = np.any(np.abs(np.diff(f[:, :2], axis=0)) > 0.25, axis=1)
    assert gate[spike].mean() > 0.9
    assert gate[~spike].mean() < 0.1      # the sample after a spike differs too, nothing else
    w = imu.as_array("wx", "wy", "wz")
    gsig = cfg.gyro_noise_density * math.sqrt(cfg.rate_hz)
    assert np.std(np.diff(w[:, 1])) == pytest.approx(math.sqrt(2) * gsig, rel=0.05)


def test_dvl_validity_follows_altitude(dive):
    cfg = DvlConfig(max_range=5.0, rate_hz=2.0)
    dvl = simulate_dvl(dive, cfg, 0.0, 60.0, np.random.default_rng(1))
    alt = altitude_at(dive, dvl.t)
    valid = dvl["valid"] == 1
    np.testing.assert_array_equal(valid, (alt >= 0.5) & (alt <= 5.0))
    assert 0 < valid.sum() < len(dvl)
    assert np.all(np.isnan(dvl["vx"][~valid])) and np.all(np.isfinite(dvl["vx"][valid]))
    v_body = np.einsum("kji,kj->ki", rotation_nb(dive.euler_at(dvl.t)), dive.velocity_at(dvl.t))
    err = dvl.as_array("vx", "vy", "vz")[valid] - v_body[valid]
    assert np.abs(err).max() < 5 * math.hypot(cfg.sigma, cfg.sigma_fraction * 2.1)
    np.testing.assert_allclose(dvl["altitude"][valid], alt[valid], atol=5 * cfg.altitude_sigma)


def test_gps_only_at_the_surface_and_depth_noise(dive):
    gps = simulate_gps(dive, GpsConfig(), 0.0, 60.0, np.random.default_rng(2))
    assert np.all(dive.position_at(gps.t)[:, 2] < 0.5) and gps.t.max() < 20.0
    assert np.all(gps["sigma"] == 2.0)
    depth = simulate_depth(dive, DepthConfig(rate_hz=10.0), 0.0, 60.0, np.random.default_rng(3))
    true = dive.position_at(depth.t)[:, 2]
    z = (depth["depth"] - true) / np.maximum(0.001 * true, 0.01)
    assert 0.8 < np.std(z) < 1.2


def test_adcp_bins_are_water_relative_and_invalid_outside_the_water(dive):
    cfg = AdcpConfig(sigma=0.0)
    adcp = simulate_adcp(dive, cfg, 0.0, 60.0, np.random.default_rng(5))
    assert np.all(np.diff(adcp.t) > 0)
    r = adcp["range"]
    assert set(np.unique(adcp["bin"])) == set(range(1, 21))
    np.testing.assert_allclose(np.unique(np.abs(r)), 0.44 + 0.25 + 0.5 * np.arange(20), atol=1e-9)
    p = dive.position_at(adcp.t)
    R = rotation_nb(dive.euler_at(adcp.t))
    z_bin = p[:, 2] + R[:, 2, 2] * r
    valid = adcp["valid"] == 1
    np.testing.assert_array_equal(valid, (z_bin > 0) & (z_bin < 16.0))
    c = dive.current.velocity(z_bin, adcp.t)
    rel = np.einsum("kji,kj->ki", R, c - dive.velocity_at(adcp.t))
    np.testing.assert_allclose(adcp.as_array("ux", "uy", "uz")[valid], rel[valid], atol=1e-3)


def test_suite_records_parameters_and_streams_are_deterministic(dive):
    suite = SensorSuite().with_overrides({"imu": {"rate_hz": 50.0}, "adcp": None})
    desc = suite.describe()
    assert desc["imu"]["rate_hz"] == 50.0 and "adcp" not in desc
    for key in ("accel_noise_density", "gyro_noise_density", "accel_bias_sigma", "accel_bias_rw",
                "gyro_bias_sigma", "gyro_bias_rw", "outlier_fraction", "outlier_sigma"):
        assert key in desc["imu"]
    assert desc["depth"]["sigma_fraction"] == 0.001 and "sigma" in desc["attitude"]
    a = simulate_sensors(dive, suite, np.random.default_rng(9))
    b = simulate_sensors(dive, suite, np.random.default_rng(9))
    assert set(a) == {"imu", "attitude", "controls", "depth", "gps", "dvl", "water_track", "truth"}
    for name in a:
        for col in a[name].columns:
            np.testing.assert_array_equal(a[name][col], b[name][col])
    assert np.all(np.diff(a["imu"].t) > 0) and a["imu"].t[1] == 0.02
