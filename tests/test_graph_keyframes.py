"""Keyframe alignment helpers (auvgraph.graph.keyframes): attitude interpolation."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from auvgraph.graph.keyframes import rotations_at


def _log(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.02, 0.06, n))
    # large steps and a heading that wraps many times: the shortest arc matters
    return t, rng.normal(0, 0.3, n), rng.normal(0, 0.5, n), np.cumsum(rng.normal(0, 0.6, n))


def test_rotations_at_is_the_slerp_of_the_attitude_log():
    t, roll, pitch, yaw = _log()
    tq = np.random.default_rng(1).uniform(t[0], t[-1], 5000)
    ref = Slerp(t, Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])))(tq).as_matrix()
    np.testing.assert_allclose(rotations_at(t, roll, pitch, yaw, tq), ref, atol=1e-12)
    # at the logged times: the logged attitude itself
    at_rows = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()
    np.testing.assert_allclose(rotations_at(t, roll, pitch, yaw, t), at_rows, atol=1e-12)


def test_rotations_outside_the_log_are_held_and_one_row_is_constant():
    t, roll, pitch, yaw = _log(50)
    R = rotations_at(t, roll, pitch, yaw, np.array([t[0] - 10.0, t[-1] + 10.0]))
    ends = Rotation.from_euler("ZYX", [[yaw[0], pitch[0], roll[0]], [yaw[-1], pitch[-1], roll[-1]]]).as_matrix()
    np.testing.assert_allclose(R, ends, atol=1e-12)
    one = rotations_at(t[:1], roll[:1], pitch[:1], yaw[:1], np.array([0.0, 5.0, 99.0]))
    np.testing.assert_allclose(one, np.repeat(ends[:1], 3, axis=0), atol=1e-12)


def test_rotations_at_on_short_logs_with_zero_arcs_and_heading_wraps():
    """The cases of the navigator's few-row attitude windows: logs of 1-30 rows, identical rows (a
    zero arc), a heading that wraps from +π to −π between rows, times before, inside and after."""
    rng = np.random.default_rng(7)
    for trial in range(400):
        n = int(rng.integers(1, 30))
        t = np.sort(rng.uniform(0.0, 5.0, n))
        if n > 1 and trial % 5 == 0:
            t[-1] = t[-2] + 0.04
        roll, pitch, yaw = rng.normal(0, 0.4, n), rng.normal(0, 0.3, n), rng.uniform(-np.pi, np.pi, n)
        if trial % 4 == 0:
            roll, pitch, yaw = np.full(n, 0.01), np.full(n, -0.02), np.full(n, 3.1)
        if trial % 4 == 1:
            yaw = np.where(np.arange(n) % 2 == 0, np.pi - 0.01, -np.pi + 0.01)
        times = rng.uniform(-1.0, 6.0, int(rng.integers(1, 6)))
        rot = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]))
        inside = np.clip(times, t[0], t[-1])
        ref = rot.as_matrix()[np.zeros(len(times), int)] if n == 1 else Slerp(t, rot)(inside).as_matrix()
        np.testing.assert_allclose(rotations_at(t, roll, pitch, yaw, times), ref, atol=1e-12)
