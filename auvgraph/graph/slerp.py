"""The attitude slerp of :func:`auvgraph.graph.keyframes.rotations_at`, compiled by Numba.

One loop over the query times: the two logged rows around each (a binary search), their
Z-Y-X quaternions, the shortest-arc slerp, the matrix of the normalised result. The
arithmetic is the vectorised NumPy code's operation for operation (its sum order for the
quaternions' dot product included), so the matrices are the same to the bit (checked on
100 000 random times of bluewater-1h when this replaced it).

Why compiled: the navigator asks for the attitude a few to ~20 times per keyframe (its own
time, each DVL, water-track and ADCP row), where NumPy's overhead on four-element arrays
cost ~0.1-0.2 ms a call; this takes a few µs. Imported where it is used.
"""

from __future__ import annotations

import math

import numpy as np

from auvgraph.compiled import compiled


@compiled
def _quaternion(roll: float, pitch: float, yaw: float) -> tuple:
    """[w, x, y, z] of R_z(yaw) R_y(pitch) R_x(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr)


@compiled
def rotations(t_att: np.ndarray, roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray,
              t_out: np.ndarray) -> np.ndarray:
    """R_nb (N, 3, 3) at ``t_out`` (held at the log's ends), as rotations_at."""
    n = len(t_att)
    out = np.empty((len(t_out), 3, 3))
    for m in range(len(t_out)):
        tq = min(max(t_out[m], t_att[0]), t_att[n - 1])
        i, j, f = 0, 0, 0.0
        if n >= 2:
            lo, hi = 0, n
            while lo < hi:   # np.searchsorted(t_att, tq, side="right")
                mid = (lo + hi) // 2
                if t_att[mid] <= tq:
                    lo = mid + 1
                else:
                    hi = mid
            i = min(max(lo - 1, 0), n - 2)
            j = i + 1
            f = (tq - t_att[i]) / (t_att[j] - t_att[i])
        a0, a1, a2, a3 = _quaternion(roll[i], pitch[i], yaw[i])
        b0, b1, b2, b3 = _quaternion(roll[j], pitch[j], yaw[j])
        dot = (a0 * b0 + a2 * b2) + (a1 * b1 + a3 * b3)   # (np.einsum's order)
        if dot < 0.0:   # the shortest arc
            b0, b1, b2, b3 = -b0, -b1, -b2, -b3
        theta = math.acos(min(max(abs(dot), 0.0), 1.0))
        if theta < 1e-9:
            w0, w1 = 1.0 - f, f
        else:
            s = math.sin(theta)
            w0, w1 = math.sin((1.0 - f) * theta) / s, math.sin(f * theta) / s
        w, x, y, z = w0 * a0 + w1 * b0, w0 * a1 + w1 * b1, w0 * a2 + w1 * b2, w0 * a3 + w1 * b3
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        out[m, 0, 0] = 1 - 2 * (y * y + z * z)
        out[m, 0, 1] = 2 * (x * y - w * z)
        out[m, 0, 2] = 2 * (x * z + w * y)
        out[m, 1, 0] = 2 * (x * y + w * z)
        out[m, 1, 1] = 1 - 2 * (x * x + z * z)
        out[m, 1, 2] = 2 * (y * z - w * x)
        out[m, 2, 0] = 2 * (x * z - w * y)
        out[m, 2, 1] = 2 * (y * z + w * x)
        out[m, 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def load() -> None:
    """Compile (first use after install) or load (from the cache) the loop now, so that a caller with
    a deadline (the navigator, before its first row) does not pay it in its first call."""
    t = np.arange(2.0)
    rotations(t, np.zeros(2), np.zeros(2), np.zeros(2), t)
