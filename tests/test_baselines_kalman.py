"""The 4-state filter of thesis eqs 5.4–5.5 (auvgraph.baselines.kalman)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from auvgraph.baselines.kalman import (
    THESIS_PROCESS_NOISE,
    fuse,
    fuse_steady,
    steady_state_gain,
    transition_matrix,
)


def test_transition_matrix_is_eq_5_4():
    F = transition_matrix(0.04)
    expected = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0.04, 0, 1, 0], [0, 0.04, 0, 1]])
    np.testing.assert_array_equal(F, expected)


def test_two_steps_by_hand():
    # One axis worked by hand with Δt = 1, q = 0, R = I, P0 = I, x0 = 0:
    # step 1, y = [1, 2]: P⁻ = [[1,1],[1,2]], K = [[2,1],[1,3]]/5 -> x = [0.8, 1.4], P_vv = 0.6
    # step 2, y = [1, 3]: x⁻ = [0.8, 2.2], P⁻ = [[0.4,0.6],[0.6,1.4]], K = [[.2,.2],[.2,8/15]]
    #                     -> x = [1.0, 8/3], P_vv = 8/15
    acc = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    aid = np.array([[0.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    out = fuse(acc, aid, 1.0, dt=1.0, sigma_ins=1.0, x0=np.zeros(4), p0=np.ones(4), q=0.0)
    np.testing.assert_allclose(out.acceleration[:, 0], [0.0, 0.8, 1.0], atol=1e-12)
    np.testing.assert_allclose(out.velocity[:, 0], [0.0, 1.4, 8.0 / 3.0], atol=1e-12)
    np.testing.assert_allclose(out.velocity_var[:, 0], [1.0, 0.6, 8.0 / 15.0], atol=1e-12)
    # the second axis saw only zeros and stays at zero
    np.testing.assert_allclose(out.velocity[:, 1], 0.0, atol=1e-15)


def _dense_kalman(acc, aid, aid_sigma, dt, sigma_ins, x0, P0, q):
    """Textbook 4-state filter with H = I (rows of absent aiding removed), for comparison."""
    F = transition_matrix(dt)
    Q = q * np.eye(4)
    x, P = x0.copy(), P0.copy()
    out = [x.copy()]
    for k in range(1, len(acc)):
        x = F @ x
        P = F @ P @ F.T + Q
        y = np.concatenate([acc[k], aid[k]])
        r = np.concatenate([[sigma_ins ** 2] * 2, aid_sigma[k] ** 2])
        rows = np.flatnonzero(np.isfinite(y) & np.isfinite(r))
        H = np.eye(4)[rows]
        S = H @ P @ H.T + np.diag(r[rows])
        K = P @ H.T @ np.linalg.inv(S)
        x = x + K @ (y[rows] - H @ x)
        P = (np.eye(4) - K @ H) @ P
        out.append(x.copy())
    return np.array(out)


def test_matches_dense_filter_with_gaps_and_varying_sigma():
    rng = np.random.default_rng(3)
    n, dt = 400, 0.04
    acc = rng.normal(0.0, 0.05, (n, 2))
    aid = 1.0 + rng.normal(0.0, 0.1, (n, 2))
    sig = np.column_stack([rng.uniform(0.05, 0.3, n)] * 2)
    gap = (np.arange(n) > 100) & (np.arange(n) < 180)  # aiding drop-out: free inertial
    aid[gap] = np.nan
    x0 = np.array([0.01, -0.02, 1.1, 0.9])
    P0 = np.diag([0.025 ** 2, 0.025 ** 2, 0.05 ** 2, 0.05 ** 2])
    out = fuse(acc, aid, sig, dt, 0.025, x0, np.diag(P0), q=1e-6)
    dense = _dense_kalman(acc, aid, sig, dt, 0.025, x0, P0, q=1e-6)
    np.testing.assert_allclose(out.acceleration, dense[:, :2], atol=1e-12)
    np.testing.assert_allclose(out.velocity, dense[:, 2:], atol=1e-12)


def test_known_truth_error_matches_predicted_covariance():
    # Truth drawn from the filter's own model (acceleration random walk, q per step), so the
    # filter is optimal and its steady-state P_vv predicts the velocity error variance.
    rng = np.random.default_rng(7)
    n, dt, q = 20000, 0.04, THESIS_PROCESS_NOISE
    sigma_ins, sigma_aid = 0.025, 0.13
    w = rng.normal(0.0, np.sqrt(q), (n, 2, 2))
    w[0] = 0.0
    a = np.cumsum(w[:, 0], axis=0)                      # a_k = a_{k−1} + w_a
    dv = np.vstack([np.zeros((1, 2)), dt * a[:-1]]) + w[:, 1]
    v = np.cumsum(dv, axis=0)                           # v_k = v_{k−1} + Δt a_{k−1} + w_v
    acc_meas = a + rng.normal(0.0, sigma_ins, a.shape)
    vel_meas = v + rng.normal(0.0, sigma_aid, v.shape)
    F = np.array([[1.0, 0.0], [dt, 1.0]])
    P_pred = scipy.linalg.solve_discrete_are(F.T, np.eye(2), q * np.eye(2), np.diag([sigma_ins ** 2, sigma_aid ** 2]))
    K = steady_state_gain(dt, sigma_ins, sigma_aid, q)
    P_upd = (np.eye(2) - K) @ P_pred
    p0 = np.zeros((4, 4))
    for i in (0, 1):
        p0[np.ix_([i, i + 2], [i, i + 2])] = P_upd
    out = fuse(acc_meas, vel_meas, sigma_aid, dt, sigma_ins, np.concatenate([a[0], v[0]]), p0, q)
    err = out.velocity[1000:] - v[1000:]
    rms = np.sqrt(np.mean(err ** 2))
    predicted = np.sqrt(P_upd[1, 1])
    # 19 000 correlated samples (τ ≈ 170 steps): ~110 independent ones, ±~7 % on the RMS
    assert rms == pytest.approx(predicted, rel=0.15)
    # and far better than the aiding alone
    assert rms < 0.25 * sigma_aid


def test_free_inertial_integrates_the_acceleration_exactly():
    n, dt, a = 250, 0.04, 0.1
    acc = np.full((n, 2), [a, -a])
    out = fuse(acc, np.full((n, 2), np.nan), np.nan, dt, 0.025,
               x0=np.array([a, -a, 2.0, 0.5]), p0=np.array([1e-6, 1e-6, 0.05 ** 2, 0.05 ** 2]))
    k = np.arange(n)
    np.testing.assert_allclose(out.velocity[:, 0], 2.0 + a * dt * k, atol=1e-12)
    np.testing.assert_allclose(out.velocity[:, 1], 0.5 - a * dt * k, atol=1e-12)


def test_steady_state_lfilter_equals_loop():
    rng = np.random.default_rng(1)
    n, dt = 5000, 0.04
    acc = rng.normal(0.0, 0.05, (n, 2))
    vel = 1.0 + rng.normal(0.0, 0.13, (n, 2))
    K = steady_state_gain(dt, 0.025, 0.13)
    F = np.array([[1.0, 0.0], [dt, 1.0]])
    P = scipy.linalg.solve_discrete_are(F.T, np.eye(2), 1e-8 * np.eye(2), np.diag([0.025 ** 2, 0.13 ** 2]))
    P_upd = P - K @ P
    p0 = np.zeros((4, 4))
    for i in (0, 1):
        p0[np.ix_([i, i + 2], [i, i + 2])] = P_upd
    x0 = np.array([0.0, 0.0, 1.0, 1.0])
    loop = fuse(acc, vel, 0.13, dt, 0.025, x0, p0)
    a, v = fuse_steady(acc, vel, dt, 0.025, 0.13, x0)
    np.testing.assert_allclose(v, loop.velocity, atol=1e-10)
    np.testing.assert_allclose(a, loop.acceleration, atol=1e-10)


def test_one_hour_at_25_hz_runs_and_stays_finite():
    """An hour at 25 Hz in one vectorised pass (its time: python -m benchmarks vectorised)."""
    rng = np.random.default_rng(0)
    n = 90_000  # one hour at 25 Hz
    acc = rng.normal(0.0, 0.05, (n, 2))
    vel = rng.normal(0.0, 0.13, (n, 2))
    out = fuse(acc, vel, 0.13, 0.04, 0.025, np.zeros(4), np.full(4, 0.01))
    for a in (out.acceleration, out.velocity, out.velocity_var):
        assert a.shape == (n, 2) and np.all(np.isfinite(a))
    # aided at every step by a velocity of σ 0.13, the filtered velocity is smoother than the aid
    assert np.std(out.velocity) < np.std(vel)


# --- σ_INS of R from the sensor specification (auvgraph.baselines.common) ------------------
def test_ins_sigma_is_the_noise_of_one_25_hz_step():
    from auvgraph.baselines.common import bin_average, ins_sigma_from_sensors

    density, imu_rate, rate = 1e-3, 100.0, 25.0  # m/s²/√Hz, the simulated unit
    assert ins_sigma_from_sensors(density, rate) == pytest.approx(density * 5.0, rel=1e-12)
    assert ins_sigma_from_sensors(density, rate, 1e-4) == pytest.approx(np.hypot(5e-3, 9.81e-4), rel=1e-12)
    # What it stands for: 100 Hz white noise of that density, averaged onto the 25 Hz grid
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 400.0, 1.0 / imu_rate)
    samples = rng.normal(0.0, density * np.sqrt(imu_rate), len(t))
    grid = np.arange(1.0, 399.0, 1.0 / rate)
    stepped = bin_average(t, samples, grid)[:, 0]
    sigma = ins_sigma_from_sensors(density, rate)
    # sample std of M independent values: standard error σ / √(2M); 4 of them
    assert np.std(stepped) == pytest.approx(sigma, abs=4 * sigma / np.sqrt(2 * len(grid)))


def _half_time_of_a_current_offset(sigma_ins: float, sigma_aid: float = 0.13, dt: float = 0.04) -> float:
    """Seconds until the block-3 filter (steady-state P0) has given up half of a constant aiding offset."""
    K = steady_state_gain(dt, sigma_ins, sigma_aid)
    P = K @ np.diag([sigma_ins ** 2, sigma_aid ** 2])
    p0 = np.zeros((4, 4))
    for i in (0, 1):
        p0[np.ix_([i, i + 2], [i, i + 2])] = P
    n = 2500
    # the vehicle at rest over ground; the model says −1 m/s (a 1 m/s current it cannot see)
    out = fuse(np.zeros((n, 2)), np.full((n, 2), -1.0), sigma_aid, dt, sigma_ins, np.zeros(4), p0)
    return float(np.argmax(-out.velocity[:, 0] > 0.5) * dt)


def test_block3_keeps_the_surface_current_only_with_the_accelerometer_sigma():
    # Shortest Tamar descent 28 s (Table 5.2): "keeps it" = still more than half after 14 s.
    from auvgraph.baselines.common import ins_sigma_from_sensors

    assert _half_time_of_a_current_offset(0.025) < 14.0   # the default σ_INS (§5.3.3 fluctuation)
    assert _half_time_of_a_current_offset(ins_sigma_from_sensors(1e-3, 25.0, 8.7e-5)) > 14.0


def test_position_kernels_give_the_filters_final_position_exactly():
    # The filter is linear in its inputs for given variances: Δp = k_x0·x0 + k_acc·acc + k_vel·aid,
    # with gaps in the aiding (steps without a velocity update) and a full start covariance.
    from auvgraph.baselines.kalman import position_kernels

    rng = np.random.default_rng(11)
    n, dt = 600, 0.04
    acc = rng.normal(0.0, 0.3, (n, 2))
    aid = rng.normal(0.0, 0.5, (n, 2))
    sig = np.full(n, 0.3)
    sig[100:160] = np.nan
    sig[400:] = 0.004
    p0 = np.array([[1e-4, 2e-5], [2e-5, 3e-3]])
    P0 = np.zeros((4, 4))
    for i in (0, 1):
        P0[np.ix_([i, i + 2], [i, i + 2])] = p0
    x0 = np.array([0.1, -0.2, 1.0, 0.5])
    v = fuse(acc, np.where(np.isfinite(sig)[:, None], aid, np.nan), np.column_stack([sig, sig]),
             dt, 0.005, x0, P0).velocity
    moved = 0.5 * dt * (v[1:] + v[:-1]).sum(axis=0)
    kx, ka, kv = position_kernels(sig, dt, 0.005, p0)
    assert ka[0] == 0.0 and np.all(kv[100:160] == 0.0)
    for ax in (0, 1):
        predicted = kx @ x0[[ax, ax + 2]] + ka @ acc[:, ax] + kv @ np.nan_to_num(aid[:, ax])
        assert predicted == pytest.approx(moved[ax], rel=1e-12, abs=1e-12)
