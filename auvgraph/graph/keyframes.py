"""Keyframe times and the alignment of every sensor sample to them.

A keyframe is a time at which the graph holds a state (pose X, velocity V, IMU
bias B). Keyframes lie on a regular grid (``rate_hz`` over the IMU span) with the
times of the precise anchors (GPS fixes, valid DVL bottom-track pings) inserted, so
that those measurements need no time shift at all; a grid point closer than
``min_gap`` to an anchor gives way to it. Samples of the other streams are moved to
the nearest keyframe with a first-order correction (depth + ḋ·δt) or, for
velocities, a sigma inflated by the acceleration bound times the shift.

IMU samples are split per keyframe interval with a zero-order hold: sample i acts
from t_i to t_{i+1}; a keyframe inside that span cuts it in two, so the
preintegrated intervals sum exactly to the keyframe spacing (no sample is lost or
counted twice).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def keyframe_times(t_start: float, t_end: float, rate_hz: float,
                   anchor_times: np.ndarray | None = None, min_gap: float | None = None) -> np.ndarray:
    """Sorted keyframe times: a ``rate_hz`` grid on [t_start, t_end] plus anchor times.

    Anchors outside the span are ignored; anchors closer than ``min_gap`` (default
    0.75/rate_hz) to a previously kept anchor are dropped, as are grid points closer
    than ``min_gap`` to any kept anchor. The span ends are always keyframes.
    """
    if not t_end > t_start:
        raise ValueError("keyframe span must have positive length")
    dt = 1.0 / rate_hz
    gap = 0.75 * dt if min_gap is None else float(min_gap)
    n = int(np.floor((t_end - t_start) / dt + 1e-9))
    grid = t_start + dt * np.arange(n + 1)
    if t_end - grid[-1] > 1e-9:
        grid = np.append(grid, t_end) if t_end - grid[-1] >= 0.25 * dt else np.append(grid[:-1], t_end)
    if anchor_times is None or len(anchor_times) == 0:
        return grid
    a = np.unique(np.asarray(anchor_times, dtype=float))
    a = a[(a > t_start + gap) & (a < t_end - gap)]
    if a.size:
        a = _thin(a, gap)
        # drop grid points (but not the span ends) within gap of an anchor
        j = np.searchsorted(a, grid)
        near = np.zeros(grid.size, bool)
        lo = np.clip(j - 1, 0, a.size - 1)
        hi = np.clip(j, 0, a.size - 1)
        near |= np.abs(grid - a[lo]) < gap
        near |= np.abs(grid - a[hi]) < gap
        near[0] = near[-1] = False
        grid = grid[~near]
    return np.union1d(grid, a)


def _thin(times: np.ndarray, gap: float) -> np.ndarray:
    """Keep the first time, then every time at least ``gap`` after the last kept one."""
    # sequential by nature but over anchors only (≤ a few thousand): greedy walk
    kept = [times[0]]
    for t in times[1:]:
        if t - kept[-1] >= gap:
            kept.append(t)
    return np.asarray(kept)


def nearest_keyframe(t_kf: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the keyframe nearest each time and the shift δt = t_kf[idx] − t (s)."""
    t = np.asarray(t, dtype=float)
    if len(t_kf) == 1:  # the first keyframe of a streaming run
        return np.zeros(t.shape, dtype=np.int64), t_kf[0] - t
    j = np.clip(np.searchsorted(t_kf, t), 1, len(t_kf) - 1)
    left_closer = (t - t_kf[j - 1]) <= (t_kf[j] - t)
    idx = np.where(left_closer, j - 1, j)
    return idx, t_kf[idx] - t


def rotations_at(t_att: np.ndarray, roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray,
                 t_out: np.ndarray) -> np.ndarray:
    """Body-to-NED rotation matrices R_nb (N,3,3) at ``t_out`` by slerp of the attitude log.

    Attitude is Z-Y-X Euler (roll φ, pitch θ, yaw ψ, NED to body), so
    R_nb = R_z(ψ) R_y(θ) R_x(φ). Between two logged rows the rotation follows the
    shortest arc (quaternion slerp); times outside the log are held at the end
    values. Only the two rows around each query are converted (a SciPy ``Slerp`` over
    the whole log, rotation vectors of every interval, cost 0.9 s per build of
    bluewater-1h), in one compiled loop (:func:`auvgraph.graph.slerp.rotations`).
    """
    from auvgraph.compiled import c_array
    from auvgraph.graph.slerp import rotations  # (Numba: imported where it is used)

    return rotations(*(c_array(a).reshape(-1) for a in (t_att, roll, pitch, yaw, t_out)))


@dataclass(frozen=True)
class ImuSplit:
    """Zero-order-hold IMU segments grouped by keyframe interval.

    Segment s uses sample ``sample[s]`` for ``dt[s]`` seconds; interval k (from
    keyframe k to k+1) owns segments ``start[k]:start[k+1]``.
    """

    sample: np.ndarray
    dt: np.ndarray
    start: np.ndarray

    def interval(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        s = slice(self.start[k], self.start[k + 1])
        return self.sample[s], self.dt[s]


def split_imu(t_imu: np.ndarray, t_kf: np.ndarray) -> ImuSplit:
    """Cut the IMU timeline at the keyframe times (vectorised, see module docstring).

    Sample i is held from t_i to t_{i+1}; the last sample is held to the last
    keyframe. Keyframes before the first sample use the first sample. One interval
    (two keyframes, as the streaming navigator asks at every keyframe) is cut without
    the union of the two time lines (``t_imu`` increasing): the same segments.
    """
    t_imu = np.asarray(t_imu, dtype=float)
    if len(t_kf) == 2:
        return _split_one(t_imu, float(t_kf[0]), float(t_kf[1]))
    return _split_general(t_imu, t_kf)


def _split_general(t_imu: np.ndarray, t_kf: np.ndarray) -> ImuSplit:
    edges = np.union1d(t_imu, t_kf)
    edges = edges[(edges >= t_kf[0]) & (edges <= t_kf[-1])]
    seg_t0, seg_t1 = edges[:-1], edges[1:]
    sample = np.clip(np.searchsorted(t_imu, seg_t0, side="right") - 1, 0, t_imu.size - 1)
    dt = seg_t1 - seg_t0
    interval = np.searchsorted(t_kf, seg_t0, side="right") - 1
    start = np.searchsorted(interval, np.arange(len(t_kf)), side="left")
    return ImuSplit(sample=sample, dt=dt, start=start)


def _split_one(t_imu: np.ndarray, t0: float, t1: float) -> ImuSplit:
    """:func:`split_imu` of the one interval [t0, t1]: t0, the samples strictly inside, t1."""
    i = int(np.searchsorted(t_imu, t0, side="right"))
    j = max(int(np.searchsorted(t_imu, t1, side="left")), i)
    edges = np.empty(j - i + 2)
    edges[0], edges[1:-1], edges[-1] = t0, t_imu[i:j], t1
    sample = np.arange(i - 1, j)
    sample[0] = min(max(i - 1, 0), len(t_imu) - 1)
    return ImuSplit(sample=sample, dt=edges[1:] - edges[:-1], start=np.array([0, j - i + 1]))


def depth_rate(t: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """ḋ (m/s) at each depth sample by central differences of the log."""
    if len(t) < 2:
        return np.zeros_like(depth)
    return np.gradient(depth, t)


def run_labels(t: np.ndarray, max_gap: float) -> np.ndarray:
    """(N,) run index of each of the increasing times ``t``: a new run after each gap > ``max_gap``."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=int)
    return np.concatenate([[0], np.cumsum(np.diff(t) > max_gap)])


def time_runs(times: np.ndarray, max_gap: float) -> list[tuple[float, float]]:
    """(t0, t1) of each run of ``times`` (sorted first), runs closer than ``max_gap`` merged."""
    t = np.sort(np.asarray(times, dtype=float))
    if t.size == 0:
        return []
    cut = np.flatnonzero(t[1:] - t[:-1] > max_gap).tolist()   # a new run after each of these
    tl = t.tolist()   # (plain floats: this runs per keyframe onboard, a few rows at a time)
    return list(zip([tl[0]] + [tl[i + 1] for i in cut], [tl[i] for i in cut] + [tl[-1]]))

