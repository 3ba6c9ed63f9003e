"""ROS frame conventions (REP-103, REP-105) and the package's NED / FRD (docs/conventions.md).

ROS states world-fixed vectors in ENU (x east, y north, z up) and body vectors in
FLU (x forward, y left, z up); auvgraph uses NED and FRD. Both changes of axes are
a swap or a sign flip, each its own inverse:

    v_ned = C_ENU · v_enu,  C_ENU = [[0, 1, 0], [1, 0, 0], [0, 0, −1]]
    v_frd = C_FLU · v_flu,  C_FLU = diag(1, −1, −1)

A ROS orientation quaternion (x, y, z, w) is the rotation R_wb taking body vectors to
world vectors in the declared frames, so the package's attitude is

    R_nb = C_world · R_wb · C_body

(C_body is its own inverse), and Z-Y-X Euler angles follow from R_nb. Nothing here
guesses a frame: callers pass the frame names a map file declared.
"""

from __future__ import annotations

import numpy as np

from auvgraph.frames import quaternion_matrix

#: Matrices taking vectors in a declared world frame to NED.
WORLD_TO_NED = {
    "ENU": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
    "NED": np.eye(3),
}
#: Matrices taking vectors in a declared body frame to FRD.
BODY_TO_FRD = {
    "FLU": np.diag([1.0, -1.0, -1.0]),
    "FRD": np.eye(3),
}


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 4) quaternions in ROS order (x, y, z, w), normalised first."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    return quaternion_matrix(q[:, [3, 0, 1, 2]])


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (x, y, z, w), w ≥ 0, of (N, 3, 3) rotation matrices.

    Each row uses the largest of the four candidate divisors (Shepperd's method), so
    it stays accurate near every rotation.
    """
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    cand = np.column_stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2], tr])
    pick = np.argmax(cand, axis=1)
    q = np.empty((len(R), 4))
    for k in range(4):  # four branches, each vectorised over its rows
        m = pick == k
        if not m.any():
            continue
        r = R[m]
        if k == 3:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.column_stack([(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                                    (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s])
        else:
            i, j, l = k, (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + r[:, i, i] - r[:, j, j] - r[:, l, l])
            out = np.empty((m.sum(), 4))
            out[:, i] = 0.25 * s
            out[:, j] = (r[:, j, i] + r[:, i, j]) / s
            out[:, l] = (r[:, l, i] + r[:, i, l]) / s
            out[:, 3] = (r[:, l, j] - r[:, j, l]) / s
            q[m] = out
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return q


def euler_from_matrix(R_nb: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw (Z-Y-X, NED to body) of (N, 3, 3) matrices R_nb; yaw in (−π, π]."""
    R = np.asarray(R_nb, dtype=float).reshape(-1, 3, 3)
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.column_stack([roll, pitch, yaw])


def attitude_from_ros(q: np.ndarray, world: str, body: str) -> np.ndarray:
    """(N, 3) roll, pitch, yaw of (N, 4) ROS quaternions stated in the declared ``world`` / ``body`` frames."""
    R_wb = quaternion_to_matrix(q)
    R_nb = WORLD_TO_NED[world] @ R_wb @ BODY_TO_FRD[body]
    return euler_from_matrix(R_nb)


def ros_quaternion(R_nb: np.ndarray, world: str = "ENU", body: str = "FLU") -> np.ndarray:
    """(N, 4) ROS quaternions (x, y, z, w) of the attitudes R_nb, stated in ``world`` / ``body`` frames."""
    R_wb = WORLD_TO_NED[world].T @ np.asarray(R_nb, dtype=float) @ BODY_TO_FRD[body].T
    return matrix_to_quaternion(R_wb)
