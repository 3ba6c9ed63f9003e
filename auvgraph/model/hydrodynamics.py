"""The 3-DOF calm-water motion model: accelerations, regressors and its integration.

Equations 2.9–2.11 (thesis §2.3; 5.1–5.3 in §5.3), body axes (FRD), velocities
relative to the water, parameters of :class:`auvgraph.model.parameters.HydroModel`::

    u̇ = α1 ṙ + α2 q̇ + α3 sinθ + α4 u³ + α5 u|u| + α6 u + α7 w q + α8 v r
        + α9 ψ|ψ| + α10 ψ + α11 + X_n RPM|RPM|
    v̇ = β1 ṙ + β2 ṗ + β3 v|v| + β4 v + β5 p + β6 q + β7 r + β8 ψ|ψ| + β9 ψ + β10
    ẇ = γ1 q̇ + γ2 w|w| + γ3 w + γ4 q + γ5 r + γ6

Inputs are the propeller RPM, pitch θ and yaw ψ (wrapped to (−π, π]), the body
rates p, q, r (rad/s) and their smoothed derivatives ṗ, q̇, ṙ (rad/s²), all on one
time grid (:class:`ModelInputs`). In :func:`accelerations` and the integrators v|v|
and w|w| are evaluated with v, w saturated at ``model.lateral_limit`` (see
:mod:`auvgraph.model.parameters`); :func:`regressors` uses the plain terms.

Note on Table 2.2: the printed heave regressor lists ``[q̇, 1, w|w|, w, q, r]``
while eq 2.11 orders the terms γ1 q̇, γ2 w|w|, γ3 w, γ4 q, γ5 r, γ6; we follow the
equation (H_w = [q̇, w|w|, w, q, r, 1]) so that Θ_w = [γ1 .. γ6]. The printed "φ²"
of H_u and H_v is read as ψ|ψ| of the equations.

Integration (:func:`simulate_water_velocity`)
-------------------------------------------
Sway and heave do not depend on u, and the surge depends on v, w only through
α7 w q + α8 v r, so the axes are integrated in that order:

* sway and heave (time constants ≈ 27–29 s for the baseline): the linear part is
  integrated exactly on the uniform internal grid (first-order recurrence with
  ``exp(β4 h)``, inputs linear between samples) and the saturated quadratic term is
  found by fixed-point (Picard) iteration over the whole record; if that iteration
  fails to converge (strongly nonlinear identified models) the axis falls back to the
  exponential-Euler loop;
* surge is stiff (∂u̇/∂u ≈ −226 s⁻¹ at 2 m/s for the baseline): a scalar loop of
  exponential-Euler steps (the drag linearised at the start of each step and the
  resulting linear ODE solved exactly, so the step is stable for any h) with step
  ``surge_step`` = 0.02 s and the forcing averaged exactly over each step (RPM held,
  the other inputs linear between samples).

The loops are compiled (:mod:`auvgraph.model.integrator`, Numba); the forcings are
computed here, with NumPy, from the inputs.

One hour of 100 Hz inputs takes ≈ 0.2 s on this machine when idle
(``benchmarks/model.py``). Against an RK4 reference at 1e-4 s (the thesis used Euler
at 1e-4 s) on a 6 s segment with rates and an RPM step, at 100 Hz inputs: surge
within 1.2e-4 m/s away from the step (8e-6 m/s with ``surge_step=0.01``; RMS 8e-3
m/s including the 4 ms transient of the step, which a 0.02 s step cannot resolve),
sway and heave within 2e-9 m/s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from auvgraph.errors import InsufficientDataError
from auvgraph.frames import interpolate_euler, wrap_angle
from auvgraph.model.parameters import HydroModel

#: Savitzky–Golay window (s) and order for the angular-rate derivatives.
DERIVATIVE_WINDOW_S = 0.25
DERIVATIVE_POLYORDER = 2

#: |v|, |w| bound (m/s) of the fallback loop, so an unstable identified model stays finite
#: (also the surge bound of a model without ``speed_range``).
LATERAL_BOUND = 20.0

_INPUT_FIELDS = ("t", "rpm", "roll", "pitch", "yaw", "p", "q", "r", "p_dot", "q_dot", "r_dot")


@dataclass
class ModelInputs:
    """Model inputs on one time grid (all arrays of length N).

    ``t`` s; ``rpm`` propeller RPM; ``roll``, ``pitch``, ``yaw`` rad (Z-Y-X Euler,
    NED to body; yaw wrapped to (−π, π]); ``p``, ``q``, ``r`` body rates rad/s;
    ``p_dot``, ``q_dot``, ``r_dot`` smoothed rate derivatives rad/s².
    """

    t: np.ndarray
    rpm: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    yaw: np.ndarray
    p: np.ndarray
    q: np.ndarray
    r: np.ndarray
    p_dot: np.ndarray
    q_dot: np.ndarray
    r_dot: np.ndarray

    def __post_init__(self) -> None:
        n = len(np.asarray(self.t))
        for f in fields(self):
            value = np.asarray(getattr(self, f.name), dtype=float)
            if value.ndim == 0:
                value = np.full(n, float(value))
            if value.shape != (n,):
                raise ValueError(f"ModelInputs.{f.name} has shape {value.shape}, expected ({n},)")
            setattr(self, f.name, value)

    def __len__(self) -> int:
        return len(self.t)

    def select(self, mask_or_index) -> "ModelInputs":
        """The inputs at a boolean mask or index array."""
        return ModelInputs(**{name: getattr(self, name)[mask_or_index] for name in _INPUT_FIELDS})

    def interpolate(self, t_new) -> "ModelInputs":
        """The inputs linearly interpolated at ``t_new`` (yaw unwrapped, RPM held)."""
        t_new = np.asarray(t_new, dtype=float)
        out = {"t": t_new}
        for name in _INPUT_FIELDS[1:]:
            x = getattr(self, name)
            if name == "yaw":
                out[name] = wrap_angle(np.interp(t_new, self.t, np.unwrap(x)))
            elif name == "rpm":
                out[name] = hold_previous(self.t, x, t_new)
            else:
                out[name] = np.interp(t_new, self.t, x)
        return ModelInputs(**out)

    @classmethod
    def constant(cls, t, rpm=700.0, pitch=0.0, yaw=0.0, **others) -> "ModelInputs":
        """Inputs with constant values (zero rates unless given), for tests and checks."""
        t = np.asarray(t, dtype=float)
        values = {name: 0.0 for name in _INPUT_FIELDS[1:]}
        values.update(rpm=rpm, pitch=pitch, yaw=yaw, **others)
        return cls(t=t, **values)


def _get(inputs, name):
    if isinstance(inputs, Mapping):
        return np.asarray(inputs[name], dtype=float)
    return np.asarray(getattr(inputs, name), dtype=float)


def hold_previous(t_samples, values, t_new) -> np.ndarray:
    """Zero-order hold: the last sample at or before each ``t_new`` (first sample before it)."""
    idx = np.searchsorted(np.asarray(t_samples), np.asarray(t_new), side="right") - 1
    return np.asarray(values, dtype=float)[np.clip(idx, 0, len(values) - 1)]


def savgol_slope_matrix(window: int, polyorder: int, delta: float) -> np.ndarray:
    """(window, window) matrix S of Savitzky–Golay slopes: S[a] · x[0 … window−1] is dx/dt at sample
    a of the least-squares polynomial of order ``polyorder`` through a window of samples ``delta``
    apart.

    At offsets j = a − h from the centre (h = window // 2) the polynomial is p(j) = Σ_i c_i j^i
    with c = V⁺ x, V_ji = j^i (Vandermonde); its slope is Σ_i i c_i j^(i−1) / delta. The centre
    row S[h] is (row 1 of V⁺) / delta, the filter's weights (:func:`savgol_derivative_weights`);
    the first and last h rows are the edge rule of ``scipy.signal.savgol_filter(..., deriv=1,
    mode="interp")``. The same values as SciPy's to rounding (tests/test_model_hydrodynamics.py),
    without importing ``scipy.signal`` (about 1 s, most of it scipy.stats, on the command line's
    path).
    """
    j = np.arange(int(window), dtype=float) - int(window) // 2
    fit = np.linalg.pinv(np.vander(j, int(polyorder) + 1, increasing=True))   # coefficients c = fit · x
    powers = np.arange(1, int(polyorder) + 1)
    return (powers * j[:, None] ** (powers - 1)) @ fit[1:] / float(delta)


def savgol_derivative_weights(window: int, polyorder: int, delta: float) -> np.ndarray:
    """The Savitzky–Golay first-derivative weights of an odd ``window``: dx/dt at the window's
    centre ≈ w · x[centre − h … centre + h] (the centre row of :func:`savgol_slope_matrix`; the same
    as ``scipy.signal.savgol_coeffs(window, polyorder, deriv=1, delta=delta, use="dot")``)."""
    return savgol_slope_matrix(window, polyorder, delta)[int(window) // 2]


def smoothed_derivative(t, x, window_s: float = DERIVATIVE_WINDOW_S,
                        polyorder: int = DERIVATIVE_POLYORDER) -> np.ndarray:
    """dx/dt by a Savitzky–Golay derivative (local quadratic fit over ``window_s``).

    The signal is put on a uniform grid at the median sample interval, differentiated
    by :func:`savgol_slope_matrix` (its centre row inside, the first and last half windows by
    the polynomial fitted to the first and last window, as ``scipy.signal.savgol_filter(...,
    deriv=1, mode="interp")``) and interpolated back. With a 0.25 s window and order 2 the filter
    passes ≈ 0–3 Hz and its gain falls below −3 dB near 3.5 Hz, so gyro noise is not
    amplified as a plain difference would.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if len(t) < 3:
        return np.zeros_like(x)
    dt = float(np.median(np.diff(t)))
    uniform = np.abs(np.diff(t) - dt).max() < 1e-6 * max(dt, 1e-12)
    grid = t if uniform else np.arange(t[0], t[-1] + 0.5 * dt, dt)
    xg = x if uniform else np.interp(grid, t, x)
    window = max(polyorder + 1 + (polyorder % 2 == 0), int(round(window_s / dt)) | 1)
    if window > len(grid):
        window = len(grid) if len(grid) % 2 else len(grid) - 1
    if window <= polyorder:
        d = np.gradient(xg, grid)
    else:
        h = window // 2
        slopes = savgol_slope_matrix(window, polyorder, dt)
        d = np.empty_like(xg)
        d[h:len(xg) - h] = np.convolve(xg, slopes[h][::-1], mode="valid")
        d[:h] = slopes[:h] @ xg[:window]
        d[len(xg) - h:] = slopes[h + 1:] @ xg[len(xg) - window:]
    return d if uniform else np.interp(t, grid, d)


def inputs_from_mission(mission, rate_hz: float | None = None) -> ModelInputs:
    """Model inputs of a mission on one grid (default the IMU times, else ``rate_hz``).

    RPM from ``controls.csv`` held from the last command (zero-order hold); roll,
    pitch and yaw from ``attitude.csv`` linearly interpolated (yaw unwrapped first,
    wrapped to (−π, π] after); p, q, r from ``imu.csv`` (wx, wy, wz); ṗ, q̇, ṙ from
    :func:`smoothed_derivative` of the IMU rates (Savitzky–Golay, 0.25 s window).
    With ``rate_hz`` the grid is uniform over the span all three streams cover.
    """
    if not mission.has("controls"):
        raise InsufficientDataError(
            f"mission {mission.name} has no controls.csv: the model needs the propeller RPM")
    imu, att, ctl = mission.imu, mission.attitude, mission.controls
    if len(imu) < 3 or len(att) < 2 or len(ctl) < 1:
        raise InsufficientDataError(f"mission {mission.name} has too few IMU/attitude samples")
    rates = {"p": imu["wx"], "q": imu["wy"], "r": imu["wz"]}
    dots = {f"{k}_dot": smoothed_derivative(imu.t, v) for k, v in rates.items()}
    if rate_hz is None:
        t = imu.t.copy()
    else:
        t0 = max(imu.t[0], att.t[0])
        t1 = min(imu.t[-1], att.t[-1])
        if t1 <= t0:
            raise InsufficientDataError(f"mission {mission.name}: IMU and attitude do not overlap")
        t = t0 + np.arange(int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1) / rate_hz
    euler = interpolate_euler(att.t, att["roll"], att["pitch"], att["yaw"], t)
    values = {"t": t, "rpm": hold_previous(ctl.t, ctl["rpm"], t),
              "roll": euler[:, 0], "pitch": euler[:, 1], "yaw": wrap_angle(euler[:, 2])}
    for name, x in {**rates, **dots}.items():
        values[name] = x if rate_hz is None else np.interp(t, imu.t, x)
    return ModelInputs(**values)


# --- the right-hand side -------------------------------------------------------------------
def _saturated_square(x, limit):
    """x|x| with x saturated at ±limit (the fitted range of the quadratic term)."""
    xs = np.clip(x, -limit, limit) if limit is not None else x
    return xs * np.abs(xs)


def surge_forcing(model: HydroModel, inputs) -> np.ndarray:
    """The terms of eq 2.9 that do not depend on u, v, w (thrust included), m/s²."""
    a = model.alpha
    yaw = wrap_angle(_get(inputs, "yaw"))
    rpm = _get(inputs, "rpm")
    return (a[0] * _get(inputs, "r_dot") + a[1] * _get(inputs, "q_dot")
            + a[2] * np.sin(_get(inputs, "pitch")) + a[8] * yaw * np.abs(yaw) + a[9] * yaw
            + a[10] + model.thrust_coefficient * rpm * np.abs(rpm))


def sway_forcing(model: HydroModel, inputs) -> np.ndarray:
    """The terms of eq 2.10 that do not depend on v, m/s²."""
    b = model.beta
    yaw = wrap_angle(_get(inputs, "yaw"))
    return (b[0] * _get(inputs, "r_dot") + b[1] * _get(inputs, "p_dot") + b[4] * _get(inputs, "p")
            + b[5] * _get(inputs, "q") + b[6] * _get(inputs, "r") + b[7] * yaw * np.abs(yaw)
            + b[8] * yaw + b[9])


def heave_forcing(model: HydroModel, inputs) -> np.ndarray:
    """The terms of eq 2.11 that do not depend on w, m/s²."""
    g = model.gamma
    return (g[0] * _get(inputs, "q_dot") + g[3] * _get(inputs, "q") + g[4] * _get(inputs, "r")
            + g[5])


def accelerations(model: HydroModel, uvw, inputs) -> np.ndarray:
    """(u̇, v̇, ẇ) of eqs 2.9–2.11, body axes, m/s², shape (N, 3).

    ``uvw`` is (N, 3) water-relative body velocity; ``inputs`` a :class:`ModelInputs`
    or a mapping with the same field names (arrays of length N or scalars).
    """
    uvw = np.atleast_2d(np.asarray(uvw, dtype=float))
    u, v, w = uvw[:, 0], uvw[:, 1], uvw[:, 2]
    a, b, g = model.alpha, model.beta, model.gamma
    q, r = _get(inputs, "q"), _get(inputs, "r")
    lim = model.lateral_limit
    u_dot = (surge_forcing(model, inputs) + a[3] * u ** 3 + a[4] * u * np.abs(u) + a[5] * u
             + a[6] * w * q + a[7] * v * r)
    v_dot = sway_forcing(model, inputs) + b[2] * _saturated_square(v, lim) + b[3] * v
    w_dot = heave_forcing(model, inputs) + g[1] * _saturated_square(w, lim) + g[2] * w
    return np.column_stack(np.broadcast_arrays(u_dot, v_dot, w_dot))


def regressors(uvw, inputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows H(t) of Table 2.2 for surge (N, 11), sway (N, 10) and heave (N, 6).

    y_u = u̇ − X_n RPM|RPM| = H_u α,  y_v = v̇ = H_v β,  y_w = ẇ = H_w γ  (eq 2.12), with
    H_u = [ṙ, q̇, sinθ, u³, u|u|, u, wq, vr, ψ|ψ|, ψ, 1],
    H_v = [ṙ, ṗ, v|v|, v, p, q, r, ψ|ψ|, ψ, 1],  H_w = [q̇, w|w|, w, q, r, 1].
    """
    uvw = np.atleast_2d(np.asarray(uvw, dtype=float))
    u, v, w = uvw[:, 0], uvw[:, 1], uvw[:, 2]
    n = len(u)
    p, q, r = (np.broadcast_to(_get(inputs, k), (n,)) for k in ("p", "q", "r"))
    p_dot, q_dot, r_dot = (np.broadcast_to(_get(inputs, k), (n,))
                           for k in ("p_dot", "q_dot", "r_dot"))
    yaw = np.broadcast_to(wrap_angle(_get(inputs, "yaw")), (n,))
    pitch = np.broadcast_to(_get(inputs, "pitch"), (n,))
    ones = np.ones(n)
    h_u = np.column_stack([r_dot, q_dot, np.sin(pitch), u ** 3, u * np.abs(u), u, w * q, v * r,
                           yaw * np.abs(yaw), yaw, ones])
    h_v = np.column_stack([r_dot, p_dot, v * np.abs(v), v, p, q, r, yaw * np.abs(yaw), yaw, ones])
    h_w = np.column_stack([q_dot, w * np.abs(w), w, q, r, ones])
    return h_u, h_v, h_w


def thrust_acceleration(model: HydroModel, rpm) -> np.ndarray:
    """X_n RPM|RPM| (m/s²), the thrust term of eq 2.9."""
    rpm = np.asarray(rpm, dtype=float)
    return model.thrust_coefficient * rpm * np.abs(rpm)


def steady_surge(model: HydroModel, rpm, pitch=0.0) -> np.ndarray:
    """Level steady surge speed (m/s) at ``rpm`` and ``pitch`` (vectorised).

    Solves 0 = α3 sinθ + α4 u³ + α5 u|u| + α6 u + α11 + X_n RPM|RPM| for u ≥ 0 by
    Newton's method on all samples at once (v = w = 0, no rates, ψ = 0).
    """
    rpm, pitch = np.broadcast_arrays(np.asarray(rpm, dtype=float), np.asarray(pitch, dtype=float))
    a = model.alpha
    f = a[2] * np.sin(pitch) + a[10] + model.thrust_coefficient * rpm * np.abs(rpm)
    u = np.full(rpm.shape, 1.0)
    for _ in range(60):
        g = f + a[3] * u ** 3 + a[4] * u * np.abs(u) + a[5] * u
        dg = 3 * a[3] * u ** 2 + 2 * a[4] * np.abs(u) + a[5]
        step = np.where(dg != 0, g / np.where(dg != 0, dg, 1.0), 0.0)
        u = u - np.clip(step, -1.0, 1.0)
        if np.all(np.abs(step) < 1e-13):
            break
    return u


# --- integration ---------------------------------------------------------------------------
def _surge_bounds(model: HydroModel) -> tuple[float, float]:
    if model.speed_range is None:   # no fitted range: only the physical bound
        return -LATERAL_BOUND, LATERAL_BOUND
    return model.speed_range[0] - 1.0, model.speed_range[1] + 1.0


def step_water_velocity(model: HydroModel, uvw, rpm: float, pitch: float, yaw: float,
                        p: float, q: float, r: float, p_dot: float, q_dot: float,
                        r_dot: float, dt: float, max_substep: float = 0.01) -> tuple:
    """Advance (u, v, w) by ``dt`` seconds with inputs held constant; plain floats.

    For the simulator's closed-loop vehicle. Each axis takes exponential-Euler
    substeps of at most ``max_substep``: ẋ ≈ F(x_k) + J(x_k)(x − x_k) with J the
    diagonal derivative of the axis' own damping, solved exactly over the substep,
    x_{k+1} = x_k + h φ1(J h) F(x_k), φ1(z) = (e^z − 1)/z (stable for any h on the
    stiff surge). Cross terms (α7 w q, α8 v r) use v, w at the start of the substep.
    Returns the new ``(u, v, w)`` tuple of floats.
    """
    from auvgraph.model.integrator import phi1

    u, v, w = (float(x) for x in uvw)
    a, b, g = model.alpha, model.beta, model.gamma
    lim = model.lateral_limit
    yaw = float(wrap_angle(yaw))
    fu = float(surge_forcing(model, {"r_dot": r_dot, "q_dot": q_dot, "pitch": pitch, "yaw": yaw,
                                     "rpm": rpm}))
    fv = float(sway_forcing(model, {"r_dot": r_dot, "p_dot": p_dot, "p": p, "q": q, "r": r,
                                    "yaw": yaw}))
    fw = float(heave_forcing(model, {"q_dot": q_dot, "q": q, "r": r}))
    lo, hi = _surge_bounds(model)
    n_sub = max(1, int(math.ceil(abs(dt) / max_substep - 1e-9)))
    h = dt / n_sub
    for _ in range(n_sub):
        au = abs(u)
        du = fu + u * (a[3] * u * u + a[4] * au + a[5]) + a[6] * w * q + a[7] * v * r
        ju = 3.0 * a[3] * u * u + 2.0 * a[4] * au + a[5]
        sv = min(max(v, -lim), lim)
        dv = fv + b[2] * sv * abs(sv) + b[3] * v
        jv = (2.0 * b[2] * abs(v) if abs(v) < lim else 0.0) + b[3]
        sw = min(max(w, -lim), lim)
        dw = fw + g[1] * sw * abs(sw) + g[2] * w
        jw = (2.0 * g[1] * abs(w) if abs(w) < lim else 0.0) + g[2]
        u = min(max(u + h * phi1(ju * h) * du, lo), hi)
        v = v + h * phi1(jv * h) * dv
        w = w + h * phi1(jw * h) * dw
    return u, v, w


def simulate_water_velocity(model: HydroModel, inputs: ModelInputs, t_out=None, v0=None,
                            surge_step: float = 0.02, lateral_step: float = 0.05) -> np.ndarray:
    """Body-axes water-relative velocity (u, v, w) (m/s) of eqs 2.9–2.11 at ``t_out``.

    ``t_out`` defaults to ``inputs.t`` (must lie within it; values outside are held).
    ``v0`` is (u, v, w) at ``inputs.t[0]``; by default u starts at the level steady
    surge of the first RPM and pitch and v = w = 0. Method (see the module docstring):
    sway and heave (exact linear part, fixed-point quadratic term) on a
    uniform grid of the input step, at most ``lateral_step`` s (forcing linear
    between nodes); surge by exponential-Euler steps of
    ``surge_step`` s on the step-averaged forcing, with v, w of the lateral solution.
    """
    t_in = np.asarray(inputs.t, dtype=float)
    if len(t_in) < 2:
        raise InsufficientDataError("the model needs at least two input samples")
    t_out = t_in if t_out is None else np.asarray(t_out, dtype=float)
    if v0 is None:
        u0 = float(steady_surge(model, inputs.rpm[0], inputs.pitch[0]))
        v0 = (u0, 0.0, 0.0)
    v0 = tuple(float(x) for x in v0)
    from auvgraph.compiled import c_array
    from auvgraph.model import integrator  # (Numba: imported where it is used, not at start-up)

    a, b, g = model.alpha, model.beta, model.gamma
    lim = model.lateral_limit
    coef = np.array([a[3], a[4], a[5], a[6], a[7], b[2], b[3], g[1], g[2],
                     np.inf if lim is None else lim, *_surge_bounds(model)], dtype=float)
    thrust = thrust_acceleration(model, inputs.rpm)
    n = t_in.shape
    return integrator.water_velocity(c_array(t_in), c_array(surge_forcing(model, inputs) - thrust, n),
                                     c_array(thrust, n), c_array(sway_forcing(model, inputs), n),
                                     c_array(heave_forcing(model, inputs), n), c_array(inputs.q, n),
                                     c_array(inputs.r, n), c_array(np.atleast_1d(t_out)), c_array(v0), coef,
                                     float(surge_step), float(lateral_step))


def model_velocity(model: HydroModel, mission, t_out=None, v0=None) -> np.ndarray:
    """Water-relative body velocity (N, 3) of ``model`` driven by ``mission``'s logs.

    Convenience for the smoothers and baselines: :func:`inputs_from_mission` then
    :func:`simulate_water_velocity` at ``t_out`` (default the IMU times).
    """
    inputs = inputs_from_mission(mission)
    return simulate_water_velocity(model, inputs, t_out=t_out, v0=v0)


def reference_water_velocity(model: HydroModel, inputs: ModelInputs, dt: float = 1e-4,
                             v0=None) -> np.ndarray:
    """Fine reference: classical RK4 at step ``dt`` (default 1e-4 s), at ``inputs.t``.

    Slow (a Python loop of 4 right-hand sides per step; ≈ 10 s of simulated time per
    second): for checking :func:`simulate_water_velocity` on short segments. Inputs are
    linear between samples (RPM held); the thesis integrated with Euler at 1e-4 s.
    """
    t_in = np.asarray(inputs.t, dtype=float)
    n = int(math.ceil((t_in[-1] - t_in[0]) / dt - 1e-9))
    t_fine = t_in[0] + np.arange(2 * n + 1) * (0.5 * (t_in[-1] - t_in[0]) / n)  # with midpoints
    fine = inputs.interpolate(t_fine)
    fu = surge_forcing(model, fine).tolist()
    fv = sway_forcing(model, fine).tolist()
    fw = heave_forcing(model, fine).tolist()
    q, r = fine.q.tolist(), fine.r.tolist()
    a, b, g = model.alpha, model.beta, model.gamma
    lim = model.lateral_limit
    h = 2.0 * (t_fine[1] - t_fine[0])

    def rhs(k, u, v, w):
        sv = min(max(v, -lim), lim)
        sw = min(max(w, -lim), lim)
        return (fu[k] + a[3] * u ** 3 + a[4] * u * abs(u) + a[5] * u + a[6] * w * q[k]
                + a[7] * v * r[k],
                fv[k] + b[2] * sv * abs(sv) + b[3] * v,
                fw[k] + g[1] * sw * abs(sw) + g[2] * w)

    if v0 is None:
        v0 = (float(steady_surge(model, inputs.rpm[0], inputs.pitch[0])), 0.0, 0.0)
    u, v, w = (float(x) for x in v0)
    out = np.empty((n + 1, 3))
    out[0] = (u, v, w)
    for i in range(n):
        k = 2 * i
        k1 = rhs(k, u, v, w)
        k2 = rhs(k + 1, u + 0.5 * h * k1[0], v + 0.5 * h * k1[1], w + 0.5 * h * k1[2])
        k3 = rhs(k + 1, u + 0.5 * h * k2[0], v + 0.5 * h * k2[1], w + 0.5 * h * k2[2])
        k4 = rhs(k + 2, u + h * k3[0], v + h * k3[1], w + h * k3[2])
        u += h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v += h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        w += h / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        out[i + 1] = (u, v, w)
    t_ref = t_fine[::2]
    return np.column_stack([np.interp(t_in, t_ref, out[:, j]) for j in range(3)])
