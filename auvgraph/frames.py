"""Frames and rotations (docs/conventions.md): NED navigation frame, FRD body frame.

Attitude is Z-Y-X Euler (roll φ, pitch θ, yaw ψ) from NED to body, so a body vector
maps to NED as v_n = R_nb v_b with

    R_nb = Rz(ψ) Ry(θ) Rx(φ) =
      [[cψcθ, cψsθsφ − sψcφ, cψsθcφ + sψsφ],
       [sψcθ, sψsθsφ + cψcφ, sψsθcφ − cψsφ],
       [−sθ,  cθsφ,          cθcφ        ]]

This is the one implementation of that matrix in the package (the ``factors``
package, importable on its own, uses GTSAM's ``Rot3.Ypr`` for the same rotation).
"""

from __future__ import annotations

import numpy as np


def rotation_nb(roll, pitch, yaw) -> np.ndarray:
    """R_nb (body → NED) for Z-Y-X Euler angles; broadcasts: shape (...) → (..., 3, 3)."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll, pitch, yaw)))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def wrap_angle(angle):
    """Wrap radians to (−π, π]."""
    a = np.asarray(angle, dtype=float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def interpolate_euler(t_att: np.ndarray, roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray,
                      t: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw at times ``t``, linear between the logged samples.

    Yaw is unwrapped before interpolating, so a logged jump of ±2π (a heading that
    wraps) does not sweep through every heading in between; the result is unwrapped.
    """
    yaw = np.asarray(yaw, dtype=float)
    if not np.all(np.abs(yaw[1:] - yaw[:-1]) < np.pi):
        yaw = np.unwrap(yaw)   # (np.unwrap changes nothing, to the bit, when no step reaches π)
    return np.column_stack([np.interp(t, t_att, roll), np.interp(t, t_att, pitch), np.interp(t, t_att, yaw)])


def rotation_nb_from_euler(euler: np.ndarray) -> np.ndarray:
    """R_nb for an (N, 3) array of [roll, pitch, yaw] rows (or one (3,) row) → (N, 3, 3)."""
    euler = np.atleast_2d(np.asarray(euler, dtype=float))
    return rotation_nb(euler[:, 0], euler[:, 1], euler[:, 2])


def quaternion_matrix(q) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 4) quaternions [w, x, y, z] (Hamilton), normalised first."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R
