"""Sensor models: the truth of :mod:`auvgraph.sim.vehicle` sampled into mission streams.

Every sensor is a frozen dataclass with documented defaults (thesis Tables 2.1 / 5.1
where the thesis gives a figure), overridable field by field. ``describe()`` gives
the parameters recorded in ``mission.manifest.extra["sensors"]``; units are in the
field docs below (SI: m, s, rad, m/s, m/s²). Written values are quantised to each
sensor's stated resolution (``np.round(x, decimals)``), which is realistic and keeps
the CSV short (values are written with ``repr``). Time is quantised to 1e-4 s.

Frames: NED nav frame, FRD body axes, Z-Y-X Euler angles; yaw is written continuous
(unwrapped), so it can leave (−π, π]; wrap it where needed.

Noise is drawn from one ``numpy.random.Generator`` per sensor, spawned from the
scenario's generator in a fixed order, so the same seed gives the same streams.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from auvgraph.io.tables import Table
from auvgraph.sim.vehicle import VehicleTruth, rotation_nb

TIME_DECIMALS = 4


def _times(t0: float, t1: float, rate_hz: float, offset: float = 0.0) -> np.ndarray:
    n = int(math.floor((t1 - t0 - offset) * rate_hz + 1e-9)) + 1
    return np.round(t0 + offset + np.arange(n) / rate_hz, TIME_DECIMALS)


class _Sensor:
    def describe(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class ImuConfig(_Sensor):
    """Strapdown IMU: specific force f_b = R_nbᵀ (a_ned − g_ned), g_ned = [0, 0, 9.81]
    (a level vehicle at rest reads f_z = −9.81 m/s²), angular rate ω_b = E(φ, θ)·[φ̇, θ̇, ψ̇].

    Errors per axis: white noise of density ``*_noise_density`` (accel m/s²/√Hz, gyro
    rad/s/√Hz; per-sample σ = density·√rate), a constant bias drawn with σ
    ``*_bias_sigma`` (m/s², rad/s) plus a bias random walk ``*_bias_rw`` (m/s²/√s,
    rad/s/√s), and accelerometer spikes: on a fraction ``outlier_fraction`` of the
    samples (thesis §5.3.3: 2–25 % rejected) all three axes get an extra N(0,
    ``outlier_sigma``²) m/s². Defaults: a tactical-grade unit (accel 1e-3 m/s²/√Hz,
    ~300 µg bias; gyro 2e-5 rad/s/√Hz, i.e. 1e-4 rad/s per sample at 25 Hz, the
    Table 2.1 rate accuracy, ~1 °/h bias) whose white noise moves consecutive samples
    by ~0.015 m/s² — far below the thesis' 0.25 m/s² OR gate — while 4 m/s² spikes on
    8 % of the samples are caught by it and make unaided dead reckoning drift by tens
    of percent of the distance (thesis: 20–60 %).
    """

    rate_hz: float = 100.0
    accel_noise_density: float = 1.0e-3
    gyro_noise_density: float = 2.0e-5
    accel_bias_sigma: float = 3.0e-3
    accel_bias_rw: float = 1.0e-4
    gyro_bias_sigma: float = 5.0e-6
    gyro_bias_rw: float = 1.0e-7
    outlier_fraction: float = 0.08
    outlier_sigma: float = 4.0
    accel_decimals: int = 5          # 1e-5 m/s² (1 µg) resolution
    gyro_decimals: int = 6           # 1e-6 rad/s

    def noise_free(self) -> "ImuConfig":
        return self.replace(accel_noise_density=0.0, gyro_noise_density=0.0, accel_bias_sigma=0.0,
                            accel_bias_rw=0.0, gyro_bias_sigma=0.0, gyro_bias_rw=0.0,
                            outlier_fraction=0.0)


@dataclass(frozen=True)
class AttitudeConfig(_Sensor):
    """INS attitude (roll, pitch, yaw in rad), white noise. Table 2.1: heading
    ±0.010°, pitch ±0.005° RMS (roll taken as pitch). ``sigma`` is the largest."""

    rate_hz: float = 25.0
    sigma_roll: float = math.radians(0.005)
    sigma_pitch: float = math.radians(0.005)
    sigma_yaw: float = math.radians(0.010)
    decimals: int = 6

    def describe(self) -> dict:
        out = super().describe()
        out["sigma"] = max(self.sigma_roll, self.sigma_pitch, self.sigma_yaw)
        return out


@dataclass(frozen=True)
class ControlsConfig(_Sensor):
    """Logged propeller speed (RPM), resolution 0.1 RPM, no noise."""

    rate_hz: float = 25.0
    decimals: int = 1


@dataclass(frozen=True)
class DepthConfig(_Sensor):
    """Pressure depth (m, positive down), σ = max(``sigma_fraction``·depth,
    ``sigma_floor``) (Keller 33Xe: 0.1 % of depth, Table 2.1), 1 mm resolution."""

    rate_hz: float = 1.0
    sigma_fraction: float = 0.001
    sigma_floor: float = 0.01
    decimals: int = 3


@dataclass(frozen=True)
class GpsConfig(_Sensor):
    """Surface fixes (north, east in m, NED) while the true depth is below
    ``max_depth`` (m); white noise σ = ``sigma`` m per axis, written in the sigma column."""

    rate_hz: float = 1.0
    sigma: float = 2.0
    max_depth: float = 0.5
    decimals: int = 2


@dataclass(frozen=True)
class DvlConfig(_Sensor):
    """Bottom-track velocity over ground in body axes (m/s), valid only while the
    altitude above the seabed is in [``min_range``, ``max_range``] m (1200 kHz RDI:
    0.5–30 m). σ per axis = √(sigma² + (sigma_fraction·|v|)²) (Table 5.1: ±0.004 m/s
    or 0.2 % of velocity). Altitude noise σ ``altitude_sigma`` m. Invalid rows: NaN
    velocity and altitude, valid = 0."""

    rate_hz: float = 1.0
    sigma: float = 0.004
    sigma_fraction: float = 0.002
    min_range: float = 0.5
    max_range: float = 30.0
    altitude_sigma: float = 0.02
    decimals: int = 4


@dataclass(frozen=True)
class WaterTrackConfig(_Sensor):
    """DVL water track: velocity relative to the water at the vehicle, body axes
    (m/s), white noise σ ``sigma`` (Table 2.1: water-track aided INS ±0.3 m/s RMS),
    a fraction ``dropout_fraction`` of pings invalid (NaN, valid = 0)."""

    rate_hz: float = 1.0
    sigma: float = 0.3
    dropout_fraction: float = 0.1
    decimals: int = 3


@dataclass(frozen=True)
class AdcpConfig(_Sensor):
    """Up- and down-looking ADCP (1200 kHz): ``n_bins`` bins of ``bin_size`` m after
    a ``blanking`` distance (m) along body z (positive down; up-looking ranges are
    negative); bin k (1-based) is centred at blanking + (k − ½)·bin_size. Measures the
    water velocity relative to the vehicle in body axes, R_nbᵀ (c(z_bin) − v_ground),
    σ ``sigma`` m/s per axis (Table 5.1: 0.5 m bins, 0.44 m blanking, ±0.1 m/s).

    Row times: the down-looking ping at t, the up-looking one half a period later
    (the two heads alternate); each bin is stamped at its echo time t + 2|r|/c
    (``sound_speed`` m/s), so times are strictly increasing. Bins above the surface
    or below the seabed are invalid (NaN, valid = 0). ``bin`` is k = 1…n_bins for both
    heads; the sign of ``range`` tells them apart."""

    rate_hz: float = 1.0
    n_bins: int = 20
    bin_size: float = 0.5
    blanking: float = 0.44
    sigma: float = 0.1
    up: bool = True
    down: bool = True
    sound_speed: float = 1500.0
    decimals: int = 3


@dataclass(frozen=True)
class SensorSuite:
    """The sensors of one mission; None leaves a stream out."""

    imu: ImuConfig = ImuConfig()
    attitude: AttitudeConfig = AttitudeConfig()
    controls: ControlsConfig = ControlsConfig()
    depth: DepthConfig = DepthConfig()
    gps: GpsConfig | None = GpsConfig()
    dvl: DvlConfig | None = DvlConfig()
    water_track: WaterTrackConfig | None = WaterTrackConfig()
    adcp: AdcpConfig | None = AdcpConfig()
    truth_rate_hz: float = 10.0

    def describe(self) -> dict:
        out = {}
        for name in ("imu", "attitude", "controls", "depth", "gps", "dvl", "water_track", "adcp"):
            cfg = getattr(self, name)
            if cfg is not None:
                out[name] = cfg.describe()
        return out

    def with_overrides(self, overrides: dict) -> "SensorSuite":
        """A copy with sensors replaced: ``{"imu": {"rate_hz": 25}, "adcp": None, ...}``;
        a value may also be a whole config object."""
        changes = {}
        for name, value in overrides.items():
            if name == "truth_rate_hz":
                changes[name] = float(value)
            elif isinstance(value, dict):
                base = getattr(self, name)
                if base is None:
                    base = {"gps": GpsConfig, "dvl": DvlConfig, "water_track": WaterTrackConfig,
                            "adcp": AdcpConfig}[name]()
                changes[name] = base.replace(**value)
            else:
                changes[name] = value
        return dataclasses.replace(self, **changes)


# --- the sensor functions ----------------------------------------------------------
# Each takes the truth, its config, the time span and a Generator, and returns a Table.

def simulate_imu(truth: VehicleTruth, cfg: ImuConfig, t0: float, t1: float,
                 rng: np.random.Generator) -> Table:
    t = _times(t0, t1, cfg.rate_hz)
    f = truth.specific_force_at(t)
    w = truth.body_rates_at(t)
    n = t.size
    dt = 1.0 / cfg.rate_hz
    sq = math.sqrt(cfg.rate_hz)
    # independent draws in a fixed order
    f_white = rng.standard_normal((n, 3)) * cfg.accel_noise_density * sq
    w_white = rng.standard_normal((n, 3)) * cfg.gyro_noise_density * sq
    f_bias = (rng.standard_normal(3) * cfg.accel_bias_sigma
              + np.cumsum(rng.standard_normal((n, 3)) * cfg.accel_bias_rw * math.sqrt(dt), axis=0))
    w_bias = (rng.standard_normal(3) * cfg.gyro_bias_sigma
              + np.cumsum(rng.standard_normal((n, 3)) * cfg.gyro_bias_rw * math.sqrt(dt), axis=0))
    spikes = rng.random(n) < cfg.outlier_fraction
    spike = rng.standard_normal((n, 3)) * cfg.outlier_sigma * spikes[:, None]
    f = np.round(f + f_white + f_bias + spike, cfg.accel_decimals)
    w = np.round(w + w_white + w_bias, cfg.gyro_decimals)
    return Table.from_arrays("imu", t=t, fx=f[:, 0], fy=f[:, 1], fz=f[:, 2],
                             wx=w[:, 0], wy=w[:, 1], wz=w[:, 2])


def simulate_attitude(truth, cfg: AttitudeConfig, t0, t1, rng) -> Table:
    t = _times(t0, t1, cfg.rate_hz)
    e = truth.euler_at(t)
    e = e + rng.standard_normal(e.shape) * np.array([cfg.sigma_roll, cfg.sigma_pitch, cfg.sigma_yaw])
    e = np.round(e, cfg.decimals)
    return Table.from_arrays("attitude", t=t, roll=e[:, 0], pitch=e[:, 1], yaw=e[:, 2])


def simulate_controls(truth, cfg: ControlsConfig, t0, t1, rng) -> Table:
    t = _times(t0, t1, cfg.rate_hz)
    return Table.from_arrays("controls", t=t, rpm=np.round(truth.rpm_at(t), cfg.decimals))


def simulate_depth(truth, cfg: DepthConfig, t0, t1, rng) -> Table:
    t = _times(t0, t1, cfg.rate_hz)
    d = truth.position_at(t)[:, 2]
    sigma = np.maximum(cfg.sigma_fraction * np.abs(d), cfg.sigma_floor)
    return Table.from_arrays("depth", t=t, depth=np.round(d + sigma * rng.standard_normal(t.size), cfg.decimals))


def simulate_gps(truth, cfg: GpsConfig, t0, t1, rng) -> Table | None:
    t = _times(t0, t1, cfg.rate_hz)
    p = truth.position_at(t)
    noise = rng.standard_normal((t.size, 2)) * cfg.sigma
    keep = p[:, 2] < cfg.max_depth
    if not keep.any():
        return None
    ne = np.round(p[:, :2] + noise, cfg.decimals)[keep]
    return Table.from_arrays("gps", t=t[keep], north=ne[:, 0], east=ne[:, 1],
                             sigma=np.full(int(keep.sum()), cfg.sigma))


def altitude_at(truth: VehicleTruth, t: np.ndarray) -> np.ndarray:
    """Height (m) of the vehicle above the seabed directly below it (inf without a seabed)."""
    p = truth.position_at(t)
    if truth.seabed is None:
        return np.full(t.size, np.inf)
    return truth.seabed.depth_at(p[:, 0], p[:, 1]) - p[:, 2]


def simulate_dvl(truth, cfg: DvlConfig, t0, t1, rng) -> Table:
    t = _times(t0, t1, cfg.rate_hz)
    v_ned = truth.velocity_at(t)
    R = rotation_nb(truth.euler_at(t))
    v_body = np.einsum("kji,kj->ki", R, v_ned)
    speed = np.linalg.norm(v_body, axis=1, keepdims=True)
    sigma = np.sqrt(cfg.sigma ** 2 + (cfg.sigma_fraction * speed) ** 2)
    vel = v_body + rng.standard_normal(v_body.shape) * sigma
    alt_true = altitude_at(truth, t)
    alt = alt_true + rng.standard_normal(t.size) * cfg.altitude_sigma
    valid = (alt_true >= cfg.min_range) & (alt_true <= cfg.max_range)
    vel = np.where(valid[:, None], np.round(vel, cfg.decimals), np.nan)
    alt = np.where(valid, np.round(alt, 3), np.nan)
    return Table.from_arrays("dvl", t=t, vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2],
                             altitude=alt, valid=valid.astype(float))


def simulate_water_track(truth, cfg: WaterTrackConfig, t0, t1, rng) -> Table:
    t = _times(t0, t1, cfg.rate_hz)
    uvw = truth.water_velocity_at(t)
    vel = uvw + rng.standard_normal(uvw.shape) * cfg.sigma
    valid = rng.random(t.size) >= cfg.dropout_fraction
    vel = np.where(valid[:, None], np.round(vel, cfg.decimals), np.nan)
    return Table.from_arrays("water_track", t=t, vx=vel[:, 0], vy=vel[:, 1], vz=vel[:, 2],
                             valid=valid.astype(float))


def simulate_adcp(truth, cfg: AdcpConfig, t0, t1, rng) -> Table:
    ranges = cfg.blanking + (np.arange(cfg.n_bins) + 0.5) * cfg.bin_size
    heads = []
    if cfg.down:
        heads.append((0.0, ranges, np.arange(1, cfg.n_bins + 1)))
    if cfg.up:
        heads.append((0.5 / cfg.rate_hz, -ranges, np.arange(1, cfg.n_bins + 1)))
    pings = _times(t0, t1 - 0.5 / cfg.rate_hz, cfg.rate_hz)
    # rows: for each ping, the down head's bins then the up head's bins, in echo-time order
    t_rows, r_rows, b_rows = [], [], []
    for offset, r, b in heads:
        t_rows.append(pings[:, None] + offset + 2.0 * np.abs(r)[None, :] / cfg.sound_speed)
        r_rows.append(np.broadcast_to(r, (pings.size, r.size)))
        b_rows.append(np.broadcast_to(b, (pings.size, r.size)))
    t = np.round(np.concatenate(t_rows, axis=1).ravel(), TIME_DECIMALS)
    rng_ = np.concatenate(r_rows, axis=1).ravel()
    bins = np.concatenate(b_rows, axis=1).ravel().astype(float)
    p = truth.position_at(t)
    R = rotation_nb(truth.euler_at(t))
    bin_pos = p + R[:, :, 2] * rng_[:, None]
    c = truth.current.velocity(bin_pos[:, 2], t)
    rel = np.einsum("kji,kj->ki", R, c - truth.velocity_at(t))
    rel = rel + rng.standard_normal(rel.shape) * cfg.sigma
    if truth.seabed is not None:
        bed = truth.seabed.depth_at(bin_pos[:, 0], bin_pos[:, 1])
    else:
        bed = np.inf
    valid = (bin_pos[:, 2] > 0.0) & (bin_pos[:, 2] < bed)
    rel = np.where(valid[:, None], np.round(rel, cfg.decimals), np.nan)
    return Table.from_arrays("adcp", t=t, bin=bins, range=np.round(rng_, 4), ux=rel[:, 0],
                             uy=rel[:, 1], uz=rel[:, 2], valid=valid.astype(float))


def truth_table(truth: VehicleTruth, rate_hz: float, t0: float, t1: float) -> Table:
    """truth.csv at ``rate_hz``: position 1e-3 m, velocity 1e-4 m/s, angles 1e-6 rad."""
    t = _times(t0, t1, rate_hz)
    p = np.round(truth.position_at(t), 3)
    v = np.round(truth.velocity_at(t), 4)
    e = np.round(truth.euler_at(t), 6)
    return Table.from_arrays("truth", t=t, north=p[:, 0], east=p[:, 1], down=p[:, 2],
                             vn=v[:, 0], ve=v[:, 1], vd=v[:, 2],
                             roll=e[:, 0], pitch=e[:, 1], yaw=e[:, 2])


_SENSOR_FUNCTIONS = (
    ("imu", simulate_imu), ("attitude", simulate_attitude), ("controls", simulate_controls),
    ("depth", simulate_depth), ("gps", simulate_gps), ("dvl", simulate_dvl),
    ("water_track", simulate_water_track), ("adcp", simulate_adcp),
)


def simulate_sensors(truth: VehicleTruth, suite: SensorSuite, rng: np.random.Generator,
                     t0: float | None = None, t1: float | None = None) -> dict[str, Table]:
    """All streams of ``suite`` (plus truth) over [t0, t1] (default: the whole truth).

    One child generator per sensor is spawned from ``rng`` in the fixed order of
    FORMAT.md, so switching one sensor off does not change the others' noise.
    """
    t0 = float(truth.t[0]) if t0 is None else t0
    t1 = float(truth.t[-1]) if t1 is None else t1
    children = rng.spawn(len(_SENSOR_FUNCTIONS))
    streams: dict[str, Table] = {}
    for (name, fn), child in zip(_SENSOR_FUNCTIONS, children):
        cfg = getattr(suite, name)
        if cfg is None:
            continue
        table = fn(truth, cfg, t0, t1, child)
        if table is not None:
            streams[name] = table
    streams["truth"] = truth_table(truth, suite.truth_rate_hz, t0, t1)
    return streams
