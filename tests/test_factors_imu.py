"""Tests of factors.imu: preintegration/ImuFactor at truth, bias factors, IMU outlier gates."""


import gtsam
import numpy as np
import pytest

from factors.imu import (
    ImuNoise,
    bias_prior_factor,
    bias_random_walk_factor,
    hampel_gate,
    imu_factor,
    or_gate,
    preintegrate,
    preintegrate_intervals,
    preintegration_params,
)
from factors.keys import B, V, X

G_NED = np.array([0.0, 0.0, 9.81])
NOISE = ImuNoise()


def constant_acceleration_case(a_ned, R_nb, v0, p0, T=1.0, rate=100):
    """Truth and noise-free IMU samples for constant attitude and NED acceleration a_ned."""
    n = int(round(T * rate))
    f_body = R_nb.T @ (np.asarray(a_ned) - G_NED)
    f = np.tile(f_body, (n, 1))
    w = np.zeros((n, 3))
    dt = np.full(n, 1.0 / rate)
    v1 = v0 + a_ned * T
    p1 = p0 + v0 * T + 0.5 * a_ned * T ** 2
    return f, w, dt, p1, v1


def imu_values(R, p0, v0, p1, v1, bias=None):
    vals = gtsam.Values()
    rot = gtsam.Rot3(R)
    vals.insert(X(0), gtsam.Pose3(rot, p0))
    vals.insert(V(0), v0)
    vals.insert(X(1), gtsam.Pose3(rot, p1))
    vals.insert(V(1), v1)
    vals.insert(B(0), gtsam.imuBias.ConstantBias() if bias is None else bias)
    return vals


def test_params_are_ned_with_noise_densities():
    params = preintegration_params(NOISE)
    np.testing.assert_allclose(params.n_gravity, G_NED)
    np.testing.assert_allclose(np.diag(params.getAccelerometerCovariance()), NOISE.accel_noise_density ** 2)


def test_stationary_imu_gives_zero_error():
    params = preintegration_params(NOISE)
    R = np.eye(3)
    f, w, dt, p1, v1 = constant_acceleration_case(np.zeros(3), R, np.zeros(3), np.zeros(3))
    np.testing.assert_allclose(f[0], [0.0, 0.0, -9.81])
    pim = preintegrate(params, gtsam.imuBias.ConstantBias(), f, w, dt)
    factor = imu_factor(0, 1, pim)
    vals = imu_values(R, np.zeros(3), np.zeros(3), p1, v1)
    assert np.max(np.abs(factor.unwhitenedError(vals))) < 1e-9


def test_accelerating_descent_zero_error_at_truth_and_velocity_sign():
    params = preintegration_params(NOISE)
    R = gtsam.Rot3.Ypr(0.7, -0.4, 0.05).matrix()  # yaw 40°, nose down 23°
    a = np.array([0.2, -0.1, 0.05])
    v0, p0 = np.array([1.5, 0.4, 0.8]), np.array([10.0, -5.0, 2.0])
    f, w, dt, p1, v1 = constant_acceleration_case(a, R, v0, p0)
    pim = preintegrate(params, gtsam.imuBias.ConstantBias(), f, w, dt)
    factor = imu_factor(0, 1, pim)
    vals = imu_values(R, p0, v0, p1, v1)
    assert np.max(np.abs(factor.unwhitenedError(vals))) < 1e-9
    # ImuFactor error is [rotation, position, velocity], preintegrated minus state-implied:
    # moving V(1) by δ (NED) changes the velocity residual by −R0ᵀ δ, p1 by δ the position one.
    delta = np.array([0.01, -0.02, 0.005])
    vals.update(V(1), v1 + delta)
    err = factor.unwhitenedError(vals)
    np.testing.assert_allclose(err[6:9], -R.T @ delta, atol=1e-9)
    np.testing.assert_allclose(err[:6], 0.0, atol=1e-9)
    vals.update(V(1), v1)
    vals.update(X(1), gtsam.Pose3(gtsam.Rot3(R), p1 + delta))
    err = factor.unwhitenedError(vals)
    np.testing.assert_allclose(err[3:6], -R.T @ delta, atol=1e-9)
    vals.update(X(1), gtsam.Pose3(gtsam.Rot3(R).compose(gtsam.Rot3.Expmap(np.array([1e-3, 0, 0]))), p1))
    np.testing.assert_allclose(factor.unwhitenedError(vals)[:3], [-1e-3, 0, 0], atol=1e-9)


def test_bias_random_walk_sigma_scales_with_sqrt_dt():
    dt = 4.0
    factor = bias_random_walk_factor(0, 1, dt, NOISE)
    vals = gtsam.Values()
    vals.insert(B(0), gtsam.imuBias.ConstantBias())
    sigma_a = NOISE.accel_bias_rw * np.sqrt(dt)
    vals.insert(B(1), gtsam.imuBias.ConstantBias(np.array([sigma_a, 0, 0]), np.zeros(3)))
    np.testing.assert_allclose(factor.unwhitenedError(vals), [sigma_a, 0, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(factor.error(vals), 0.5, rtol=1e-9)  # one sigma: ½·1²


def test_bias_prior_whitened_by_initial_sigma():
    factor = bias_prior_factor(0, NOISE)
    vals = gtsam.Values()
    vals.insert(B(0), gtsam.imuBias.ConstantBias(np.zeros(3), np.array([0, 0, 2 * NOISE.gyro_bias_sigma])))
    np.testing.assert_allclose(factor.error(vals), 0.5 * 4.0, rtol=1e-9)


def test_preintegrate_rejects_bad_dt():
    params = preintegration_params(NOISE)
    with pytest.raises(ValueError):
        preintegrate(params, gtsam.imuBias.ConstantBias(), np.zeros((2, 3)), np.zeros((2, 3)), np.array([0.01, 0.0]))


def test_preintegrate_intervals_equal_one_preintegration_per_interval():
    """Consecutive intervals preintegrated in one call, each with its own parameters, are the
    per-interval preintegrations exactly (same C++ calls on the same numbers)."""
    rng = np.random.default_rng(4)
    n = 230
    f = rng.normal(size=(n, 3)) + [0.0, 0.0, -9.81]
    w = 0.02 * rng.normal(size=(n, 3))
    dt = rng.uniform(0.005, 0.015, n)
    start = [0, 50, 50, 120, 230]      # an empty interval too
    normal = preintegration_params(NOISE)
    loose = preintegration_params(ImuNoise(accel_noise_density=0.1, gyro_noise_density=1e-3))
    params = [normal, loose, normal, loose]
    bias = gtsam.imuBias.ConstantBias(np.array([0.01, 0.0, -0.02]), np.zeros(3))
    pims = preintegrate_intervals(params, bias, f, w, dt, start)
    assert len(pims) == 4
    for i, pim in enumerate(pims):
        a, b = start[i], start[i + 1]
        one = preintegrate(params[i], bias, f[a:b], w[a:b], dt[a:b])
        assert np.array_equal(pim.preintegrated(), one.preintegrated())
        assert np.array_equal(pim.preintMeasCov(), one.preintMeasCov())
        assert pim.deltaTij() == pytest.approx(dt[a:b].sum(), abs=1e-12)
    # the loose parameters do enter: the second interval's covariance is that of its own params
    assert not np.allclose(pims[1].preintMeasCov(), preintegrate(normal, bias, f[50:120], w[50:120],
                                                                 dt[50:120]).preintMeasCov())
    with pytest.raises(ValueError):
        preintegrate_intervals(normal, bias, f, w, dt, [0, 100, 90, 230])
    with pytest.raises(ValueError):
        preintegrate_intervals(normal, bias, f, w, dt, [0, 100])


# --- outlier gates --------------------------------------------------------------

def _hampel_reference(a, window, n_sigmas, min_scale, scale_quantile):
    """The Hampel identifier's flags from a median and a scale computed at every sample."""
    from statistics import NormalDist

    from numpy.lib.stride_tricks import sliding_window_view

    half = window // 2
    rank = int(round(scale_quantile * (window - 1)))
    to_sigma = 1.0 / NormalDist().inv_cdf(0.5 + 0.5 * scale_quantile)
    flagged = np.zeros(a.shape, bool)
    medians = np.zeros(a.shape)
    for axis in range(3):
        w = sliding_window_view(np.pad(a[:, axis], half, mode="reflect" if len(a) > half else "edge"), window)
        med = np.sort(w, axis=1)[:, half]
        scale = to_sigma * np.sort(np.abs(w - med[:, None]), axis=1)[:, rank]
        flagged[:, axis] = np.abs(a[:, axis] - med) > n_sigmas * np.maximum(scale, min_scale)
        medians[:, axis] = med
    return flagged, medians


@pytest.mark.parametrize("n", [3, 20, 21, 2000, 5000])    # 5000: the running median filter's path
def test_hampel_gate_equals_a_scale_computed_at_every_sample(n):
    """The gate computes the scale only where the deviation exceeds the floor; the flags (and
    the median fill) are those of the scale at every sample, with ties and spikes."""
    rng = np.random.default_rng(n)
    a = np.round(0.02 * rng.standard_normal((n, 3)), 3)      # rounded: equal values in a window
    a[:, 2] -= 9.81
    spikes = rng.random((n, 3)) < 0.1                          # per axis, of every size around the floor
    a[spikes] += rng.choice([-1.0, 1.0], int(spikes.sum())) * rng.uniform(0.05, 1.0, int(spikes.sum()))
    for kwargs in ({"window": 21, "n_sigmas": 4.0, "min_scale": 0.025},
                   {"window": 21, "n_sigmas": 3.0, "min_scale": 1e-6, "scale_quantile": 0.25},
                   {"window": 5, "n_sigmas": 4.0, "min_scale": 0.0}):
        clean, rejected = hampel_gate(a, **kwargs)
        flagged, medians = _hampel_reference(a, kwargs["window"], kwargs["n_sigmas"], kwargs["min_scale"],
                                             kwargs.get("scale_quantile", 0.5))
        assert np.array_equal(rejected, flagged.any(axis=1))
        assert np.array_equal(clean, np.where(flagged, medians, a))   # each flagged axis at its median
        if n >= 2000:
            assert flagged.sum() >= 0.5 * spikes.sum()



def test_or_gate_single_spike_is_dropped_and_previous_value_held():
    a = np.zeros((10, 3))
    a[:, 0] = np.linspace(0.0, 0.09, 10)  # 0.01 per step, well inside 0.25
    a[4, 0] += 1.0
    clean, rejected = or_gate(a)
    assert rejected.tolist() == [i == 4 for i in range(10)]
    np.testing.assert_allclose(clean[4], a[3])
    np.testing.assert_allclose(clean[5:], a[5:])


def test_or_gate_threshold_and_axes():
    a = np.zeros((3, 3))
    a[1, 1] = 0.24  # below threshold on y
    a[2, 2] = 5.0   # z is not checked by default (thesis: x and y only)
    _, rejected = or_gate(a)
    assert not rejected.any()
    _, rejected = or_gate(a, axes=(0, 1, 2))
    assert rejected.tolist() == [False, False, True]


def test_or_gate_previous_reading_rejects_sample_after_spike():
    a = np.zeros((6, 3))
    a[2, 0] = 1.0
    _, rejected = or_gate(a, reference="previous")
    assert rejected.tolist() == [False, False, True, True, False, False]


def test_or_gate_locks_out_after_a_genuine_step_unless_max_hold():
    a = np.zeros((100, 3))
    a[50:, 0] = 0.5
    _, rejected = or_gate(a)
    assert rejected[50:].all() and not rejected[:50].any()
    _, rejected = or_gate(a, max_hold=5)
    assert rejected[50:55].all() and not rejected[55:].any()


def test_hampel_gate_follows_a_genuine_step_where_the_or_gate_locks_out():
    rng = np.random.default_rng(4)
    a = 0.01 * rng.standard_normal((500, 3))
    a[250:, 0] += 0.5  # a real surge-acceleration change, twice the OR threshold
    clean, rejected = hampel_gate(a)
    assert not rejected[245:256].any()
    np.testing.assert_allclose(clean[260:, 0].mean(), 0.5, atol=0.01)
    # 3σ on Gaussian noise flags 0.27 % per axis: ~4 of 1500 axis-samples expected.
    assert rejected.sum() < 15
    _, or_rejected = or_gate(a)
    assert or_rejected[250:].all()


def spiky_specific_force(n, fraction, seed, noise=0.02, rate=25.0):
    """Smooth body-axes specific force + white noise + spikes on ``fraction`` of samples.

    White noise σ = 0.02 m/s² gives a mean sample-to-sample fluctuation of
    0.02·√2·√(2/π) ≈ 0.023 m/s², the thesis' 0.025 m/s² (§5.3.3). Spikes are
    0.4–3 m/s² with random sign on every axis.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    true = np.stack([0.15 * np.sin(2 * np.pi * t / 20.0), 0.08 * np.sin(2 * np.pi * t / 13.0 + 1.0),
                     -9.81 + 0.05 * np.sin(2 * np.pi * t / 9.0)], axis=1)
    measured = true + noise * rng.standard_normal((n, 3))
    spikes = rng.random(n) < fraction
    k = int(spikes.sum())
    measured[spikes] += rng.choice([-1.0, 1.0], (k, 3)) * rng.uniform(0.4, 3.0, (k, 3))
    return true, measured, spikes, 1.0 / rate


def gate_scores(true, clean, rejected, spikes, dt):
    """(precision, recall, max horizontal velocity error after integrating the cleaned signal)."""
    hits = np.sum(rejected & spikes)
    precision = hits / max(1, rejected.sum())
    recall = hits / max(1, spikes.sum())
    velocity_error = np.cumsum((clean - true)[:, :2] * dt, axis=0)  # horizontal, body axes
    return np.array([precision, recall, float(np.max(np.linalg.norm(velocity_error, axis=1)))])


GATES = {
    "or_held": lambda a: or_gate(a),
    "or_previous": lambda a: or_gate(a, reference="previous"),
    "hampel": lambda a: hampel_gate(a),
}


def mean_scores(fraction, seeds=(1, 2, 3), n=6000):
    """Scores of every gate averaged over seeded 240 s records at 25 Hz."""
    totals = {name: np.zeros(3) for name in GATES}
    for seed in seeds:
        true, measured, spikes, dt = spiky_specific_force(n, fraction, seed)
        for name, gate in GATES.items():
            totals[name] += gate_scores(true, *gate(measured), spikes, dt) / len(seeds)
    return totals


# 240 s of 0.02 m/s² white noise at 25 Hz integrates to 0.02·√(240/25) ≈ 0.06 m/s per
# axis (1 σ); the max over the record of the horizontal norm is ~2–3 times that.
NOISE_FLOOR_VELOCITY = 0.2


@pytest.mark.parametrize("fraction", [0.10, 0.25])
def test_hampel_beats_or_gate_on_spiky_data(fraction):
    scores = mean_scores(fraction)
    hampel = scores["hampel"]
    assert hampel[0] > 0.97 and hampel[1] > 0.97, scores
    assert hampel[2] < NOISE_FLOOR_VELOCITY, scores
    for name in ("or_held", "or_previous"):
        assert hampel[0] > scores[name][0], scores   # precision
        assert hampel[2] < scores[name][2], scores   # velocity error


def test_gates_tie_with_few_spikes():
    # At the thesis' lowest outlier rate (2 %) both gates reach the noise floor.
    scores = mean_scores(0.02)
    for name, (_precision, recall, verr) in scores.items():
        assert recall > 0.97 and verr < NOISE_FLOOR_VELOCITY, (name, scores)


def test_or_gate_on_a_long_mission_rejects_the_spikes():
    """An hour at 100 Hz in one pass (its time: python -m benchmarks vectorised)."""
    _, measured, truth_spikes, _ = spiky_specific_force(360_000, 0.25, seed=3)
    _, rejected = or_gate(measured)
    assert rejected.shape == (360_000,)
    assert rejected[truth_spikes].mean() > 0.9


def burst_of_spikes(seed=16, n=3000, rate=100.0):
    """100 Hz specific force: white noise 0.01 m/s², spikes N(0, 4²) on 10 % of the
    samples and, from sample 1500, a 0.5 s burst with 34 spikes in 51 samples (a
    window of the graph's Hampel gate with a majority of spikes, as the deep descents
    of issue 16 have about once in a thousand windows at 30 % spikes)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    true = np.stack([0.3 * np.sin(2 * np.pi * t / 30.0), np.zeros(n), np.full(n, -9.81)], axis=1)
    measured = true + 0.01 * rng.standard_normal((n, 3))
    spikes = rng.random(n) < 0.10
    spikes[1500:1551] = False
    spikes[1500 + rng.choice(51, 34, replace=False)] = True
    measured[spikes] += 4.0 * rng.standard_normal((int(spikes.sum()), 3))
    return true, measured, spikes


GRAPH_GATE = dict(window=51, n_sigmas=4.0, min_scale=0.1 / 4.0)   # GraphConfig's gate at 100 Hz


def test_hampel_quartile_scale_survives_a_window_with_a_majority_of_spikes():
    true, measured, spikes = burst_of_spikes()
    big = spikes & (np.abs(measured - true).max(axis=1) > 0.3)
    _, rej_mad = hampel_gate(measured, scale_quantile=0.5, **GRAPH_GATE)
    _, rej_q25 = hampel_gate(measured, scale_quantile=0.25, **GRAPH_GATE)
    # the MAD's 50 % breakdown: inside the burst the scale jumps to the spikes' size
    missed_mad = big & ~rej_mad
    assert missed_mad.sum() >= 3 and np.all((np.flatnonzero(missed_mad) >= 1475) & (np.flatnonzero(missed_mad) < 1576))
    # the lower quartile breaks down only beyond 75 % spikes: every spike > 0.3 m/s² caught
    assert not (big & ~rej_q25).any()
    # and no clean sample is rejected (the 0.1 m/s² floor is 10 σ of the white noise)
    assert not (rej_q25 & ~spikes).any()


def test_hampel_interpolating_fill_follows_a_curved_signal_the_median_lags():
    # a 1.2 m/s² surge pulse of 0.4 s (a pitch-over), 30 % spikes: the velocity error
    # the gated record integrates to. The flagged axis at its window median: 0.0015 m/s;
    # the whole sample interpolated: 0.0022 m/s (the white noise alone integrates to
    # ~0.01·√20 s·0.01 = 0.0004 m/s; replacing every axis by its median gave 0.020).
    rate, n = 100.0, 2000
    t = np.arange(n) / rate
    true = np.zeros((n, 3))
    true[:, 2] = -9.81
    true[:, 0] = -1.2 * np.exp(-(((t - 10.0) / 0.4) ** 2))
    rng = np.random.default_rng(5)
    measured = true + 0.01 * rng.standard_normal((n, 3))
    spikes = rng.random(n) < 0.3
    measured[spikes] += 4.0 * rng.standard_normal((int(spikes.sum()), 3))
    errors = {}
    for fill in ("median", "interpolate"):
        clean, rejected = hampel_gate(measured, scale_quantile=0.25, fill=fill, **GRAPH_GATE)
        assert np.array_equal(rejected, spikes)
        errors[fill] = abs(np.sum(clean[:, 0] - true[:, 0]) / rate)
    assert errors["median"] < 0.004, errors
    assert errors["interpolate"] < 0.004, errors
    # a rejected sample is replaced on every axis by its accepted neighbours' line
    clean, rejected = hampel_gate(measured, scale_quantile=0.25, fill="interpolate", **GRAPH_GATE)
    i = int(np.flatnonzero(rejected[1:-1] & ~rejected[:-2] & ~rejected[2:])[0]) + 1
    np.testing.assert_allclose(clean[i], 0.5 * (measured[i - 1] + measured[i + 1]))


def test_hampel_gate_options_are_checked():
    a = np.zeros((100, 3))
    with pytest.raises(ValueError, match="scale_quantile"):
        hampel_gate(a, scale_quantile=1.0)
    with pytest.raises(ValueError, match="fill"):
        hampel_gate(a, fill="hold")
    a[40, 1] = np.nan
    with pytest.raises(ValueError, match="finite specific force"):
        hampel_gate(a)
    _, rejected = hampel_gate(a, axes=(0, 2))   # not a gated axis: its samples pass through
    assert not rejected.any()


def test_graph_gate_uses_the_configured_scale_and_fill():
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.streams import imu as imu_stream

    true, measured, spikes = burst_of_spikes()
    big = spikes & (np.abs(measured - true).max(axis=1) > 0.3)
    # the heavy-spike setting (lower-quartile scale, interpolating fill) catches every big spike
    _, rejected = imu_stream.gate(measured, 100.0, GraphConfig(imu_gate_scale_quantile=0.25,
                                                               imu_gate_fill="interpolate"))
    assert not (big & ~rejected).any()
    # the default, the classical MAD, breaks down inside the burst
    _, rejected_mad = imu_stream.gate(measured, 100.0, GraphConfig())
    assert (big & ~rejected_mad).sum() >= 3
    with pytest.raises(ValueError, match="imu_gate_fill"):
        GraphConfig(imu_gate_fill="hold").validate()
    with pytest.raises(ValueError, match="imu_gate_scale_quantile"):
        GraphConfig(imu_gate_scale_quantile=0.0).validate()


def test_graph_thesis_gate_checks_every_axis():
    # spikes on body z only (x, y clean): the thesis' x, y test lets them all through,
    # the graph's OR gate (GraphConfig.imu_gate_or_axes, all three) rejects each one
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.streams import imu as imu_stream

    rng = np.random.default_rng(9)
    a = 0.01 * rng.standard_normal((2000, 3))
    a[:, 2] -= 9.81
    spikes = rng.random(2000) < 0.2
    spikes[0] = False
    a[spikes, 2] += rng.choice([-1.0, 1.0], int(spikes.sum())) * rng.uniform(0.5, 4.0, int(spikes.sum()))
    _, rejected_xy = or_gate(a, 0.25, axes=(0, 1))
    assert not rejected_xy.any()
    clean, rejected = imu_stream.gate(a, 100.0, GraphConfig(imu_gate="thesis"))
    assert np.array_equal(rejected, spikes)
    assert np.abs(clean[:, 2] + 9.81).max() < 0.1
    with pytest.raises(ValueError, match="imu_gate_or_axes"):
        GraphConfig(imu_gate_or_axes=(0, 3)).validate()
