"""GPS stream (``gps.csv``: t, north, east, sigma): surface fixes, keyframes at their own times.

Check: a fix taken deeper than ``GraphConfig.gps_max_depth_m`` (antenna
submerged) is rejected; the depth at the fix is interpolated from the depth log,
so a fix is decided once a depth reading after it has arrived.

The surface current (the first guess of every current layer, and the mean of its
weak prior) is the GPS ground velocity minus the model's over the longest run of
fixes seen so far (:func:`surface_current`); the navigator evaluates it on the
fixes before each new layer state, the batch on every fix.

Factor: ``gps`` (:func:`factors.anchors.gps_factor`), σ from the row (the
config's default where ≤ 0) inflated by speed × shift when the fix is not at its
keyframe.
"""

from __future__ import annotations

import numpy as np

from factors import anchors
from factors.keys import X

NAME = "gps"
COLUMNS = ("north", "east", "sigma")


def deep(depth_at_fix: np.ndarray, config) -> np.ndarray:
    return depth_at_fix > config.gps_max_depth_m


def deep_reason(config) -> str:
    return f"fix taken deeper than {config.gps_max_depth_m} m (antenna submerged)"


def surface_current(t: np.ndarray, north: np.ndarray, east: np.ndarray, t_kf: np.ndarray, R_kf: np.ndarray,
                    v_model: np.ndarray | None) -> np.ndarray:
    """Horizontal current at the surface (NED m/s): GPS ground velocity minus the model's.

    The ground velocity is the least-squares slope of the fixes in the longest run of
    fixes (no gap over 5 s); without a model or with fewer than 3 fixes, zero.
    """
    if v_model is None or len(t) < 3:
        return np.zeros(2)
    runs = np.split(np.arange(t.size), np.flatnonzero(np.diff(t) > 5.0) + 1)
    run = max(runs, key=len)
    if run.size < 3 or t[run[-1]] - t[run[0]] < 2.0:
        return np.zeros(2)
    tr = t[run]
    ne = np.column_stack([north[run], east[run]])
    A = np.column_stack([np.ones_like(tr), tr - tr.mean()])
    slope = np.linalg.lstsq(A, ne, rcond=None)[0][1]
    inside = (t_kf >= tr[0]) & (t_kf <= tr[-1])
    if not inside.any():
        return np.zeros(2)
    v_water_ned = np.einsum("kij,kj->ki", R_kf[inside], np.nan_to_num(v_model[inside]))
    return slope - v_water_ned[:, :2].mean(axis=0)


def emit(book, layout, t: np.ndarray, north: np.ndarray, east: np.ndarray, sigma: np.ndarray) -> None:
    """GPS factors of the accepted fixes."""
    if len(t) == 0:
        return
    config = layout.config
    k_of, shift, step = layout.place(t)
    speed = np.linalg.norm(layout.nav_v[k_of, :2], axis=1)
    sig = np.where(sigma > 0, sigma, config.gps_sigma_default)
    sig = np.hypot(sig, speed * shift)
    for k, n, e, s, ti, st in zip(k_of.tolist(), north.tolist(), east.tolist(), sig.tolist(), t.tolist(),
                                  step.tolist()):
        book.add(anchors.gps_factor(X(k), n, e, s, robust_kernel=config.robust_kernel), "gps", ti, st)
