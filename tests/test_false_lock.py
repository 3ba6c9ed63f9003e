"""The DVL false-lock rule (auvgraph.graph.false_lock) and its batch gate.

Two kinds of case. The rule alone, on synthetic pings whose numbers are chosen to
sit far from the threshold (ln 1000 = 6.9): a true lock in a deep current that
opposes the one the smoother predicted is kept, the same pings reading the water
are rejected, and without water track or a usable prediction the altitude (the
seabed the vehicle's depths imply, the slope of the implied seabed) and the
persistence of the lock decide.
End to end, on short random descents of the simulated Gavia
(:mod:`auvgraph.sim.random_currents`): an injected lock on a water layer is
rejected whole and nothing of the true lock; without water track, in a weak
current, the altitude and persistence evidence still reject it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from auvgraph.graph import false_lock
from auvgraph.graph.assembly import FaultChecks

CHECKS = FaultChecks()
THRESHOLD = float(np.log(CHECKS.dvl_gate_likelihood_ratio))


def _pings(n: int, delta: np.ndarray, c_hat: np.ndarray, water: bool = True, bottom: float = 60.0,
           t0: float = 100.0, water_sigma: float = 0.3, model_sigma: float = 0.02) -> false_lock.Pings:
    """``n`` pings at 1 Hz running north at 2 m/s whose bottom track exceeds the water-relative
    velocity by ``delta`` (NED), with the smoother predicting the current ``c_hat``."""
    t = t0 + np.arange(n, dtype=float)
    water_rel = np.tile([2.0, 0.0, 0.1], (n, 1))
    eye = np.tile(np.eye(3), (n, 1, 1))
    return false_lock.Pings(
        t=t, velocity=water_rel + delta, velocity_cov=eye * 0.004 ** 2, bottom=np.full(n, bottom),
        position=np.column_stack([2.0 * (t - t0), np.zeros(n)]),
        water=water_rel if water else np.full((n, 3), np.nan),
        water_cov=eye * water_sigma ** 2 if water else np.full((n, 3, 3), np.nan),
        v_hat=water_rel + c_hat, v_cov=eye * 0.03 ** 2, c_hat=np.tile(c_hat, (n, 1)), c_cov=eye * 0.03 ** 2,
        model_cov=eye * model_sigma ** 2, current_spread=np.zeros(n))


def _bounds(max_depth: float = 50.0) -> false_lock.SeabedBounds:
    """The vehicle ran north at 2 m/s, from the surface 100 m south of the pings down to
    ``max_depth`` 40 m north of the first (no invalid pings)."""
    north = np.linspace(-100.0, 40.0, 71)
    return false_lock.SeabedBounds(position=np.column_stack([north, np.zeros_like(north)]),
                                   depth=(north + 100.0) / 140.0 * max_depth)


def test_a_true_lock_in_a_deep_current_against_the_prediction_is_kept():
    """Predicted +0.3 m/s (the current above, carried down), true −0.3 m/s below the
    interface: the bottom track reads the ground, 0.3 m/s off the water track and
    0.6 m/s off the prediction. The old χ² test called this a water reading."""
    c_true, c_pred = np.array([-0.3, 0.0, 0.0]), np.array([0.3, 0.0, 0.0])
    verdict = false_lock.judge(_pings(20, c_true, c_pred), _bounds(), CHECKS, broad_sigma=1.0)
    assert not verdict.rejected.any()
    assert verdict.evidence[0]["total"] < -THRESHOLD    # not a close call: decisively a true lock


def test_the_same_pings_reading_the_water_are_rejected():
    verdict = false_lock.judge(_pings(20, np.zeros(3), np.array([0.3, 0.0, 0.0])), _bounds(), CHECKS,
                               broad_sigma=1.0)
    assert verdict.rejected.all()
    assert verdict.evidence[0]["velocity"] > THRESHOLD
    assert verdict.evidence[0]["altitude"] == 0.0       # the velocity alone decided


def test_without_water_track_or_a_current_the_altitude_decides():
    """No water track, a current too weak to tell the readings apart (0.01 m/s): the
    velocity is no evidence; a lock implying a seabed at 30 m on a vehicle that went
    down to 50 m nearby is rejected, one implying 60 m is kept."""
    weak = np.array([0.01, 0.0, 0.0])
    above = false_lock.judge(_pings(15, np.zeros(3), weak, water=False, bottom=30.0), _bounds(), CHECKS, 1.0)
    below = false_lock.judge(_pings(15, np.zeros(3), weak, water=False, bottom=60.0), _bounds(), CHECKS, 1.0)
    assert abs(above.evidence[0]["velocity"]) < 2.0 and abs(below.evidence[0]["velocity"]) < 2.0
    assert above.rejected.all() and above.evidence[0]["altitude"] > THRESHOLD
    assert not below.rejected.any() and below.evidence[0]["altitude"] == 0.0


def test_a_lock_lost_while_its_seabed_is_in_range_is_a_false_one():
    """Persistence: after the lock the vehicle descends towards its implied seabed
    (30 m) and the DVL reports invalid pings at 20-25 m altitude of it, inside a
    30 m range: each one is ln 5 of evidence."""
    weak = np.array([0.01, 0.0, 0.0])
    bounds = dataclasses.replace(
        _bounds(max_depth=10.0), invalid_t=np.arange(115.0, 125.0), invalid_position=np.zeros((10, 2)),
        invalid_depth=np.linspace(5.0, 10.0, 10), max_range=30.0)
    verdict = false_lock.judge(_pings(15, np.zeros(3), weak, water=False, bottom=30.0), bounds, CHECKS, 1.0)
    e = verdict.evidence[0]
    assert e["invalid_in_range"] == 10
    assert e["persistence"] == pytest.approx(10 * np.log(1.0 / CHECKS.dvl_gate_dropout_probability))
    assert verdict.rejected.all()


def test_a_seabed_that_follows_the_vehicle_down_is_a_water_layer():
    """An echo at a fixed 12 m range while the vehicle descends at 0.9 m/s and runs at
    2 m/s: its implied seabed slopes 0.45 along the track, far steeper than the 0.1
    allowed (σ of the slope 1 m / √Σx² ≈ 0.02 over 15 pings); with no water track and
    a weak current nothing else tells. The same pings over a flat bed are kept."""
    weak = np.array([0.01, 0.0, 0.0])
    following = _pings(15, np.zeros(3), weak, water=False)
    following.bottom = 20.0 + 12.0 + 0.9 * (following.t - following.t[0])
    flat = _pings(15, np.zeros(3), weak, water=False, bottom=60.0)
    bounds = _bounds(max_depth=20.0)
    steep = false_lock.judge(following, bounds, CHECKS, 1.0)
    level = false_lock.judge(flat, bounds, CHECKS, 1.0)
    assert steep.evidence[0]["seabed_slope_fitted"] == pytest.approx(0.45, abs=1e-6)
    assert steep.rejected.all() and steep.evidence[0]["altitude"] > THRESHOLD
    assert not level.rejected.any() and level.evidence[0]["seabed_slope"] == 0.0


def test_a_lock_that_moves_to_another_target_is_two_segments():
    t = np.arange(10.0)
    bottom = np.r_[np.full(5, 40.0), np.full(5, 55.0)]       # the implied seabed jumps by 15 m
    velocity = np.tile([2.0, 0.0, 0.0], (10, 1))
    np.testing.assert_array_equal(false_lock.segments(t, bottom, velocity, CHECKS), [0] * 5 + [1] * 5)


# --------------------------------------------------------------------------- end to end

@pytest.fixture(scope="module")
def gavia():
    from auvgraph.model.modelfile import gavia_baseline

    return gavia_baseline()


def _gate(mission, model):
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import dvl_false_lock_gate
    from auvgraph.methods import SmoothOptions

    return dvl_false_lock_gate(mission, model, GraphConfig.from_mission(mission, SmoothOptions(), model))


@pytest.mark.parametrize("kind, seed, water_track, window, altitude", [
    ("opposed", 7000, True, (41.0, 58.0), 16.0),   # deep current against the one above, water track
    ("weak", 7033, False, (58.0, 72.0), 24.0),     # under 0.08 m/s, no water track: altitude and persistence
])
def test_an_injected_false_lock_is_rejected_and_the_true_lock_kept(gavia, kind, seed, water_track, window,
                                                                    altitude):
    from auvgraph.sim.random_currents import inject_false_lock, random_descent

    mission = random_descent("gavia", kind, seed, water_track=water_track)
    mission = inject_false_lock(mission, *window, np.random.default_rng(seed + 1), altitude)
    exclude, reports = _gate(mission, gavia)
    d = mission.dvl
    false = (d.t >= window[0]) & (d.t < window[1])
    np.testing.assert_array_equal(exclude, false & (d["valid"] > 0.5))     # every false ping, no true one
    assert len(reports) >= 1 and all(window[0] <= r["t0"] and r["t1"] < window[1] for r in reports)
    assert all("false lock" in r["reason"] and "ln LR" in r["reason"] for r in reports)
    if not water_track:
        assert all("altitude" in r["reason"] or "persistence" in r["reason"] for r in reports)


# --------------------------------------------------------------------------- one graph, built once

@pytest.fixture(scope="module")
def opposed_false_lock(gavia):
    """The opposed-current descent with its injected false lock: (mission, false pings, problem, pre-pass)."""
    from auvgraph.graph.assembly import build_graph
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import false_lock_prepass
    from auvgraph.methods import SmoothOptions
    from auvgraph.sim.random_currents import inject_false_lock, random_descent

    mission = random_descent("gavia", "opposed", 7000, water_track=True)
    mission = inject_false_lock(mission, 41.0, 58.0, np.random.default_rng(7001), 16.0)
    d = mission.dvl
    false = (d.t >= 41.0) & (d.t < 58.0) & (d["valid"] > 0.5)
    config = GraphConfig.from_mission(mission, SmoothOptions(), gavia)
    problem = build_graph(mission, gavia, config)
    return mission, false, problem, false_lock_prepass(mission, problem), config


def test_the_prepass_graph_is_the_real_graph_without_its_dvl_factors(opposed_false_lock):
    """The pre-pass solves a sub-graph of the one graph: the same factor objects, every
    type but ``dvl``, of the keyframes up to its last; the DVL factors are recorded with
    the dvl.csv row each came from."""
    from auvgraph.graph.smoother import prepass_factors, prepass_problem

    mission, false, problem, gate, _ = opposed_false_lock
    d = mission.dvl
    types = np.asarray(problem.factor_type)
    usable = np.flatnonzero((d["valid"] > 0.5) & np.all(np.isfinite(d.as_array("vx", "vy", "vz")), axis=1))
    np.testing.assert_array_equal(problem.dvl_factor_row, usable)            # every usable ping, false ones too
    np.testing.assert_array_equal(np.flatnonzero(types == "dvl"), np.sort(problem.dvl_factor_index))
    np.testing.assert_allclose(problem.factor_time[problem.dvl_factor_index], d.t[problem.dvl_factor_row])
    assert len(gate.windows) == 1 and gate.windows[0][0] == 0                 # a single descent: one window
    k1 = gate.windows[0][1]
    assert k1 < problem.n_keyframes - 1                                       # up to the last ping judged only
    idx = prepass_factors(problem, k1)
    in_span = problem.factor_step <= k1
    expected = {kind: int(np.sum((types == kind) & in_span)) for kind in set(types) if kind != "dvl"}
    got = {kind: int(np.sum(types[idx] == kind)) for kind in set(types[idx])}
    assert got == {k: v for k, v in expected.items() if v}
    assert "dvl" not in got and np.sum((types == "dvl") & in_span) > 0
    graph, values = prepass_problem(problem, k1)
    assert graph.size() == gate.factors == idx.size
    # the same factors (not rebuilt ones): equal error at the built initial values, factor by factor
    for i in idx[:: max(1, idx.size // 50)].tolist():
        j = int(np.searchsorted(idx, i))
        assert graph.at(j).error(values) == pytest.approx(problem.graph.at(i).error(problem.initial), rel=1e-12)
    # every variable the sub-graph uses has its value, no other
    assert values.size() == len(set(graph.keyVector()))


def test_the_rejected_rows_factors_are_absent_from_the_solve(gavia, opposed_false_lock):
    """Where the gate rejects pings the graph solved has no factor of those rows and every
    other usable ping's; its keyframes are the one build's (the pre-pass solution maps
    onto it key by key), and the solve starts from that solution."""
    from auvgraph.graph.smoother import build_and_gate, solve_problem, start_values

    mission, false, problem, gate, config = opposed_false_lock
    solved, gate2 = build_and_gate(mission, gavia, config)
    np.testing.assert_array_equal(gate2.exclude, gate.exclude)
    np.testing.assert_array_equal(gate.exclude, false)
    assert gate2.rebuilt
    rows = set(solved.dvl_factor_row.tolist())
    assert not rows & set(np.flatnonzero(false).tolist())
    assert rows == set(problem.dvl_factor_row.tolist()) - set(np.flatnonzero(false).tolist())
    assert np.sum(np.asarray(solved.factor_type) == "dvl") == len(rows)
    np.testing.assert_array_equal(solved.t_kf, problem.t_kf)
    start = start_values(solved, gate2)
    from factors.keys import V

    k = gate2.windows[0][1] // 2
    np.testing.assert_array_equal(start.atVector(V(k)), gate2.values.atVector(V(k)))
    result = solve_problem(mission, solved, start=start)
    assert any(r["stream"] == "dvl" and "false lock" in r["reason"] for r in result.summary["rejected"])


def test_prepass_windows_start_at_the_surface_run_before_each_tested_segment():
    """One window per dive (from its surface GPS run; the first from the mission's start),
    overlapping ones merged."""
    from types import SimpleNamespace

    from auvgraph.graph.smoother import prepass_windows

    t_kf = np.arange(0.0, 4000.0, 0.5)
    gps = np.concatenate([np.arange(0.0, 100.0), np.arange(2000.0, 2100.0, 2.0)])   # two surface runs
    problem = SimpleNamespace(t_kf=t_kf, factor_time=gps, factor_type=["gps"] * gps.size)
    k = lambda t: int(np.searchsorted(t_kf, t, side="right")) - 1  # noqa: E731
    # dive 1: two segments (merged); dive 2: one segment
    windows = prepass_windows(problem, [300.0, 500.0, 2300.0], [330.0, 520.0, 2330.0])
    assert windows == [(0, k(521.0)), (k(2000.0), k(2331.0))]
    # a segment before any surface run: from the first keyframe
    assert prepass_windows(problem, [50.0], [60.0]) == [(0, k(61.0))]


def test_a_window_from_a_later_keyframe_keeps_the_priors_of_what_it_inherits(opposed_false_lock):
    """A window that starts after the first keyframe (as each dive's of a survey day does)
    uses variables from before it (the bias, the layer states, T, the calibration): they
    keep their priors, the system is determined, and its prediction at the last pings
    judged agrees with the window from the first keyframe within the σ of their
    difference (nested estimates: √(σ_late² − σ_first²), the information of the
    keyframes left out)."""
    from auvgraph.graph import batch
    from auvgraph.graph.smoother import prepass_problem
    from factors.keys import V

    mission, _, problem, gate, _ = opposed_false_lock
    k1 = gate.windows[0][1]
    late = [V(k) for k in range(k1 - 10, k1 + 1)]
    sigma = {}
    for k0 in (0, 2):
        graph, values = prepass_problem(problem, k1, k0, mission)
        if k0:
            inherited = [key for key in graph.keyVector() if problem.key_step.get(key, 0) < k0]
            assert len(inherited) >= 3      # bias, layer state(s), T block
        sol = batch.solve_batch(graph, values, step_tol=0.1)
        cov = batch.vector_covariances(batch.bayes_tree(graph, sol.values), late)
        sigma[k0] = (np.array([sol.values.atVector(key)[:2] for key in late]), cov[:, [0, 1], [0, 1]])
    diff = sigma[2][0] - sigma[0][0]
    spread = np.sqrt(np.maximum(sigma[2][1] - sigma[0][1], 0.0))
    assert np.all(sigma[2][1] >= sigma[0][1] * (1 - 1e-6))          # less data, not more certainty
    assert np.all(np.abs(diff) < 2.0 * spread + 1e-3)


def test_a_false_lock_before_each_dive_of_a_survey_day_is_rejected_and_no_true_ping(gavia):
    """A two-dive survey day (``survey-8h`` shortened to 3000 s over a 150 m bed): a water-layer
    lock injected 2 s before each dive's first true ping is rejected whole, in the second dive
    too, whose pre-pass window starts at the surface run between the dives, and no ping of
    either true lock is rejected."""
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import dvl_false_lock_gate
    from auvgraph.methods import SmoothOptions
    from auvgraph.sim.faults import dvl_false_lock
    from auvgraph.sim.scenarios import simulate_scenario

    mission = simulate_scenario("survey-8h", seed=900, duration=3000.0, dive_duration=1300.0,
                                seabed_depth=150.0, lane_s=300.0)
    t = np.asarray(mission.dvl.t)
    valid = np.asarray(mission.dvl["valid"]) > 0.5
    onsets = t[np.flatnonzero(valid[1:] & ~valid[:-1]) + 1]
    onsets = onsets[np.diff(onsets, prepend=-np.inf) > 300.0]       # each dive's first lock
    assert onsets.size == 2
    rng = np.random.default_rng(3)
    injected = np.zeros(t.size, dtype=bool)
    for onset, length, altitude in zip(onsets, (12.0, 8.0), (18.0, 6.0)):
        mission = dvl_false_lock(mission, onset - 2.0 - length, onset - 2.0, rng, layer_altitude=altitude)
        injected |= (t >= onset - 2.0 - length) & (t <= onset - 2.0)
    exclude, _ = dvl_false_lock_gate(mission, gavia, GraphConfig.from_mission(mission, SmoothOptions(), gavia))
    false_pings = injected & (np.asarray(mission.dvl["valid"]) > 0.5)
    for onset in onsets:
        this_dive = false_pings & (np.abs(t - onset) < 60.0)
        assert this_dive.sum() >= 6 and np.all(exclude[this_dive])
    assert not np.any(exclude[valid & ~injected])
