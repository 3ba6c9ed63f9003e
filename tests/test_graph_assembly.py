"""Graph assembly: keyframes, sample alignment, which factor for which sample, input errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from auvgraph.errors import InsufficientDataError
from auvgraph.graph.assembly import LayerStates, build_graph
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.keyframes import keyframe_times, nearest_keyframe, rotations_at, split_imu
from auvgraph.graph.streams import FactorBook
from auvgraph.graph.testing import SyntheticDescent, synthetic_descent
from auvgraph.io.tables import Mission, Table
from factors.keys import C


@pytest.fixture(scope="module")
def descent():
    return synthetic_descent(SyntheticDescent(duration_s=50.0, surface_s=15.0, level_at_s=40.0, bottom_depth_m=19.0), seed=3)


def test_keyframes_cover_span_and_hold_anchor_times():
    rng = np.random.default_rng(1)
    anchors = np.sort(rng.uniform(1.0, 29.0, 25))
    t = keyframe_times(0.0, 30.0, 2.0, anchors)
    assert t[0] == 0.0 and t[-1] == 30.0
    assert np.all(np.diff(t) > 0)
    # no two keyframes closer than the minimum gap (0.75 / rate)
    assert np.diff(t).min() >= 0.375 - 1e-12
    # every anchor is a keyframe or within the gap of a kept anchor keyframe
    kept = np.isin(anchors, t)
    assert kept.sum() >= 10
    for a in anchors[~kept]:
        assert np.min(np.abs(t - a)) < 0.375
    # a gap without keyframes is at most a grid step plus the two exclusion zones
    assert np.diff(t).max() <= 0.5 + 2 * 0.375 + 1e-9


def test_split_imu_is_an_exact_partition_of_the_keyframe_intervals():
    rng = np.random.default_rng(2)
    t_imu = np.cumsum(rng.uniform(0.008, 0.012, 2000))
    t_kf = keyframe_times(t_imu[0], t_imu[-1], 2.0, t_imu[[300, 301, 950]] + 0.0031)
    split = split_imu(t_imu, t_kf)
    for k in range(len(t_kf) - 1):
        idx, dt = split.interval(k)
        assert dt.sum() == pytest.approx(t_kf[k + 1] - t_kf[k], abs=1e-12)
        # each segment uses the sample that was held at the segment's start
        seg_start = t_kf[k] + np.concatenate([[0.0], np.cumsum(dt)[:-1]])
        assert np.all(t_imu[idx] <= seg_start + 1e-12)
        nxt = np.minimum(idx + 1, len(t_imu) - 1)
        assert np.all((t_imu[nxt] > seg_start - 1e-12) | (idx == len(t_imu) - 1))
    assert split.dt.sum() == pytest.approx(t_kf[-1] - t_kf[0], abs=1e-9)


def test_rotations_at_reproduce_the_log_and_slerp_between():
    t = np.array([0.0, 1.0])
    rpy = np.array([[0.1, -0.2, 0.3], [0.1, -0.2, 0.5]])
    R = rotations_at(t, rpy[:, 0], rpy[:, 1], rpy[:, 2], np.array([0.0, 0.5, 1.0]))
    expected0 = Rotation.from_euler("ZYX", [0.3, -0.2, 0.1]).as_matrix()
    assert np.allclose(R[0], expected0, atol=1e-12)
    # a yaw-only change: halfway is halfway in yaw (slerp), body x in NED rotated by 0.4
    mid = Rotation.from_matrix(R[1]).as_euler("ZYX")
    assert mid == pytest.approx([0.4, -0.2, 0.1], abs=1e-9)


def test_nearest_keyframe_shift():
    t_kf = np.array([0.0, 0.5, 1.0])
    idx, shift = nearest_keyframe(t_kf, np.array([0.1, 0.3, 0.99, 2.0]))
    assert idx.tolist() == [0, 1, 2, 2]
    assert shift == pytest.approx([-0.1, 0.2, 0.01, -1.0])


def test_config_reads_mission_sensors_and_model_rms(descent):
    mission, _, _ = descent

    class Model:
        velocity_rms = (0.04, 0.01, 0.01)

    cfg = GraphConfig.from_mission(mission, None, Model())
    assert cfg.accel_noise_density == SyntheticDescent.accel_noise_density
    assert cfg.depth_sigma_min == SyntheticDescent.depth_sigma
    assert cfg.model_velocity_rms == (0.04, 0.01, 0.01)
    assert GraphConfig.from_mission(None).model_velocity_rms == (0.13, 0.03, 0.02)


def test_factor_counts_follow_the_streams(descent):
    mission, model_velocity, _ = descent
    cfg = GraphConfig.from_mission(mission)
    problem = build_graph(mission, None, cfg, model_velocity_body=model_velocity)
    K = problem.n_keyframes
    counts = {k: problem.factor_type.count(k) for k in set(problem.factor_type)}
    assert counts["imu"] == K - 1
    assert counts["attitude"] == K
    assert counts["model_velocity"] == K
    assert counts["gps"] == len(mission.gps)          # all fixes taken at the surface
    assert counts["dvl"] == int(mission.dvl["valid"].sum())  # only valid bottom track
    assert counts["depth"] == len(mission.depth)
    # GPS fixes and valid DVL pings sit exactly on keyframes
    assert np.all(np.isin(mission.gps.t, problem.t_kf))
    assert np.all(np.isin(mission.dvl.t[mission.dvl["valid"] > 0.5], problem.t_kf))
    # one layer state per metre visited, chained by smoothness factors
    depth_max = mission.depth["depth"].max()
    assert len(problem.layer_states) == pytest.approx(np.floor(depth_max) + 1, abs=1)
    assert counts["current_smoothness"] == len(problem.layer_states) - 1
    # the graph's key set equals the initial values' key set (nothing dangling)
    assert set(problem.graph.keyVector()) == set(problem.initial.keys())
    # online bookkeeping: no factor becomes available before its variables
    keys_ok = [max(problem.key_step[key] for key in problem.graph.at(i).keys()) <= problem.factor_step[i]
               for i in range(problem.graph.size())]
    assert all(keys_ok)


def _layer_use(carry_s: float) -> tuple[LayerStates, dict]:
    """80 keyframes at 2 Hz through LayerStates: the vehicle in layer 10, a ping of each ADCP
    head every 5 s (layers 0-9 at k ≡ 1, 11-20 at k ≡ 2 mod 10), layer 30 seen once at 5 s and
    layer 23 at 25 s, a new epoch at 30 s (k = 60). Returns the states and the (epoch, layer)
    each add made."""
    layers = LayerStates(dataclasses.replace(GraphConfig(), layer_epoch_carry_s=carry_s))
    made = {}
    for k in range(80):
        made[k] = sorted((layers.epoch[i], layers.layer[i]) for i in layers.add(k, 0.5 * k, k // 60, 10, _pings(k)))
    return layers, made


def _pings(k: int) -> list[int]:
    """The ADCP layers of keyframe k in :func:`_layer_use`'s pattern."""
    pings = list(range(0, 10)) if k % 10 == 1 else list(range(11, 21)) if k % 10 == 2 else []
    return pings + ([30] if k == 10 else [23] if k == 50 else [])


def test_a_new_epoch_makes_the_states_of_the_layers_used_just_before_it():
    """An epoch's first keyframe makes, with its own layer's state, those of the layers used in
    the last ``layer_epoch_carry_s`` within a layer of the newest pings' span (both heads' last
    pings, 4 and 4.5 s before), so the heads' first pings of the epoch make none. Not carried:
    layer 30, last seen 25 s before, and layer 23, seen 5 s before but two layers beyond the
    newest pings (as a layer the vehicle has descended away from). Without the carry the
    states appear ping by ping."""
    layers, made = _layer_use(12.0)
    assert made[60] == [(1, j) for j in range(21)]
    assert made[61] == made[62] == []
    for j in (23, 30):
        assert (1, j) not in layers.state_of and (0, j) in layers.state_of
    _, piecewise = _layer_use(0.0)
    assert piecewise[60] == [(1, 10)]
    assert piecewise[61] == [(1, j) for j in range(10)]
    assert piecewise[62] == [(1, j) for j in range(11, 21)]
    assert sum(map(len, made.values())) == sum(map(len, piecewise.values()))


def _prior_sigmas(book) -> dict[int, float]:
    """Layer state -> the horizontal σ of its current prior, from a FactorBook."""
    out = {}
    for factor, kind, _, _ in book.items():
        if kind == "current_prior":
            out[int(factor.keys()[0]) - C(0)] = float(factor.noiseModel().sigmas()[0])
    return out


def test_a_layer_revisited_by_a_later_epoch_counts_its_prior_once():
    """The states of epoch 1 that a time walk links to their layer's state of epoch 0 get the
    revisit σ (20: as good as none); the layers' first states keep theirs (the epoch's first 2,
    the others the linked σ), batch and keyframe by keyframe alike. With the revisit σ at None
    every state has its own prior, as before."""
    layers, _ = _layer_use(12.0)
    t_kf = 0.5 * np.arange(80)
    batch = FactorBook()
    layers.emit_all(batch, t_kf, lambda step: np.zeros(2))
    sigmas = _prior_sigmas(batch)
    walks = {int(f.keys()[1]) - C(0) for f, kind, _, _ in batch.items() if kind == "current_time_walk"}
    assert walks and all(layers.epoch[layers.states.index(s)] == 1 for s in walks)
    cfg = layers.config
    for s, sigma in sigmas.items():
        i = layers.states.index(s)
        expected = cfg.current_prior_revisit_sigma if s in walks else \
            cfg.current_prior_sigma if i in layers.opens_epoch else cfg.current_prior_linked_sigma
        assert sigma == pytest.approx(expected)
    assert cfg.current_prior_revisit_sigma == 20.0 and len(sigmas) == len(layers.states)

    streamed, book = LayerStates(layers.config), FactorBook()   # the navigator's path: emit_new per keyframe
    for k in range(80):
        new = streamed.add(k, 0.5 * k, k // 60, 10, _pings(k))
        streamed.emit_new(book, t_kf[:k + 1], new, lambda step: np.zeros(2))
    assert _prior_sigmas(book) == sigmas

    every, book = LayerStates(dataclasses.replace(layers.config, current_prior_revisit_sigma=None)), FactorBook()
    for k in range(80):
        every.add(k, 0.5 * k, k // 60, 10, _pings(k))
    every.emit_all(book, t_kf, lambda step: np.zeros(2))
    assert all(sigma < 20.0 for sigma in _prior_sigmas(book).values())


def test_initial_values_come_from_dead_reckoning_not_truth(descent):
    mission, model_velocity, truth = descent
    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=model_velocity)
    from factors.keys import X
    p0 = np.array([problem.initial.atPose3(X(k)).translation() for k in range(problem.n_keyframes)])
    tp = np.column_stack([np.interp(problem.t_kf, truth["t"], truth["position"][:, i]) for i in range(3)])
    err = np.linalg.norm(p0[:, :2] - tp[:, :2], axis=1)
    # dead reckoning with a biased model drifts (not truth), but stays in the right area
    assert err.max() > 0.1
    assert err.max() < 0.5 * SyntheticDescent.duration_s


def test_no_model_means_no_model_prior_and_a_note(descent):
    mission, _, _ = descent
    problem = build_graph(mission, None, GraphConfig.from_mission(mission))
    assert "model_velocity" not in problem.factor_type
    assert any("no model-velocity prior" in n for n in problem.notes)
    assert len(problem.layer_states) == 0


def test_imu_gate_reports_injected_spikes(descent):
    mission, model_velocity, _ = descent
    imu = dict(mission.imu.columns)
    fx = imu["fx"].copy()
    spikes = np.arange(400, 4000, 337)
    fx[spikes] += 3.0
    imu["fx"] = fx
    spiked = Mission(mission.manifest, {**mission.streams, "imu": Table("imu", imu)})
    for gate in ("robust", "thesis"):
        cfg = dataclasses.replace(GraphConfig.from_mission(spiked), imu_gate=gate)
        problem = build_graph(spiked, None, cfg, model_velocity_body=model_velocity)
        flagged = np.isin(mission.imu.t[spikes], problem.imu_outliers_t)
        assert flagged.all(), gate
        imu_rows = [r for r in problem.rejected if r["stream"] == "imu"]
        assert len(imu_rows) >= len(spikes)
    cfg = dataclasses.replace(GraphConfig.from_mission(spiked), imu_gate="none")
    assert len(build_graph(spiked, None, cfg, model_velocity_body=model_velocity).imu_outliers_t) == 0


@pytest.mark.parametrize("drop", ["depth", "gps", "imu"])
def test_insufficient_data_raises_one_clear_error(descent, drop):
    mission, model_velocity, _ = descent
    streams = {k: v for k, v in mission.streams.items() if k != drop}
    if drop == "gps":
        streams.pop("dvl")
    broken = Mission(mission.manifest, streams)
    with pytest.raises(InsufficientDataError) as info:
        build_graph(broken, None, GraphConfig(), model_velocity_body=model_velocity)
    assert drop in str(info.value).lower() or "anchor" in str(info.value)
    assert "\n" not in str(info.value)


def test_time_runs_split_at_gaps_and_sort_first():
    from auvgraph.graph.keyframes import run_labels, time_runs

    t = np.array([0.0, 0.5, 1.0, 4.0, 4.5, 10.0])
    assert run_labels(t, 1.0).tolist() == [0, 0, 0, 1, 1, 2]
    assert time_runs(t[::-1], 1.0) == [(0.0, 1.0), (4.0, 4.5), (10.0, 10.0)]
    assert time_runs(np.array([]), 1.0) == []


def test_the_batched_linear_factors_are_the_one_by_one_factors():
    """The handlers make the calibrated model-velocity factors and the V = W + T splits of a
    whole mission in one batch: the same keys, errors and whitened Jacobians as made one by one."""
    import gtsam

    from factors.current_layers import linear_sum_factor, linear_sum_factors
    from factors.keys import A, C, T, V, W
    from factors.model_velocity import calibrated_model_velocity_factor, calibrated_model_velocity_factors

    rng = np.random.default_rng(5)
    n = 40
    R = Rotation.from_rotvec(rng.normal(size=(n, 3))).as_matrix()
    v = rng.normal(size=(n, 3))
    sig = np.array([0.13, 0.03, 0.02])
    one = [calibrated_model_velocity_factor(W(k), C(k % 7), A(k // 10), R[k], v[k], sig) for k in range(n)]
    batch = calibrated_model_velocity_factors([W(k) for k in range(n)], [C(k % 7) for k in range(n)],
                                              [A(k // 10) for k in range(n)], R, v, sig)
    one += [linear_sum_factor(V(k), [W(k), T(k // 20)], 1e-3, in_dims=(3, 6)) for k in range(n)]
    batch += linear_sum_factors([V(k) for k in range(n)], [[W(k), T(k // 20)] for k in range(n)], 1e-3,
                                in_dims=(3, 6))
    x = gtsam.Values()
    for k in range(n):
        x.insert(V(k), rng.normal(size=3))
        x.insert(W(k), rng.normal(size=3))
    for j in range(7):
        x.insert(C(j), rng.normal(size=3))
    for j in range(4):
        x.insert(A(j), rng.normal(size=3))
        x.insert(T(j), rng.normal(size=6))
    assert len(one) == len(batch) == 2 * n
    for f, g in zip(one, batch):
        assert list(f.keys()) == list(g.keys())
        assert g.error(x) == pytest.approx(f.error(x), rel=1e-12)
        lf, lg = f.linearize(x), g.linearize(x)
        assert np.allclose(lg.jacobian()[0], lf.jacobian()[0], rtol=1e-12, atol=1e-12)
        assert np.allclose(lg.jacobian()[1], lf.jacobian()[1], rtol=1e-12, atol=1e-9)
