"""Depth stream (``depth.csv``: t, depth): a depth factor per reading on its nearest keyframe.

Check: a stuck sensor. A run of identical consecutive readings lasting at least
``FaultChecks.stuck_depth_min_s`` while the model's vertical velocity integrates
to at least ``stuck_depth_min_motion_m`` is stuck. Causally (``causal=True``, the
navigator) a reading is rejected when the run that ends with it already
qualifies, so the readings before that moment (at least ``stuck_depth_min_s`` of
the run) were used; with hindsight (batch) the whole run after its first reading
is rejected. The depth rate for the time shift is a central difference, so a
reading is emitted once the next one has arrived (latency one depth interval).

Factor: ``depth`` (:func:`factors.anchors.depth_factor`), shifted to the keyframe
by ḋ·δt, robust kernel of the config.
"""

from __future__ import annotations

import numpy as np

from factors import anchors
from factors.keys import X

NAME = "depth"
COLUMNS = ("depth",)


def stuck_rows(depth_t: np.ndarray, depth: np.ndarray, t_kf: np.ndarray, v_down_kf: np.ndarray,
               checks, causal: bool = False) -> np.ndarray:
    """(N,) bool: depth readings of a stuck sensor (see the module docstring)."""
    n = len(depth)
    out = np.zeros(n, bool)
    if n < 3 or len(t_kf) < 2:
        return out
    same = np.r_[False, depth[1:] == depth[:-1]]      # reading equals the previous one
    start = np.flatnonzero(~same)                      # each run begins at a False
    stop = np.r_[start[1:], n] - 1
    cum = np.r_[0.0, np.cumsum(0.5 * (v_down_kf[1:] + v_down_kf[:-1]) * np.diff(t_kf))]
    if causal:
        run_start = start[np.cumsum(~same) - 1]        # first reading of each reading's run
        i = np.arange(n)
        moved = np.abs(np.interp(depth_t, t_kf, cum) - np.interp(depth_t[run_start], t_kf, cum))
        return ((depth_t - depth_t[run_start] >= checks.stuck_depth_min_s) & (i - run_start >= 2)
                & (moved >= checks.stuck_depth_min_motion_m))
    long = (depth_t[stop] - depth_t[start] >= checks.stuck_depth_min_s) & (stop - start >= 2)
    if not long.any():
        return out
    moved = np.abs(np.interp(depth_t[stop[long]], t_kf, cum) - np.interp(depth_t[start[long]], t_kf, cum))
    for a, b in zip(start[long][moved >= checks.stuck_depth_min_motion_m],
                    stop[long][moved >= checks.stuck_depth_min_motion_m]):
        out[a + 1:b + 1] = True
    return out


def stuck_reason(checks) -> str:
    return (f"depth sensor stuck (identical readings for at least {checks.stuck_depth_min_s:g} s while the "
            f"model says the vehicle moved at least {checks.stuck_depth_min_motion_m:g} m vertically): rejected")


def emit(book, layout, t: np.ndarray, depth: np.ndarray, rate: np.ndarray) -> None:
    """Depth factors of the readings ``t`` (already checked), ``rate`` their ḋ (m/s)."""
    if len(t) == 0:
        return
    config = layout.config
    k_of, shift, step = layout.place(t)
    d_at_kf = depth + rate * shift
    sig_d = config.depth_sigma(d_at_kf)
    for k, d, s, ti, st in zip(k_of.tolist(), d_at_kf.tolist(), sig_d.tolist(), t.tolist(), step.tolist()):
        book.add(anchors.depth_factor(X(k), d, s, robust_kernel=config.robust_kernel), "depth", ti, st)
