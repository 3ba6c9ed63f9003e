"""The navigator's per-keyframe shortcuts give the numbers of the general functions they stand for.

Each shortcut of the streaming navigator (and of the stream handlers it calls) is
checked against the function it replaces on the rows of one keyframe: the median by
partition, one interval's IMU split, the runs of gate rejections, the model inputs
computed from the first sample used, the Hampel gate's verdicts kept from one run
for the next keyframe, the ADCP thinning keyframe by keyframe, the live verdict's
residual-gate counts. Equal means equal to the last bit unless stated.
"""

from __future__ import annotations

import numpy as np
import pytest

from auvgraph.graph import keyframes, navigator
from auvgraph.graph.keyframes import run_labels, split_imu, time_runs
from auvgraph.graph.streams import imu as imu_stream
from auvgraph.graph.streams import median_of, runs


def test_median_of_is_numpys_median():
    rng = np.random.default_rng(0)
    for n in list(range(1, 40)) + [1999, 2000]:
        x = rng.normal(size=n)
        if n % 3 == 0:
            x = np.round(x, 1)   # ties
        assert median_of(x) == float(np.median(x))
    assert np.isnan(median_of(np.array([1.0, np.nan, 2.0])))
    assert np.isnan(median_of(np.zeros(0)))


def test_one_interval_split_is_the_general_split():
    rng = np.random.default_rng(1)
    cases = 0
    for trial in range(2000):
        t = 100.0 + np.cumsum(rng.uniform(0.001, 0.02, int(rng.integers(1, 30))))
        if trial % 4 == 0:
            t = np.unique(np.round(t, 2))   # keyframes on sample times below
        t0 = t[int(rng.integers(len(t)))] if trial % 3 == 0 else t[0] + rng.uniform(-0.01, 0.2)
        t1 = t[int(rng.integers(len(t)))] if trial % 5 == 0 else t0 + rng.uniform(0.005, 0.3)
        if t1 <= t0:
            continue
        a, b = keyframes._split_general(t, np.array([t0, t1])), split_imu(t, np.array([t0, t1]))
        for name in ("sample", "dt", "start"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), (trial, name)
        cases += 1
    assert cases > 1500


def test_gaps_and_runs_are_the_general_ones():
    rng = np.random.default_rng(2)
    for n in (0, 1, 2, 5, 50, 500):
        t = np.sort(rng.uniform(0.0, 20.0, n))
        assert np.array_equal(imu_stream.gaps(t, 0.1), np.r_[np.diff(t) > 0.1, False])
        mask = rng.random(n) < 0.3
        # the runs by their labels (a new run after each gap > 1 s), first and last time of each
        tm = t[mask]
        label = run_labels(tm, 1.0)
        expected = [(float(tm[label == r][0]), float(tm[label == r][-1])) for r in np.unique(label)]
        assert runs(t, mask, 1.0) == time_runs(tm, 1.0) == expected


def _inputs_reference(imu_rows, att_rows, ctl_rows, t_from):
    """The model inputs over the whole window, then cut at ``t_from`` (what the navigator computed
    before it started from the first sample used)."""
    from auvgraph.frames import interpolate_euler, wrap_angle
    from auvgraph.model import hydrodynamics as hd

    t = imu_rows[:, 0]
    dt = float(np.median(np.diff(t)))
    window = max(hd.DERIVATIVE_POLYORDER + 1 + (hd.DERIVATIVE_POLYORDER % 2 == 0),
                 int(round(hd.DERIVATIVE_WINDOW_S / dt)) | 1)
    rates = imu_rows[:, 4:7]
    if np.abs(np.diff(t) - dt).max() < 1e-6 * dt and window <= len(t):
        h = window // 2
        dots = np.gradient(rates, t, axis=0)
        # the navigator's filter: made for the spacing rounded to 1e-12 s (whatever ran before)
        coeffs = hd.savgol_derivative_weights(window, hd.DERIVATIVE_POLYORDER, round(dt, 12))
        dots[h:len(t) - h] = np.lib.stride_tricks.sliding_window_view(rates, window, axis=0) @ coeffs
    else:
        dots = np.column_stack([hd.smoothed_derivative(t, rates[:, i]) for i in range(3)])
    first = max(int(np.searchsorted(t, t_from, side="right")) - 1, 0)
    tt = t[first:]
    euler = interpolate_euler(att_rows[:, 0], att_rows[:, 1], att_rows[:, 2], att_rows[:, 3], tt)
    return {"t": tt, "rpm": hd.hold_previous(ctl_rows[:, 0], ctl_rows[:, 1], tt), "roll": euler[:, 0],
            "pitch": euler[:, 1], "yaw": wrap_angle(euler[:, 2]), "p": rates[first:, 0], "q": rates[first:, 1],
            "r": rates[first:, 2], "p_dot": dots[first:, 0], "q_dot": dots[first:, 1], "r_dot": dots[first:, 2]}


@pytest.mark.parametrize("jitter", [0.0, 1e-7])
def test_model_inputs_from_the_first_sample_used_equal_the_whole_windows(jitter):
    """Exactly spaced samples (np.gradient's scalar-spacing form) and jittered ones (its
    non-uniform form, still the uniform filter path), start anywhere in the window, a heading
    through ±π."""
    rng = np.random.default_rng(4)
    for trial in range(150):
        n = int(rng.integers(30, 160))
        t = 50.0 + 0.01 * np.arange(n) + rng.normal(0.0, jitter, n)
        imu = np.column_stack([t, rng.normal(size=(n, 3)), np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0)])
        ta = np.arange(49.5, t[-1] + 0.6, 0.1)
        yaw = np.pi - 0.02 * np.arange(len(ta)) * (1 if trial % 2 else -1)
        att = np.column_stack([ta, 0.1 * np.sin(ta), 0.05 * np.cos(ta), np.angle(np.exp(1j * yaw))])
        ctl = np.array([[t[0] - 0.3, 900.0], [t[n // 2], 1100.0]])
        t_from = t[0] + rng.uniform(-0.05, 1.0) * (t[-1] - t[0])
        got = navigator._model_inputs(imu, att, ctl, t_from)
        want = _inputs_reference(imu, att, ctl, t_from)
        for name, x in want.items():
            assert np.array_equal(getattr(got, name), x), (trial, name)
        # to the first sample at or after t_to (the keyframe): the same values, cut there
        t_to = t_from + rng.uniform(0.0, 1.2) * (t[-1] - t_from)
        cut = navigator._model_inputs(imu, att, ctl, t_from, t_to)
        stop = min(max(int(np.searchsorted(got.t, t_to, side="left")) + 1, 2), len(got.t))
        assert cut.t[-1] >= min(t_to, t[-1]) and (len(cut.t) == 2 or cut.t[-2] < t_to), trial
        for name, x in want.items():
            assert np.array_equal(getattr(cut, name), x[:stop]), (trial, name)


@pytest.fixture(scope="module")
def spiky():
    """tamar-m5's start with specific-force spikes (the Hampel gate rejects them)."""
    from auvgraph.io.tables import Table
    from auvgraph.sim.scenarios import simulate_scenario

    mission = simulate_scenario("tamar-m5", level_run=10.0)
    imu = mission.streams["imu"]
    cols = {c: np.array(imu[c], dtype=float) for c in imu.columns}
    rng = np.random.default_rng(5)
    hit = rng.random(len(cols["t"])) < 0.02
    cols["fx"][hit] += rng.normal(0.0, 3.0, hit.sum())
    mission.streams["imu"] = Table.from_arrays("imu", **cols)
    return mission


def test_the_gates_kept_verdicts_are_those_of_each_keyframes_window(spiky, monkeypatch):
    """Every keyframe's gated samples equal the gate run on its own window; runs are reused,
    and a late IMU row (inserted, not appended) drops the kept run."""
    from auvgraph.model.modelfile import gavia_baseline

    seen = {"calls": 0, "runs": 0, "late_drops": 0}
    gate, kept = imu_stream.gate, navigator.Navigator._gate

    def counted(*args, **kw):
        seen["runs"] += 1
        return gate(*args, **kw)

    def checked(self, imu, win, seg, rate):
        f, rej = kept(self, imu, win, seg, rate)
        f_all, rej_all = gate(imu.data[win, 1:4], rate, self.config)
        a, b = seg.start - win.start, seg.stop - win.start
        assert np.array_equal(f, f_all[a:b]) and np.array_equal(rej, rej_all[a:b])
        seen["calls"] += 1
        return f, rej

    monkeypatch.setattr(imu_stream, "gate", counted)
    monkeypatch.setattr(navigator.Navigator, "_gate", checked)
    rows = list(navigator.mission_rows(spiky))
    # one IMU row held back 0.5 s (within the latency): it is inserted in time order
    i = next(j for j, r in enumerate(rows) if r[1] == "imu" and r[0] > 30.0)
    late = rows.pop(i)
    j = next(j for j, r in enumerate(rows) if r[0] > late[0] + 0.5)
    rows.insert(j, late)
    from auvgraph.graph.config import GraphConfig
    from auvgraph.methods import SmoothOptions

    model = gavia_baseline()
    nav = navigator.Navigator(model, GraphConfig.from_mission(spiky, SmoothOptions(), model), lag_s=30.0)
    for t, name, values in rows:
        if (t, name) == late[:2]:
            assert nav._gate_run is not None and t < nav.buffers["imu"].last_t
            nav.push(name, t, values)
            seen["late_drops"] += nav._gate_run is None
        else:
            nav.push(name, t, values)
    nav.flush()
    assert seen["calls"] == nav.K - 1 and seen["late_drops"] == 1 and not nav.late_rows
    assert seen["runs"] < 0.7 * seen["calls"]   # one run serves about two keyframes at 2 Hz
    assert any("specific-force outlier" in r["reason"] for r in nav.rejected)


@pytest.mark.parametrize("interval_s", [0.0, 2.0])
def test_adcp_thinning_keyframe_by_keyframe_is_that_of_all_rows(interval_s):
    """The navigator's calls of adcp.groups (each keyframe's rows, the slots taken so far)
    keep the pings and make the groups one call over all rows makes: thinned while the DVL
    is locked (the default) or throughout."""
    from dataclasses import replace

    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.streams import Layout, adcp
    from auvgraph.methods import SmoothOptions
    from auvgraph.sim.scenarios import simulate_scenario

    m = simulate_scenario("bluewater-500")
    cfg = replace(GraphConfig.from_mission(m, SmoothOptions(), None), adcp_ping_interval_s=interval_s)
    assert cfg.adcp_ping_interval_locked_s > 0
    a = m.adcp
    # keyframes about 0.5 s apart, each between two pings (a ping cut by a keyframe is two pings online)
    between_pings = [0.5 * (x + y) for x, y in zip(a.t[:-1], a.t[1:]) if y - x > adcp.PING_GAP_S]
    grid = np.arange(a.t[0] + 1.0, a.t[-1] - 1.0, 0.5)
    t_kf = np.unique(np.asarray(between_pings)[np.searchsorted(between_pings, grid)])
    att = m.attitude
    lay = Layout(t_kf=t_kf, R_kf=None, depth_kf=np.interp(t_kf, m.depth.t, m.depth["depth"]), nav_p=None,
                 nav_v=None, layer_state_kf=None, epoch_kf=None, bias_of_kf=None,
                 attitude=(att.t, att["roll"], att["pitch"], att["yaw"]), config=cfg)
    cols = (a.t, a["range"], a.as_array("ux", "uy", "uz"), a["valid"])
    dvl_t = m.dvl.t[m.dvl["valid"] > 0.5]
    whole = adcp.groups(lay, *cols, dvl_t)
    taken, parts = set(), []
    for k in range(len(t_kf)):
        sl = slice(*np.searchsorted(a.t, (t_kf[k - 1] if k else -np.inf, t_kf[k]), side="right"))
        g = adcp.groups(lay, *(c[sl] for c in cols), dvl_t, taken) if sl.stop > sl.start else None
        if g is not None:
            parts.append(g)
    assert len(parts) > 20 and len(whole["t"]) > 100
    every = replace(cfg, adcp_ping_interval_s=0.0, adcp_ping_interval_locked_s=0.0)
    assert len(whole["t"]) < 0.9 * len(adcp.groups(replace(lay, config=every), *cols, dvl_t)["t"])   # thinned
    for name in ("t", "k", "layer", "u", "sigma", "R"):
        np.testing.assert_array_equal(np.concatenate([p[name] for p in parts]), whole[name])


def test_the_live_residual_gate_counts_follow_the_window(spiky):
    """The per-type counts the live verdict reads are those of the factors in its window."""
    from auvgraph.graph.verdict import CHI2_95, FACTOR_DOF
    from auvgraph.model.modelfile import gavia_baseline

    nav, _ = navigator.run_mission(spiky, gavia_baseline(), lag_s=30.0)
    assert len(nav._gated) > 10
    want: dict = {}
    for _, kind, d2 in nav._gated:
        c = want.setdefault(kind, [0, 0])
        c[0] += 1
        c[1] += d2 > CHI2_95[FACTOR_DOF[kind]]
    assert {k: v for k, v in nav._gated_count.items() if v[0]} == want


def test_the_stale_rpm_limit_is_the_checks_or_ten_median_intervals():
    """The shortcut (no interval reaches a tenth of the check's limit) gives the rule's number."""
    from auvgraph.graph.assembly import FaultChecks
    from auvgraph.graph.streams import controls

    checks = FaultChecks()
    rng = np.random.default_rng(6)
    for scale in (0.01, 0.1, 0.19, 0.2, 0.21, 0.5, 3.0):
        for _ in range(20):
            t = np.cumsum(rng.exponential(scale, int(rng.integers(2, 300))))
            want = max(checks.controls_stale_s, 10.0 * float(np.median(np.diff(t))))
            assert controls.stale_limit(t, checks) == want
    assert controls.stale_limit(np.array([1.0]), checks) == checks.controls_stale_s


def test_a_buffer_trimmed_during_a_commit_keeps_the_rows_it_sees():
    """Trimming (fixed lag) moves the first row; the rows visible to the keyframe being
    committed stay those it saw, less the trimmed ones (a second keyframe committed by
    the same row sees no row beyond the trigger), and the rows survive growth and compaction."""
    buf = navigator._Buffer(2)
    for i in range(1000):
        buf.append(np.array([float(i), 10.0 * i]))
    buf.vis = 900                       # the rows up to the trigger
    buf.trim_before(500.0)
    assert buf.offset == 498 and buf.m == 402
    np.testing.assert_array_equal(buf.t, np.arange(498.0, 900.0))
    buf.vis = None
    for i in range(1000, 5000):         # through compactions and growth
        buf.append(np.array([float(i), 10.0 * i]))
        if i % 97 == 0:
            buf.trim_before(i - 300.0)
    buf.insert(np.array([4999.5, -1.0]))
    buf.append(np.array([5000.0, 0.0]))
    t = buf.t
    assert np.all(np.diff(t) > 0) and t[-3:].tolist() == [4999.0, 4999.5, 5000.0]
    np.testing.assert_array_equal(buf.col(1)[:-3], 10.0 * t[:-3])
    assert buf.offset + buf.n == 5002 and t[0] == buf.offset
