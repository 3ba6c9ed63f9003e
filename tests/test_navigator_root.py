"""The online smoother's ordering at a layer epoch change (issues 15 and 18).

A linear toy of the navigator's graph: a velocity chain, one current layer per keyframe
(the vehicle's own) and, every 5 s, an ADCP ping of each of two heads onto ten layers
each; a new layer epoch every 30 s, whose states appear at their first use and are
linked to the previous epoch's states by a time walk. After the change the previous
epoch's layers are never touched again, so they belong below the new ones: a ping onto
the new epoch's layers must not re-eliminate them (with the ordering before this test
it did, for the whole first ping cycle: the old layers sat above the new ones).
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from auvgraph.graph.assembly import EPOCH_STRIDE
from auvgraph.graph.online import _Smoother, isam2_params
from factors.keys import C, V

DT = 0.5
EPOCH_S = 30.0
OWN = 10
HEADS = (tuple(range(0, 10)), tuple(range(11, 21)))   # layers each head's ping sees
NOISE = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
LOOSE = gtsam.noiseModel.Isotropic.Sigma(3, 2.0)


def _epoch(k: int) -> int:
    return int(k * DT // EPOCH_S)


def _keyframe(k: int, made: dict, rng) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Keyframe k's new variables and factors (the layer states first used at k included)."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    values.insert(V(k), np.zeros(3))
    if k == 0:
        graph.add(gtsam.PriorFactorVector(V(0), np.zeros(3), NOISE))
    else:
        graph.add(gtsam.BetweenFactorVector(V(k - 1), V(k), rng.normal(0, 0.01, 3), NOISE))
    e = _epoch(k)
    used = [OWN] + (list(HEADS[k % 10 - 1]) if k % 10 in (1, 2) else [])
    for j in used:
        if (e, j) in made:
            continue
        key = C(e * EPOCH_STRIDE + j)
        made[(e, j)] = key
        values.insert(key, np.zeros(3))
        graph.add(gtsam.PriorFactorVector(key, np.zeros(3), LOOSE))
        for jj in (j - 1, j + 1):   # smoothness to the epoch's existing neighbours
            if (e, jj) in made and (jj not in used or jj < j):
                graph.add(gtsam.BetweenFactorVector(made[(e, jj)], key, np.zeros(3), NOISE))
        if (e - 1, j) in made:      # the time walk from the previous epoch's state
            graph.add(gtsam.BetweenFactorVector(made[(e - 1, j)], key, np.zeros(3), NOISE))
    for j in used:                  # velocity relative to the water of each layer used
        graph.add(gtsam.BetweenFactorVector(V(k), made[(e, j)], rng.normal(0, 0.05, 3), NOISE))
    return graph, values


def _run(root_layers_s: float, K: int = 200):
    smoother = _Smoother(isam2_params(relinearize=False), None, "isam2", root_layers_s=root_layers_s)
    rng = np.random.default_rng(3)
    made: dict = {}
    old_in_pings, estimates = [], []
    for k in range(K):
        graph, values = _keyframe(k, made, rng)
        stamps = {key: k * DT for key in graph.keyVector()}
        e = _epoch(k)
        if e >= 1 and k % 10 in (1, 2) and (e, HEADS[k % 10 - 1][0]) in made and k * DT - e * EPOCH_S > 2.0:
            # a ping onto the new epoch's existing layers: which variables would it re-eliminate?
            params = smoother._ordering(graph, stamps) if root_layers_s > 0 else gtsam.ISAM2UpdateParams()
            affected, _ = smoother.engine.predictUpdateInfo(graph, values, params)
            old = [key for key in affected
                   if chr(gtsam.Symbol(key).chr()) == "c" and gtsam.Symbol(key).index() // EPOCH_STRIDE < e]
            old_in_pings.append(len(old))
        smoother.update(graph, values, stamps)
        estimates.append(smoother.engine.calculateEstimateVector(V(k)))
    return np.array(old_in_pings), np.array(estimates)


@pytest.fixture(scope="module")
def runs():
    return _run(3.0), _run(0.0)


def test_pings_after_an_epoch_change_leave_the_old_layers_below(runs):
    (old_in_pings, _), _ = runs
    assert len(old_in_pings) >= 10   # the pings of five epochs after their first cycle
    # at most the one old layer eliminated just before the new ones, merged into their clique
    # (all 21 of them with the ordering before)
    assert np.all(old_in_pings <= 1)


def test_the_ordering_changes_the_cost_not_the_estimate(runs):
    (_, ordered), (_, default) = runs
    assert np.max(np.abs(ordered - default)) < 1e-9


def test_a_restart_keeps_both_heads_last_layers_at_the_root():
    """A handover restarts the engine with ``_root_keys`` at the root: at t = 39.5 s the heads
    last pinged 4 and 3.5 s ago (past the 3 s of ``root_layers_s``), and their next pings would
    re-eliminate the paths up to those layers (bluewater-1h: 77-86 variables against 63-66
    in the two updates after a handover), so the current epoch's layers seen within
    ``hold_s`` are in the root too; the previous epoch's are not."""
    smoother = _Smoother(isam2_params(relinearize=False), None, "isam2", root_layers_s=3.0)
    rng = np.random.default_rng(3)
    made: dict = {}
    K = 80
    for k in range(K):
        graph, values = _keyframe(k, made, rng)
        smoother.update(graph, values, {key: k * DT for key in graph.keyVector()})
    held = set(smoother.engine.calculateEstimate().keys())
    root = smoother._root_keys(held)
    e = _epoch(K - 1)
    heads = {made[(e, j)] for head in HEADS for j in head}
    assert heads <= root
    assert not heads <= set(smoother.layer_touch)       # the 3 s of layers alone miss them
    assert not any(key == made.get((e - 1, j)) for key in root for j in range(OWN + 12))
    assert V(K - 1) in root


def _run_window(epoch_restart: bool, K: int = 200, lag_s: float = 10.0, period_s: float = 40.0):
    """The toy through the fixed lag (handover engine), driven as ``OnlineStep.step`` drives it."""
    smoother = _Smoother(isam2_params(relinearize=False), lag_s, "handover", period_s, root_layers_s=3.0,
                         epoch_restart=epoch_restart)
    rng = np.random.default_rng(3)
    made: dict = {}
    touch: dict = {}
    handovers, estimates = [], []
    for k in range(K):
        graph, values = _keyframe(k, made, rng)
        stamps = {key: k * DT for key in graph.keyVector()}
        touch.update(stamps)
        if smoother.due(k * DT, graph):
            smoother.handover(k * DT, touch)
            handovers.append(k)
        smoother.update(graph, values, stamps)
        estimates.append(smoother.engine.calculateEstimateVector(V(k)))
    return handovers, np.array(estimates)


def test_the_fixed_lag_restarts_at_an_epoch_change(runs):
    """Epochs change at 30, 60 and 90 s (keyframes 60, 120, 180); with ``epoch_restart`` the
    window restarts at the keyframe of each change, before its update (each window then spans
    at least lag + period / 2 = 30 s), instead of every lag + period = 50 s (keyframes 100 and
    180). Either way each causal estimate is the full smoother's (``runs``, the same 200
    keyframes): in this linear toy the handover's marginal prior is exact."""
    (_, full), _ = runs
    handovers, after = _run_window(True)
    assert handovers == [60, 120, 180]
    periodic, before = _run_window(False)
    assert periodic == [100, 180]
    assert np.max(np.abs(after - full)) < 1e-9
    assert np.max(np.abs(before - full)) < 1e-9
