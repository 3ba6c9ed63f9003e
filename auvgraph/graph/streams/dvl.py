"""DVL bottom-track stream (``dvl.csv``: t, vx, vy, vz, altitude, valid): ground velocity, keyframes at the pings.

Rows accepted: valid = 1 and a finite velocity (invalid pings are counted in a note).

Check: the false lock (a ping flagged valid that reads the water, not the ground).
The rule is :mod:`auvgraph.graph.false_lock` (velocity against water track or the
prediction, altitude against the seabed the vehicle and other locks imply,
persistence of the lock while the seabed is in range); this module gathers its
inputs from the mission (:func:`bottom_depth`, :func:`water_at`,
:func:`seabed_bounds`). The prediction is the batch smoother's solution without DVL
in batch (:func:`auvgraph.graph.smoother.dvl_false_lock_gate`, which has seen the
whole mission) and the navigator's own causal estimate online
(:class:`auvgraph.graph.navigator.Navigator`), where a run is judged on its pings so
far and the onset pings wait until ``FaultChecks.dvl_online_hold_pings`` are
tested.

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


def emit(book, layout, t: np.ndarray, vb: np.ndarray) -> np.ndarray:
    """DVL factors of the accepted pings ``t`` with body velocities ``vb`` (N,3).

    Returns the book's index of each ping's factor (N,), in the order of ``t``: the
    batch keeps it beside the ping's ``dvl.csv`` row (``GraphProblem.dvl_factor_index``
    / ``dvl_factor_row``), so that the false-lock pre-pass can leave the DVL out of
    the one graph and the rejected rows' factors can be told apart."""
    first = len(book)
    if len(t) == 0:
        return np.zeros(0, np.int64)
    config = layout.config
    R_ping = layout.rotations(t)
    k_of, shift, step = layout.place(t)
    sig = sigma(config, vb, shift)
    for i in range(len(t)):
        book.add(anchors.dvl_velocity_factor(V(int(k_of[i])), R_ping[i], vb[i], sig[i],
                                             robust_kernel=config.robust_kernel),
                 "dvl", t[i], int(step[i]))
    return np.arange(first, len(book), dtype=np.int64)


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


def segment_onsets(t: np.ndarray, segment: np.ndarray, window_s: float) -> np.ndarray:
    """(N,) bool: pings within ``window_s`` of the first ping of their segment (labels increasing)."""
    if t.size == 0:
        return np.zeros(0, bool)
    first = np.concatenate([[0], np.flatnonzero(np.diff(segment)) + 1])
    start = np.repeat(t[first], np.diff(np.r_[first, t.size]))
    return t <= start + window_s


def depth_at(mission, t: np.ndarray) -> np.ndarray:
    """(N,) the depth sensor interpolated at ``t`` (NaN without a depth stream)."""
    t = np.asarray(t, dtype=float)
    if not mission.has("depth") or len(mission.depth) == 0:
        return np.full(t.shape, np.nan)
    return np.interp(t, mission.depth.t, mission.depth["depth"])


def bottom_depth(mission, t: np.ndarray, altitude: np.ndarray) -> np.ndarray:
    """(N,) implied seabed depth (m): the depth sensor at ``t`` plus the DVL altitude (NaN where none)."""
    alt = np.asarray(altitude, dtype=float)
    return depth_at(mission, t) + np.where(alt > 0, alt, np.nan)


def water_at(mission, t: np.ndarray, R: np.ndarray, config, max_dt: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """((N,3) water track rotated to NED with the pings' attitude ``R``, (N,3,3) its covariance):
    the valid water-track row nearest each ping within ``max_dt`` s, NaN where there is none."""
    n = len(t)
    out, cov = np.full((n, 3), np.nan), np.full((n, 3, 3), np.nan)
    if not mission.has("water_track") or len(mission.water_track) == 0:
        return out, cov
    wt = mission.water_track
    vb = wt.as_array("vx", "vy", "vz")
    ok = valid_velocity_rows(wt["valid"], vb)
    if not ok.any():
        return out, cov
    tw, vb = wt.t[ok], vb[ok]
    j = np.clip(np.searchsorted(tw, t), 1, max(len(tw) - 1, 1)) if len(tw) > 1 else np.zeros(n, int)
    if len(tw) > 1:
        j = np.where(np.abs(tw[j - 1] - t) <= np.abs(tw[j] - t), j - 1, j)
    near = np.abs(tw[j] - t) <= max_dt
    out[near] = np.einsum("kij,kj->ki", R[near], vb[j[near]])
    cov[near] = np.eye(3) * config.water_track_sigma ** 2
    return out, cov


def max_range(mission, checks) -> float:
    """The DVL's range (m): ``checks.dvl_gate_max_range_m``, else the manifest's
    ``sensors.dvl.max_range``, else the 90th percentile of the valid altitudes."""
    if checks.dvl_gate_max_range_m is not None:
        return float(checks.dvl_gate_max_range_m)
    stated = (getattr(mission.manifest, "extra", {}) or {}).get("sensors", {}).get("dvl", {}).get("max_range")
    try:
        if stated is not None and np.isfinite(float(stated)) and float(stated) > 0:
            return float(stated)
    except (TypeError, ValueError):
        pass
    alt = mission.dvl["altitude"][mission.dvl["valid"] > 0.5]
    alt = alt[np.isfinite(alt) & (alt > 0)]
    return float(np.percentile(alt, 90)) if alt.size >= 3 else float("inf")


def seabed_bounds(mission, position: np.ndarray, t_kf: np.ndarray, checks):
    """:class:`auvgraph.graph.false_lock.SeabedBounds` from the keyframe positions (K,3)
    at ``t_kf`` (the vehicle's depths) and the pings flagged invalid in that span."""
    from auvgraph.graph.false_lock import SeabedBounds
    from auvgraph.graph.keyframes import nearest_keyframe

    d = mission.dvl
    inv = (d["valid"] <= 0.5) & (d.t >= t_kf[0]) & (d.t <= t_kf[-1])
    k_inv, _ = nearest_keyframe(t_kf, d.t[inv])
    depth = (np.interp(d.t[inv], mission.depth.t, mission.depth["depth"]) if mission.has("depth")
             else position[k_inv, 2])
    return SeabedBounds(position=position[:, :2], depth=position[:, 2], invalid_t=d.t[inv],
                        invalid_position=position[k_inv, :2], invalid_depth=depth,
                        max_range=max_range(mission, checks))
