"""Online smoother: iSAM2 keyframe by keyframe ends where the batch smoother does; causal
estimates are consistent with their sigmas; the fixed-lag variant stays bounded."""

from __future__ import annotations

import numpy as np
import pytest

from auvgraph.graph.assembly import build_graph
from auvgraph.graph.batch import solve_batch
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.online import solve_online
from auvgraph.graph.smoother import solve_problem
from auvgraph.graph.testing import SyntheticDescent, synthetic_descent
from auvgraph.methods import SmoothOptions
from factors.keys import X

PARAMS = SyntheticDescent(duration_s=50.0, surface_s=25.0, level_at_s=40.0, bottom_depth_m=17.0)


@pytest.fixture(scope="module")
def problem_and_truth():
    mission, model_velocity, truth = synthetic_descent(PARAMS, seed=7)
    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=model_velocity)
    return mission, problem, truth


@pytest.fixture(scope="module")
def online(problem_and_truth):
    _, problem, _ = problem_and_truth
    return solve_online(problem)


def test_online_final_matches_batch_within_5_cm(problem_and_truth, online):
    _, problem, _ = problem_and_truth
    batch = solve_batch(problem.graph, problem.initial)
    p_batch = np.array([batch.values.atPose3(X(k)).translation() for k in range(problem.n_keyframes)])
    assert np.max(np.linalg.norm(online.final_position - p_batch, axis=1)) < 0.05


def test_causal_estimate_is_consistent_with_its_sigma(problem_and_truth, online):
    _, problem, truth = problem_and_truth
    tp = np.column_stack([np.interp(problem.t_kf, truth["t"], truth["position"][:, i]) for i in range(3)])
    err = online.causal_position - tp
    sig = online.causal_sigma
    assert np.all(np.isfinite(sig))
    inside = np.all(np.abs(err[:, :2]) <= 3 * sig[:, :2], axis=1)
    assert inside.mean() >= 0.95
    # causal is not smoothed: before bottom lock its sigma grows with the descent
    lock = np.flatnonzero(np.isin(problem.t_kf, problem_and_truth[0].dvl.t[problem_and_truth[0].dvl["valid"] > 0.5]))[0]
    surface_end = np.searchsorted(problem.t_kf, PARAMS.surface_s)
    assert sig[lock - 1, 0] > 1.5 * sig[surface_end, 0]
    # and the DVL lock shrinks it at once
    assert sig[lock + 2, 0] < sig[lock - 1, 0]


def test_latency_recorded_per_keyframe(online, problem_and_truth):
    _, problem, _ = problem_and_truth
    assert online.latency_ms.shape == (problem.n_keyframes,)
    assert np.all(online.latency_ms > 0)


def test_fixed_lag_runs_with_a_bounded_window(problem_and_truth):
    _, problem, truth = problem_and_truth
    lag = 5.0
    fl = solve_online(problem, lag_s=lag)
    # only the window remains in the smoother
    n_poses = sum(1 for k in range(problem.n_keyframes) if fl.final_values.exists(X(k)))
    assert n_poses <= lag * GraphConfig().keyframe_rate_hz + 3
    assert np.all(np.isfinite(fl.final_position))
    # causal estimate of the fixed-lag smoother equals the full iSAM2's while nothing has left the window
    full = solve_online(problem, sigma_every=0)
    early = problem.t_kf < problem.t_kf[0] + lag
    assert np.allclose(fl.causal_position[early], full.causal_position[early], atol=1e-3)


def test_solve_problem_refuses_online_on_a_graph_built_from_the_whole_mission(problem_and_truth):
    """The graph has seen the whole mission, so it has no causal estimate: the onboard
    solution is the streaming navigator's (solve with online, tests/test_graph_navigator.py)."""
    mission, problem, _ = problem_and_truth
    with pytest.raises(ValueError, match="no causal estimate.*SmoothOptions\\(online=True\\)"):
        solve_problem(mission, problem, SmoothOptions(online=True))


# --- ADCP pings as layer chains, thresholds, and surviving a bad update ----------------

from pathlib import Path  # noqa: E402

import gtsam  # noqa: E402

from auvgraph.graph.online import RELINEARIZE_THRESHOLDS, adcp_layer_chain  # noqa: E402
from auvgraph.io.mission import load_mission  # noqa: E402
from auvgraph.model.modelfile import gavia_baseline  # noqa: E402
from factors import water  # noqa: E402
from factors.keys import C, V  # noqa: E402

TAMAR_M1 = Path(__file__).resolve().parents[1] / "datasets" / "tamar-m1"


def _ping(rng, layers, sigma=0.1):
    """One ping's bin factors at a random attitude, with the exact (noise-free) measurements."""
    R = gtsam.Rot3.RzRyRx(*rng.uniform(-0.5, 0.5, 3)).matrix()
    v = rng.normal(0.0, 1.0, 3)
    currents = {j: rng.normal(0.0, 0.3, 3) for j in layers}
    factors = [water.adcp_bin_factor(V(0), C(j), R, R.T @ (currents[j] - v), np.full(3, sigma * (1 + 0.1 * i)),
                                     robust_kernel="huber") for i, j in enumerate(layers)]
    truth = gtsam.Values()
    truth.insert(V(0), v)
    for j, c in currents.items():
        truth.insert(C(j), c)
    return factors, truth


def test_layer_chain_keeps_one_bin_on_the_velocity_and_is_exact_at_the_truth():
    rng = np.random.default_rng(11)
    layers = [7, 3, 5, 4, 6, 8]
    factors, truth = _ping(rng, layers)
    chain = adcp_layer_chain(factors, layers, anchor_layer=5)
    assert len(chain) == len(layers)
    on_velocity = [f for f in chain if V(0) in f.keys()]
    assert len(on_velocity) == 1 and C(5) in on_velocity[0].keys()  # the bin of the vehicle's own layer
    for f in chain:
        assert f.error(truth) < 1e-20
    # each difference links neighbouring bins of the ping, so the layers form one chain
    pairs = sorted(tuple(sorted(gtsam.Symbol(k).index() for k in f.keys())) for f in chain if V(0) not in f.keys())
    assert pairs == [(3, 4), (4, 5), (5, 6), (6, 7), (7, 8)]


def test_layer_chain_difference_carries_the_summed_covariance():
    rng = np.random.default_rng(12)
    factors, truth = _ping(rng, [2, 3])
    diff = [f for f in adcp_layer_chain(factors, [2, 3], anchor_layer=2) if V(0) not in f.keys()][0]
    expected = factors[0].noiseModel().noise().covariance() + factors[1].noiseModel().noise().covariance()
    assert np.allclose(diff.noiseModel().noise().covariance(), expected, rtol=1e-9, atol=1e-15)
    # moving the deeper layer by δ costs ½ δᵀ Σ⁻¹ δ (inside the Huber region)
    delta = np.array([0.01, -0.02, 0.005])
    moved = gtsam.Values(truth)
    moved.update(C(3), truth.atVector(C(3)) + delta)
    assert diff.error(moved) == pytest.approx(0.5 * delta @ np.linalg.solve(expected, delta), rel=1e-6)


def test_rotations_alone_are_relinearised():
    """Position, velocity and current enter linearly given the rotation (see isam2_params)."""
    assert max(RELINEARIZE_THRESHOLDS["x"][:3]) <= 1e-4
    assert min(RELINEARIZE_THRESHOLDS["x"][3:]) >= 100 and min(RELINEARIZE_THRESHOLDS["v"]) >= 100
    assert min(RELINEARIZE_THRESHOLDS["c"]) >= 100


@pytest.fixture(scope="module")
def tamar_problem():
    mission = load_mission(TAMAR_M1)
    model = gavia_baseline()
    problem = build_graph(mission, model, GraphConfig.from_mission(mission, SmoothOptions(), model))
    assert "adcp" in problem.factor_type
    return mission, problem


def test_online_with_adcp_bins_or_chains_ends_at_the_batch_solution(tamar_problem):
    mission, problem = tamar_problem
    chain = solve_online(problem, sigma_every=5, adcp="chain")
    bins = solve_online(problem, sigma_every=0)
    batch = solve_batch(problem.graph, problem.initial)
    p_batch = np.array([batch.values.atPose3(X(k)).translation() for k in range(problem.n_keyframes)])
    assert chain.adcp == "chain" and bins.adcp == "bins"
    assert np.max(np.linalg.norm(chain.final_position - p_batch, axis=1)) < 0.05
    assert np.max(np.linalg.norm(bins.final_position - p_batch, axis=1)) < 0.05
    with pytest.raises(ValueError):
        solve_online(problem, lag_s=5.0, adcp="chain", fixed_lag_engine="gtsam")
    # the chains are conservative: the causal error stays inside 3 of its sigma
    tr = mission.truth
    t = problem.t_kf[::5]
    truth = np.column_stack([np.interp(t, tr.t, tr[c]) for c in ("north", "east")])
    err = chain.causal_position[::5, :2] - truth
    sig = chain.causal_sigma[::5, :2]
    assert np.mean(np.all(np.abs(err) <= 3 * sig, axis=1)) >= 0.95


def _with_extra_factor(problem, factor, kind, k):
    """A copy of ``problem`` with one more factor available at keyframe k."""
    import dataclasses

    graph = gtsam.NonlinearFactorGraph(problem.graph)
    graph.add(factor)
    return dataclasses.replace(problem, graph=graph, factor_type=list(problem.factor_type) + [kind],
                               factor_time=np.append(problem.factor_time, problem.t_kf[k]),
                               factor_step=np.append(problem.factor_step, k))


def test_a_nan_measurement_is_left_out_and_reported(problem_and_truth, online):
    _, problem, _ = problem_and_truth
    k = problem.n_keyframes // 2
    bad = gtsam.PriorFactorVector(V(k), np.array([np.nan, 0.0, 0.0]), gtsam.noiseModel.Isotropic.Sigma(3, 0.01))
    sol = solve_online(_with_extra_factor(problem, bad, "dvl", k), sigma_every=0)
    assert [r for r in sol.rejected if r["stream"] == "dvl" and r["t0"] == problem.t_kf[k]]
    assert np.all(np.isfinite(sol.causal_position)) and np.all(np.isfinite(sol.final_position))
    assert np.max(np.linalg.norm(sol.final_position - online.final_position, axis=1)) < 0.01


@pytest.mark.parametrize("lag, engine", [(None, "handover"), (5.0, "handover"), (5.0, "gtsam")])
def test_an_update_that_throws_is_recovered_and_reported(problem_and_truth, online, lag, engine):
    """A factor that raises inside GTSAM's update (as an indeterminate system would):
    the smoother is rebuilt, the keyframe's measurements are deferred, the run goes on."""
    _, problem, _ = problem_and_truth
    k = problem.n_keyframes // 2

    def explode(this, values, jacobians):
        raise RuntimeError("injected failure")

    bad = gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, 0.1), [V(k)], explode)
    sol = solve_online(_with_extra_factor(problem, bad, "water_track", k), lag_s=lag, sigma_every=0,
                       fixed_lag_engine=engine, handover_period_s=5.0)
    hits = [r for r in sol.rejected if r["stream"] == "water_track"]
    assert hits and hits[0]["t0"] <= problem.t_kf[k] <= hits[0]["t1"]
    assert "injected failure" in hits[0]["reason"]
    assert np.all(np.isfinite(sol.causal_position))
    assert np.all(np.isfinite(sol.final_position))
    if lag is None:
        assert np.max(np.linalg.norm(sol.final_position - online.final_position, axis=1)) < 0.05
    else:
        assert np.max(np.abs(sol.causal_position - online.causal_position)) < 5.0


def _causal_batch(problem, k):
    """The exact causal estimate of X(k): Gauss-Newton on every factor available at k."""
    graph, keys = gtsam.NonlinearFactorGraph(), set()
    for i in np.flatnonzero(problem.factor_step <= k):
        f = problem.graph.at(int(i))
        graph.add(f)
        keys |= set(f.keys())
    values = gtsam.Values()
    for key in keys:
        ch = chr(gtsam.Symbol(key).chr())
        values.insert(key, problem.initial.atPose3(key) if ch == "x" else
                      problem.initial.atConstantBias(key) if ch == "b" else problem.initial.atVector(key))
    return solve_batch(graph, values).values.atPose3(X(k)).translation()


def test_handover_fixed_lag_is_as_close_to_the_exact_causal_estimate_and_bounds_the_window(problem_and_truth):
    """Restarting on the last lag seconds with the exact marginal prior (relinearised at the
    estimate) tracks the exact causal solution at least as well as the full iSAM2 does,
    while the window stays within lag + period."""
    _, problem, _ = problem_and_truth
    lag, period = 5.0, 5.0
    full = solve_online(problem, sigma_every=0)
    fl = solve_online(problem, lag_s=lag, sigma_every=1, handover_period_s=period)
    ks = list(range(20, problem.n_keyframes, 15))
    exact = np.array([_causal_batch(problem, k) for k in ks])
    err_full = np.abs(full.causal_position[ks] - exact).max(axis=1)
    err_fl = np.abs(fl.causal_position[ks] - exact).max(axis=1)
    assert np.mean(err_fl) <= np.mean(err_full) + 0.02
    # what the online approximations (the robust weights' IRLS state, the marginal prior)
    # move the causal estimate by stays inside its own reported 1-σ on every axis
    assert np.all(np.abs(fl.causal_position[ks] - exact) <= fl.causal_sigma[ks])
    n_poses = sum(1 for k in range(problem.n_keyframes) if fl.final_values.exists(X(k)))
    assert n_poses <= lag * GraphConfig().keyframe_rate_hz + 3
    assert np.all(np.isfinite(fl.final_position))


# --- what keeps the online updates small must not change what they compute ---------------

from auvgraph.graph import online as online_module  # noqa: E402


@pytest.fixture(scope="module")
def gaussian_problem():
    """The synthetic descent with plain Gaussian noise models (no robust kernel)."""
    import dataclasses

    mission, model_velocity, _ = synthetic_descent(PARAMS, seed=7)
    config = dataclasses.replace(GraphConfig.from_mission(mission), robust_kernel=None)
    return build_graph(mission, None, config, model_velocity_body=model_velocity)


def test_online_causal_estimate_is_the_exact_causal_solution_without_robust_kernels(gaussian_problem):
    """Given the rotation the graph is linear: with Gaussian noise the blended attitude guess,
    the ordering, the wildfire and the thresholds change nothing the vehicle knows."""
    problem = gaussian_problem
    sol = solve_online(problem, sigma_every=0)
    ks = list(range(20, problem.n_keyframes, 15))
    exact = np.array([_causal_batch(problem, k) for k in ks])
    assert np.max(np.abs(sol.causal_position[ks] - exact)) < 1e-3


def test_layers_at_the_root_change_the_cost_not_the_estimate(tamar_problem):
    _, problem = tamar_problem
    kept = solve_online(problem, sigma_every=0, root_layers_s=3.0, final_relinearize=False)
    default_order = solve_online(problem, sigma_every=0, root_layers_s=0.0, final_relinearize=False)
    # the ordering only changes which cliques the partial relinearisation check and the
    # wildfire visit: under a millimetre here, against causal sigmas of decimetres
    assert np.max(np.abs(kept.causal_position - default_order.causal_position)) < 1e-3


def test_reweighting_brings_the_causal_estimate_towards_the_exact_one(problem_and_truth):
    """Robust factors that arrived down-weighted at the prediction are re-weighted at the estimate."""
    _, problem, _ = problem_and_truth
    ks = list(range(20, problem.n_keyframes, 15))
    exact = np.array([_causal_batch(problem, k) for k in ks])
    frozen = solve_online(problem, sigma_every=0, reweigh_passes=0)
    reweighed = solve_online(problem, sigma_every=0)
    err_frozen = np.abs(frozen.causal_position[ks] - exact).max()
    err_reweighed = np.abs(reweighed.causal_position[ks] - exact).max()
    assert err_reweighed < 0.75 * err_frozen


def test_robust_weight_is_the_huber_weight_and_the_reweighted_factor_carries_it():
    base = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.2, 0.4]))
    k = 1.345
    factor = gtsam.PriorFactorVector(V(0), np.zeros(3),
                                     gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), base))
    values = gtsam.Values()
    for e, expected in ((np.array([0.05, 0.0, 0.0]), 1.0), (np.array([0.3, 0.4, 0.0]), k / np.hypot(3.0, 2.0))):
        values = gtsam.Values()
        values.insert(V(0), e)
        assert online_module.robust_weight(factor, values) == pytest.approx(expected, rel=1e-12)
    w = 0.37
    clone = online_module.reweighted(factor, w)
    assert not isinstance(clone.noiseModel(), gtsam.noiseModel.Robust)
    whitened = base.whiten(values.atVector(V(0)))
    assert clone.error(values) == pytest.approx(0.5 * w * whitened @ whitened, rel=1e-12)


def test_attitude_gain_is_the_steady_state_of_the_attitude_filter(problem_and_truth):
    """Iterating the scalar Kalman recursion (gyro random walk, INS attitude measurement)
    converges to the closed-form gain used for the new poses' rotation guess."""
    _, problem, _ = problem_and_truth
    cfg = problem.config
    dt = float(np.median(np.diff(problem.t_kf)))
    q = cfg.gyro_noise_density ** 2 * dt
    r = np.asarray(cfg.attitude_sigma_rpy) ** 2
    p = r.copy()
    for _ in range(2000):
        prior = p + q
        gain = prior / (prior + r)
        p = (1.0 - gain) * prior
    assert np.allclose(online_module.attitude_gain(problem), gain, rtol=1e-9)
    assert np.all((gain > 0.0) & (gain < 1.0))


def test_marginal_covariances_in_one_pass_equal_isam2s_one_key_at_a_time(problem_and_truth):
    """The layer covariances a handover records (one elimination with the layers last) are
    iSAM2's marginal covariance of each layer, at its linearisation point."""
    import gtsam

    _, problem, _ = problem_and_truth
    params = online_module.isam2_params(relinearize=False)
    engine = gtsam.ISAM2(params)
    engine.update(problem.graph, problem.initial)
    layers = [key for key in problem.initial.keys() if chr(gtsam.Symbol(key).chr()) == "c"]
    assert len(layers) >= 5
    covs = online_module.marginal_covariances(problem.graph, engine.getLinearizationPoint(), layers)
    for key in layers:
        one = np.asarray(engine.marginalCovariance(key))
        np.testing.assert_allclose(covs[key], one, rtol=1e-7, atol=1e-12 * np.abs(one).max())
    # a graph that does not determine them gives NaN, not an exception
    bad = online_module.marginal_covariances(gtsam.NonlinearFactorGraph(), problem.initial, layers[:2])
    assert all(np.all(np.isnan(c)) and c.shape == (3, 3) for c in bad.values())


def test_handover_forgets_the_stamps_of_what_it_marginalised_and_still_drops_their_factors(problem_and_truth):
    """Bounded memory: after a handover the step keeps stamps and predictions for the window
    only, and a factor on a marginalised variable is still left out (counted)."""
    import gtsam

    _, problem, _ = problem_and_truth
    lag, period = 5.0, 5.0
    fl = solve_online(problem, lag_s=lag, sigma_every=0, handover_period_s=period)
    assert len(fl.handover_keyframes) >= 3
    # replay the run's machinery by hand to look at the step's own state
    params = online_module.isam2_params(None, 1, online_module.WILDFIRE_THRESHOLD_FULL)
    smoother = online_module._Smoother(params, lag, "handover", period)
    step = online_module.OnlineStep(smoother, sigma_every=0)
    order, bounds = online_module._step_slices(problem)
    new_keys_at: dict = {}
    for key, k_new in problem.key_step.items():
        new_keys_at.setdefault(int(k_new), []).append(int(key))
    K = problem.n_keyframes
    for k in range(K):
        values = gtsam.Values()
        for key in new_keys_at.get(k, []):
            values.insert(key, online_module._value(problem.initial, key))
        items = [(problem.graph.at(int(i)), problem.factor_type[int(i)], float(problem.factor_time[int(i)]))
                 for i in order[bounds[k]:bounds[k + 1]]]
        step.step(k, float(problem.t_kf[k]), values, items)
    t_last = float(problem.t_kf[-1])
    t_keep = float(problem.t_kf[step.handover_at[-1]]) - lag
    assert min(step.last_touch.values()) >= t_keep
    assert all(step.last_touch.get(key, -np.inf) >= t_keep for key in step.guesses.keys())
    assert not smoother.engine.valueExists(X(0)) and X(0) not in step.last_touch
    # a late factor on the first pose (long marginalised) is left out, not fed to the engine
    dropped = step.dropped
    late = gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1.0))
    step.step(K - 1, t_last, gtsam.Values(), [(late, "gps", t_last)])
    assert step.dropped == dropped + 1
