"""The 4-state Kalman filter of thesis §5.3.4 (Figure 5.3 blocks 3 and 5), eqs 5.4–5.5.

State and model, per step k of constant length Δt::

    x_k = [u̇, v̇, u, v]ᵀ,   x_k = F x_{k−1} + w_{k−1},   y_k = H x_k + v_k       (5.4, 5.5)

    F = [[1, 0, 0, 0],      H = I₄,   Q = q·I₄ (thesis: q = 1e-8, "empirically
         [0, 1, 0, 0],                 established"),
         [Δt, 0, 1, 0],     R = diag(σ²_INS, σ²_INS, σ²_u,aid, σ²_v,aid)
         [0, Δt, 0, 1]]

with the measurements y_k = [u̇_INS, v̇_INS, u_aid, v_aid]. F, H, Q and R are
block diagonal, so the 4-state filter is exactly two independent 2-state filters
([u̇, u] and [v̇, v]); :func:`fuse` runs them as such. Because R is diagonal, the
joint update with H = I equals two sequential scalar updates (acceleration, then
velocity), which lets a step without an aiding velocity (DVL invalid, water
track dropped out, unaided INS) simply skip the velocity update: the thesis'
"free inertial mode".

The process noise q is per step, so the tuning depends on Δt; the pipeline runs
the filter at the thesis' INS rate of 25 Hz (Δt = 0.04 s, §5.2.1).

Frames: the filter itself is frame-agnostic. The pipeline (:mod:`.common`) feeds
it the NED north/east components (see there for why); "u, v" below are the two
horizontal axes of whatever frame the caller chose.

Speed: the covariance is time varying (initial transient, aiding gaps, per-sample
aiding σ), so the recursion is a tight loop over Python floats (about 1 µs per
step and axis; the one-hour mission at 25 Hz, 90 000 steps, takes ~0.2 s).
:func:`steady_state_gain` and :func:`fuse_steady` give the linear time-invariant
limit (gain from the discrete algebraic Riccati equation, recursion by
``scipy.signal.lfilter``) for constant aiding; they agree with :func:`fuse` once
the transient has died out (tests/test_baselines_kalman.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Thesis' process noise per step (§5.3.4).
THESIS_PROCESS_NOISE = 1e-8


@dataclass(frozen=True)
class FusionOutput:
    """The filtered states: ``acceleration`` and ``velocity`` (N, 2); ``velocity_var`` (N, 2)."""

    acceleration: np.ndarray
    velocity: np.ndarray
    velocity_var: np.ndarray


def transition_matrix(dt: float) -> np.ndarray:
    """F of eq 5.4 for state [u̇, v̇, u, v]."""
    F = np.eye(4)
    F[2, 0] = F[3, 1] = dt
    return F


def _filter_axis(acc, vel, vel_var, acc_var, dt, q, x0, p0):
    """One 2-state axis [a, v]: predict with F = [[1, 0], [Δt, 1]], update a, then v if finite.

    ``vel_var`` NaN (or ``vel`` NaN) marks a step without an aiding velocity.
    Returns (a (N,), v (N,), P_vv (N,)). Pure Python floats: see the module docstring.
    """
    n = len(acc)
    a_out = [0.0] * n
    v_out = [0.0] * n
    pvv_out = [0.0] * n
    a, v = float(x0[0]), float(x0[1])
    paa, pav, pvv = float(p0[0, 0]), float(p0[0, 1]), float(p0[1, 1])
    a_out[0], v_out[0], pvv_out[0] = a, v, pvv
    acc_l = acc.tolist()
    vel_l = vel.tolist()
    rv_l = vel_var.tolist()
    ra_l = acc_var.tolist()
    dt2 = dt * dt
    for k in range(1, n):
        # predict: x = F x, P = F P Fᵀ + Q
        v = v + dt * a
        pvv = pvv + 2.0 * dt * pav + dt2 * paa + q
        pav = pav + dt * paa
        paa = paa + q
        # acceleration measurement (H row [1, 0])
        za = acc_l[k]
        if za == za:  # not NaN
            s = paa + ra_l[k]
            ka, kv = paa / s, pav / s
            innov = za - a
            a += ka * innov
            v += kv * innov
            paa, pav, pvv = paa - ka * paa, pav - ka * pav, pvv - kv * pav
        # aiding velocity (H row [0, 1]); skipped where absent
        zv, rv = vel_l[k], rv_l[k]
        if zv == zv and rv == rv:
            s = pvv + rv
            ka, kv = pav / s, pvv / s
            innov = zv - v
            a += ka * innov
            v += kv * innov
            paa, pav, pvv = paa - ka * pav, pav - kv * pav, pvv - kv * pvv
        a_out[k], v_out[k], pvv_out[k] = a, v, pvv
    return np.array(a_out), np.array(v_out), np.array(pvv_out)


def fuse(
    ins_acceleration: np.ndarray,
    aiding_velocity: np.ndarray,
    aiding_sigma: np.ndarray,
    dt: float,
    sigma_ins: float | np.ndarray,
    x0: np.ndarray,
    p0: np.ndarray,
    q: float = THESIS_PROCESS_NOISE,
) -> FusionOutput:
    """Run the filter of eqs 5.4–5.5 over N steps of length ``dt``.

    ins_acceleration : (N, 2) [u̇_INS, v̇_INS] (m/s²); NaN skips that update.
    aiding_velocity  : (N, 2) [u_aid, v_aid] (m/s); NaN where there is no aiding.
    aiding_sigma     : (N, 2) or (2,) or scalar 1-σ of the aiding (m/s), i.e.
                       σ_u,aid and σ_v,aid of R; NaN or inf where there is none.
    sigma_ins        : σ_INS of R (m/s²), scalar or (N,).
    x0               : initial state [u̇, v̇, u, v] at step 0 (the thesis uses the
                       GPS-aided INS at the start of the descent).
    p0               : initial covariance, (4, 4) or the diagonal (4,).
    q                : Q = q·I₄ per step.

    Row 0 of the output is x0; rows 1..N−1 are the filtered states.
    """
    acc = np.asarray(ins_acceleration, dtype=float).reshape(-1, 2)
    n = len(acc)
    vel = np.broadcast_to(np.asarray(aiding_velocity, dtype=float), (n, 2))
    sig = np.broadcast_to(np.asarray(aiding_sigma, dtype=float), (n, 2))
    vel_var = np.where(np.isfinite(sig), sig * sig, np.nan)
    acc_var = np.broadcast_to(np.asarray(sigma_ins, dtype=float) ** 2, (n,))
    x0 = np.asarray(x0, dtype=float)
    p0 = np.asarray(p0, dtype=float)
    P0 = np.diag(p0) if p0.ndim == 1 else p0
    a_out = np.empty((n, 2))
    v_out = np.empty((n, 2))
    var_out = np.empty((n, 2))
    if n == 0:
        return FusionOutput(a_out, v_out, var_out)
    for axis in (0, 1):
        idx = [axis, axis + 2]  # [u̇, u] or [v̇, v]
        a_out[:, axis], v_out[:, axis], var_out[:, axis] = _filter_axis(
            acc[:, axis], vel[:, axis], vel_var[:, axis], acc_var, float(dt), float(q),
            x0[idx], P0[np.ix_(idx, idx)])
    return FusionOutput(a_out, v_out, var_out)


def steady_state_gain(dt: float, sigma_ins: float, sigma_aid: float,
                      q: float = THESIS_PROCESS_NOISE) -> np.ndarray:
    """The 2×2 steady-state Kalman gain K of one axis [a, v] (discrete algebraic Riccati equation).

    P = F P Fᵀ + Q − F P Hᵀ (H P Hᵀ + R)⁻¹ H P Fᵀ for the predicted covariance,
    K = P Hᵀ (H P Hᵀ + R)⁻¹, with F = [[1, 0], [Δt, 1]], H = I, R = diag(σ²_INS, σ²_aid).
    """
    F = np.array([[1.0, 0.0], [dt, 1.0]])
    H = np.eye(2)
    Q = q * np.eye(2)
    R = np.diag([sigma_ins ** 2, sigma_aid ** 2])
    import scipy.linalg  # imported where used, not at start-up (docs/performance.md)

    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    return P @ H.T @ np.linalg.inv(H @ P @ H.T + R)


def fuse_steady(ins_acceleration: np.ndarray, aiding_velocity: np.ndarray, dt: float,
                sigma_ins: float, sigma_aid: float, x0: np.ndarray,
                q: float = THESIS_PROCESS_NOISE) -> tuple[np.ndarray, np.ndarray]:
    """The steady-state filter for aiding at every step, as two LTI filters per axis.

    x_k = A x_{k−1} + K y_k with A = (I − K H) F. Each output component is the sum
    of two single-input IIR filters (transfer functions from y_a and y_v), computed
    with ``scipy.signal.lfilter``, plus the free response A^k x0 of the initial
    state. Returns (acceleration (N, 2), velocity (N, 2)); row 0 is x0.
    """
    acc = np.asarray(ins_acceleration, dtype=float).reshape(-1, 2)
    vel = np.asarray(aiding_velocity, dtype=float).reshape(-1, 2)
    K = steady_state_gain(dt, sigma_ins, sigma_aid, q)
    F = np.array([[1.0, 0.0], [dt, 1.0]])
    A = (np.eye(2) - K) @ F
    x0 = np.asarray(x0, dtype=float)
    a_out = np.empty_like(acc)
    v_out = np.empty_like(acc)
    for axis in (0, 1):
        y = np.column_stack([acc[1:, axis], vel[1:, axis]])
        state = _free_response(A, x0[[axis, axis + 2]], len(y))
        for j in (0, 1):
            for i in (0, 1):
                state[:, i] += _iir_response(A, K[:, j], i, y[:, j])
        a_out[0, axis], v_out[0, axis] = x0[axis], x0[axis + 2]
        a_out[1:, axis], v_out[1:, axis] = state[:, 0], state[:, 1]
    return a_out, v_out


def _iir_response(A: np.ndarray, b: np.ndarray, row: int, u: np.ndarray) -> np.ndarray:
    """Component ``row`` of x where x_k = A x_{k−1} + b u_k, x_{−1} = 0, via lfilter.

    (I − A z⁻¹)⁻¹ b = adj(I − A z⁻¹) b / det(I − A z⁻¹); for 2×2 A:
    det = 1 − tr(A) z⁻¹ + det(A) z⁻², adj(I − A z⁻¹) = [[1 − A11 z⁻¹, A01 z⁻¹], [A10 z⁻¹, 1 − A00 z⁻¹]].
    """
    den = np.array([1.0, -np.trace(A), np.linalg.det(A)])
    if row == 0:
        num = np.array([b[0], -A[1, 1] * b[0] + A[0, 1] * b[1], 0.0])
    else:
        num = np.array([b[1], A[1, 0] * b[0] - A[0, 0] * b[1], 0.0])
    import scipy.signal  # imported where used, not at start-up (docs/performance.md)

    return scipy.signal.lfilter(num, den, u)


def _free_response(A: np.ndarray, x0: np.ndarray, n: int) -> np.ndarray:
    """A^k x0 for k = 1..n (rows), by the same second-order recursion (lfilter of an impulse)."""
    impulse = np.zeros(n)
    impulse[0] = 1.0
    # x_k = A x_{k−1} with x_0 given  <=>  x_k = A x_{k−1} + (A x0) δ_{k−1}: input b = A x0 at step 1.
    b = A @ x0
    return np.column_stack([_iir_response(A, b, 0, impulse), _iir_response(A, b, 1, impulse)])


def position_kernels(aiding_sigma: np.ndarray, dt: float, sigma_ins: float | np.ndarray,
                     p0: np.ndarray, q: float = THESIS_PROCESS_NOISE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How the filter's final position depends on each input, for one axis: an error budget.

    The filter of :func:`fuse` is linear in its inputs for given variances (the
    gains do not depend on the data), so the trapezoid integral of its velocity
    over the N steps, Δp = Δt·(v_0/2 + v_1 + … + v_{N−2} + v_{N−1}/2), is

        Δp = k_x0 · [a_0, v_0] + Σ_k k_acc[k] · u̇_INS(k) + Σ_k k_vel[k] · u_aid(k).

    Returns (k_x0 (2,), k_acc (N,), k_vel (N,)); k_vel is 0 where ``aiding_sigma``
    is NaN/inf (no update) and k_acc[0] = 0 (row 0 is x0). ``p0`` is the axis's
    2×2 covariance of [a, v]. With these, the part of a final position error due
    to any input error e is Σ k·e exactly, and the standard deviation due to
    independent errors of σ_k is sqrt(Σ (k σ_k)²): what the tests use to derive
    their bounds from the sensors' stated noise. Computed by the adjoint of the
    recursion (one backward pass), with the covariance recursion of :func:`fuse`.
    """
    sig = np.asarray(aiding_sigma, dtype=float).reshape(-1)
    n = len(sig)
    rv = np.where(np.isfinite(sig), sig * sig, np.nan).tolist()
    ra = np.broadcast_to(np.asarray(sigma_ins, dtype=float) ** 2, (n,)).tolist()
    A = np.zeros((n, 2, 2))
    b_a = np.zeros((n, 2))
    b_v = np.zeros((n, 2))
    Fp = np.array([[1.0, 0.0], [dt, 1.0]])
    P = np.array(p0, dtype=float).reshape(2, 2)
    for k in range(1, n):
        P = Fp @ P @ Fp.T + q * np.eye(2)
        ga = P[:, 0] / (P[0, 0] + ra[k])           # acceleration update, then velocity
        Ma = np.eye(2) - np.outer(ga, [1.0, 0.0])
        P = Ma @ P
        M = Ma @ Fp
        if rv[k] == rv[k]:
            g = P[:, 1] / (P[1, 1] + rv[k])
            Mv = np.eye(2) - np.outer(g, [0.0, 1.0])
            P = Mv @ P
            M = Mv @ M
            ga = Mv @ ga
            b_v[k] = g
        A[k], b_a[k] = M, ga
        P = 0.5 * (P + P.T)
    w = np.full(n, dt)
    w[0] = w[-1] = 0.5 * dt
    if n == 1:
        w[0] = 0.0
    lam = np.array([0.0, w[-1]])
    k_acc = np.zeros(n)
    k_vel = np.zeros(n)
    for k in range(n - 1, 0, -1):
        k_acc[k] = lam @ b_a[k]
        k_vel[k] = lam @ b_v[k]
        lam = A[k].T @ lam + np.array([0.0, w[k - 1]])
    return lam, k_acc, k_vel
