"""The truth vehicle: a simple autopilot closing the loop around the thesis' 3-DOF
water-relative model.

State (NED nav frame, body axes FRD, Z-Y-X Euler roll φ, pitch θ, yaw ψ)::

    position n, e, d            NED metres
    u, v, w                     water-relative velocity, body axes (m/s)
    φ, θ, ψ and φ̇, θ̇, ψ̇         Euler angles and Euler rates (ψ continuous, not wrapped)
    RPM                         propeller speed (follows its command with a lag)

Equations
---------
* Water-relative velocity: eqs 2.9–2.11 (thesis §2.3) with the vehicle's own
  :class:`~auvgraph.model.parameters.HydroModel` (see :func:`water_acceleration`).
  The body rates p, q, r and their derivatives come from the Euler states by the
  exact kinematics ``ω_b = E(φ, θ) · [φ̇, θ̇, ψ̇]`` and its time derivative.
* Ground velocity (NED): ``ṗ_n = R_nb(φ, θ, ψ) · [u, v, w] + c(d, t)`` (thesis eq 3.1
  rearranged: v_AUV,ground = v_AUV,water + v_water,ground).
* Autopilot (not in the thesis, which takes p, q, r as measured inputs): each Euler
  rate follows a saturated rate command with a first-order lag,

      θ̈ = (clip(k_θ (θ_c − θ), ±q_max) − θ̇) / τ_θ      (likewise ψ with r_max, τ_ψ)
      θ_c = clip(k_z (d − d_c) + k_ż ḋ, ±θ_max) + pitch wobble(t)

  so a depth (or altitude, or pitch) command gives a smooth pitch history with finite
  q̇; the heading loop is the same. Roll follows ``φ_c = k_φr ψ̇`` plus a small wobble.
  The wobbles are sums of three seeded sinusoids (periods 10–60 s) so that pitch and
  yaw oscillate by a degree or two on straight legs, as in the field data (§2.2.2).

Integration: the surge drag D(u) = α4 u³ + α5 u|u| + α6 u is stiff (∂D/∂u ≈ −225 1/s
at 2 m/s, a 4 ms time constant: the reason the thesis used Euler at 1e-4 s, §2.4.3).
The loop uses the IMEX Runge–Kutta scheme ARS(2,2,2) (Ascher, Ruuth & Spiteri 1997,
second order; L-stable implicit part): D(u) and the thrust X_n RPM|RPM| implicit (a
scalar Newton solve in u per stage, the thrust taken at the stage's RPM so that the
fast surge follows its forcing without lag), every other term explicit, at a fixed
step ``dt`` (0.02 s by default, 50 Hz; the fastest non-stiff time constant, the 0.4 s
rate lag, is twenty steps). Halving the step reduces the position and attitude error
about fourfold (second order; checked in ``tests/test_sim_vehicle.py``): at 0.02 s
the trajectory is within ~0.1 mm and 1e-5 rad of a 0.0025 s reference over 30 s,
the surge within 1e-4 m/s RMS (up to 1 mm/s in the step right after an RPM command
step).
The loop runs on Python floats; everything after it (splines, sensors) is vectorised.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline

from auvgraph.frames import rotation_nb_from_euler
from auvgraph.model.hydrodynamics import steady_surge  # the one level steady-surge solver
from auvgraph.sim.currents import CurrentField, Seabed, UniformCurrent

# --- frames ----------------------------------------------------------------------

rotation_nb = rotation_nb_from_euler  # R_nb (body → NED), (N, 3) Euler rows → (N, 3, 3)


def body_rates(euler: np.ndarray, euler_rate: np.ndarray) -> np.ndarray:
    """Body angular rates ω_b = E(φ, θ) · [φ̇, θ̇, ψ̇] (Z-Y-X Euler), (N, 3)."""
    roll, pitch = euler[:, 0], euler[:, 1]
    dr, dp, dy = euler_rate.T
    return np.column_stack([
        dr - dy * np.sin(pitch),
        dp * np.cos(roll) + dy * np.sin(roll) * np.cos(pitch),
        -dp * np.sin(roll) + dy * np.cos(roll) * np.cos(pitch),
    ])


def body_rate_derivatives(euler, euler_rate, euler_acc) -> np.ndarray:
    """d/dt of :func:`body_rates` (ṗ, q̇, ṙ), (N, 3)."""
    r, p = euler[:, 0], euler[:, 1]
    dr, dp, dy = euler_rate.T
    ar, ap, ay = euler_acc.T
    sr, cr, sp, cp = np.sin(r), np.cos(r), np.sin(p), np.cos(p)
    return np.column_stack([
        ar - ay * sp - dy * dp * cp,
        ap * cr - dp * dr * sr + ay * sr * cp + dy * dr * cr * cp - dy * dp * sr * sp,
        -ap * sr - dp * dr * cr + ay * cr * cp - dy * dr * sr * cp - dy * dp * cr * sp,
    ])


def wrap_pi(a: float) -> float:
    """An angle (rad, a float) wrapped to (−π, π]: :func:`auvgraph.frames.wrap_angle` on one float,
    without numpy's per-call cost, for the simulators' right-hand sides (evaluated per step)."""
    return math.pi - (math.pi - a) % (2 * math.pi)


# --- hydrodynamics on floats -----------------------------------------------------

def water_acceleration(model):
    """A float closure ``f(u, v, w, rpm, θ, ψ, p, q, r, ṗ, q̇, ṙ) -> (u̇, v̇, ẇ)``.

    The same equations as :func:`auvgraph.model.hydrodynamics.accelerations` (eqs
    2.9–2.11 with the conventions of :mod:`auvgraph.model.parameters`: thrust
    X_n RPM|RPM|, ψ wrapped to (−π, π], v|v| and w|w| evaluated with v, w saturated
    at ``model.lateral_limit``), written on Python floats for the closed loop; a test
    checks that both agree.
    """
    a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11 = model.alpha
    b1, b2, b3, b4, b5, b6, b7, b8, b9, b10 = model.beta
    g1, g2, g3, g4, g5, g6 = model.gamma
    xn = model.thrust_coefficient
    lim = float(getattr(model, "lateral_limit", 1e9))

    def f(u, v, w, rpm, pitch, yaw, p, q, r, pd, qd, rd):
        psi = wrap_pi(yaw)
        vs = min(max(v, -lim), lim)
        ws = min(max(w, -lim), lim)
        ud = (a1 * rd + a2 * qd + a3 * math.sin(pitch) + a4 * u * u * u + a5 * u * abs(u)
              + a6 * u + a7 * w * q + a8 * v * r + a9 * psi * abs(psi) + a10 * psi + a11
              + xn * rpm * abs(rpm))
        vd = (b1 * rd + b2 * pd + b3 * vs * abs(vs) + b4 * v + b5 * p + b6 * q + b7 * r
              + b8 * psi * abs(psi) + b9 * psi + b10)
        wd = g1 * qd + g2 * ws * abs(ws) + g3 * w + g4 * q + g5 * r + g6
        return ud, vd, wd

    return f


# --- commands --------------------------------------------------------------------

@dataclass(frozen=True)
class Leg:
    """One piece of the vehicle's plan: hold these commands for ``duration`` s.

    Exactly one of ``depth`` (m), ``altitude`` (m above the seabed) or ``pitch``
    (rad, nose up positive) sets the vertical mode. ``heading`` is the yaw command
    (rad, NED), ``rpm`` the propeller command.
    """

    duration: float
    rpm: float
    heading: float
    depth: float | None = None
    altitude: float | None = None
    pitch: float | None = None
    pitch_max: float | None = None   # rad; None: the autopilot's pitch_max (dive angle)
    name: str = ""

    def __post_init__(self) -> None:
        if sum(x is not None for x in (self.depth, self.altitude, self.pitch)) != 1:
            raise ValueError("a Leg needs exactly one of depth, altitude or pitch")
        if self.duration <= 0:
            raise ValueError("a Leg needs a positive duration")


@dataclass(frozen=True)
class AutopilotConfig:
    """Gains and limits of the autopilot (see the module docstring). Angles in rad."""

    pitch_gain: float = 0.8            # 1/s: pitch-rate command per rad of pitch error
    pitch_rate_max: float = math.radians(8.0)
    pitch_rate_tau: float = 0.4        # s
    yaw_gain: float = 0.6
    yaw_rate_max: float = math.radians(10.0)
    yaw_rate_tau: float = 0.5
    depth_gain: float = 0.25           # rad of pitch per m of depth error
    depth_rate_gain: float = 0.5       # rad of pitch per m/s of depth rate
    pitch_max: float = math.radians(25.0)
    roll_per_yaw_rate: float = 0.25    # rad of roll per rad/s of yaw rate
    roll_tau: float = 1.0              # s
    rpm_tau: float = 0.6               # s
    pitch_wobble: float = math.radians(1.0)   # amplitude of each of 3 sinusoids
    yaw_wobble: float = math.radians(1.2)
    roll_wobble: float = math.radians(0.3)


@dataclass(frozen=True)
class InitialState:
    north: float = 0.0
    east: float = 0.0
    depth: float = 0.0
    heading: float = 0.0
    rpm: float = 700.0
    surge: float | None = None   # None: the steady surge at ``rpm``


def wobble_parameters(rng: np.random.Generator, amplitude: float) -> tuple:
    """Three seeded sinusoids (amplitude × U(0.5, 1), periods U(10, 60) s, random phases) as
    (a, ω, φ) triples for :func:`wobble` (the autopilots' attitude wobbles, 3-DOF and 6-DOF)."""
    periods = rng.uniform(10.0, 60.0, 3)
    phases = rng.uniform(0.0, 2 * math.pi, 3)
    amps = amplitude * rng.uniform(0.5, 1.0, 3)
    return tuple((float(a), float(2 * math.pi / T), float(ph)) for a, T, ph in zip(amps, periods, phases))


def wobble(params: tuple, t: float) -> float:
    """Σ a sin(ω t + φ) over :func:`wobble_parameters`' triples (0 for none)."""
    return sum(a * math.sin(om * t + ph) for a, om, ph in params)


def pitch_command(leg: Leg, d: float, vd: float, n: float, e: float, seabed_depth, gain: float,
                  rate_gain: float, pitch_max: float) -> float:
    """The depth autopilot's pitch command θ_c (rad, before the wobble), shared by the 3-DOF and
    6-DOF simulators: the leg's own pitch if it has one, else clip(k_z (d − d_c) + k_ż ḋ, ±θ_max)
    towards its depth d_c, or towards its altitude above ``seabed_depth(n, e)``; the leg's
    ``pitch_max`` replaces ``pitch_max`` where given."""
    if leg.pitch is not None:
        return leg.pitch
    d_c = leg.depth if leg.depth is not None else seabed_depth(n, e) - leg.altitude
    lim = pitch_max if leg.pitch_max is None else leg.pitch_max
    return min(max(gain * (d - d_c) + rate_gain * vd, -lim), lim)


# --- the truth -------------------------------------------------------------------

@dataclass
class VehicleTruth:
    """Samples of the closed-loop truth on the integrator's grid, and C¹ interpolants.

    ``euler`` has a continuous (unwrapped) yaw. Derived quantities at any time come
    from splines, so position, velocity and acceleration (and attitude and body rates)
    are consistent with each other: the NED ground velocity is a C² cubic spline
    through the node values, position its analytic integral, acceleration its
    derivative. (The model's own u̇ at the nodes is not used for the velocity spline:
    the surge is stiff, so u̇ = D(u) + F amplifies the integrator's O(dt²) error in u
    by |∂D/∂u| ≈ 225 s⁻¹.) Attitude is a cubic Hermite spline with the Euler-rate
    states as node derivatives.
    """

    t: np.ndarray
    position: np.ndarray          # (K, 3) NED, from the integrator
    water_velocity: np.ndarray    # (K, 3) body axes
    water_acceleration: np.ndarray
    euler: np.ndarray
    euler_rate: np.ndarray
    euler_acc: np.ndarray
    rpm: np.ndarray
    rpm_rate: np.ndarray
    current: CurrentField
    seabed: Seabed | None = None
    _splines: dict = field(default_factory=dict, repr=False)

    def node_ground_velocity(self) -> np.ndarray:
        """NED ground velocity at the nodes: R_nb · [u, v, w] + c(d, t)."""
        R = rotation_nb(self.euler)
        c = self.current.velocity(self.position[:, 2], self.t)
        return np.einsum("kij,kj->ki", R, self.water_velocity) + c

    def spline(self, name: str):
        if name not in self._splines:
            if name in ("velocity", "position"):
                sv = CubicSpline(self.t, self.node_ground_velocity(), axis=0)
                self._splines["velocity"] = sv
                anti = sv.antiderivative()
                self._splines["position"] = (anti, self.position[0] - anti(self.t[0]))
            elif name == "euler":
                self._splines[name] = CubicHermiteSpline(self.t, self.euler, self.euler_rate, axis=0)
            elif name == "water_velocity":
                self._splines[name] = CubicSpline(self.t, self.water_velocity, axis=0)
            elif name == "rpm":
                self._splines[name] = CubicHermiteSpline(self.t, self.rpm, self.rpm_rate)
            else:
                raise KeyError(name)
        return self._splines[name]

    def position_at(self, t) -> np.ndarray:
        anti, offset = self.spline("position")
        return anti(t) + offset

    def velocity_at(self, t) -> np.ndarray:
        return self.spline("velocity")(t)

    def acceleration_at(self, t) -> np.ndarray:
        return self.spline("velocity")(t, 1)

    def euler_at(self, t) -> np.ndarray:
        return self.spline("euler")(t)

    def euler_rate_at(self, t) -> np.ndarray:
        return self.spline("euler")(t, 1)

    def body_rates_at(self, t) -> np.ndarray:
        return body_rates(self.euler_at(t), self.euler_rate_at(t))

    def water_velocity_at(self, t) -> np.ndarray:
        return self.spline("water_velocity")(t)

    def rpm_at(self, t) -> np.ndarray:
        return self.spline("rpm")(t)

    def specific_force_at(self, t) -> np.ndarray:
        """f_b = R_nbᵀ (a_ned − g_ned), g_ned = [0, 0, 9.81] (a level vehicle at rest
        reads f_z = −9.81)."""
        a = self.acceleration_at(t) - np.array([0.0, 0.0, GRAVITY])
        R = rotation_nb(self.euler_at(t))
        return np.einsum("kji,kj->ki", R, a)


GRAVITY = 9.81

# IMEX Runge–Kutta ARS(2,2,2) (Ascher, Ruuth & Spiteri 1997): the stiff surge drag and
# thrust implicit (L-stable), everything else explicit; second order.
_ARS_GAMMA = 1.0 - 1.0 / math.sqrt(2.0)
_ARS_DELTA = 1.0 - 1.0 / (2.0 * _ARS_GAMMA)


def _current_sampler(current: CurrentField, plan_duration: float, t0: float,
                     depth_max: float, dz: float = 0.1, dt_table: float = 10.0):
    """A fast float (depth, t) → (cn, ce, cd) by bilinear interpolation of a table of
    the field (dz m by dt_table s); only the autopilot sees it, the truth velocities
    are recomputed from the field itself."""
    depths = np.arange(-5.0, depth_max + 10.0, dz)
    if current.time_varying:
        times = np.arange(t0 - dt_table, t0 + plan_duration + 2 * dt_table, dt_table)
    else:
        times = np.array([t0])
    tables = [current.velocity(depths, np.full(depths.size, tt)).tolist() for tt in times]
    z0, nz = float(depths[0]), len(depths)
    t_first, nt = float(times[0]), len(times)

    def sample(z: float, t: float):
        x = (z - z0) / dz
        i = min(max(int(x), 0), nz - 2)
        fz = min(max(x - i, 0.0), 1.0)
        if nt == 1:
            a, b = tables[0][i], tables[0][i + 1]
            return (a[0] + fz * (b[0] - a[0]), a[1] + fz * (b[1] - a[1]), a[2] + fz * (b[2] - a[2]))
        y = (t - t_first) / dt_table
        j = min(max(int(y), 0), nt - 2)
        ft = min(max(y - j, 0.0), 1.0)
        out = []
        for k in range(3):
            lo = tables[j][i][k] + fz * (tables[j][i + 1][k] - tables[j][i][k])
            hi = tables[j + 1][i][k] + fz * (tables[j + 1][i + 1][k] - tables[j + 1][i][k])
            out.append(lo + ft * (hi - lo))
        return tuple(out)

    return sample


def simulate_vehicle(model, plan: list[Leg], *, current: CurrentField | None = None,
                     seabed: Seabed | None = None, initial: InitialState = InitialState(),
                     autopilot: AutopilotConfig = AutopilotConfig(), dt: float = 0.02,
                     rng: np.random.Generator | None = None, t0: float = 0.0) -> VehicleTruth:
    """Fly ``plan`` with the truth vehicle ``model`` (a HydroModel) and return the truth.

    IMEX RK with step ``dt`` (see the module docstring); ``rng`` draws the attitude
    wobbles (None: no wobble). The plan's legs run back to back from ``t0``.
    """
    current = current or UniformCurrent()
    accel = water_acceleration(model)
    ap = autopilot
    if rng is not None:
        wob_p = wobble_parameters(rng, ap.pitch_wobble)
        wob_y = wobble_parameters(rng, ap.yaw_wobble)
        wob_r = wobble_parameters(rng, ap.roll_wobble)
    else:
        wob_p = wob_y = wob_r = ()
    ends = np.cumsum([leg.duration for leg in plan]).tolist()
    total = ends[-1]
    n_steps = int(round(total / dt))
    depth_max = max([leg.depth or 0.0 for leg in plan]
                    + ([seabed.depth0 + 50.0] if seabed is not None else [100.0]))
    sample_current = _current_sampler(current, total, t0, depth_max)
    seabed_depth = seabed.depth_at_float if seabed is not None else None

    kp, qmax, tq = ap.pitch_gain, ap.pitch_rate_max, ap.pitch_rate_tau
    ky, rmax, tr = ap.yaw_gain, ap.yaw_rate_max, ap.yaw_rate_tau
    kz, kzd, thmax = ap.depth_gain, ap.depth_rate_gain, ap.pitch_max
    krr, troll, trpm = ap.roll_per_yaw_rate, ap.roll_tau, ap.rpm_tau

    def rhs(t, y, leg: Leg):
        n, e, d, u, v, w, ph, th, ps, dph, dth, dps, rpm = y
        sph, cph, sth, cth = math.sin(ph), math.cos(ph), math.sin(th), math.cos(th)
        sps, cps = math.sin(ps), math.cos(ps)
        # ground velocity: R_nb [u v w] + current
        cn, ce, cd = sample_current(d, t)
        vn = cps * cth * u + (cps * sth * sph - sps * cph) * v + (cps * sth * cph + sps * sph) * w + cn
        ve = sps * cth * u + (sps * sth * sph + cps * cph) * v + (sps * sth * cph - cps * sph) * w + ce
        vd = -sth * u + cth * sph * v + cth * cph * w + cd
        # autopilot
        th_c = pitch_command(leg, d, vd, n, e, seabed_depth, kz, kzd, thmax) + wobble(wob_p, t)
        ddth = (min(max(kp * (th_c - th), -qmax), qmax) - dth) / tq
        ps_c = leg.heading + wobble(wob_y, t)
        ddps = (min(max(ky * wrap_pi(ps_c - ps), -rmax), rmax) - dps) / tr
        ph_c = krr * dps + wobble(wob_r, t)
        ddph = ((ph_c - ph) / troll - dph) / tq
        drpm = (leg.rpm - rpm) / trpm
        # body rates and their derivatives from the Euler states
        p = dph - dps * sth
        q = dth * cph + dps * sph * cth
        r = -dth * sph + dps * cph * cth
        pd = ddph - ddps * sth - dps * dth * cth
        qd = (ddth * cph - dth * dph * sph + ddps * sph * cth + dps * dph * cph * cth
              - dps * dth * sph * sth)
        rd = (-ddth * sph - dth * dph * cph + ddps * cph * cth - dps * dph * sph * cth
              - dps * dth * cph * sth)
        ud, vdot, wd = accel(u, v, w, rpm, th, ps, p, q, r, pd, qd, rd)
        return (vn, ve, vd, ud, vdot, wd, dph, dth, dps, ddph, ddth, ddps, drpm)

    a4, a5, a6 = model.alpha[3], model.alpha[4], model.alpha[5]
    xn = model.thrust_coefficient

    def damping(u):  # the stiff surge drag D(u) = α4 u³ + α5 u|u| + α6 u and D'(u)
        return a4 * u * u * u + a5 * u * abs(u) + a6 * u, 3 * a4 * u * u + 2 * a5 * abs(u) + a6

    def solve_surge(c, hg, u):  # u = c + hγ D(u) by Newton (g' = 1 − hγ D' ≥ 1)
        for _ in range(8):
            d, dd = damping(u)
            step = (u - c - hg * d) / (1.0 - hg * dd)
            u -= step
            if abs(step) < 1e-13:
                break
        return u

    u0 = initial.surge if initial.surge is not None else float(steady_surge(model, initial.rpm))
    y = [initial.north, initial.east, initial.depth, u0, 0.0, 0.0, 0.0, 0.0,
         initial.heading, 0.0, 0.0, 0.0, initial.rpm]
    states = np.empty((n_steps + 1, 13))
    derivs = np.empty((n_steps + 1, 13))
    h = dt
    hg = h * _ARS_GAMMA
    idx = range(13)
    for k in range(n_steps):
        t = t0 + k * h
        leg = plan[min(bisect.bisect_right(ends, k * h + 1e-9), len(plan) - 1)]
        k1 = rhs(t, y, leg)
        states[k] = y
        derivs[k] = k1
        # implicit part: surge drag and thrust (the thrust at the stage's RPM, which the
        # explicit part gives first), so the fast surge sees its forcing at the stage time
        e1 = list(k1)
        e1[3] -= damping(y[3])[0] + xn * y[12] * abs(y[12])
        y2 = [y[i] + hg * e1[i] for i in idx]
        thrust2 = xn * y2[12] * abs(y2[12])
        y2[3] = solve_surge(y[3] + hg * (e1[3] + thrust2), hg, y[3])
        stiff2 = damping(y2[3])[0] + thrust2
        e2 = list(rhs(t + hg, y2, leg))
        e2[3] -= stiff2
        ynew = [y[i] + h * (_ARS_DELTA * e1[i] + (1.0 - _ARS_DELTA) * e2[i]) for i in idx]
        thrust3 = xn * ynew[12] * abs(ynew[12])
        ynew[3] = solve_surge(ynew[3] + h * (1.0 - _ARS_GAMMA) * stiff2 + hg * thrust3, hg, y2[3])
        y = ynew
    states[n_steps] = y
    derivs[n_steps] = rhs(t0 + n_steps * h, y, plan[-1])
    t = t0 + h * np.arange(n_steps + 1)
    return VehicleTruth(
        t=t, position=states[:, 0:3], water_velocity=states[:, 3:6],
        water_acceleration=derivs[:, 3:6], euler=states[:, 6:9], euler_rate=states[:, 9:12],
        euler_acc=derivs[:, 9:12], rpm=states[:, 12], rpm_rate=derivs[:, 12],
        current=current, seabed=seabed)
