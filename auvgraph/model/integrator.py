"""The loops of :func:`auvgraph.model.hydrodynamics.simulate_water_velocity`, compiled by Numba.

The method is that module's (its docstring, "Integration"): sway and heave on a uniform
grid of the input step (at most ``lateral_step``), the linear part exact (a first-order
recurrence with e^{λh}) and the saturated quadratic term found by fixed-point iteration,
with the exponential-Euler loop where that iteration does not converge; then the stiff
surge by exponential-Euler steps of ``surge_step`` on the forcing averaged exactly over
each step. Written as loops, the arithmetic is NumPy's and SciPy's operation for
operation (``np.interp``'s formula, ``lfilter``'s recurrence, ``np.linspace``'s grid, a
cumulative sum in order), so the velocities are the same numbers the vectorised code
gave (checked when this replaced it: identical on the 598 keyframe windows of the first
300 s of bluewater-1h, on whole missions, and the navigator's causal track over its first
1800 s identical to the bit; the tests hold it to the RK4 reference).

Why compiled: the navigator integrates 0.5 s of inputs at every keyframe, where the
vectorised form paid ~0.44 ms of NumPy call overhead for ~50 samples; the call now takes
~0.09 ms, the forcings included (docs/online.md, "Compiled loops"). Numba compiles on first use and keeps
the machine code in ``__pycache__`` (or the user's cache directory), so a process pays
the compilation once per installation and then 0.4–0.7 s to load it (measured on a slow
day, besides ~0.5 s for ``import numba``); the module is imported
where it is used, not at start-up. Every function here takes and returns plain float
arrays and numbers.

:func:`interp` and :func:`median_step` are NumPy's functions written out because Numba's own
versions of ``np.interp`` and ``np.median(np.diff(t))`` took 1.8 s and 4.2 s to compile here,
against 0.6 s for a plain loop.
"""

from __future__ import annotations

import math

import numpy as np

from auvgraph.compiled import compiled
from auvgraph.model.hydrodynamics import LATERAL_BOUND

#: Fixed-point iteration of the lateral axes: tolerance (m/s) and iteration limit.
LATERAL_TOL = 1e-10
LATERAL_MAX_ITER = 60


@compiled
def phi1(z: float) -> float:
    """(e^z − 1)/z, 1 at z = 0 (z capped at 50: an unstable fit grows, but stays finite)."""
    z = min(z, 50.0)
    return math.expm1(z) / z if abs(z) > 1e-12 else 1.0 + 0.5 * z


@compiled
def _select(x: np.ndarray, k: int) -> float:
    """The k-th smallest element of ``x`` (x is reordered): Hoare's quickselect."""
    lo, hi = 0, len(x) - 1
    while lo < hi:
        pivot = x[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while x[i] < pivot:
                i += 1
            while x[j] > pivot:
                j -= 1
            if i <= j:
                x[i], x[j] = x[j], x[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return x[k]
    return x[k]


@compiled
def median_step(t: np.ndarray) -> float:
    """``np.median(np.diff(t))`` of finite, increasing times (the mean of the two middle steps
    for an even count, as NumPy)."""
    d = t[1:] - t[:-1]
    n = len(d)
    h = n // 2
    if n % 2:
        return _select(d, h)
    upper = _select(d, h)
    lower = d[0]
    for i in range(1, h):   # after the selection, d[:h] holds the h smallest
        if d[i] > lower:
            lower = d[i]
    return (lower + upper) / 2


@compiled
def interp(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``np.interp(x, xp, fp)`` for increasing ``xp`` (its formula and its edge rules)."""
    n = len(xp)
    out = np.empty(len(x))
    j = 0
    for i in range(len(x)):
        v = x[i]
        if math.isnan(v):
            out[i] = v
            continue
        if v < xp[0]:
            out[i] = fp[0]
            continue
        if v > xp[n - 1]:
            out[i] = fp[n - 1]
            continue
        if v == xp[n - 1]:
            out[i] = fp[n - 1]
            continue
        # xp[j] <= v < xp[j + 1]
        if not (xp[j] <= v < xp[j + 1]):
            a, b = 0, n - 1
            while b - a > 1:
                m = (a + b) // 2
                if xp[m] <= v:
                    a = m
                else:
                    b = m
            j = a
        if v == xp[j]:
            out[i] = fp[j]
            continue
        slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
        r = slope * (v - xp[j]) + fp[j]
        if math.isnan(r):
            r = slope * (v - xp[j + 1]) + fp[j + 1]
            if math.isnan(r) and fp[j] == fp[j + 1]:
                r = fp[j]
        out[i] = r
    return out


@compiled
def _lateral_axis(linear: float, quadratic: float, forcing: np.ndarray, h: float, x0: float,
                  limit: float) -> tuple:
    """ẋ = linear·x + quadratic·sat(x)|sat(x)| + forcing(t) on a uniform grid: the linear part exact
    (x_i = e^{λh} x_{i−1} + h φ1(λh) · the step's mean forcing, the recurrence ``lfilter`` ran), the
    quadratic term iterated to a fixed point (trapezoid average over each step).
    Returns (x, converged)."""
    n = len(forcing)
    z = min(linear * h, 50.0)
    c = math.exp(z)
    gain = h * phi1(z)
    x = np.full(n, x0)
    new = np.empty(n)
    for _ in range(LATERAL_MAX_ITER):
        new[0] = x0
        state = c * x0
        s = min(max(x[0], -limit), limit)
        nl_prev = quadratic * (s * abs(s))
        for i in range(1, n):
            s = min(max(x[i], -limit), limit)
            nl = quadratic * (s * abs(s))
            y = gain * (0.5 * (forcing[i] + forcing[i - 1]) + 0.5 * (nl + nl_prev)) + state
            state = c * y
            new[i] = y
            nl_prev = nl
        change = 0.0
        for i in range(n):
            if not math.isfinite(new[i]):
                return x, False
            d = abs(new[i] - x[i])
            if d > change:
                change = d
        x, new = new, x
        if change < LATERAL_TOL:
            return x, True
    return x, False


@compiled
def _lateral_loop(linear: float, quadratic: float, forcing: np.ndarray, h: float, x0: float,
                  limit: float) -> np.ndarray:
    """Exponential-Euler loop for one lateral axis (where the fixed point does not converge)."""
    out = np.empty(len(forcing))
    x = x0
    out[0] = x
    for k in range(len(forcing) - 1):
        s = min(max(x, -limit), limit)
        dx = 0.5 * (forcing[k] + forcing[k + 1]) + quadratic * s * abs(s) + linear * x
        jx = (2.0 * quadratic * abs(x) if abs(x) < limit else 0.0) + linear
        x = min(max(x + h * phi1(jx * h) * dx, -LATERAL_BOUND), LATERAL_BOUND)
        out[k + 1] = x
    return out


@compiled
def _block_mean(x: np.ndarray, t: np.ndarray, grid: np.ndarray, held: bool) -> np.ndarray:
    """Mean of a sampled signal over each interval of ``grid``, exactly, from its integral: the
    signal piecewise linear between samples, or with ``held`` each sample held to the next."""
    m = len(t)
    integral = np.empty(m)
    integral[0] = 0.0
    total = 0.0
    for i in range(m - 1):
        if held:
            total += x[i] * (t[i + 1] - t[i])
        else:
            total += 0.5 * (x[i + 1] + x[i]) * (t[i + 1] - t[i])
        integral[i + 1] = total
    if held:   # within a held piece the integral grows linearly: interpolation is exact
        at = interp(grid, t, integral)
    else:      # piecewise quadratic: the correction inside the piece
        at = np.empty(len(grid))
        k = 0
        for j in range(len(grid)):
            while k < m - 2 and t[k + 1] <= grid[j]:
                k += 1
            while k > 0 and t[k] > grid[j]:
                k -= 1
            s = grid[j] - t[k]
            slope = (x[k + 1] - x[k]) / (t[k + 1] - t[k])
            at[j] = integral[k] + x[k] * s + 0.5 * slope * s * s
    out = np.empty(len(grid) - 1)
    for j in range(len(grid) - 1):
        out[j] = (at[j + 1] - at[j]) / (grid[j + 1] - grid[j])
    return out


@compiled
def water_velocity(t_in: np.ndarray, surge: np.ndarray, thrust: np.ndarray, sway: np.ndarray,
                   heave: np.ndarray, q: np.ndarray, r: np.ndarray, t_out: np.ndarray, v0: np.ndarray,
                   coef: np.ndarray, surge_step: float, lateral_step: float) -> np.ndarray:
    """(u, v, w) at ``t_out`` (len, 3) from the forcings at the input times ``t_in``.

    ``surge`` is eq 2.9's forcing without the thrust, ``thrust`` X_n RPM|RPM| (held between
    samples), ``sway``, ``heave`` the forcings of eqs 2.10–2.11, ``q``, ``r`` the body rates
    of the coupling terms, ``v0`` (u, v, w) at t_in[0]. ``coef``: α4, α5, α6, α7, α8, β3, β4,
    γ2, γ3, the lateral limit (inf: none) and the surge bounds (lo, hi)."""
    a3, a4, a5, a6, a7 = coef[0], coef[1], coef[2], coef[3], coef[4]
    b2, b3, g1, g2 = coef[5], coef[6], coef[7], coef[8]
    limit, lo, hi = coef[9], coef[10], coef[11]
    span = t_in[-1] - t_in[0]
    # lateral axes on a uniform grid of the input step (at most lateral_step)
    step = min(median_step(t_in), lateral_step)
    n = int(math.ceil(span / step - 1e-9))
    grid = t_in[0] + np.arange(n + 1) * (span / max(n, 1))
    h_lat = grid[1] - grid[0]
    fv = interp(grid, t_in, sway)
    fw = interp(grid, t_in, heave)
    v_lat, ok = _lateral_axis(b3, b2, fv, h_lat, v0[1], limit)
    if not ok:
        v_lat = _lateral_loop(b3, b2, fv, h_lat, v0[1], limit)
    w_lat, ok = _lateral_axis(g2, g1, fw, h_lat, v0[2], limit)
    if not ok:
        w_lat = _lateral_loop(g2, g1, fw, h_lat, v0[2], limit)
    # surge: the coupling terms at the input samples, the forcing averaged per step
    v_in = interp(t_in, grid, v_lat)
    w_in = interp(t_in, grid, w_lat)
    fu = surge + a6 * w_in * q + a7 * v_in * r
    n_u = max(1, int(math.ceil(span / surge_step - 1e-9)))
    grid_u = np.arange(n_u + 1) * (span / n_u) + t_in[0]   # np.linspace's grid
    grid_u[n_u] = t_in[-1]
    h_u = grid_u[1] - grid_u[0]
    forcing = _block_mean(fu, t_in, grid_u, False) + _block_mean(thrust, t_in, grid_u, True)
    u_grid = np.empty(n_u + 1)
    u = v0[0]
    u_grid[0] = u
    for k in range(n_u):
        au = u if u >= 0.0 else -u
        du = forcing[k] + u * (a3 * u * u + a4 * au + a5)
        z = (3.0 * a3 * u * u + 2.0 * a4 * au + a5) * h_u
        u += (math.expm1(z) / z if z != 0.0 else 1.0) * h_u * du
        u = lo if u < lo else (hi if u > hi else u)
        u_grid[k + 1] = u
    out = np.empty((len(t_out), 3))
    out[:, 0] = interp(t_out, grid_u, u_grid)
    out[:, 1] = interp(t_out, grid, v_lat)
    out[:, 2] = interp(t_out, grid, w_lat)
    return out


def load() -> None:
    """Compile (first use after install) or load (from the cache, 0.4–0.7 s) the loops now, so that a
    caller with a deadline (the navigator, before its first row) does not pay it in its first call."""
    t = np.arange(3) * 0.01
    zeros = np.zeros(3)
    water_velocity(t, zeros, zeros, zeros, zeros, zeros, zeros, t, zeros,
                   np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0, -1.0, np.inf, -1.0, 1.0]), 0.02, 0.05)
