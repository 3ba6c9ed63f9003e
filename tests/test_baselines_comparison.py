"""The comparison methods (dvl, water-track, model-aided, unaided) on simulated Tamar descents."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from auvgraph.baselines import comparison
from auvgraph.baselines.common import (
    attitude_at,
    config_for_mission,
    initial_covariance,
    model_velocity_body,
    prepare_descent,
    rotation_body_to_ned,
    stream_velocity_ned,
)
from auvgraph.baselines.kalman import fuse, position_kernels
from auvgraph.errors import InsufficientDataError
from auvgraph.evaluate import solution_metrics
from auvgraph.io.tables import CURRENT_COLUMNS, Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import simulate_scenario

MODEL = gavia_baseline()
OPTIONS = SmoothOptions()


@pytest.fixture(scope="module")
def m5():
    """Tamar M5 (mean flow 0.71 m/s), DVL lock only in the last metres; short level run."""
    return simulate_scenario("tamar-m5", level_run=10.0)


@pytest.fixture(scope="module")
def m5_locked():
    """The same descent with a DVL that bottom-locks from the surface (range 100 m)."""
    return simulate_scenario("tamar-m5", level_run=10.0, dvl={"max_range": 100.0})


def _without(mission: Mission, *streams: str) -> Mission:
    keep = {k: v for k, v in mission.streams.items() if k not in streams}
    manifest = dataclasses.replace(mission.manifest, streams={k: f"{k}.csv" for k in keep})
    return Mission(manifest, keep, mission.root)


def _current_drift(mission: Mission, t0: float, t1: float) -> float:
    """|∫ c dt| (m) of the true current along the true track between t0 and t1."""
    tr, ct = mission.truth, mission.current_truth
    sel = (tr.t >= t0) & (tr.t <= t1)
    c = np.column_stack([np.interp(tr["down"][sel], ct["depth"], ct[k]) for k in ("cn", "ce")])
    return float(np.linalg.norm(np.trapezoid(c, tr.t[sel], axis=0)))


def _true_current(mission: Mission, t: np.ndarray) -> np.ndarray:
    """(N, 3) NED true current at the true vehicle depth at times t (Tamar currents are steady)."""
    tr, ct = mission.truth, mission.current_truth
    d = np.interp(t, tr.t, tr["down"])
    return np.column_stack([np.interp(d, ct["depth"], ct[k]) for k in ("cn", "ce", "cd")])


def _to_body(mission: Mission, t: np.ndarray, v_ned: np.ndarray) -> np.ndarray:
    att = attitude_at(mission, t)
    return np.einsum("nji,nj->ni", rotation_body_to_ned(att[:, 0], att[:, 1], att[:, 2]), v_ned)


def _final(res) -> np.ndarray:
    return np.array([res.trajectory["north"][-1], res.trajectory["east"][-1]])


def _kernels(data, config, sigma):
    """position_kernels of a method's filter: (k_x0, k_acc, k_vel), the same on both axes."""
    p0 = initial_covariance(data, config, sigma[0])[np.ix_([0, 2], [0, 2])]
    return position_kernels(sigma, data.dt, config.sigma_ins, p0, config.process_noise)


def _error_budget(mission: Mission, data, config, kernels, water_steps: np.ndarray,
                  sigma_aid: float, ins_sigma_step: float):
    """The filter's final NE position error split by cause (kernels are exact: the filter is linear).

    Returns (prediction, sigma): the error the filter makes from the true motion, its
    start state and the true current it is not given on ``water_steps`` (aiding
    relative to the water); and the per-axis 1-σ of what is left, from stated
    statistics: the aiding error (σ_aid as a constant offset over the water-relative
    steps, the worst case for an RMS of σ_aid when the kernel is one-signed), the
    accelerometer bias (sensors block ``imu.accel_bias_sigma``, constant) and white
    per-step INS noise of ``ins_sigma_step``.
    """
    kx, ka, kv = kernels
    tr = mission.truth
    pos = np.column_stack([np.interp(data.t, tr.t, tr[k]) for k in ("north", "east")])
    vel = np.column_stack([np.interp(data.t, tr.t, tr[k]) for k in ("vn", "ve")])
    acc = np.column_stack([np.interp(data.t, tr.t, np.gradient(tr[k], tr.t)) for k in ("vn", "ve")])
    aid = vel - np.where(water_steps[:, None], _true_current(mission, data.t)[:, :2], 0.0)
    x0 = np.array([*data.start_acceleration, *data.start_velocity])
    pred = np.array([data.start_position[ax] + kx @ x0[[ax, ax + 2]] + ka @ acc[:, ax] + kv @ aid[:, ax]
                     for ax in (0, 1)]) - pos[-1]
    bias = mission.manifest.extra["sensors"]["imu"]["accel_bias_sigma"]
    sigma = np.sqrt((sigma_aid * np.sum(np.abs(kv[water_steps]))) ** 2 + (bias * np.sum(ka)) ** 2
                    + (ins_sigma_step * np.linalg.norm(ka)) ** 2)
    return pred, sigma


def test_rotation_and_gravity_conventions():
    R = rotation_body_to_ned(np.array([0.0]), np.array([np.radians(30)]), np.array([np.pi / 2]))[0]
    # nose 30° up, heading east: body x points east and up (negative down)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, np.cos(np.radians(30)), -0.5], atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_dvl_locked_throughout_is_accurate(m5_locked):
    res = comparison.solve_dvl(m5_locked, MODEL, OPTIONS)
    m = solution_metrics(m5_locked, res)
    # Only the GPS start error remains: 2 m fixes, ~20 in the window -> ≈0.5 m per axis;
    # the bottom track (σ 0.004 m/s) adds centimetres.
    assert m["final_error_m"] < 3.0
    assert res.summary["aided_fraction"] > 0.95
    assert res.summary["imu_rejected_fraction"] > 0.05  # the OR-gated INS, as block 3's
    assert np.isnan(res.trajectory["sigma_north"]).all()
    # Velocity RMS bound from the stated sigmas, per axis 3σ, in quadrature:
    # * the bottom track: max(0.004 m/s, 0.2 % of speed) (Table 5.1), every step;
    # * a 1 Hz ping held until the next one misses the velocity change since it was
    #   taken: a·age with age uniform over the ping interval, RMS |a|·T_ping/√3, |a| from truth;
    # * the start velocity error (σ of the GPS fit, per axis) as the filter forgets it:
    #   its decay r(t) is the filter's response to a unit start error.
    config = config_for_mission(m5_locked)
    data = prepare_descent(m5_locked, config, or_gate=True)
    aid, sigma = comparison.bottom_track_aiding(m5_locked, data, config)
    decay = fuse(np.zeros((len(data.t), 2)), np.where(np.isfinite(aid), 0.0, np.nan), np.column_stack([sigma, sigma]),
                 data.dt, config.sigma_ins, np.array([0.0, 0.0, 1.0, 0.0]),
                 initial_covariance(data, config, sigma[0]), config.process_noise).velocity[:, 0]
    tr = m5_locked.truth
    after = tr.t >= data.t[0]
    a_rms = np.sqrt(np.mean([np.gradient(tr[k], tr.t)[after] ** 2 for k in ("vn", "ve")]) * 2)
    ping = float(np.median(np.diff(m5_locked.dvl.t)))
    bound = np.sqrt(2 * (3 * np.nanmax(sigma)) ** 2 + (a_rms * ping / np.sqrt(3)) ** 2
                    + 2 * (3 * data.start_velocity_sigma) ** 2 * np.mean(decay ** 2))
    assert m["velocity_rms_mps"] < bound
    # the raw INS spikes (8 % of the samples, σ 4 m/s²) would break it: that is why the reference is gated
    raw = solution_metrics(m5_locked, comparison.solve_dvl(m5_locked, MODEL, SmoothOptions(imu_gate="none")))
    assert raw["velocity_rms_mps"] > bound


def test_model_aided_ignores_the_current(m5):
    res = comparison.solve_model_aided(m5, MODEL, OPTIONS)
    m = solution_metrics(m5, res)
    t_d, t_lock = res.summary["descent_start_s"], res.summary["bottom_lock_s"]
    assert t_lock is not None and t_lock > t_d + 20
    assert res.summary["imu_rejected_fraction"] > 0.05  # the OR gate is on by default
    assert len(res.currents) == 0 and set(res.currents.column_names) == set(CURRENT_COLUMNS)
    config = config_for_mission(m5)
    data = prepare_descent(m5, config, or_gate=True)
    n = len(data.t)
    sigma_model = MODEL.velocity_rms[0]
    _, sigma = comparison.with_bottom_lock(m5, data, config, np.zeros((n, 2)), np.full(n, sigma_model))
    water = sigma == sigma_model
    kernels = _kernels(data, config, sigma)
    # 1. The current's part, exactly: the same mission with a model that also knows the true
    #    current (every noise identical, the filter linear) ends where the kernels say.
    def model_plus_current(t):
        return model_velocity_body(m5, MODEL, t) + _to_body(m5, t, _true_current(m5, t))
    informed = comparison.solve_model_aided(m5, model_plus_current, OPTIONS)
    current_part = -np.array([kernels[2][water] @ _true_current(m5, data.t)[water, ax] for ax in (0, 1)])
    np.testing.assert_allclose(_final(res) - _final(informed), current_part, rtol=1e-6, atol=1e-6)
    # 2. The final error is that, give or take the model's 0.13 m/s (Table 2.4), the
    #    accelerometer bias and the INS noise left after the OR gate, each through the
    #    filter (not over the whole descent: with σ_INS from the accelerometer the filter
    #    gives up the surface current only with a half-time of ~16 s). The gated INS's
    #    per-step error is measured against the truth acceleration (it is the data the
    #    filter was given; the gate's leftovers have no stated σ).
    tr = m5.truth
    acc_true = np.column_stack([np.interp(data.t, tr.t, np.gradient(tr[k], tr.t)) for k in ("vn", "ve")])
    ins_step = float(np.sqrt(np.mean((data.acc_ned[:, :2] - acc_true) ** 2)))
    pred, sig = _error_budget(m5, data, config, kernels, water, sigma_model, ins_step)
    err = _final(res) - np.array([np.interp(res.trajectory.t[-1], tr.t, tr[k]) for k in ("north", "east")])
    assert np.linalg.norm(err - pred) < 3 * np.sqrt(2) * sig
    # and the current, not the noise, is what it is: recovering the current would move it further
    assert np.linalg.norm(current_part) > 3 * np.sqrt(2) * sig
    assert m["final_error_m"] == pytest.approx(np.linalg.norm(err), rel=1e-9)


def test_water_track_does_not_recover_the_current(m5):
    res = comparison.solve_water_track(m5, MODEL, OPTIONS)
    m = solution_metrics(m5, res)
    assert 0.8 < res.summary["aided_fraction"] < 1.0  # the simulated water track drops out
    assert len(res.currents) == 0
    assert res.summary["imu_rejected_fraction"] == 0.0  # raw INS, as the thesis (§5.4.1.2)
    config = config_for_mission(m5)
    data = prepare_descent(m5, config, or_gate=False)
    vel, valid = stream_velocity_ned(m5, "water_track", data)
    wt_sigma = np.where(valid, config.sigma_water_track, np.nan)
    _, sigma = comparison.with_bottom_lock(m5, data, config, vel[:, :2], wt_sigma)
    water = valid & (sigma == config.sigma_water_track)
    kernels = _kernels(data, config, sigma)
    # 1. The current's part, exactly: a water track that also measured the current (over
    #    ground), every noise identical, ends where the kernels say.
    wt = m5.water_track
    shift = _to_body(m5, wt.t, _true_current(m5, wt.t))
    over_ground = type(wt)("water_track", {**wt.columns, **{k: wt[k] + shift[:, i] for i, k in enumerate(("vx", "vy", "vz"))}})
    informed_mission = Mission(m5.manifest, {**m5.streams, "water_track": over_ground}, m5.root)
    informed = comparison.solve_water_track(informed_mission, MODEL, OPTIONS)
    vel_g, _ = stream_velocity_ned(informed_mission, "water_track", data)
    seen = np.where(water[:, None], vel_g[:, :2] - vel[:, :2], 0.0)  # the current as the filter would see it
    current_part = -np.array([kernels[2] @ seen[:, ax] for ax in (0, 1)])
    np.testing.assert_allclose(_final(res) - _final(informed), current_part, rtol=1e-6, atol=1e-6)
    # the kernels' current part is the true current through the filter (held 1 Hz samples aside)
    c_grid = -np.array([kernels[2][water] @ _true_current(m5, data.t)[water, ax] for ax in (0, 1)])
    assert np.linalg.norm(current_part - c_grid) < 0.05 * np.linalg.norm(c_grid)
    # 2. The final error is that plus noise whose σ follows from the stated statistics:
    #    the water track's 0.3 m/s (Table 2.1) and the raw INS, white per 25 Hz step with
    #    σ² = σ_INS² + f·σ_out²/k (a fraction f of the k IMU samples per step carries a
    #    spike of σ_out, sensors block). With σ_INS from the accelerometer that noise is
    #    ~13 m per axis on this descent, so no single-draw bound like "error > 0.3·drift"
    #    follows; the current's part above is what the method cannot remove.
    imu = m5.manifest.extra["sensors"]["imu"]
    k = imu["rate_hz"] / config.filter_rate_hz
    ins_step = float(np.sqrt(config.sigma_ins ** 2 + imu["outlier_fraction"] * imu["outlier_sigma"] ** 2 / k))
    pred, sig = _error_budget(m5, data, config, kernels, water, config.sigma_water_track, ins_step)
    tr = m5.truth
    err = _final(res) - np.array([np.interp(res.trajectory.t[-1], tr.t, tr[k]) for k in ("north", "east")])
    assert np.linalg.norm(err - pred) < 3 * np.sqrt(2) * sig
    assert m["final_error_m"] == pytest.approx(np.linalg.norm(err), rel=1e-9)


def test_ordering_on_a_strong_current_descent(m5):
    pct = {name: solution_metrics(m5, solve(m5, MODEL, OPTIONS))["final_error_pct_distance"]
           for name, solve in (("model-aided", comparison.solve_model_aided),
                               ("water-track", comparison.solve_water_track),
                               ("unaided", comparison.solve_unaided))}
    assert pct["model-aided"] < pct["unaided"]
    assert pct["water-track"] < pct["unaided"]


def test_unaided_uses_neither_dvl_nor_model(m5):
    a = comparison.solve_unaided(m5, MODEL, OPTIONS)
    b = comparison.solve_unaided(_without(m5, "dvl", "water_track", "controls"), None, OPTIONS)
    np.testing.assert_array_equal(a.trajectory["north"], b.trajectory["north"])


def test_every_method_starts_from_the_same_gps_state(m5):
    starts = [solve(m5, MODEL, OPTIONS).trajectory for solve in
              (comparison.solve_dvl, comparison.solve_water_track, comparison.solve_model_aided,
               comparison.solve_unaided)]
    for traj in starts[1:]:
        assert traj.t[0] == starts[0].t[0]
        assert traj["north"][0] == starts[0]["north"][0] and traj["vn"][0] == starts[0]["vn"][0]
    # and that state is the truth's within the GPS fit's uncertainty
    tr = m5.truth
    t0 = starts[0].t[0]
    err = np.hypot(starts[0]["north"][0] - np.interp(t0, tr.t, tr["north"]),
                   starts[0]["east"][0] - np.interp(t0, tr.t, tr["east"]))
    assert err < 3.0


def test_imu_gate_option(m5):
    off = comparison.solve_model_aided(m5, MODEL, SmoothOptions(imu_gate="none"))
    assert off.summary["imu_rejected_fraction"] == 0.0
    raw = solution_metrics(m5, comparison.solve_unaided(m5, MODEL, OPTIONS))
    gated = solution_metrics(m5, comparison.solve_unaided(m5, MODEL, SmoothOptions(imu_gate="thesis")))
    # the simulated IMU has outliers: the OR gate helps the free-inertial solution
    assert gated["velocity_rms_mps"] < raw["velocity_rms_mps"]


def test_missing_streams_are_input_errors(m5):
    with pytest.raises(InsufficientDataError, match="water_track"):
        comparison.solve_water_track(_without(m5, "water_track"), MODEL, OPTIONS)
    with pytest.raises(InsufficientDataError, match="dvl"):
        comparison.solve_dvl(_without(m5, "dvl"), MODEL, OPTIONS)
    with pytest.raises(InsufficientDataError, match="gps"):
        comparison.solve_unaided(_without(m5, "gps"), MODEL, OPTIONS)


def test_one_hour_of_100_hz_data_takes_seconds():
    # the preparation and filter are vectorised / tight loops (its time: python -m benchmarks vectorised)
    from auvgraph.graph.testing import resting_hour

    res = comparison.solve_unaided(resting_hour(), None, OPTIONS)
    assert len(res.trajectory) > 5 * 3500
    # a vehicle at rest after the surface run at 1 m/s: free inertial keeps 1 m/s north
    assert res.trajectory["vn"][-1] == pytest.approx(1.0, abs=0.05)


def test_start_state_ignores_gps_outliers(m5):
    gps = m5.gps
    t_d = comparison.solve_unaided(m5, MODEL, OPTIONS).trajectory.t[0]
    rows = np.flatnonzero(gps.t <= t_d)[-8:-6]  # two fixes inside the surface window
    north = gps["north"].copy()
    north[rows] += 30.0
    bad_gps = type(gps)("gps", {**gps.columns, "north": north})
    bad = Mission(m5.manifest, {**m5.streams, "gps": bad_gps})
    clean = comparison.solve_unaided(m5, MODEL, OPTIONS).trajectory
    spoilt = comparison.solve_unaided(bad, MODEL, OPTIONS).trajectory
    # with the two fixes dropped the start moves by much less than 2/20 of 30 m
    assert abs(spoilt["north"][0] - clean["north"][0]) < 1.0
    assert abs(spoilt["vn"][0] - clean["vn"][0]) < 0.1
