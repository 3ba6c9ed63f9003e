"""The streaming navigator (auvgraph.graph.navigator) against the batch assembly, causality, faults.

The synthetic descent (auvgraph.graph.testing) is exactly consistent, so the
batch and the streaming handlers must give the same keyframes and the same
factors; the navigator's estimate at a keyframe must not change when the rows
after it (beyond the documented latency) are withheld; and faults injected into
the stream are reported when the navigator decides them, no later than the
check's own delay after the fault starts.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from auvgraph.graph.assembly import build_graph
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.navigator import Navigator, mission_rows, run_mission
from auvgraph.graph.testing import SyntheticDescent, synthetic_descent
from auvgraph.io.tables import Mission

PARAMS = SyntheticDescent()   # 60 s: 10 s at the surface (GPS), descent, DVL lock near the bottom
#: measurement factors whose values the streaming handlers must reproduce exactly
EXACT = ("imu", "bias_walk", "bias_prior", "attitude", "gps", "dvl", "model_velocity", "current_smoothness",
         "current_time_walk")


@pytest.fixture(scope="module")
def descent():
    mission, model_velocity, truth = synthetic_descent(PARAMS, seed=11)
    return mission, truth, model_velocity


def _config(mission) -> GraphConfig:
    from auvgraph.methods import SmoothOptions

    return GraphConfig.from_mission(mission, SmoothOptions(), None)


def _streamed(mission, mv, **kw) -> Navigator:
    nav = Navigator(None, _config(mission), model_velocity_body=mv, **kw)
    for t, name, values in mission_rows(mission):
        nav.push(name, t, values)
    nav.flush()
    return nav


def _truncated(mission: Mission, t_end: float) -> Mission:
    return Mission(mission.manifest, {k: (v.select(v.t <= t_end) if "t" in v else v)
                                      for k, v in mission.streams.items()})


def test_streaming_handlers_make_the_batch_factors(descent):
    """Same keyframes; same (type, time, step) of every factor; the same errors for IMU,
    attitude, GPS and DVL at one set of values; depth within its time-shift term."""
    mission, _, mv = descent
    problem = build_graph(mission, None, _config(mission), model_velocity_body=mv)
    nav = _streamed(mission, mv)
    t_nav = nav._t_kf[:nav.K]
    # the batch ends on the span's end, the stream may hold one more grid point before it
    assert t_nav[:-1] == pytest.approx(problem.t_kf[:len(t_nav) - 1], abs=1e-9)
    assert abs(len(t_nav) - problem.n_keyframes) <= 1
    K = min(len(t_nav), problem.n_keyframes) - 1   # keyframes both have, the last excepted
    # the batch alone adds Q = C + T per reported layer (what currents.csv reports, not data)
    batch = Counter((ty, round(t, 6), int(st)) for ty, t, st in
                    zip(problem.factor_type, problem.factor_time, problem.factor_step)
                    if st < K and ty != "current_report")
    stream = Counter((ty, round(t, 6), int(st)) for ty, t, st in
                     zip(nav.book.types, nav.book.times, nav.book.steps) if st < K)
    assert stream == batch
    # errors at the batch's initial values, factor by factor (matched on type, time and keys)
    values = problem.initial
    ref = {}
    for i in range(problem.graph.size()):
        f = problem.graph.at(i)
        if problem.factor_step[i] < K:
            ref[(problem.factor_type[i], round(problem.factor_time[i], 6), tuple(f.keys()))] = f.error(values)
    n_checked = 0
    for f, ty, t, st in nav.book.items():
        if st >= K or ty == "start_prior":
            continue
        e_ref = ref[(ty, round(t, 6), tuple(f.keys()))]
        if ty in EXACT:
            assert f.error(values) == pytest.approx(e_ref, rel=1e-7, abs=1e-7), (ty, t)
            n_checked += 1
        elif ty == "depth":
            # the depth rate of the last reading is one-sided online (the next one has not arrived):
            # the factor moves by ḋ·δt ≤ 0.3 m/s · 0.25 s against σ ≈ 0.02 m
            assert abs(np.sqrt(2 * f.error(values)) - np.sqrt(2 * e_ref)) < 0.3 * 0.25 / 0.02
    assert n_checked > 2 * K   # an IMU and an attitude factor per keyframe, GPS and DVL besides


def test_the_causal_estimate_has_not_seen_the_future(descent):
    """Withholding every row after T leaves the estimates of the keyframes up to T − latency unchanged."""
    mission, _, mv = descent
    full = _streamed(mission, mv)
    T = 41.3
    part = Navigator(None, _config(mission), model_velocity_body=mv)
    for t, name, values in mission_rows(_truncated(mission, T)):
        part.push(name, t, values)
    n = part.K
    assert part._t_kf[n - 1] <= T - part.latency_s + 1e-9
    assert n > 40
    np.testing.assert_array_equal(part.causal_p[:n], full.causal_p[:n])
    np.testing.assert_array_equal(part.causal_v[:n], full.causal_v[:n])


def test_the_causal_estimate_follows_the_truth(descent):
    """Onboard error within 4 σ of its own sigma, and what iSAM2 fed the batch graph knew (the
    former --online path) within 0.2 m: the difference is the current prior's mean, from the fixes
    so far here and from the whole surface run there (the descent dead-reckons on the model for
    35 s, so the causal error itself reaches ~10 m before the bottom lock, σ ~9 m)."""
    from auvgraph.graph.online import solve_online

    mission, truth, mv = descent
    nav = _streamed(mission, mv)
    t = nav._t_kf[:nav.K]
    err = np.column_stack([nav.causal_p[:nav.K, i] - np.interp(t, truth["t"], truth["position"][:, i])
                           for i in range(2)])
    sig = nav.causal_s[:nav.K, :2]
    assert np.all(np.abs(err) < 4.0 * sig)
    problem = build_graph(mission, None, _config(mission), model_velocity_body=mv)
    old = solve_online(problem)
    n = min(nav.K, problem.n_keyframes) - 1
    np.testing.assert_allclose(nav.causal_p[:n, :2], old.causal_position[:n, :2], atol=0.2)


def test_estimate_at_any_moment_and_the_smoothed_solution(descent):
    mission, truth, mv = descent
    nav = Navigator(None, _config(mission), model_velocity_body=mv)
    rows = list(mission_rows(mission))
    assert nav.estimate() is None
    for t, name, values in rows[: len(rows) // 2]:
        nav.push(name, t, values)
    est = nav.estimate()
    assert est is not None and est.keyframe == nav.K - 1
    assert np.all(np.isfinite(est.position)) and np.all(np.isfinite(np.diag(est.velocity_cov)))
    assert est.status in ("ok", "suspect")
    # the profile so far: every layer state of the current epoch with its 1-σ, shallowest first,
    # the vehicle's own layer among them with the estimate's current and covariance
    assert est.profile and all(len(entry) == 5 for entry in est.profile)
    depths = [entry[0] for entry in est.profile]
    assert depths == sorted(depths)
    sig = np.array([entry[3:] for entry in est.profile])
    assert np.all(np.isfinite(sig)) and np.all(sig > 0)
    own = [entry for entry in est.profile if np.allclose(entry[1:3], est.current[:2])]
    assert len(own) == 1
    np.testing.assert_allclose(own[0][3:], np.sqrt(np.diag(est.current_cov)[:2]))
    quick = nav.estimate(profile=False)   # what follow reads
    assert quick.profile == [] and np.array_equal(quick.current, est.current)
    for t, name, values in rows[len(rows) // 2:]:
        nav.push(name, t, values)
    result = nav.finish(mission)
    assert len(result.extra_tables["causal.csv"]) == nav.K
    assert result.summary["method"] == "graph-online"
    lat = result.summary["update_latency_ms"]
    assert 0 < lat["median"] <= lat["p99"] <= lat["max"]
    # the causal error at bottom lock is within 3 of its own sigma
    assert result.summary["causal_error_at_bottom_lock_m"] <= 3 * result.summary["causal_sigma_at_bottom_lock_m"]
    # the smoothed solution is the batch smoother's on the same rows, and within 3 σ of the truth
    from auvgraph.graph.smoother import solve_problem

    batch = solve_problem(mission, build_graph(mission, None, _config(mission), model_velocity_body=mv))
    end = result.trajectory.t[-1]
    for i, c in enumerate(("north", "east")):
        np.testing.assert_allclose(result.trajectory[c], batch.trajectory[c], atol=1e-6)
        assert abs(result.trajectory[c][-1] - np.interp(end, truth["t"], truth["position"][:, i])) \
            < 3.0 * result.trajectory[f"sigma_{c}"][-1]


def test_late_repeated_and_unknown_rows(descent):
    """Rows late within the latency are used; later ones and repeats are dropped and counted."""
    mission, _, mv = descent
    rows = list(mission_rows(mission))
    # hold every depth row back by 0.3 s of arrivals (within the latency)
    delayed = sorted(((t + 0.3 if name == "depth" else t), i, t, name, v) for i, (t, name, v) in enumerate(rows))
    nav = Navigator(None, _config(mission), model_velocity_body=mv)
    for _, _, t, name, v in delayed:
        nav.push(name, t, v)
    nav.flush()
    ref = _streamed(mission, mv)
    assert nav.K == ref.K
    np.testing.assert_allclose(nav.causal_p[:nav.K], ref.causal_p[:ref.K], atol=1e-9)
    # a GPS fix long after its keyframe, and a replayed IMU row (a restarted logger)
    nav.push("gps", 5.3, [0.0, 0.0, 1.5])
    t_imu, _, v_imu = next(r for r in rows if r[1] == "imu")
    nav.push("imu", t_imu, v_imu)
    assert nav.late_rows == {"gps": 1}
    assert nav.dropped_rows == {"imu": 1}
    assert any("arrived after its keyframe" in r["reason"] for r in nav.rejected)
    with pytest.raises(ValueError):
        nav.push("sonar", 1.0, [0.0])


# --------------------------------------------------------------------------- faults, decided causally

@pytest.fixture(scope="module")
def tamar():
    from auvgraph.sim.scenarios import simulate_scenario

    return simulate_scenario("tamar-m5", level_run=10.0)


def _reports(nav, stream, fragment):
    return [r for r in nav.rejected if r["stream"] == stream and fragment in r["reason"]]


def test_faults_in_the_stream_are_decided_causally(tamar):
    """docs/reliability.md's faults injected into the replayed rows: each is reported, and
    decided no later than the check's own delay after the fault (tamar-m5, 10 s level run)."""
    from auvgraph.model.modelfile import gavia_baseline
    from auvgraph.sim import faults

    faulty = faults.rpm_dropout(faults.stuck_depth(faults.imu_gaps(tamar, [(50.0, 3.0)]), 40.0, 8.0), 60.0, 5.0)
    nav, result = run_mission(faulty, gavia_baseline(), lag_s=30.0)
    (gap,) = _reports(nav, "imu", "gap")
    assert gap["t0"] == pytest.approx(50.0, abs=0.05) and gap["decided_t"] <= 53.0 + nav.latency_s + 0.1
    (stuck,) = _reports(nav, "depth", "stuck")
    # stuck_depth_min_s = 3 s of identical readings (1 Hz depth) while the model says it moved
    assert 40.0 + 3.0 - 1e-6 <= stuck["t0"] <= 40.0 + 5.0 and stuck["t1"] >= 46.0
    assert stuck["decided_t"] <= stuck["t0"] + nav.latency_s + 0.6   # the next keyframe after it, committed
    (stale,) = _reports(nav, "controls", "stale")
    assert 60.0 < stale["t0"] <= 60.0 + 2.0 + 0.6 and stale["decided_t"] <= stale["t0"] + nav.latency_s + 0.6
    assert np.all(np.isfinite(result.trajectory["north"]))
    # the live verdict: ok until the first fault is decided, suspect from then on (the faults
    # follow each other within HEALTH_RECENT_S), each fault among the reasons at the end
    t, level = nav._t_kf[:nav.K], nav.status_level[:nav.K]
    assert np.all(level[t < 40.0] == 0) and np.all(level[t >= stuck["decided_t"]] == 1)
    codes = {r["code"] for r in nav.estimate().reasons}
    assert {"rejected_depth", "rejected_imu", "rejected_controls"} <= codes
    assert nav.estimate().status == "suspect"

    lock = faults.dvl_false_lock(tamar, 50.0, 70.0, np.random.default_rng(3))
    nav, _ = run_mission(lock, gavia_baseline(), lag_s=30.0)
    found = _reports(nav, "dvl", "false lock")
    assert found and min(r["t0"] for r in found) <= 52.0 and max(r["t1"] for r in found) >= 69.0
    # a ping on its own at once, a run on its means after 3 pings (1 Hz)
    assert all(r["decided_t"] <= r["t0"] + 3.0 + nav.latency_s for r in found)
    first = min(r["decided_t"] for r in found)
    t, level = nav._t_kf[:nav.K], nav.status_level[:nav.K]
    assert np.all(level[t < 50.0] == 0) and np.all(level[t >= first] == 1)


def test_the_live_verdict_of_a_clean_run_and_its_failed_rules(tamar):
    """A clean run is ok at every keyframe; an impossible speed or a non-finite state fails."""
    from auvgraph.model.modelfile import gavia_baseline

    nav, _ = run_mission(tamar, gavia_baseline(), lag_s=30.0)
    assert np.all(nav.status_level[:nav.K] == 0) and nav.estimate().status == "ok"
    k = nav.K - 1
    env = nav.envelope()
    assert 1.0 < env < 4.0   # the Gavia's top speed, the DVL and the surface run
    nav.causal_v[k] = [3.5 * env, 0.0, 0.0]
    (r,) = nav.health(k)
    assert r["code"] == "implausible_speed" and r["level"] == "failed"
    nav.causal_p[k, 0] = np.nan
    assert [x["code"] for x in nav.health(k)] == ["non_finite_state"]


def test_fixed_lag_writes_the_current_profile(descent, monkeypatch):
    """Fixed lag: currents.csv holds every layer the batch reports, those marginalised as they
    left the window; each within 3 σ of the truth, and the layers still in the window at the end
    (after the bottom lock) within 0.02 m/s of the batch. A handover every 10 s, 5 s lag."""
    from auvgraph.graph import navigator
    from auvgraph.graph.smoother import solve_problem

    mission, truth, mv = descent
    monkeypatch.setattr(navigator, "HANDOVER_PERIOD_S", 10.0)
    nav = _streamed(mission, mv, lag_s=5.0)
    result = nav.finish(mission)
    assert nav.smoother.handovers >= 3 and len(nav.left_currents) > 5
    batch = solve_problem(mission, build_graph(mission, None, _config(mission), model_velocity_body=mv)).currents
    cur = result.currents
    np.testing.assert_allclose(cur["depth"], batch["depth"])
    c_true = truth["current"](cur["depth"])
    for i, c in enumerate(("cn", "ce")):
        assert np.all(np.abs(cur[c] - c_true[:, i]) < 3.0 * cur[f"sigma_{c}"])
    deep = cur["depth"] > 15.0
    assert deep.sum() >= 5
    for c in ("cn", "ce"):
        np.testing.assert_allclose(cur[c][deep], batch[c][deep], atol=0.02)


def _with_bad_rows(rows, bad: dict):
    """``rows`` with the first row of each stream at or after a time replaced: {(stream, t): values}."""
    out, pending = [], dict(bad)
    for t, name, values in rows:
        hit = next((key for key in pending if key[0] == name and t >= key[1]), None)
        if hit is not None:
            values = np.asarray(pending.pop(hit), dtype=float)
        out.append((t, name, values))
    assert not pending
    return out


def test_bad_rows_arriving_live_are_dropped_and_reported(descent):
    """A NaN reading of the IMU, attitude, depth or GPS, a depth of 1e12 m, a fix 1e12 m away, a roll
    of 1e12 rad, a NaN DVL ping flagged valid: each is dropped (or left out by its handler) and
    reported, the loop goes on; without the two fixes the end moves by less than 0.05 m."""
    mission, _, mv = descent
    rows = list(mission_rows(mission))
    nan3 = [np.nan] * 3
    bad = {("gps", 4.0): [np.nan, 0.0, 1.5], ("gps", 6.0): [1e12, 0.0, 1.5], ("imu", 20.0): nan3 + [0.0] * 3,
           ("attitude", 22.0): [1e12, 0.0, 0.4], ("depth", 24.0): [np.nan], ("depth", 30.0): [1e12],
           ("attitude", 35.0): [0.0, np.nan, 0.4], ("dvl", 52.0): nan3 + [8.0, 1.0]}
    clean = _streamed(mission, mv)
    nav = Navigator(None, _config(mission), model_velocity_body=mv)
    for t, name, values in _with_bad_rows(rows, bad):
        nav.push(name, t, values)
    nav.flush()
    assert nav.K == clean.K and np.all(np.isfinite(nav.causal_p[:nav.K]))
    assert nav.bad_rows == {"gps": 2, "imu": 1, "attitude": 2, "depth": 2}
    reports = [r for r in nav.rejected if "dropped" in r["reason"]]
    for stream, t in bad:   # each within a report of its stream (rows less than 5 s apart: one report)
        if stream != "dvl":
            assert any(r["stream"] == stream and r["t0"] - 1e-9 <= t + 0.05 and t <= r["t1"] + 1.0
                       for r in reports), (stream, t)
    # two of the ten surface fixes are lost (σ 1.5 m each): the end moves within its 1-σ
    end = np.linalg.norm(nav.causal_p[nav.K - 1, :2] - clean.causal_p[clean.K - 1, :2])
    assert end < np.hypot(*clean.causal_s[clean.K - 1, :2])
    # the rest costs a sample of 100 Hz IMU or 25 Hz attitude, a 1 Hz depth reading, one ping
    nav = Navigator(None, _config(mission), model_velocity_body=mv)
    for t, name, values in _with_bad_rows(rows, {key: v for key, v in bad.items() if key[0] != "gps"}):
        nav.push(name, t, values)
    nav.flush()
    assert np.linalg.norm(nav.causal_p[nav.K - 1, :2] - clean.causal_p[clean.K - 1, :2]) < 0.05


def test_heading_jumps_of_two_pi_change_nothing_live(descent):
    """docs/reliability.md's heading jumps: ψ and ψ ± 2π are one rotation for the navigator too."""
    from auvgraph.sim import faults

    mission, _, mv = descent
    jumped = faults.heading_jumps(mission, [20.0, 35.0, 50.0])
    a, b = _streamed(mission, mv), _streamed(jumped, mv)
    assert a.K == b.K
    np.testing.assert_allclose(b.causal_p[:b.K], a.causal_p[:a.K], atol=1e-6)


def test_a_diverging_model_is_left_out_live(tamar):
    """Positive linear damping (the open-loop speed grows without bound, docs/reliability.md): the
    navigator leaves the model prior out from the keyframe its speed passes 2× the envelope, the
    causal estimate stays a vehicle's, and the result says so (suspect, model_diverges)."""
    from auvgraph.model.modelfile import gavia_baseline

    model = gavia_baseline().with_parameters(alpha6=30.0, beta4=0.5, gamma3=0.5)
    nav, result = run_mission(tamar, model, lag_s=30.0)
    assert np.max(np.abs(nav.causal_v[:nav.K])) < 3.0          # the vehicle's own speed (~2 m/s)
    (entry,) = [r for r in nav.rejected if r["reason"].startswith("model velocity")]
    assert entry["decided_t"] < 20.0 and entry["t1"] >= nav._t_kf[nav.K - 1] - 1.0
    assert np.all(nav.status_level[:nav.K] < 2)
    assert result.summary["status"] == "suspect"
    assert "model_diverges" in {r["code"] for r in result.summary["reasons"]}


def test_the_fixed_lag_restarts_after_each_layer_epoch(descent, monkeypatch):
    """Layer epochs every 15 s (5 s lag, a handover period of 10 s): the window restarts at the
    keyframe that opens each epoch (before its update), besides the period's own handovers,
    and the estimates stay those of the periodic handovers alone up to the marginal's
    linearisation point (≤ 2 cm here), with every layer of currents.csv within 3 σ of the truth."""
    import dataclasses

    from auvgraph.graph import navigator, online

    mission, truth, mv = descent
    monkeypatch.setattr(navigator, "HANDOVER_PERIOD_S", 10.0)
    config = dataclasses.replace(_config(mission), layer_epoch_max_s=15.0)
    class Periodic(online._Smoother):   # the handovers at the period only, as before
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **{**kwargs, "epoch_restart": False})

    runs = {}
    for restart in (True, False):
        if not restart:
            monkeypatch.setattr(online, "_Smoother", Periodic)
        nav = Navigator(None, config, model_velocity_body=mv, lag_s=5.0)
        for t, name, values in mission_rows(mission):
            nav.push(name, t, values)
        runs[restart] = (nav, nav.finish(mission))
    nav, result = runs[True]
    t_kf = nav._t_kf[:nav.K]
    changes = t_kf[1:][np.diff(nav._epoch[:nav.K]) > 0]
    restarts = t_kf[np.asarray(nav.step.handover_at)]
    assert len(changes) >= 3
    # a restart at each change (every window then spans at least lag + period / 2 = 10 s)
    for c in changes:
        assert np.any(np.abs(restarts - c) <= 1e-9)
    periodic = t_kf[np.asarray(runs[False][0].step.handover_at)]
    assert not np.array_equal(restarts, periodic)
    # and the period's own: every window between restarts spans at most lag + period
    lag, period = 5.0, navigator.HANDOVER_PERIOD_S
    window_starts = np.r_[t_kf[0], restarts[:-1] - lag]
    assert np.all(restarts - window_starts <= lag + period + 0.5 + 1e-9)
    causal = {r: np.asarray(runs[r][0].causal_p[:nav.K]) for r in runs}
    assert np.max(np.abs(causal[True] - causal[False])) < 0.02
    cur = result.currents
    c_true = truth["current"](cur["depth"])
    for i, c in enumerate(("cn", "ce")):
        assert np.all(np.abs(cur[c] - c_true[:, i]) < 3.0 * cur[f"sigma_{c}"])
