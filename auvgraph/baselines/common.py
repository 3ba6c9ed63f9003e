"""What the thesis pipeline and the comparison filters share: time grid, INS accelerations, start state.

Every baseline follows the same steps (thesis §5.3, Figure 5.3):

1. **Time grid.** The filter runs at the thesis' INS rate, 25 Hz (Δt = 0.04 s,
   §5.2.1), because its process noise Q = 1e-8·I is per step (§5.3.4). The grid
   starts at the start of the descent t_d (below) and ends at the end of the IMU
   and attitude logs.
2. **INS accelerations.** From the specific force f (body axes) and the attitude,
   the body-axes acceleration over ground is a_b = f + R_nbᵀ g with
   g = [0, 0, 9.81] NED (a level vehicle at rest reads f = [0, 0, −9.81], a_b = 0).
   It is averaged over each 0.04 s grid interval (the IMU may log faster than
   25 Hz), optionally cleaned by the thesis' OR gate on body x and y
   (:func:`factors.imu.or_gate`, §5.3.3), and rotated to NED: a_n = R_nb a_b.
   The gate compares each sample with the last accepted one, so as the thesis
   states it, one accepted spike (or a genuine step above 0.25 m/s²) is held for
   the rest of the mission: on the simulated Tamar missions that happened and
   rejected 99.5 % of the samples. We therefore re-accept a sample after
   ``or_max_hold`` = 12 rejections in a row (0.48 s), far longer than any spike.
3. **The filter's frame.** The thesis writes the filter of eqs 5.4–5.5 in surge and
   sway, u, v. Here its two horizontal axes are **NED north and east**: the state
   [u̇, v̇, u, v] is [a_N, a_E, v_N, v_E], and aiding velocities given in body axes
   (model, water track, DVL) are rotated to NED with the attitude before fusion.
   Reason: in body axes the derivative of the velocity is a_b − ω × v_b, a
   transport term F cannot represent, so a turning vehicle would be filtered
   wrongly; in NED the state's derivative is exactly the INS acceleration. For a
   straight descent at constant attitude and equal σ on both axes the two
   formulations give the same velocity (the gain commutes with the rotation), so
   the thesis' results carry over. The aiding σ is therefore one value for both
   horizontal axes (:class:`BaselineConfig`).
4. **Position.** North and east are the trapezoid integral of the filtered NED
   velocity from the start position; down is the depth sensor interpolated to the
   grid, and v_D its time derivative (central differences). The thesis fuses only
   u, v and has no position covariance: the sigma columns are NaN.
5. **Start state from the surface GPS** (:func:`surface_start`). The start of the
   descent t_d is the time of the last GPS fix before the depth first exceeds
   ``dive_depth_m``. With the fixes p_i of the last ``surface_window_s`` seconds
   (t_i ≤ t_d) and the INS displacement D(t_i) relative to t_d (double integral of
   the NED acceleration), each axis is fitted by weighted least squares

       p_i = p_d + v_d (t_i − t_d) + D(t_i),      weights 1 / σ_i²,

   i.e. p_d is the (weighted) mean of the surface fixes, each carried to t_d by
   the vehicle's own motion (fixes more than 4 σ off the fit are dropped and the
   fit repeated, against GPS outliers), and v_d is the GPS-derived ground velocity at the
   start of the descent (the thesis' "GPS-aided INS" initial condition, §5.3.4).
   The INS used here is the OR-gated one for every method, so that all methods
   start from the same state. The filter starts from x0 = [a_N, a_E, v_d], a the
   median gated NED acceleration over the last second before t_d (one sample may
   be an outlier), with P0 of :func:`initial_covariance`.

After bottom lock the descent methods (thesis, model-aided, water-track) switch
to the DVL bottom track where it is valid, as a vehicle would (and as the thesis
assumes: "once the AUV ... has acquired the DVL bottom-lock, the accuracy of the
INS localisation solution will be maintained", §5.1), so the final error is the
descent's error carried to the end of the mission. ``unaided`` never uses it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from auvgraph import events
from auvgraph.baselines.kalman import THESIS_PROCESS_NOISE, fuse
from auvgraph.errors import InsufficientDataError
from auvgraph.frames import interpolate_euler, rotation_nb
from auvgraph.graph.config import sensor_fields
from auvgraph.io.tables import CURRENT_COLUMNS, TRAJECTORY_COLUMNS, Table
from factors.imu import or_gate as thesis_or_gate

GRAVITY_NED = np.array([0.0, 0.0, 9.81])


@dataclass(frozen=True)
class BaselineConfig:
    """Settings of the baselines, with the thesis' values and where they come from.

    Sigmas are 1-σ, SI units; a mission's manifest ``sensors`` block overrides the
    sensor ones (see :func:`config_for_mission`).
    """

    filter_rate_hz: float = 25.0        # thesis INS log rate (§5.2.1); Q is per step
    process_noise: float = THESIS_PROCESS_NOISE  # Q = 1e-8 I (§5.3.4)
    sigma_ins: float = 0.025            # σ_INS, m/s², when not from the sensors (fallback, §5.3.3 fluctuation)
    sigma_ins_from_sensors: bool = True   # σ_INS from the manifest's imu/attitude noise (ins_sigma_from_sensors)
    sigma_model: float | None = None    # σ of the model velocity; None: the model's velocity_rms
    sigma_model_default: float = 0.13   # Table 2.4 surge RMS of the baseline (used if the model has none)
    sigma_water_track: float = 0.3      # Table 2.1 DVL water-track aided INS, m/s
    sigma_current_prior: float = 0.0    # m/s added (in quadrature) to water-relative aiding used as ground velocity
    sigma_dvl: float = 0.004            # Table 5.1 bottom track, m/s ...
    sigma_dvl_fraction: float = 0.002   # ... or 0.2 % of the velocity, whichever is larger
    sigma_v0: float = 0.05              # GPS-aided INS velocity at the start (Table 2.1)
    or_threshold: float = 0.25          # OR gate, m/s² between 0.04 s samples (§5.3.3)
    or_max_hold: int | None = 12        # re-accept after this many rejections in a row (0.48 s)
    dive_depth_m: float = 1.0           # depth that marks the dive
    surface_window_s: float = 20.0      # GPS fixes used for the start state
    flow_threshold: float = 0.001       # Algorithm 1 step limit, m/s per step (§5.3.5)
    flow_step_s: float = 0.04           # ... the "step": one 25 Hz sample (0.03 m of depth at 25°)
    layer_thickness_m: float = 1.0      # depth bins of currents.csv
    output_rate_hz: float = 5.0         # rows of trajectory.csv (the filter runs at filter_rate_hz)
    dvl_after_lock: bool = True         # descent methods use the bottom track after lock
    initial_covariance: str = "steady-state"  # P0: "steady-state" or "gps" (initial_covariance())
    sigma_ins_source: str = "config"    # set by config_for_mission: "sensors", "fallback" or "config"


def config_for_mission(mission, base: BaselineConfig | None = None) -> BaselineConfig:
    """``base`` with the sensor sigmas of the manifest's ``sensors`` block where given.

    The block is read as the graph reads it (:func:`auvgraph.graph.config.sensor_fields`):
    ``water_track.sigma``, ``dvl.sigma``, ``dvl.sigma_fraction``; with
    ``base.sigma_ins_from_sensors`` (the default) also ``imu.accel_noise_density``
    and the roll / pitch sigmas of ``attitude`` for σ_INS (:func:`ins_sigma_from_sensors`).

    σ_INS, the one reading here that is ours: the thesis defines σ²_INS as "the
    variance of INS acceleration measurements" in R, "the measurement noise
    matrix" (§5.3.4), and gives no value. We read it as what it says, the noise
    of one 25 Hz acceleration sample from the sensor specification
    (0.0051 m/s² for the simulated unit), chosen from the definition of R before
    its effect on the results was measured. Without an ``imu.accel_noise_density``
    in the manifest σ_INS falls back to ``base.sigma_ins`` = 0.025 m/s², the mean
    step-to-step change of the measured acceleration of §5.3.3 (the vehicle's own
    motion, an upper bound on the white noise), and ``sigma_ins_source`` says
    "fallback" (the baselines write it, with a note, into summary.json).
    ``BaselineConfig(sigma_ins_from_sensors=False)`` always uses ``base.sigma_ins``.

    What the sensor σ_INS changes (measured, ``python -m benchmarks.thesis_ordering``):
    the block-3 filter gives up a constant current offset with a half-time of
    ~16 s instead of ~4 s, so it keeps the surface current through a Tamar
    descent, as the thesis' "higher weight" on the INS (§5.3.2) asks; and every
    filter that fuses the raw INS (water-track, unaided) now follows its outliers
    more closely (the thesis fused those two with the raw INS, :mod:`.comparison`).
    """
    base = base or BaselineConfig()
    fields = sensor_fields(dict(getattr(mission.manifest, "extra", {}).get("sensors", {}) or {}))
    changes = {name: fields[key] for name, key in (("sigma_water_track", "water_track_sigma"),
                                                   ("sigma_dvl", "dvl_sigma"),
                                                   ("sigma_dvl_fraction", "dvl_sigma_fraction"))
               if key in fields}
    if base.sigma_ins_from_sensors:
        if "accel_noise_density" in fields:
            tilt = max(fields["attitude_sigma_rpy"][:2]) if "attitude_sigma_rpy" in fields else 0.0
            changes["sigma_ins"] = ins_sigma_from_sensors(fields["accel_noise_density"], base.filter_rate_hz, tilt)
            changes["sigma_ins_source"] = "sensors"
        else:
            changes["sigma_ins_source"] = "fallback"
    else:
        changes["sigma_ins_source"] = "config"
    return replace(base, **changes)


def sigma_ins_summary(config: BaselineConfig) -> dict:
    """summary.json fields saying which σ_INS the filter used (and a note on the fallback)."""
    out = {"sigma_ins_mps2": float(config.sigma_ins), "sigma_ins_source": config.sigma_ins_source}
    if config.sigma_ins_source == "fallback":
        out["notes"] = [f"sigma_INS = {config.sigma_ins:g} m/s^2 (fallback, the thesis' step-to-step "
                        "acceleration fluctuation of section 5.3.3): the mission's sensors block gives no "
                        "imu.accel_noise_density"]
    return out


def ins_sigma_from_sensors(accel_noise_density: float, filter_rate_hz: float,
                           tilt_sigma: float = 0.0) -> float:
    """σ_INS of R (eq 5.5) from the sensor specification, m/s² per filter step.

    The thesis defines σ²_INS as "the variance of INS acceleration measurements"
    in R, "the measurement noise matrix" (§5.3.4), and gives no value. It is the
    error of one filter-step acceleration sample, not the vehicle's own
    step-to-step fluctuation of §5.3.3 (0.025 m/s², the motion the OR threshold
    is built on, which the filter must follow rather than average away). The INS
    samples averaged over one step of 1/f_filter carry white noise of density N
    (m/s²/√Hz) as σ = N·√f_filter whatever the IMU rate; a tilt error σ_tilt
    (rad, white per attitude sample) leaks gravity into the horizontal as
    g·σ_tilt. They add in quadrature. A constant accelerometer bias is not white
    noise and has no place in R (the thesis' filter has no bias state).
    """
    white = float(accel_noise_density) * float(np.sqrt(filter_rate_hz))
    return float(np.hypot(white, GRAVITY_NED[2] * float(tilt_sigma)))


# --- rotations ---------------------------------------------------------------------------
rotation_body_to_ned = rotation_nb  # R_nb (N, 3, 3) of Z-Y-X Euler angles: v_ned = R_nb v_body


def body_to_ned(R_nb: np.ndarray, v_body: np.ndarray) -> np.ndarray:
    """Rotate (N, 3) body-axes vectors to NED."""
    return np.einsum("nij,nj->ni", R_nb, v_body)


def body_acceleration(specific_force: np.ndarray, R_nb: np.ndarray) -> np.ndarray:
    """a_b = f + R_nbᵀ g (body axes, m/s²): the INS acceleration over ground."""
    return specific_force + np.einsum("nji,j->ni", R_nb, GRAVITY_NED)


def attitude_at(mission, t: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw of the mission's attitude.csv at ``t`` (yaw unwrapped)."""
    att = mission.attitude
    return interpolate_euler(att.t, att["roll"], att["pitch"], att["yaw"], t)


def bin_average(t_samples: np.ndarray, values: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Mean of the samples within half a grid step of each grid time; interpolated where none.

    values (M, K) -> (N, K). ``grid`` is uniform.
    """
    values = np.asarray(values, dtype=float).reshape(len(t_samples), -1)
    n = len(grid)
    if n == 1:
        return np.array([[np.interp(grid[0], t_samples, c) for c in values.T]])
    dt = grid[1] - grid[0]
    k = np.floor((t_samples - grid[0]) / dt + 0.5).astype(np.int64)
    inside = (k >= 0) & (k < n)
    k, vals = k[inside], values[inside]
    counts = np.bincount(k, minlength=n)
    out = np.empty((n, values.shape[1]))
    have = counts > 0
    for j in range(values.shape[1]):
        sums = np.bincount(k, weights=vals[:, j], minlength=n)
        col = np.full(n, np.nan)
        col[have] = sums[have] / counts[have]
        col[~have] = np.interp(grid[~have], t_samples, values[:, j])
        out[:, j] = col
    return out


# --- the grid and the INS ------------------------------------------------------------------
@dataclass
class DescentData:
    """Everything a baseline needs on its filter grid (NED unless said otherwise)."""

    t: np.ndarray                 # (N,) grid times, t[0] = t_d
    dt: float
    R_nb: np.ndarray              # (N, 3, 3)
    acc_body: np.ndarray          # (N, 3) a_b, OR-gated when asked
    acc_ned: np.ndarray           # (N, 3) R_nb a_b
    rejected: np.ndarray          # (N,) bool, samples the OR gate rejected
    depth: np.ndarray             # (N,) depth sensor interpolated
    start_position: np.ndarray    # (2,) north, east at t_d
    start_velocity: np.ndarray    # (2,) ground velocity at t_d
    start_acceleration: np.ndarray  # (2,) NED acceleration at t_d (median of the last second)
    start_velocity_sigma: float   # its 1-σ: max(σ_v0, the fit's σ)
    surface_window: tuple[float, float]
    t_lock: float | None          # first valid bottom-track sample after t_d


def descent_start(mission, config: BaselineConfig) -> float:
    """t_d at ``config.dive_depth_m`` (:func:`auvgraph.events.descent_start`)."""
    return events.descent_start(mission, config.dive_depth_m)


def _ins_acceleration(mission, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_nb on the grid, body acceleration averaged onto the grid)."""
    imu = mission.imu
    att_imu = attitude_at(mission, imu.t)
    R_imu = rotation_body_to_ned(att_imu[:, 0], att_imu[:, 1], att_imu[:, 2])
    a_body = body_acceleration(imu.as_array("fx", "fy", "fz"), R_imu)
    att = attitude_at(mission, grid)
    return rotation_body_to_ned(att[:, 0], att[:, 1], att[:, 2]), bin_average(imu.t, a_body, grid)


def prepare_descent(mission, config: BaselineConfig, or_gate: bool) -> DescentData:
    """Grid, INS accelerations (OR-gated if ``or_gate``), depth and the GPS start state."""
    for stream in ("imu", "attitude", "depth"):
        if not mission.has(stream) or len(mission.streams[stream]) < 2:
            raise InsufficientDataError(f"mission {mission.name} has too few {stream} samples")
    t_d = descent_start(mission, config)
    t_end = min(mission.imu.t[-1], mission.attitude.t[-1])
    dt = 1.0 / config.filter_rate_hz
    window0 = max(t_d - config.surface_window_s, mission.imu.t[0], mission.attitude.t[0])
    if t_end - t_d < 2 * dt:
        raise InsufficientDataError(f"mission {mission.name}: no IMU data after the descent start")
    # One grid from the start of the surface window; the descent part starts at t_d.
    n_pre = int(np.floor((t_d - window0) / dt))
    n_post = int(np.floor((t_end - t_d) / dt + 1e-9))
    full = t_d + dt * np.arange(-n_pre, n_post + 1)
    R_full, a_raw = _ins_acceleration(mission, full)
    a_gated, rejected = thesis_or_gate(a_raw, threshold=config.or_threshold, axes=(0, 1),
                                       max_hold=config.or_max_hold)
    # The start state is the same for every method: from the gated INS (module docstring, 5).
    start_pos, start_vel, start_vel_sigma = surface_start(
        mission, full[: n_pre + 1], body_to_ned(R_full[: n_pre + 1], a_gated[: n_pre + 1])[:, :2], t_d)
    # Initial acceleration state: median of the gated NED acceleration over the last second
    # (a single sample may be an outlier, and the steady-state P0 would trust it for ~10 s).
    last = slice(max(0, n_pre + 1 - int(round(1.0 / dt))), n_pre + 1)
    start_acc = np.median(body_to_ned(R_full[last], a_gated[last])[:, :2], axis=0)
    if not or_gate:
        rejected = np.zeros(len(full), dtype=bool)
    a_full = a_gated if or_gate else a_raw
    acc_ned_full = body_to_ned(R_full, a_full)
    sl = slice(n_pre, None)
    t = full[sl]
    return DescentData(
        t=t, dt=dt, R_nb=R_full[sl], acc_body=a_full[sl], acc_ned=acc_ned_full[sl],
        rejected=rejected[sl], depth=np.interp(t, mission.depth.t, mission.depth["depth"]),
        start_position=start_pos, start_velocity=start_vel, start_acceleration=start_acc,
        start_velocity_sigma=max(config.sigma_v0, start_vel_sigma),
        surface_window=(float(full[0]), t_d), t_lock=events.bottom_lock_time(mission, t_d))


def surface_start(mission, t_pre: np.ndarray, acc_pre: np.ndarray,
                  t_d: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Position and ground velocity (north, east) at t_d from the surface fixes (module docstring, 5).

    Also returns the 1-σ of the fitted velocity (from the fixes' σ, per axis).

    ``t_pre`` is the grid from the start of the surface window to t_d (last
    element), ``acc_pre`` the NED horizontal INS acceleration on it.
    """
    gps = mission.gps
    use = (gps.t >= t_pre[0] - 1e-9) & (gps.t <= t_d + 1e-9)
    if use.sum() < 2:
        raise InsufficientDataError(
            f"mission {mission.name}: fewer than two GPS fixes before the descent start at t = {t_d:.1f} s")
    tf = gps.t[use]
    fixes = np.column_stack([gps["north"][use], gps["east"][use]])
    sigma = np.where(gps["sigma"][use] > 0, gps["sigma"][use], 1.0)
    # D(t) relative to t_d: integrate backwards from t_d (D(t_d) = 0, Ḋ(t_d) = 0).
    if len(t_pre) >= 2:
        dt = t_pre[1] - t_pre[0]
        vel = _cumtrapz(acc_pre, dt)
        vel -= vel[-1]
        disp = _cumtrapz(vel, dt)
        disp -= disp[-1]
        D = np.column_stack([np.interp(tf, t_pre, disp[:, j]) for j in (0, 1)])
    else:
        D = np.zeros_like(fixes)
    tau = tf - t_d
    A = np.column_stack([np.ones_like(tau), tau]) / sigma[:, None]
    b = (fixes - D) / sigma[:, None]
    use = np.ones(len(tau), dtype=bool)
    for _ in range(3):  # drop fixes more than 4 σ off the line (GPS outliers), refit
        sol, *_ = np.linalg.lstsq(A[use], b[use], rcond=None)
        normalised = np.linalg.norm(A @ sol - b, axis=1)
        keep = normalised <= max(4.0, 3.0 * float(np.median(normalised[use])))
        if keep.sum() < 2 or np.array_equal(keep, use):
            break
        use = keep
    velocity_sigma = float(np.sqrt(np.linalg.inv(A[use].T @ A[use])[1, 1]))
    return sol[0], sol[1], velocity_sigma


def _cumtrapz(y: np.ndarray, dt: float) -> np.ndarray:
    """Cumulative trapezoid integral along axis 0, starting at 0."""
    out = np.zeros_like(y, dtype=float)
    out[1:] = np.cumsum(0.5 * dt * (y[1:] + y[:-1]), axis=0)
    return out


# --- aiding --------------------------------------------------------------------------------
def stream_velocity_ned(mission, stream: str, data: DescentData) -> tuple[np.ndarray, np.ndarray]:
    """A body-axes velocity stream (dvl or water_track) on the grid, in NED (N, 3), and its validity.

    Each grid time takes the nearest earlier valid sample if it is at most one
    sample interval old (the DVL logs at 0.5–2 Hz); elsewhere NaN / invalid.
    """
    table = mission.streams[stream]
    ok = table["valid"] > 0.5
    vel_body = np.full((len(data.t), 3), np.nan)
    valid = np.zeros(len(data.t), dtype=bool)
    if ok.sum() == 0:
        return vel_body, valid
    ts = table.t[ok]
    vs = table.as_array("vx", "vy", "vz")[ok]
    interval = float(np.median(np.diff(table.t))) if len(table) > 1 else 1.0
    j = np.searchsorted(ts, data.t + 1e-9, side="right") - 1
    fresh = (j >= 0)
    age = np.where(fresh, data.t - ts[np.clip(j, 0, None)], np.inf)
    valid = fresh & (age <= 1.5 * interval)
    vel_body[valid] = vs[j[valid]]
    out = np.full_like(vel_body, np.nan)
    out[valid] = body_to_ned(data.R_nb[valid], vel_body[valid])
    return out, valid


def dvl_sigma(config: BaselineConfig, vel_ned: np.ndarray) -> np.ndarray:
    """σ of the bottom track: max(σ_dvl, fraction·|v|) (Table 5.1), (N,)."""
    speed = np.linalg.norm(np.nan_to_num(vel_ned), axis=1)
    return np.maximum(config.sigma_dvl, config.sigma_dvl_fraction * speed)


def water_relative_sigma(sigma: float, config: BaselineConfig) -> float:
    """σ of a water-relative velocity used as ground velocity: sqrt(σ² + σ²_current,prior)."""
    return float(np.hypot(sigma, config.sigma_current_prior))


def model_sigma(model, config: BaselineConfig) -> float:
    """σ of the model's horizontal velocity: config, else the model's surge fit RMS, else 0.13."""
    if config.sigma_model is not None:
        return float(config.sigma_model)
    rms = getattr(model, "velocity_rms", None)
    if rms:
        return float(rms[0])
    return config.sigma_model_default


def model_velocity_body(mission, model, t: np.ndarray) -> np.ndarray:
    """Block 1: the model's water-relative velocity (body axes, (N, 3)) at ``t``.

    ``model`` is a :class:`auvgraph.model.parameters.HydroModel` (simulated with
    :func:`auvgraph.model.hydrodynamics.model_velocity` from the mission's logs), or
    any callable ``t -> (N, 3)`` body velocity (a seam for tests and other models).
    """
    if callable(model):
        return np.asarray(model(t), dtype=float).reshape(len(t), 3)
    from auvgraph.model.hydrodynamics import model_velocity

    return model_velocity(model, mission, t_out=t)


def model_velocity_ned(mission, model, data: DescentData) -> np.ndarray:
    """The model velocity on the grid, rotated to NED with the attitude (N, 3)."""
    return body_to_ned(data.R_nb, model_velocity_body(mission, model, data.t))


# --- fusion and output ---------------------------------------------------------------------
def run_filter(data: DescentData, config: BaselineConfig, aiding: np.ndarray,
               aiding_sigma: np.ndarray) -> np.ndarray:
    """Blocks 3/5: fuse the NED INS acceleration with an aiding velocity; (N, 2) NED velocity.

    ``aiding`` (N, 2) NED horizontal, NaN where absent; ``aiding_sigma`` (N,) or scalar.
    """
    sig = np.broadcast_to(np.asarray(aiding_sigma, dtype=float), (len(data.t),))
    sig = np.where(np.all(np.isfinite(aiding), axis=1), sig, np.nan)
    x0 = np.array([*data.start_acceleration, *data.start_velocity])
    p0 = initial_covariance(data, config, sig[0])
    out = fuse(data.acc_ned[:, :2], aiding, np.column_stack([sig, sig]), data.dt,
               config.sigma_ins, x0, p0, q=config.process_noise)
    return out.velocity


def initial_covariance(data: DescentData, config: BaselineConfig, first_sigma: float) -> np.ndarray:
    """P0 (4, 4) of the filter at t_d (module docstring, 5).

    ``config.initial_covariance`` "steady-state": the filter's own steady-state
    (updated) covariance for the aiding σ it starts with, from the discrete
    Riccati equation — the filter is taken to be running in steady state when the
    descent begins, as the GPS-aided INS at the surface is; without aiding at the
    start (unaided) and with "gps": diag(σ²_INS, σ²_INS, σ²_v0, σ²_v0) with σ_v0
    of the surface fit.
    """
    if config.initial_covariance == "steady-state" and np.isfinite(first_sigma):
        from auvgraph.baselines.kalman import steady_state_gain

        sigma_ins = config.sigma_ins
        K = steady_state_gain(data.dt, sigma_ins, float(first_sigma), config.process_noise)
        R = np.diag([sigma_ins ** 2, float(first_sigma) ** 2])
        # updated covariance: with H = I, K = P⁻ (P⁻ + R)⁻¹, so P = (I − K) P⁻ = K R
        P = K @ R
        P = 0.5 * (P + P.T)
        P0 = np.zeros((4, 4))
        for i in (0, 1):
            P0[np.ix_([i, i + 2], [i, i + 2])] = P
        return P0
    return np.diag([config.sigma_ins ** 2] * 2 + [data.start_velocity_sigma ** 2] * 2)


def trajectory_table(data: DescentData, config: BaselineConfig, velocity_ne: np.ndarray) -> Table:
    """Integrate to position (trapezoid), add depth; decimate to ``output_rate_hz`` (last row kept)."""
    ne = data.start_position + _cumtrapz(velocity_ne, data.dt)
    vd = np.gradient(data.depth, data.t) if len(data.t) > 1 else np.zeros(1)
    step = max(1, int(round(config.filter_rate_hz / config.output_rate_hz)))
    rows = np.arange(0, len(data.t), step)
    if rows[-1] != len(data.t) - 1:
        rows = np.append(rows, len(data.t) - 1)
    nan = np.full(len(rows), np.nan)
    cols = dict(t=data.t[rows], north=ne[rows, 0], east=ne[rows, 1], down=data.depth[rows],
                vn=velocity_ne[rows, 0], ve=velocity_ne[rows, 1], vd=vd[rows],
                sigma_north=nan, sigma_east=nan, sigma_down=nan)
    return Table("trajectory", {c: np.asarray(cols[c], dtype=float) for c in TRAJECTORY_COLUMNS})


def empty_currents() -> Table:
    """A currents table with no rows (methods without a current estimate)."""
    return Table("currents", {c: np.zeros(0) for c in CURRENT_COLUMNS})


def currents_by_depth(depth: np.ndarray, current_ne: np.ndarray, thickness: float) -> Table:
    """Mean current (north, east) in depth bins of ``thickness`` m; depth = bin centre; sigma NaN.

    Depths above the surface count as 0. Only bins with samples are written.
    """
    d = np.maximum(np.asarray(depth, dtype=float), 0.0)
    k = np.floor(d / thickness).astype(np.int64)
    if len(k) == 0:
        return empty_currents()
    counts = np.bincount(k)
    have = np.flatnonzero(counts)
    cn = np.bincount(k, weights=current_ne[:, 0])[have] / counts[have]
    ce = np.bincount(k, weights=current_ne[:, 1])[have] / counts[have]
    nan = np.full(len(have), np.nan)
    return Table("currents", {"depth": (have + 0.5) * thickness, "cn": cn, "ce": ce,
                              "sigma_cn": nan, "sigma_ce": nan})


def gate_for(options, method_default: bool) -> bool:
    """Whether to OR-gate the INS for a method: ``imu_gate`` "thesis" forces it on, "none" off."""
    gate = getattr(options, "imu_gate", "robust") if options is not None else "robust"
    if gate == "thesis":
        return True
    if gate == "none":
        return False
    return method_default


def base_summary(method: str, mission, data: DescentData, extra: dict | None = None,
                 config: BaselineConfig | None = None) -> dict:
    """Summary fields every baseline writes (the CLI adds runtime and the metrics).

    With ``config`` also the σ_INS used and where it came from (:func:`sigma_ins_summary`).
    """
    summary = {
        "method": method,
        "mission": mission.name,
        "descent_start_s": float(data.t[0]),
        "bottom_lock_s": data.t_lock,
        "surface_window_s": list(data.surface_window),
        "filter_rate_hz": 1.0 / data.dt,
        "imu_rejected_fraction": float(np.mean(data.rejected)) if len(data.rejected) else 0.0,
        # what the loader repaired (duplicated rows dropped): docs/conventions.md, "Time"
        "rejected": [dict(note) for note in getattr(mission, "load_notes", [])],
    }
    if config is not None:
        summary.update(sigma_ins_summary(config))
    summary.update(extra or {})
    return summary
