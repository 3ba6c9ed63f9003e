"""Batch smoother (LM with QR) on small synthetic descents: errors against the reported sigmas."""

from __future__ import annotations

import numpy as np
import pytest

from auvgraph.graph.assembly import build_graph
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.smoother import solve_problem
from auvgraph.graph.testing import SyntheticDescent, synthetic_descent
from auvgraph.io.tables import CURRENT_COLUMNS, TRAJECTORY_COLUMNS, Mission, Table

SHORT = SyntheticDescent(duration_s=50.0, surface_s=15.0, level_at_s=40.0, bottom_depth_m=19.0)


def _solve(params=SHORT, seed=0, mission_edit=None):
    mission, model_velocity, truth = synthetic_descent(params, seed=seed)
    if mission_edit is not None:
        mission = mission_edit(mission)
    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=model_velocity)
    return mission, truth, problem, solve_problem(mission, problem)


def _truth_at(truth, t):
    return np.column_stack([np.interp(t, truth["t"], truth["position"][:, i]) for i in range(3)])


@pytest.fixture(scope="module")
def runs():
    return [_solve(seed=s) for s in (0, 1, 2)]


def test_result_tables_follow_the_format(runs):
    mission, _, problem, result = runs[0]
    assert result.trajectory.column_names[:len(TRAJECTORY_COLUMNS)] == TRAJECTORY_COLUMNS
    assert result.currents.column_names == CURRENT_COLUMNS
    assert len(result.trajectory) == problem.n_keyframes
    assert np.all(np.diff(result.currents["depth"]) > 0)
    assert result.summary["method"] == "graph"
    assert result.summary["keyframes"] == problem.n_keyframes
    assert result.summary["final_graph_error"] < result.summary["initial_graph_error"]
    assert result.diagnostics["position_cov"].shape == (problem.n_keyframes, 3, 3)
    assert {"imu", "gps", "depth", "dvl", "model_velocity"} <= set(result.diagnostics["residuals"])
    sig = np.column_stack([result.trajectory[c] for c in ("sigma_north", "sigma_east", "sigma_down")])
    assert np.all(np.isfinite(sig)) and np.all(sig > 0)


def test_position_errors_lie_inside_the_reported_sigmas(runs):
    """|error| ≤ 3σ per axis at ≥ 95 % of keyframes (pooled over three seeds), and the
    final horizontal Mahalanobis distance below 3 in every run."""
    inside, total = 0, 0
    for _, truth, _problem, result in runs:
        tr = result.trajectory
        est = np.column_stack([tr["north"], tr["east"], tr["down"]])
        sig = np.column_stack([tr["sigma_north"], tr["sigma_east"], tr["sigma_down"]])
        err = est - _truth_at(truth, tr["t"])
        inside += np.sum(np.all(np.abs(err) <= 3 * sig, axis=1))
        total += len(err)
        assert np.hypot(*(err[-1, :2] / sig[-1, :2])) < 3.0
    assert inside / total >= 0.95


def test_sigmas_are_not_inflated_to_pass(runs):
    """The reported sigma must mean something: the final 1-σ is well below the error an
    unaided descent would make, and at bottom lock the DVL makes the velocity sharp."""
    for _, _truth, _problem, result in runs:
        tr = result.trajectory
        assert tr["sigma_north"][-1] < 2.0 * SHORT.gps_sigma
        assert tr["sigma_down"][-1] < 5 * SHORT.depth_sigma


def test_current_profile_within_its_sigma_when_the_model_is_unbiased():
    params = SyntheticDescent(**{**SHORT.__dict__, "model_bias_body": (0.0, 0.0, 0.0)})
    _, truth, problem, result = _solve(params, seed=4)
    cur = result.currents
    true = truth["current"](cur["depth"])
    err = np.column_stack([cur["cn"], cur["ce"]]) - true
    sig = np.column_stack([cur["sigma_cn"], cur["sigma_ce"]])
    assert np.mean(np.all(np.abs(err) <= 3 * sig, axis=1)) >= 0.9
    assert np.sqrt(np.mean(err ** 2)) < 0.1


def test_a_gps_outlier_is_down_weighted_and_reported():
    def corrupt(mission):
        g = dict(mission.gps.columns)
        north = g["north"].copy()
        north[3] += 40.0
        g["north"] = north
        return Mission(mission.manifest, {**mission.streams, "gps": Table("gps", g)})

    mission, truth, problem, result = _solve(seed=5, mission_edit=corrupt)
    bad_t = mission.gps.t[3]
    flagged = [r for r in result.summary["rejected"] if r["stream"] == "gps"]
    assert any(r["t0"] <= bad_t <= r["t1"] for r in flagged)
    tr = result.trajectory
    err = tr["north"][-1] - np.interp(tr["t"][-1], truth["t"], truth["position"][:, 0])
    assert abs(err) <= 3 * tr["sigma_north"][-1]


# --- Gauss-Newton solver and one-pass marginals ---------------------------------------

import gtsam  # noqa: E402

from auvgraph.graph import batch as batch_solver  # noqa: E402
from factors.keys import B, C, V, X  # noqa: E402


@pytest.fixture(scope="module")
def solved():
    mission, model_velocity, truth = synthetic_descent(SHORT, seed=3)
    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=model_velocity)
    gn = batch_solver.solve_batch(problem.graph, problem.initial)
    lm = batch_solver.solve_batch(problem.graph, problem.initial, method="lm")
    return problem, gn, lm


def _positions(values, K):
    return np.array([values.atPose3(X(k)).translation() for k in range(K)])


def test_gauss_newton_reaches_the_lm_solution(solved):
    problem, gn, lm = solved
    assert gn.method == "gauss-newton" and lm.method == "levenberg-marquardt"
    assert gn.tree is not None
    K = problem.n_keyframes
    # both stop within a fraction of the 2 cm step tolerance of the optimum
    assert np.max(np.abs(_positions(gn.values, K) - _positions(lm.values, K))) < 0.02
    assert gn.final_error <= lm.final_error * (1 + 1e-5)  # the cost is flat to 1e-6 near the optimum
    assert gn.final_error < gn.initial_error


def test_one_pass_marginals_equal_the_bayes_tree_per_key(solved):
    problem, gn, _ = solved
    tree = batch_solver.bayes_tree(problem.graph, gn.values)
    keys = ([X(k) for k in range(problem.n_keyframes)] + [V(k) for k in range(problem.n_keyframes)]
            + [C(int(s)) for s in problem.layer_states] + [B(int(b)) for b in np.unique(problem.bias_of_keyframe)])
    cov = batch_solver.marginal_covariances(tree, keys)
    assert set(cov) == set(keys)
    for key in keys:
        ref = tree.marginalCovariance(key)
        assert np.allclose(cov[key], ref, rtol=1e-6, atol=1e-9 * np.abs(ref).max())


def _cliques(tree, keys):
    """Each clique's conditional once, by its first frontal key."""
    out = {}
    for key in keys:
        cond = tree[key].conditional()
        out.setdefault(int(cond.firstFrontalKey()), cond)
    return out


def test_the_qr_tree_has_gtsam_s_conditionals_step_and_marginals(solved):
    """qr_tree copies each clique's conditional out of GTSAM's stacked matrix: the same R, S and d
    in every clique, so the same step and marginals as GTSAM's EliminateQR on the same ordering."""
    problem, gn, _ = solved
    linear = problem.graph.linearize(gn.values)
    ordering = problem.graph.orderingCOLAMD()
    ours = batch_solver.qr_tree(linear, ordering)
    gtsams = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR)
    keys = list(gn.values.keys())
    a, b = _cliques(ours, keys), _cliques(gtsams, keys)
    assert a.keys() == b.keys() and len(a) > 10
    for first, cond in a.items():
        ref = b[first]
        assert list(cond.keys()) == list(ref.keys()) and cond.R().shape == ref.R().shape
        assert np.array_equal(cond.augmentedJacobian(), ref.augmentedJacobian())
    assert np.array_equal(ours.optimize().vector(), gtsams.optimize().vector())
    key = X(problem.n_keyframes - 1)
    assert np.array_equal(ours.marginalCovariance(key), gtsams.marginalCovariance(key))


def test_the_qr_tree_keeps_only_each_conditional_s_own_rows():
    """A clique stacked from 40 three-row factors: GTSAM's conditional carries the whole 120-row
    stack (it shows in its serialised size), the one qr_tree keeps only its 6 rows."""
    rng = np.random.default_rng(0)
    linear = gtsam.GaussianFactorGraph()
    for _ in range(40):
        linear.add(gtsam.JacobianFactor(1, rng.normal(size=(3, 3)), 2, rng.normal(size=(3, 3)), rng.normal(size=3),
                                        gtsam.noiseModel.Unit.Create(3)))
    ordering = gtsam.Ordering()
    for key in (1, 2):
        ordering.push_back(key)
    ours = batch_solver.qr_tree(linear, ordering)[1].conditional()
    gtsams = linear.eliminateMultifrontal(ordering, gtsam.EliminateQR)[1].conditional()
    assert np.array_equal(ours.augmentedJacobian(), gtsams.augmentedJacobian())
    assert 5 * len(ours.serialize()) < len(gtsams.serialize())


def test_the_qr_tree_keeps_a_constrained_conditional_as_gtsam_made_it():
    """A hard constraint (σ = 0) gives a conditional with a constrained noise model, which the copy
    into unit-weighted rows would lose: qr_tree keeps GTSAM's own."""
    linear = gtsam.GaussianFactorGraph()
    linear.add(gtsam.JacobianFactor(1, np.eye(2), np.array([1.0, 2.0]), gtsam.noiseModel.Constrained.All(2)))
    linear.add(gtsam.JacobianFactor(1, -np.eye(2), 2, np.eye(2), np.array([0.5, -0.5]),
                                    gtsam.noiseModel.Isotropic.Sigma(2, 0.1)))
    tree = batch_solver.qr_tree(linear)
    delta = tree.optimize()
    assert np.allclose(delta.at(1), [1.0, 2.0]) and np.allclose(delta.at(2), [1.5, 1.5])
    # the constrained variable has no variance (unit-weighted rows would give it 1)
    assert np.allclose(tree.marginalCovariance(1), 0.0, atol=1e-12)
    assert np.allclose(tree.marginalCovariance(2), 0.01 * np.eye(2))


def test_covariances_from_the_solver_tree_match_a_fresh_linearisation(solved):
    """The kept tree is linearised one (sub-2 cm) step before the returned values."""
    problem, gn, _ = solved
    K = problem.n_keyframes
    kept = batch_solver.position_covariances(gn.tree, gn.values, K)
    fresh = batch_solver.position_covariances(batch_solver.bayes_tree(problem.graph, gn.values), gn.values, K)
    sig_kept = np.sqrt(np.diagonal(kept, axis1=1, axis2=2))
    sig_fresh = np.sqrt(np.diagonal(fresh, axis1=1, axis2=2))
    assert np.max(np.abs(sig_kept / sig_fresh - 1)) < 0.01


def test_a_step_that_raises_the_cost_hands_over_to_lm():
    """A factor with a wrong-signed Jacobian makes the Gauss-Newton step go uphill."""
    target = np.array([1.0, -2.0, 0.5])

    def wrong_jacobian(this, values, jacobians):
        e = values.atVector(this.keys()[0]) - target
        if jacobians is not None:
            jacobians[0] = -np.eye(3)
        return e

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, 1.0), [V(0)], wrong_jacobian))
    initial = gtsam.Values()
    initial.insert(V(0), np.zeros(3))
    sol = batch_solver.solve_batch(graph, initial, max_iterations=5)
    assert sol.method == "levenberg-marquardt"
    assert sol.final_error <= sol.initial_error


def test_blas_threads_are_restored():
    libs = batch_solver._loaded_openblas()
    before = [get() for get, _ in libs]
    with batch_solver.single_threaded_blas():
        assert all(get() == 1 for get, _ in libs)
    assert [get() for get, _ in libs] == before


@pytest.fixture(scope="module")
def long_chain():
    params = SyntheticDescent(duration_s=600.0, surface_s=15.0, level_at_s=40.0, bottom_depth_m=19.0)
    mission, model_velocity, _ = synthetic_descent(params, seed=3)
    problem = build_graph(mission, None, GraphConfig.from_mission(mission), model_velocity_body=model_velocity)
    return problem, batch_solver.solve_batch(problem.graph, problem.initial)


def test_one_pass_marginals_stay_exact_on_a_long_chain(long_chain):
    """1200 keyframes: the covariance form of the recursion lost every digit here (errors of
    1e14 relative to the largest entry); the square-root form matches GTSAM's per-key
    marginals to 1e-6 of the largest entry."""
    problem, sol = long_chain
    K = problem.n_keyframes
    keys = [X(k) for k in range(K)]
    cov = batch_solver.marginal_covariances(sol.tree, keys)
    assert len(cov) == K
    for k in range(0, K, 7):
        ref = sol.tree.marginalCovariance(X(k))
        assert np.max(np.abs(cov[int(X(k))] - ref)) <= 1e-6 * np.abs(ref).max()
    assert all(np.all(np.linalg.eigvalsh(c) > 0) for c in cov.values())


def _counting_qr(monkeypatch):
    import scipy.linalg.lapack as lapack

    calls = []
    qr = lapack.dgeqrf

    def counted(*args, **kwargs):
        calls.append(1)
        return qr(*args, **kwargs)

    monkeypatch.setattr(lapack, "dgeqrf", counted)
    return calls


def test_compressing_only_the_wide_square_roots_changes_only_rounding(long_chain, monkeypatch):
    """A clique's square root is compressed (one QR) once it has twice as many columns as rows,
    not at every clique: far fewer QRs, the same covariances to rounding."""
    problem, sol = long_chain
    K = problem.n_keyframes
    keys = ([X(k) for k in range(K)] + [V(k) for k in range(K)] + [C(int(s)) for s in problem.layer_states])
    calls = _counting_qr(monkeypatch)
    lazy = batch_solver.marginal_covariances(sol.tree, keys)
    n_lazy = len(calls)
    monkeypatch.setattr(batch_solver, "_COMPRESS_RATIO", 1.0)   # every clique whose root can shrink
    calls.clear()
    eager = batch_solver.marginal_covariances(sol.tree, keys)
    assert 0 < n_lazy < 0.7 * len(calls)
    assert set(lazy) == set(eager) == {int(k) for k in keys}
    for key in lazy:
        assert np.max(np.abs(lazy[key] - eager[key])) <= 1e-12 * np.abs(eager[key]).max()


def test_a_second_pass_over_the_same_tree_reuses_its_index(long_chain):
    """The pipeline asks for the positions, then for the currents, of one tree: the second pass
    reuses the first one's index of the tree (key dimensions, cliques) and gives what a fresh
    pass gives; the index goes with its tree."""
    import gc
    import weakref

    problem, sol = long_chain
    currents = [C(int(s)) for s in problem.layer_states]
    batch_solver._INDEX.clear()
    fresh = batch_solver.marginal_covariances(sol.tree, currents)
    batch_solver._INDEX.clear()
    batch_solver.marginal_covariances(sol.tree, [X(k) for k in range(problem.n_keyframes)])
    index = batch_solver._INDEX[0]
    again = batch_solver.marginal_covariances(sol.tree, currents)
    assert batch_solver._INDEX == [index] and index.tree() is sol.tree
    assert set(again) == set(fresh) and all(np.array_equal(again[k], fresh[k]) for k in fresh)
    tree = batch_solver.bayes_tree(problem.graph, sol.values)
    batch_solver.marginal_covariances(tree, currents[:3])
    assert batch_solver._INDEX[0] is not index   # a new tree, a new index
    gone = weakref.ref(batch_solver._INDEX[0])
    del tree
    gc.collect()
    assert batch_solver._INDEX == [] and gone() is None


def test_cholesky_iterations_end_on_a_qr_check(solved):
    """Cholesky steps until converged, then one QR elimination at the result: the same
    estimate as QR throughout (to 1e-6 m) and the kept tree linearised at the result."""
    problem, gn, _ = solved
    qr = batch_solver.solve_batch(problem.graph, problem.initial, cholesky=False)
    K = problem.n_keyframes
    assert gn.cholesky_iterations >= 1 and qr.cholesky_iterations == 0
    assert gn.iterations == gn.cholesky_iterations + 1 and gn.converged
    assert np.max(np.abs(_positions(gn.values, K) - _positions(qr.values, K))) < 1e-6
    fresh = batch_solver.bayes_tree(problem.graph, gn.values)
    for k in (0, K // 2, K - 1):
        assert np.allclose(gn.tree.marginalCovariance(X(k)), fresh.marginalCovariance(X(k)), rtol=1e-9, atol=1e-15)


def test_a_cholesky_check_keeps_the_estimate_and_gives_the_qr_sigmas(solved):
    """check="cholesky" (the false-lock pre-pass): the point where Cholesky stops is checked by
    one more Cholesky elimination, whose tree (at the result) gives the QR tree's marginals to
    rounding, and the estimate is the QR-checked one."""
    problem, gn, _ = solved
    chol = batch_solver.solve_batch(problem.graph, problem.initial, check="cholesky")
    K = problem.n_keyframes
    assert chol.converged and chol.tree is not None and chol.iterations == gn.iterations
    assert np.max(np.abs(_positions(chol.values, K) - _positions(gn.values, K))) < 1e-9
    keys = [X(k) for k in range(0, K, 5)] + [V(k) for k in range(0, K, 5)]
    mine, ref = batch_solver.marginal_covariances(chol.tree, keys), batch_solver.marginal_covariances(gn.tree, keys)
    for key in keys:
        assert np.max(np.abs(mine[key] - ref[key])) <= 1e-6 * np.abs(ref[key]).max()
    with pytest.raises(ValueError):
        batch_solver.solve_batch(problem.graph, problem.initial, check="lu")


def test_no_check_stops_where_cholesky_stops(solved):
    """check="none" (the calibration hold's re-solve): the point where Cholesky's steps stop is
    the result, one elimination fewer than the checked solve, the same estimate, no tree."""
    problem, gn, _ = solved
    plain = batch_solver.solve_batch(problem.graph, problem.initial, check="none")
    K = problem.n_keyframes
    assert plain.converged and plain.tree is None
    assert plain.iterations == plain.cholesky_iterations == gn.iterations - 1
    assert np.max(np.abs(_positions(plain.values, K) - _positions(gn.values, K))) < 1e-9
    # the ordering it used is handed on, and given back it gives the same steps to the bit
    assert plain.ordering is not None and plain.ordering.size() == problem.initial.size()
    again = batch_solver.solve_batch(problem.graph, problem.initial, check="none", ordering=plain.ordering)
    assert again.iterations == plain.iterations
    assert np.array_equal(_positions(again.values, K), _positions(plain.values, K))
    reversed_order = gtsam.Ordering()
    for i in reversed(range(plain.ordering.size())):
        reversed_order.push_back(plain.ordering.at(i))
    other = batch_solver.solve_batch(problem.graph, problem.initial, check="none", ordering=reversed_order)
    assert other.ordering.at(0) == plain.ordering.at(plain.ordering.size() - 1)
    assert np.max(np.abs(_positions(other.values, K) - _positions(plain.values, K))) < 1e-6


def test_combination_covariance_equals_the_joint_marginal(solved):
    """Cov(V_k − C_s) and Cov(X_i + X_j) by the triangular solve up the tree equal A Σ_joint Aᵀ
    from GTSAM's joint marginal; a key missing from the tree gives NaN."""
    problem, gn, _ = solved
    K = problem.n_keyframes
    for k in (3, K // 2, K - 2):
        s = int(problem.layer_state_of_keyframe[k])
        keys = [V(k), C(s)]
        joint = gn.tree.jointMarginalCovariance(keys).fullMatrix()
        A = np.hstack([np.eye(3), -np.eye(3)])
        mine, ref = batch_solver.combination_covariance(gn.tree, keys, [np.eye(3), -np.eye(3)]), A @ joint @ A.T
        assert np.max(np.abs(mine - ref)) <= 1e-8 * np.abs(ref).max()
    keys = [X(1), X(K - 1)]
    joint = gn.tree.jointMarginalCovariance(keys).fullMatrix()
    A = np.hstack([np.eye(6)[3:], 2.0 * np.eye(6)[3:]])   # translation of one plus twice the other's
    mine, ref = batch_solver.combination_covariance(gn.tree, keys, [np.eye(6)[3:], 2.0 * np.eye(6)[3:]]), A @ joint @ A.T
    assert np.max(np.abs(mine - ref)) <= 1e-8 * np.abs(ref).max()
    assert not np.allclose(mine, A[:, :6] @ joint[:6, :6] @ A[:, :6].T, rtol=1e-3)   # both keys count
    assert np.all(np.isnan(batch_solver.combination_covariance(gn.tree, [V(K + 5)], [np.eye(3)])))


def test_residual_report_gives_the_base_gaussians_whitened_norms(solved):
    """Each factor's residual is ‖Σ^{-1/2} e‖ of its base Gaussian, before any robust kernel."""
    from auvgraph.graph.smoother import residual_report

    problem, gn, _ = solved
    residuals, _ = residual_report(problem, gn.values)
    types = np.asarray(problem.factor_type)
    for kind, (t, norms) in residuals.items():
        idx = np.flatnonzero(types == kind)
        assert len(idx) == len(norms) and np.array_equal(t, problem.factor_time[idx])
        for i, got in zip(idx[::7].tolist(), norms[::7].tolist()):
            f = problem.graph.at(i)
            if hasattr(f, "noiseModel"):
                want = float(np.linalg.norm(f.noiseModel().whiten(f.unwhitenedError(gn.values))))
            else:
                want = float(np.sqrt(2.0 * f.error(gn.values)))
            assert got == pytest.approx(want, rel=1e-12, abs=1e-12)
