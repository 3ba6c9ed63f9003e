"""Initial values of the keyframe velocities: a bounded dead reckoning, never a diverging model.

Each keyframe's NED velocity comes from the first of these that it has:

1. DVL bottom track where a valid ping lies within 0.5 s (rotated with the INS attitude);
2. the model, R_nb v_model + the surface current, where the model check
   (:mod:`auvgraph.graph.model_check`) found it credible and its value is finite;
3. water track, R_nb v_wt + the surface current, where a valid ping lies within 0.5 s;
4. the surface GPS run's ground velocity (least-squares slope of the run's fixes);
5. the INS: the NED acceleration R_nb f_b + g integrated from the neighbouring
   keyframes that have a velocity, its drift removed linearly so that it meets
   both neighbours (free at an end with only one).

The horizontal speed is then bounded by ``max_speed`` and the down component is
the depth rate, as before. With a credible model every keyframe takes 1 or 2, so
the initial values are those of the plain model dead reckoning.
"""

from __future__ import annotations

import numpy as np

from auvgraph.graph.keyframes import nearest_keyframe, rotations_at, run_labels


def initial_velocity(mission, t_kf, R_kf, depth_kf, v_model, model_use, c_surface, dvl_rows,
                     specific_force, gravity: float, max_speed: float) -> np.ndarray:
    """(K,3) NED initial velocity at the keyframes (see the module docstring).

    ``v_model`` (K,3) body or None; ``model_use`` (K,) bool where it may be used;
    ``specific_force`` (N,3) the (gated) IMU specific force at ``mission.imu.t``.
    """
    K = len(t_kf)
    v = np.zeros((K, 3))
    known = np.zeros(K, bool)
    c3 = np.array([c_surface[0], c_surface[1], 0.0])
    if v_model is not None:
        ok = model_use & np.all(np.isfinite(v_model), axis=1)
        v[ok] = np.einsum("kij,kj->ki", R_kf[ok], v_model[ok]) + c3
        known |= ok
    if not known.all() and mission.has("water_track") and len(mission.water_track):
        wt = mission.water_track
        vb = wt.as_array("vx", "vy", "vz")
        good = (wt["valid"] > 0.5) & np.all(np.isfinite(vb), axis=1)
        if good.any():
            k_of, shift = nearest_keyframe(t_kf, wt.t[good])
            close = (np.abs(shift) < 0.5) & ~known[k_of]
            k = k_of[close]
            v[k] = np.einsum("kij,kj->ki", R_kf[k], vb[good][close]) + c3
            known[k] = True
    if not known.all() and mission.has("gps") and len(mission.gps) >= 3:
        slope, t0, t1 = _gps_run_velocity(mission)
        if slope is not None:
            inside = (t_kf >= t0) & (t_kf <= t1) & ~known
            v[inside, :2] = slope
            v[inside, 2] = 0.0
            known |= inside
    if len(dvl_rows):
        d = mission.dvl
        vb = d.as_array("vx", "vy", "vz")[dvl_rows]
        k_of, shift = nearest_keyframe(t_kf, d.t[dvl_rows])
        close = np.abs(shift) < 0.5
        v[k_of[close]] = np.einsum("kij,kj->ki", R_kf[k_of[close]], vb[close])
        known[k_of[close]] = True
    if not known.all():
        v = _ins_fill(mission, t_kf, v, known, specific_force, gravity)
    speed = np.hypot(v[:, 0], v[:, 1])
    over = speed > max_speed
    v[over, :2] *= (max_speed / speed[over])[:, None]
    v[:, 2] = np.gradient(depth_kf, t_kf) if K > 1 else 0.0
    return v


def _gps_run_velocity(mission):
    """(slope (2,), t0, t1) of the longest run of GPS fixes (gaps ≤ 5 s, ≥ 3 fixes over ≥ 2 s)."""
    g = mission.gps
    t = g.t
    runs = np.split(np.arange(t.size), np.flatnonzero(np.diff(t) > 5.0) + 1)
    run = max(runs, key=len)
    if run.size < 3 or t[run[-1]] - t[run[0]] < 2.0:
        return None, None, None
    tr = t[run]
    ts = tr - tr.mean()
    ne = np.column_stack([g["north"][run], g["east"][run]])
    return ts @ (ne - ne.mean(axis=0)) / float(np.sum(ts ** 2)), float(tr[0]), float(tr[-1])


def _ins_fill(mission, t_kf, v, known, specific_force, gravity) -> np.ndarray:
    """Velocities of the unknown keyframes from the integrated INS acceleration, pinned to known neighbours."""
    imu_t = mission.imu.t
    att = mission.attitude
    R = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], imu_t)
    a = np.einsum("kij,kj->ki", R, specific_force) + np.array([0.0, 0.0, gravity])
    A = np.vstack([np.zeros(3), np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(imu_t)[:, None], axis=0)])
    A_kf = np.column_stack([np.interp(t_kf, imu_t, A[:, i]) for i in range(3)])
    out = v.copy()
    unknown = np.flatnonzero(~known)
    run = run_labels(unknown.astype(float), 1.0)
    for r in np.unique(run):  # one pass per gap between known keyframes
        idx = unknown[run == r]
        i0, i1 = idx[0] - 1, idx[-1] + 1
        has0, has1 = i0 >= 0, i1 < len(t_kf)
        if has0:
            out[idx] = v[i0] + (A_kf[idx] - A_kf[i0])
            if has1:
                miss = v[i1] - (v[i0] + A_kf[i1] - A_kf[i0])
                frac = (t_kf[idx] - t_kf[i0]) / (t_kf[i1] - t_kf[i0])
                out[idx] += frac[:, None] * miss
        elif has1:
            out[idx] = v[i1] - (A_kf[i1] - A_kf[idx])
        else:
            out[idx] = A_kf[idx] - A_kf[idx[0]]
    return out
