"""Synthetic calm-water identification missions built from the model itself.

For tests and examples of the identification when no simulator mission is at hand
(the full vehicle simulator is :mod:`auvgraph.sim`). The attitude follows the thesis'
identification manoeuvres in shortened form (§2.5.1): a yaw zig-zag, a pitch
zig-zag and RPM steps, as smooth Euler-angle histories; body rates follow from the
Z-Y-X kinematics; the water-relative velocity is :func:`simulate_water_velocity` of
the "true" model; the IMU specific force is

    f = v̇_body + ω × v − R_nbᵀ g     (g = [0, 0, 9.81] NED; level and at rest fz = −9.81)

and the DVL (calm water: ground velocity = water velocity) is sampled at ``dvl_hz``.
Noise levels are arguments (1-σ); randomness only from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

import numpy as np

from auvgraph.frames import rotation_nb_from_euler
from auvgraph.io.tables import Manifest, Mission, Table
from auvgraph.model.hydrodynamics import ModelInputs, accelerations, simulate_water_velocity
from auvgraph.model.parameters import HydroModel

GRAVITY = 9.81


def _smooth_square(t, period, amplitude, sharpness=4.0):
    """A zig-zag command smoothed to a tanh square wave, its first and second derivative."""
    w = 2 * np.pi / period
    s = np.sin(w * t)
    x = amplitude * np.tanh(sharpness * s) / np.tanh(sharpness)
    sech2 = 1.0 / np.cosh(sharpness * s) ** 2
    k = amplitude * sharpness / np.tanh(sharpness)
    dx = k * sech2 * w * np.cos(w * t)
    ddx = k * (-2 * sharpness * sech2 * np.tanh(sharpness * s) * (w * np.cos(w * t)) ** 2
               - sech2 * w * w * s)
    return x, dx, ddx


def manoeuvre_inputs(duration: float = 240.0, rate_hz: float = 100.0, rpm_levels=None,
                     rpm_step_s: float = 20.0, yaw_amplitude: float = np.radians(35),
                     pitch_amplitude: float = np.radians(15), yaw0: float = 0.3,
                     seed: int = 0):
    """Euler angles, their rates and accelerations and the RPM of a shortened ID run.

    Thirds of ``duration``: yaw zig-zag (period 40 s), pitch zig-zag (30 s) with a slow
    yaw drift, RPM steps through ``rpm_levels`` every ``rpm_step_s`` s (the RPM also
    varies slowly during the first two thirds so that the drag terms are excited).
    Returns ``(t, euler (N,3), euler_rate, euler_acc, rpm)``.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * rate_hz)) + 1) / rate_hz
    third = duration / 3.0
    yaw_zz, dyaw_zz, ddyaw_zz = _smooth_square(t, 40.0, yaw_amplitude)
    pitch_zz, dpitch_zz, ddpitch_zz = _smooth_square(t, 30.0, pitch_amplitude)
    win1 = _window(t, 0.0, third)
    win2 = _window(t, third, 2 * third)
    yaw = yaw0 + yaw_zz * win1[0] + 0.002 * t
    dyaw = dyaw_zz * win1[0] + yaw_zz * win1[1] + 0.002
    ddyaw = ddyaw_zz * win1[0] + 2 * dyaw_zz * win1[1] + yaw_zz * win1[2]
    pitch = pitch_zz * win2[0]
    dpitch = dpitch_zz * win2[0] + pitch_zz * win2[1]
    ddpitch = ddpitch_zz * win2[0] + 2 * dpitch_zz * win2[1] + pitch_zz * win2[2]
    phase = rng.uniform(0, 2 * np.pi)
    roll = np.radians(2.0) * np.sin(2 * np.pi * t / 7.0 + phase)
    droll = np.radians(2.0) * 2 * np.pi / 7.0 * np.cos(2 * np.pi * t / 7.0 + phase)
    ddroll = -np.radians(2.0) * (2 * np.pi / 7.0) ** 2 * np.sin(2 * np.pi * t / 7.0 + phase)
    levels = np.asarray(rpm_levels if rpm_levels is not None
                        else (450, 550, 650, 750, 850, 975, 700, 525, 825), dtype=float)
    rpm = 700.0 + 150.0 * np.sin(2 * np.pi * t / 50.0)
    late = t >= 2 * third
    k = ((t[late] - 2 * third) // rpm_step_s).astype(int) % len(levels)
    rpm[late] = levels[k]
    euler = np.column_stack([roll, pitch, yaw])
    return (t, euler, np.column_stack([droll, dpitch, dyaw]),
            np.column_stack([ddroll, ddpitch, ddyaw]), rpm)


def _window(t, t0, t1, ramp=5.0):
    """A smooth 0→1→0 window over [t0, t1] with cosine ramps; value and two derivatives."""
    x = np.zeros_like(t)
    dx = np.zeros_like(t)
    ddx = np.zeros_like(t)
    for a, sign in ((t0, 1.0), (t1 - ramp, -1.0)):
        s = np.clip((t - a) / ramp, 0.0, 1.0)
        inside = (t > a) & (t < a + ramp)
        x += sign * 0.5 * (1 - np.cos(np.pi * s))
        dx += sign * np.where(inside, 0.5 * np.pi / ramp * np.sin(np.pi * s), 0.0)
        ddx += sign * np.where(inside, 0.5 * (np.pi / ramp) ** 2 * np.cos(np.pi * s), 0.0)
    return x, dx, ddx


def _body_rates(euler, rate, acc):
    roll, pitch = euler[:, 0], euler[:, 1]
    dr, dp, dy = rate.T
    ar, ap, ay = acc.T
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    w = np.column_stack([dr - dy * sp, dp * cr + dy * sr * cp, -dp * sr + dy * cr * cp])
    wd = np.column_stack([
        ar - ay * sp - dy * dp * cp,
        ap * cr - dp * dr * sr + ay * sr * cp + dy * dr * cr * cp - dy * dp * sr * sp,
        -ap * sr - dp * dr * cr + ay * cr * cp - dy * dr * sr * cp - dy * dp * cr * sp])
    return w, wd


def synthetic_id_mission(model: HydroModel, duration: float = 240.0, seed: int = 0,
                         imu_hz: float = 100.0, dvl_hz: float = 1.0,
                         accel_noise: float = 0.02, gyro_noise: float = 2e-4,
                         dvl_noise: float = 0.004, name: str = "synthetic-id",
                         current_ned=(0.0, 0.0, 0.0), **manoeuvre) -> Mission:
    """A calm-water identification mission of ``model`` (see the module docstring).

    ``current_ned`` (m/s) adds a uniform current: the DVL then measures
    water-relative velocity plus the current in body axes (for calibration tests).
    The true parameters are in ``manifest.extra["simulation"]["vehicle"]``.
    """
    rng = np.random.default_rng(seed)
    t, euler, rate, acc, rpm = manoeuvre_inputs(duration, imu_hz, seed=seed, **manoeuvre)
    omega, omega_dot = _body_rates(euler, rate, acc)
    inputs = ModelInputs(t=t, rpm=rpm, roll=euler[:, 0], pitch=euler[:, 1], yaw=euler[:, 2],
                         p=omega[:, 0], q=omega[:, 1], r=omega[:, 2], p_dot=omega_dot[:, 0],
                         q_dot=omega_dot[:, 1], r_dot=omega_dot[:, 2])
    uvw = simulate_water_velocity(model, inputs)
    uvw_dot = accelerations(model, uvw, inputs)
    R = rotation_nb_from_euler(euler)
    current_body = np.einsum("nji,j->ni", R, np.asarray(current_ned, dtype=float))
    # d/dt of R_nbᵀ c for a constant NED current c is −ω × (R_nbᵀ c).
    ground = uvw + current_body
    ground_dot = uvw_dot - np.cross(omega, current_body)
    g_body = np.einsum("nji,j->ni", R, np.array([0.0, 0.0, GRAVITY]))
    f = ground_dot + np.cross(omega, ground) - g_body
    f = f + rng.normal(0.0, accel_noise, f.shape)
    gyro = omega + rng.normal(0.0, gyro_noise, omega.shape)
    v_ned = np.einsum("nij,nj->ni", R, ground)
    dt = np.diff(t)[:, None]
    pos = np.vstack([np.zeros((1, 3)), np.cumsum(0.5 * (v_ned[1:] + v_ned[:-1]) * dt, axis=0)])
    pos[:, 2] += 5.0
    k_dvl = np.arange(0, len(t), max(1, int(round(imu_hz / dvl_hz))))
    dvl = ground[k_dvl] + rng.normal(0.0, dvl_noise, (len(k_dvl), 3))
    streams = {
        "imu": Table.from_arrays("imu", t=t, fx=f[:, 0], fy=f[:, 1], fz=f[:, 2], wx=gyro[:, 0],
                                 wy=gyro[:, 1], wz=gyro[:, 2]),
        "attitude": Table.from_arrays("attitude", t=t, roll=euler[:, 0], pitch=euler[:, 1],
                                      yaw=np.pi - np.mod(np.pi - euler[:, 2], 2 * np.pi)),
        "controls": Table.from_arrays("controls", t=t, rpm=rpm),
        "depth": Table.from_arrays("depth", t=t, depth=pos[:, 2]),
        "dvl": Table.from_arrays("dvl", t=t[k_dvl], vx=dvl[:, 0], vy=dvl[:, 1], vz=dvl[:, 2],
                                 altitude=np.full(len(k_dvl), 10.0), valid=np.ones(len(k_dvl))),
        "truth": Table.from_arrays("truth", t=t, north=pos[:, 0], east=pos[:, 1], down=pos[:, 2],
                                   vn=v_ned[:, 0], ve=v_ned[:, 1], vd=v_ned[:, 2],
                                   roll=euler[:, 0], pitch=euler[:, 1], yaw=euler[:, 2]),
    }
    manifest = Manifest(name=name, streams={k: f"{k}.csv" for k in streams},
                        description="synthetic calm-water identification run (auvgraph.model.synthetic)",
                        extra={"simulation": {"generator": "auvgraph.model.synthetic", "seed": seed,
                                              "vehicle": {"alpha": list(model.alpha),
                                                          "beta": list(model.beta),
                                                          "gamma": list(model.gamma),
                                                          "thrust_coefficient": model.thrust_coefficient}}})
    return Mission(manifest=manifest, streams=streams)
