"""DVL bottom-track stream (``dvl.csv``: t, vx, vy, vz, altitude, valid): ground velocity, keyframes at the pings.

Rows accepted: valid = 1 and a finite velocity (invalid pings are counted in a note).

Check: the false lock (a ping flagged valid that reads the water, not the ground).
Each ping at the onset of a lock run (its first ``FaultChecks.dvl_gate_window_s``)
is compared with a prediction of the velocity made without the DVL under two
hypotheses, ground and water (:func:`ping_tests`); a run of pings is also judged on
its means (:func:`water_runs`). The prediction is the batch smoother's solution
without DVL in batch (:func:`auvgraph.graph.smoother.dvl_false_lock_gate`, which has
seen the whole mission) and the navigator's own causal estimate online
(:class:`auvgraph.graph.navigator.Navigator`), where the run test is decided on the
pings of the run so far and the onset pings wait until it is decided
(``FaultChecks.dvl_online_hold_pings``).

Factor: ``dvl`` (:func:`factors.anchors.dvl_velocity_factor`), body σ of the config
inflated by the acceleration bound times the time shift.
"""

from __future__ import annotations

import numpy as np

from auvgraph.graph.keyframes import run_labels
from auvgraph.graph.streams import valid_velocity_rows
from factors import anchors
from factors.keys import V

NAME = "dvl"
COLUMNS = ("vx", "vy", "vz", "altitude", "valid")


usable = valid_velocity_rows


def sigma(config, vb: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(N,3) body 1-σ of pings moved by ``shift`` seconds to their keyframe."""
    return np.hypot(config.dvl_sigma_body(vb), config.alignment_accel_mps2 * np.abs(shift)[:, None])


def emit(book, layout, t: np.ndarray, vb: np.ndarray) -> None:
    """DVL factors of the accepted pings ``t`` with body velocities ``vb`` (N,3)."""
    if len(t) == 0:
        return
    config = layout.config
    R_ping = layout.rotations(t)
    k_of, shift, step = layout.place(t)
    sig = sigma(config, vb, shift)
    for i in range(len(t)):
        book.add(anchors.dvl_velocity_factor(V(int(k_of[i])), R_ping[i], vb[i], sig[i],
                                             robust_kernel=config.robust_kernel),
                 "dvl", t[i], int(step[i]))


def lock_run_onsets(t: np.ndarray, window_s: float) -> np.ndarray:
    """(N,) bool: pings within ``window_s`` of the start of their lock run.

    A run is a sequence of valid pings without a gap over 5 s (or 3 median intervals).
    """
    if t.size == 0:
        return np.zeros(0, bool)
    step = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    run = run_labels(t, max(5.0, 3.0 * step))
    starts = t[np.concatenate([[0], np.flatnonzero(np.diff(run)) + 1])]
    return t <= starts[run] + window_s


def mahalanobis2(e: np.ndarray, S: np.ndarray) -> np.ndarray:
    """eᵀ S⁻¹ e per row of (N,3) ``e`` with (N,3,3) ``S``."""
    return np.einsum("ki,ki->k", e, np.linalg.solve(S, e[..., None])[..., 0])


def ping_tests(R: np.ndarray, vb: np.ndarray, v_hat: np.ndarray, c_hat: np.ndarray, P: np.ndarray,
               sig: np.ndarray, checks) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(bad, ok, d²_g, d²_w, separation) of pings against a prediction without DVL.

    e_g = R v_dvl − V̂, e_w = R v_dvl − (V̂ − Ĉ), S = P_V + R Σ_dvl Rᵀ; a ping is bad when
    d²_g > ``dvl_gate_chi2``, or d²_g > ``dvl_gate_chi2_water`` with the water
    hypothesis ``dvl_gate_water_ratio`` times better and the two ``dvl_gate_separation``
    apart (ĈᵀS⁻¹Ĉ). ``ok``: the test could be evaluated (finite S).
    """
    n = len(vb)
    v_dvl = np.einsum("kij,kj->ki", R, vb)
    S = P + np.einsum("kij,kj,klj->kil", R, sig ** 2, R)
    ok = np.all(np.isfinite(S), axis=(1, 2)) & np.all(np.isfinite(v_hat), axis=1)
    d2_g, d2_w, sep = (np.full(n, np.nan) for _ in range(3))
    S_ok = S[ok]
    d2_g[ok] = mahalanobis2(v_dvl[ok] - v_hat[ok], S_ok)
    d2_w[ok] = mahalanobis2(v_dvl[ok] - (v_hat[ok] - c_hat[ok]), S_ok)
    sep[ok] = mahalanobis2(c_hat[ok], S_ok)
    bad = ok & ((d2_g > checks.dvl_gate_chi2)
                | ((d2_g > checks.dvl_gate_chi2_water) & (d2_w * checks.dvl_gate_water_ratio < d2_g)
                   & (sep >= checks.dvl_gate_separation)))
    return bad, ok, d2_g, d2_w, sep


def run_reads_water(d2_g: np.ndarray, d2_w: np.ndarray, sep: np.ndarray, checks) -> bool:
    """The run test on one run's testable pings (at least 3): does it read the water on average?"""
    if d2_g.size < 3:
        return False
    g, w = float(np.mean(d2_g)), float(np.mean(d2_w))
    return (g > checks.dvl_gate_run_chi2 and w * checks.dvl_gate_run_ratio < g
            and float(np.mean(sep)) >= checks.dvl_gate_run_separation)


def water_runs(t: np.ndarray, d2_g: np.ndarray, d2_w: np.ndarray, sep: np.ndarray, ok: np.ndarray,
               checks) -> np.ndarray:
    """(N,) bool: pings of lock runs that read the water on average (the weak-current case).

    A run is a sequence of tested pings without a gap over 3 median ping intervals
    (see :func:`auvgraph.graph.smoother.dvl_false_lock_gate` for the measured figures).
    """
    out = np.zeros(t.size, bool)
    if t.size < 3:
        return out
    run = run_labels(t, 3.0 * float(np.median(np.diff(t))))
    for r in np.unique(run):
        sel = (run == r) & ok
        if run_reads_water(d2_g[sel], d2_w[sel], sep[sel], checks):
            out[run == r] = True
    return out


def false_lock_reports(t: np.ndarray, bad: np.ndarray, d2_g: np.ndarray, d2_w: np.ndarray,
                       against: str = "the smoother's prediction without DVL") -> list[dict]:
    from auvgraph.graph.keyframes import time_runs

    reports = []
    for t0, t1 in time_runs(t[bad], 5.0):
        sel = bad & (t >= t0) & (t <= t1)
        reports.append({"stream": NAME, "t0": t0, "t1": t1,
                        "reason": f"bottom track rejected as a false lock: {int(sel.sum())} valid ping(s) "
                                  f"disagree with {against} (median d² "
                                  f"{float(np.median(d2_g[sel])):.0f} as ground velocity, "
                                  f"{float(np.median(d2_w[sel])):.0f} as water-relative velocity)"})
    return reports
