"""A small, exactly consistent synthetic descent for the graph's unit tests and benchmarks.

Not the project's simulator (:mod:`auvgraph.sim`): this builds, with numpy alone, a
mission whose every stream agrees with one analytic truth, so a test failure points
at the graph and not at a vehicle model. The vehicle runs at a constant
water-relative surge speed ``u`` (body axes) on a constant heading, level at the
surface (GPS), pitches nose-down smoothly and descends through a current that
varies linearly with depth, then levels off near the bottom (DVL valid below
``dvl_altitude_m`` altitude). Ground velocity is v = R_nb [u, 0, 0] + c(depth);
the IMU reads f_b = R_nbᵀ (a − g) with g = [0, 0, 9.81] NED and ω_b = [0, θ̇, 0].

Also returns the "model" (a callable t → body water-relative velocity with a
constant bias, the baseline model's dominant error) and the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvgraph.frames import rotation_nb
from auvgraph.io.tables import Manifest, Mission, Table


@dataclass(frozen=True)
class SyntheticDescent:
    """Parameters of :func:`synthetic_descent` (SI units, NED, body FRD)."""

    duration_s: float = 60.0
    surface_s: float = 10.0
    surge_mps: float = 1.6
    heading_rad: float = 0.4
    dive_pitch_rad: float = -0.35
    level_at_s: float = 48.0          # pitch back to level from here
    current_surface: tuple = (0.25, -0.10)   # NED m/s at depth 0
    current_shear: tuple = (0.010, 0.006)    # d c / d depth, (m/s)/m
    bottom_depth_m: float = 26.0
    dvl_altitude_m: float = 8.0
    imu_rate_hz: float = 100.0
    attitude_rate_hz: float = 25.0
    depth_rate_hz: float = 1.0
    gps_rate_hz: float = 1.0
    dvl_rate_hz: float = 1.0
    accel_noise_density: float = 3.5e-3
    gyro_noise_density: float = 3.2e-5
    accel_bias: tuple = (0.004, -0.003, 0.002)
    attitude_sigma: float = 1e-4
    depth_sigma: float = 0.02
    gps_sigma: float = 1.5
    dvl_sigma: float = 0.004
    model_bias_body: tuple = (0.06, 0.01, 0.0)


def _smoothstep(t, t0, t1):
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return s * s * (3 - 2 * s), 6 * s * (1 - s) / (t1 - t0)


def synthetic_descent(params: SyntheticDescent = SyntheticDescent(), seed: int = 0):
    """Return (mission, model_velocity(t) -> (N,3) body, truth dict with t, p, v, current(depth))."""
    p = params
    rng = np.random.default_rng(seed)
    fine_dt = 1e-3
    t = np.arange(0.0, p.duration_s + fine_dt / 2, fine_dt)
    s_down, ds_down = _smoothstep(t, p.surface_s - 2.0, p.surface_s + 4.0)
    s_up, ds_up = _smoothstep(t, p.level_at_s, p.level_at_s + 5.0)
    pitch = p.dive_pitch_rad * (s_down - s_up)
    pitch_rate = p.dive_pitch_rad * (ds_down - ds_up)
    yaw = np.full_like(t, p.heading_rad)
    cp, sp, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    # R_nb = Rz(yaw) Ry(pitch), roll 0; body x axis in NED:
    x_axis = np.column_stack([cy * cp, sy * cp, -sp])
    v_water = p.surge_mps * x_axis
    # integrate depth first (the current depends on it): ḋ = v_water_down (current has no down part)
    ddot = v_water[:, 2]
    depth = np.concatenate([[0.0], np.cumsum(0.5 * (ddot[1:] + ddot[:-1]) * fine_dt)])
    c0, sh = np.asarray(p.current_surface), np.asarray(p.current_shear)
    current = np.column_stack([c0[0] + sh[0] * depth, c0[1] + sh[1] * depth, np.zeros_like(depth)])
    v = v_water + current
    pos = np.vstack([np.zeros(3), np.cumsum(0.5 * (v[1:] + v[:-1]) * fine_dt, axis=0)])
    pos[:, 2] = depth
    acc = np.gradient(v, fine_dt, axis=0)


    def at(rate):
        return np.arange(0, len(t), int(round(1.0 / (rate * fine_dt))))

    g = np.array([0.0, 0.0, 9.81])
    i_imu = at(p.imu_rate_hz)
    Ri = rotation_nb(0.0, pitch[i_imu], yaw[i_imu])
    f_b = np.einsum("kji,kj->ki", Ri, acc[i_imu] - g)
    f_b += np.asarray(p.accel_bias) + rng.normal(0, p.accel_noise_density * np.sqrt(p.imu_rate_hz), f_b.shape)
    w_b = np.column_stack([np.zeros(len(i_imu)), pitch_rate[i_imu], np.zeros(len(i_imu))])
    w_b += rng.normal(0, p.gyro_noise_density * np.sqrt(p.imu_rate_hz), w_b.shape)
    i_att = at(p.attitude_rate_hz)
    n_att = len(i_att)
    i_dep = at(p.depth_rate_hz)
    i_gps = at(p.gps_rate_hz)
    i_gps = i_gps[t[i_gps] < p.surface_s - 2.0]
    i_dvl = at(p.dvl_rate_hz)
    altitude = p.bottom_depth_m - depth[i_dvl]
    valid = (altitude < p.dvl_altitude_m).astype(float)
    Rd = rotation_nb(0.0, pitch[i_dvl], yaw[i_dvl])
    v_dvl_b = np.einsum("kji,kj->ki", Rd, v[i_dvl]) + rng.normal(0, p.dvl_sigma, (len(i_dvl), 3))

    streams = {
        "imu": Table.from_arrays("imu", t=t[i_imu], fx=f_b[:, 0], fy=f_b[:, 1], fz=f_b[:, 2],
                                 wx=w_b[:, 0], wy=w_b[:, 1], wz=w_b[:, 2]),
        "attitude": Table.from_arrays("attitude", t=t[i_att],
                                      roll=rng.normal(0, p.attitude_sigma, n_att),
                                      pitch=pitch[i_att] + rng.normal(0, p.attitude_sigma, n_att),
                                      yaw=yaw[i_att] + rng.normal(0, p.attitude_sigma, n_att)),
        "controls": Table.from_arrays("controls", t=t[i_att], rpm=np.full(n_att, 700.0)),
        "depth": Table.from_arrays("depth", t=t[i_dep], depth=depth[i_dep] + rng.normal(0, p.depth_sigma, len(i_dep))),
        "gps": Table.from_arrays("gps", t=t[i_gps], north=pos[i_gps, 0] + rng.normal(0, p.gps_sigma, len(i_gps)),
                                 east=pos[i_gps, 1] + rng.normal(0, p.gps_sigma, len(i_gps)),
                                 sigma=np.full(len(i_gps), p.gps_sigma)),
        "dvl": Table.from_arrays("dvl", t=t[i_dvl], vx=v_dvl_b[:, 0], vy=v_dvl_b[:, 1], vz=v_dvl_b[:, 2],
                                 altitude=altitude, valid=valid),
        "truth": Table.from_arrays("truth", t=t[i_att], north=pos[i_att, 0], east=pos[i_att, 1],
                                   down=pos[i_att, 2], vn=v[i_att, 0], ve=v[i_att, 1], vd=v[i_att, 2],
                                   roll=np.zeros(n_att), pitch=pitch[i_att], yaw=yaw[i_att]),
    }
    sensors = {"imu": {"accel_noise_density": p.accel_noise_density, "gyro_noise_density": p.gyro_noise_density},
               "depth": {"sigma": p.depth_sigma}, "dvl": {"sigma": p.dvl_sigma},
               "attitude": {"sigma_rpy": [p.attitude_sigma] * 3}}
    manifest = Manifest(name="synthetic-descent", streams={k: f"{k}.csv" for k in streams},
                        description="graph unit-test descent", extra={"sensors": sensors})
    mission = Mission(manifest=manifest, streams=streams)
    bias = np.asarray(p.model_bias_body, dtype=float)

    def model_velocity(tq):
        return np.tile(np.array([p.surge_mps, 0.0, 0.0]) + bias, (len(np.atleast_1d(tq)), 1))

    truth = {"t": t[i_att], "position": pos[i_att], "velocity": v[i_att],
             "current": lambda d: np.column_stack([c0[0] + sh[0] * np.asarray(d), c0[1] + sh[1] * np.asarray(d)])}
    return mission, model_velocity, truth


def resting_hour(rate_hz: float = 100.0) -> Mission:
    """An hour of a vehicle at rest below a surface run: IMU at ``rate_hz`` reading gravity only,
    attitude level, depth ramping to 200 m after 30 s, 30 s of GPS fixes moving north at 1 m/s.

    Big enough to show whether a method's preparation and filter are vectorised (the
    baselines' test and ``benchmarks/vectorised.py``), simple enough that the answer is known:
    free inertial keeps the surface run's 1 m/s."""
    t = np.arange(0.0, 3600.0, 1.0 / rate_hz)
    z = np.zeros_like(t)
    per_s = max(int(round(rate_hz)), 1)
    gps = slice(0, 30 * per_s, per_s)
    streams = {
        "imu": Table.from_arrays("imu", t=t, fx=z, fy=z, fz=z - 9.81, wx=z, wy=z, wz=z),
        "attitude": Table.from_arrays("attitude", t=t[::4], roll=z[::4], pitch=z[::4], yaw=z[::4]),
        "depth": Table.from_arrays("depth", t=t[::per_s], depth=np.minimum(t[::per_s] - 30.0, 200.0).clip(0)),
        "gps": Table.from_arrays("gps", t=t[gps], north=t[gps], east=z[gps], sigma=z[gps] + 2.0),
    }
    return Mission(Manifest("hour", {k: f"{k}.csv" for k in streams}), streams)
