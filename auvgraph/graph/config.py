"""Noise parameters and structure of the factor graph (one dataclass, documented defaults).

Defaults come from the sensor table of METHOD.md (thesis Tables 2.1 and 5.1); a
mission's manifest may override them with ``extra["sensors"]`` (see
:meth:`GraphConfig.from_mission`). Units are SI; sigmas are 1-σ.

IMU white noise from the thesis figures (§5.3 block 2): consecutive 25 Hz
accelerations fluctuate by 0.025 m/s² on average (a tenth of the 0.25 m/s² OR-gate
threshold), i.e. σ ≈ 0.025/√2 ≈ 0.018 m/s² per sample and a noise density of
0.018/√25 ≈ 3.5e-3 m/s²/√Hz. The INS rate accuracy (±1.6e-4 rad/s at 25 Hz, Table
5.1) gives ≈ 3.2e-5 rad/s/√Hz. Bias figures are not in the thesis; they are those
of a navigation-grade unit and are documented on the field.

Model-velocity noise. The calm-water model's error against the truth (RMS
σ = 0.13, 0.03, 0.02 m/s in u, v, w, thesis Table 2.4) is not white: it is a slowly
varying bias set by the vehicle's state (speed, pitch). Treated as first-order
Gauss–Markov (AR(1)) with correlation time τ and sampled every Δt, ρ = exp(−Δt/τ),
the mean of N samples has variance (σ²/N)(1+ρ)/(1−ρ); independent factors carry
the same information about the mean only if each has
σ_k = σ·sqrt((1+ρ)/(1−ρ)) ≈ σ·sqrt(2τ/Δt) for τ ≫ Δt (``factors.model_velocity.
correlated_sigma``). The graph then trusts the model over a span of τ about as much
as one sample of σ, not τ/Δt times more. Default τ = 10 s (σ_u ≈ 0.82 m/s per
keyframe at 2 Hz). Measured on tamar-m4/m5 and bluewater-500: τ = 10, 60 or 300 s
changed the final error by < 1 cm, because with ADCP, water track and DVL the
model prior carries little weight; it matters on missions without them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

#: Baseline model error (thesis Table 2.4): RMS u, v, w in m/s, body axes.
BASELINE_MODEL_VELOCITY_RMS = (0.13, 0.03, 0.02)


@dataclass(frozen=True)
class GraphConfig:
    """Every noise parameter and structural choice of the graph, with its default.

    Attribute names follow the stream they describe; values are 1-σ in SI units.
    """

    # --- structure -----------------------------------------------------------
    keyframe_rate_hz: float = 2.0          # keyframes per second over the IMU span
    layer_thickness_m: float = 1.0         # current-layer thickness
    bias_block_s: float = 10.0             # one IMU bias shared per block of this many seconds (0: one per keyframe);
                                           # bluewater-500: LM 1.8 s vs 2.3 s per keyframe, same error (0.06 vs 0.07 %)
    robust_kernel: str | None = "huber"    # M-estimator on measurement factors (None: Gaussian)
    imu_gate: str = "robust"               # "robust" (Hampel), "thesis" (OR gate), "none"
    imu_gate_threshold: float = 0.25       # OR gate: m/s² between consecutive samples (thesis §5.3)
    imu_gate_or_axes: tuple[int, ...] = (0, 1, 2)  # OR gate: body axes checked. The thesis checks x and y
                                           # (its filter fuses only those); the graph integrates z too, and a
                                           # spike that passes on x, y leaks its z into the horizontal at dive
                                           # pitch: x, y only on gavia-deep-shear (20 % spikes) held one value
                                           # for 47 s and the graph ended 92 % off
    imu_gate_window_s: float = 0.5         # Hampel gate: window length
    imu_gate_n_sigmas: float = 4.0         # Hampel gate: MAD multiples
    imu_gate_floor_mps2: float = 0.1       # Hampel gate: never reject a deviation below this (m/s²):
                                           # with a quiet IMU the MAD is ~0.01 m/s² and the curvature
                                           # of a real pitch manoeuvre would otherwise be clipped
    imu_gate_scale_quantile: float = 0.5   # Hampel gate: the scale is this quantile of the window's absolute
                                           # deviations (0.5: the MAD, breaks down at 50 % spikes; 0.25: at 75 %)
    imu_gate_fill: str = "median"          # Hampel gate: the flagged axis set to the window median ("median"),
                                           # or the whole sample interpolated between its accepted neighbours
                                           # ("interpolate"). 0.25 with "interpolate" keeps a cleaner record at
                                           # 30 % spikes (docs/reliability.md, "Deep descents": gavia-deep-tide
                                           # 0.80 -> 0.64 %, -opposed 0.88 -> 0.90, npsauv-deep-opposed 0.35 ->
                                           # 0.44) but the shipped tamar table worsened with it (m2 0.14 -> 0.22,
                                           # m3 0.02 -> 0.06, m5 0.44 -> 0.45 %): the classical gate stays default;
                                           # see factors.imu.hampel_gate and docs/reliability.md, "Deep descents"

    # --- IMU (body axes) ---------------------------------------------------
    accel_noise_density: float = 3.5e-3    # m/s²/√Hz
    gyro_noise_density: float = 3.2e-5     # rad/s/√Hz
    accel_bias_rw: float = 1.0e-4          # m/s²/√s (random walk of the bias)
    gyro_bias_rw: float = 1.0e-6           # rad/s/√s
    accel_bias_sigma: float = 0.02         # m/s², prior on the initial bias
    gyro_bias_sigma: float = 1.0e-4        # rad/s
    integration_sigma: float = 1.0e-3      # m/s·√s, preintegration integration noise (NOTES: 1e-4 made systems indeterminate)
    gravity: float = 9.81                  # m/s², NED +z

    # --- attitude (INS, thesis Table 5.1) ------------------------------------
    attitude_sigma_rpy: tuple[float, float, float] = (8.7e-5, 8.7e-5, 1.75e-4)  # rad: roll, pitch ±0.005°, heading ±0.010°

    # --- depth (Keller 33Xe, 0.1 % of depth) -----------------------------------
    depth_sigma_fraction: float = 1.0e-3
    depth_sigma_min: float = 0.02          # m, floor near the surface (waves, offset)

    # --- GPS ---------------------------------------------------------------
    gps_sigma_default: float = 3.0         # m, used only if a fix's own sigma is not positive
    gps_max_depth_m: float = 0.5           # fixes taken deeper than this are rejected (antenna submerged)

    # --- DVL bottom track (±0.004 m/s and 0.2 % of velocity, combined as √(σ² + (f·|v|)²)) ---
    dvl_sigma: float = 0.004               # m/s, body axes
    dvl_sigma_fraction: float = 2.0e-3

    # --- water track and ADCP ------------------------------------------------
    water_track_sigma: float = 0.3         # m/s, body axes, relative to the water (Table 2.1: ±0.3 m/s RMS)
    adcp_sigma: float = 0.1                # m/s per bin (±0.1 m/s, METHOD.md sensor table)
    adcp_max_range_m: float = 100.0        # use bins up to this range (m) from the vehicle (fan-out of each keyframe)
    adcp_ping_interval_s: float = 0.0      # use ADCP pings at least this far apart (0: all); see assembly
    adcp_ping_interval_locked_s: float = 5.0  # the same while DVL bottom track is valid (the ADCP then only
                                              # refines the current profile, not the navigation)

    # --- model velocity --------------------------------------------------------
    model_velocity_rms: tuple[float, float, float] = BASELINE_MODEL_VELOCITY_RMS  # m/s, body u, v, w
    model_error_correlation_s: float = 10.0  # τ of the model error (see module docstring)

    # --- current layers --------------------------------------------------------
    current_prior_sigma: float = 2.0            # m/s, weak prior on the horizontal current of each epoch's first layer
    current_prior_linked_sigma: float = 2.0     # m/s, the same on the other layers (linked to it by the smoothness).
                                                # Together the per-layer priors act as one on the mean current at
                                                # σ/√n, pulled to the surface's. 20 (as good as none), measured on
                                                # the six deep descents and bluewater-500, three seeds each (21
                                                # missions): mean final error 0.740 -> 0.680 %, mean 2-D NEES
                                                # 2.98 -> 2.34, the tides worse, tamar unchanged; but onboard, with
                                                # a diverging model (tests/test_graph_navigator.py), the first
                                                # keyframes' causal speed reached 3.3 m/s (2.1 at 2): kept at 2
                                                # (docs/reliability.md, "Deep descents")
    current_prior_revisit_sigma: float | None = 20.0  # m/s, the horizontal prior of a state that a time walk
                                                      # links to its layer's state of an earlier epoch: as good
                                                      # as none, so a layer's prior counts once (through its
                                                      # first state) however many epochs revisit it, not once
                                                      # per epoch. None: as the other states. 21 missions as
                                                      # above, None -> 20: mean 0.699 -> 0.664 %, NEES 2.87 ->
                                                      # 2.53 (docs/reliability.md, "Deep descents")
    current_vertical_sigma: float = 0.01        # m/s, tight prior: no vertical mean current
    current_smoothness_per_sqrt_m: float = 0.05  # m/s/√m, random walk of the current with depth
    current_time_walk_per_sqrt_s: float = 1.0e-2  # m/s/√s, random walk in time between visits. Loose on
                                                 # purpose: a tide changes every layer together, which
                                                 # independent per-layer walks cannot express; at 3e-3 the
                                                 # bluewater-1h bottom legs sat 5.6 m off at 3.9 σ (the
                                                 # descent and ascent currents were forced to agree), at
                                                 # 1e-2 1.7 m at 0.7 σ; tamar / bluewater-500 unchanged
    current_time_walk_max_sigma: float = 0.4     # m/s: a revisit whose walk σ exceeds this gets no link
    layer_revisit_gap_s: float = 300.0           # a layer visited again after this long gets a new state
    layer_epoch_max_s: float = 120.0             # and no layer state spans more than this (a current that changes in time)
    layer_epoch_carry_s: float = 12.0            # s: a new epoch's first keyframe also makes the states of the
                                                 # layers used this recently near the newest pings
                                                 # (assembly.LayerStates), so both ADCP heads' first pings find
                                                 # them (onboard: one reordering of the root per epoch, not one
                                                 # per head; docs/online.md); at 6 s the other head's first
                                                 # ping still cost 15-18 ms on 4 of 15 epochs of bluewater-1h
    common_current_block_s: float = 10.0         # s per state of the depth-uniform, time-varying current T
                                                 # (factors.current_layers; 0: no T, layers only). A tide
                                                 # growing 0.6 %/s on a 480 s descent: 4.2 % of distance
                                                 # without T (the ADCP tied each layer state to bins seen
                                                 # a minute earlier or later)
    common_current_rate_sigma: float = 1.0e-4    # m/s², prior on T's rate of change: a 1 m/s tidal stream
                                                 # turns at up to 1.4e-4; the data override it where they
                                                 # see a trend (npsauv-growing, 6e-4: 0.39 %). At 1e-3 a
                                                 # trend fitted to the model error at the bottom lock was
                                                 # carried back over the descent (tamar-m3 0.06 -> 0.34 %)
    common_current_rate_walk: float = 2.0e-6     # m/s²/√s, random walk of that rate (white-noise jerk)
    common_current_start_sigma: float = 1.0e-3   # m/s, T's first block: the layers carry the mean current
    common_current_split_sigma: float = 1.0e-4   # m/s, V = W + T and Q = C + T (definitions, near exact)

    # --- model calibration in the graph ------------------------------------------------
    model_calibration: bool = True               # estimate A(0) = (surge scale k_u, sway b_v, heave b_w)
    model_calibration_sigma: tuple = (0.1, 0.05, 0.05)  # its prior: a 10 % surge change (≈ 20 % thrust), 5 cm/s
                                                 # offsets (a trim or payload change since identification)
    model_calibration_block_s: float = 120.0     # s per calibration state A(b), linked by a slow random walk (0: one
                                                 # state for the mission). One state for an hour sits in every
                                                 # keyframe's factor, so onboard every iSAM2 update re-solved the
                                                 # whole tree (full iSAM2 median 10.8 ms against 0.9 without it)
    model_calibration_walk: tuple = (1.0e-4, 3.0e-4, 3.0e-4)  # per √s: its random walk between blocks (over an
                                                 # hour ±0.006 surge scale, ±0.02 m/s offsets: a propeller or a
                                                 # payload does not change under way, a trim drifts with temperature
                                                 # and buoyancy). At 1e-3 the surge scale of a three-dive mid-water
                                                 # survey rested on its last dive (σ 0.020 against 0.007 pooled,
                                                 # docs/model.md, "The model calibrated on the mission"); tamar-m1..m6
                                                 # and bluewater-500 unchanged to 1e-4 points of distance
    model_calibration_min_z: float | None = 2.0  # a parameter whose estimate is within this many σ of the
                                                 # identified model (the 95 % test) is held there and the
                                                 # track re-solved: an unsupported estimate only adds noise
                                                 # (mid-water L, model right: +42 % estimated freely against
                                                 # -2 % tested, six seeds; docs/model.md). None: keep every estimate

    # --- measurement alignment -------------------------------------------------
    alignment_accel_mps2: float = 0.2      # m/s², bound on acceleration for velocity samples moved to a keyframe

    @classmethod
    def from_mission(cls, mission, options=None, model=None) -> "GraphConfig":
        """Defaults, then the mission's ``extra["sensors"]``, then the smooth options.

        ``model.velocity_rms`` (when the model has it) sets the model-velocity noise.
        Sensor entries understood (any subset; unknown entries are ignored)::

            {"imu": {"accel_noise_density", "gyro_noise_density", "accel_bias_rw",
                     "gyro_bias_rw", "accel_bias_sigma", "gyro_bias_sigma"},
             "attitude": {"sigma_rpy" | "sigma_roll", "sigma_pitch", "sigma_yaw"},
             "depth": {"sigma_floor" | "sigma", "sigma_fraction"}, "gps": {"max_depth"},
             "dvl": {"sigma", "sigma_fraction"},
             "water_track": {"sigma"}, "adcp": {"sigma"}}
        """
        updates: dict = {}
        sensors = {}
        if mission is not None:
            sensors = dict(getattr(mission.manifest, "extra", {}).get("sensors", {}) or {})
        updates.update(sensor_fields(sensors))
        if model is not None and getattr(model, "velocity_rms", None) is not None:
            rms = np.asarray(model.velocity_rms, dtype=float).ravel()
            if rms.size == 3 and np.all(np.isfinite(rms)) and np.all(rms > 0):
                updates["model_velocity_rms"] = tuple(float(x) for x in rms)
        if options is not None:
            for name, attr in (("keyframe_rate_hz", "keyframe_rate_hz"),
                               ("layer_thickness_m", "layer_thickness_m"),
                               ("imu_gate", "imu_gate")):
                if hasattr(options, attr):
                    updates[name] = getattr(options, attr)
            if hasattr(options, "robust"):
                r = options.robust
                updates["robust_kernel"] = None if r in (None, "", "none") else r
        config = replace(cls(), **updates)
        config.validate()
        return config

    def validate(self) -> None:
        """ValueError naming the first parameter out of its domain."""
        if not self.keyframe_rate_hz > 0:
            raise ValueError("keyframe_rate_hz must be positive")
        if not self.layer_thickness_m > 0:
            raise ValueError("layer_thickness_m must be positive")
        if self.imu_gate not in ("robust", "thesis", "none"):
            raise ValueError(f"imu_gate must be 'robust', 'thesis' or 'none', not {self.imu_gate!r}")
        if not self.imu_gate_or_axes or not set(self.imu_gate_or_axes) <= {0, 1, 2}:
            raise ValueError("imu_gate_or_axes must name body axes among 0, 1, 2")
        if not 0.0 < self.imu_gate_scale_quantile < 1.0:
            raise ValueError("imu_gate_scale_quantile must be in (0, 1)")
        if self.imu_gate_fill not in ("interpolate", "median"):
            raise ValueError(f"imu_gate_fill must be 'interpolate' or 'median', not {self.imu_gate_fill!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not np.isfinite(v):
                raise ValueError(f"{f.name} must be finite")

    def depth_sigma(self, depth: np.ndarray) -> np.ndarray:
        """σ_z = max(σ_min, fraction·|depth|) in metres (Keller 33Xe: 0.1 % of depth)."""
        return np.maximum(self.depth_sigma_min, self.depth_sigma_fraction * np.abs(depth))

    def dvl_sigma_body(self, v_body: np.ndarray) -> np.ndarray:
        """Per-axis σ of bottom track: √(σ² + (fraction·|v|)²), (N,3) for (N,3) body velocities.

        The two terms are independent errors (a white noise and a scale error), combined as
        the simulator draws them (``auvgraph.sim.sensors.DvlConfig``). Until 17 December this
        was max(σ, fraction·|v|): 0.004 m/s against the 0.005 drawn at 1.5 m/s, and the
        DVL factors' whitened norms came out with a median of 1.93–1.98 at the solution
        (bluewater-500, tamar-m4) where χ₃ has 1.54."""
        speed = np.linalg.norm(np.atleast_2d(v_body), axis=1, keepdims=True)
        return np.hypot(self.dvl_sigma, self.dvl_sigma_fraction * speed) * np.ones((1, 3))


_IMU_KEYS = ("accel_noise_density", "gyro_noise_density", "accel_bias_rw", "gyro_bias_rw",
             "accel_bias_sigma", "gyro_bias_sigma")


def sensor_fields(sensors: dict) -> dict:
    """Map the manifest's ``sensors`` block to GraphConfig field updates.

    Only what the block gives (positive, finite numbers) appears; the one reader of
    that block, for the graph and the baselines alike (see
    :meth:`GraphConfig.from_mission` for the keys understood)."""
    out: dict = {}

    def num(d: dict, *names):
        for n in names:
            if n in d and d[n] is not None:
                try:
                    x = float(d[n])
                except (TypeError, ValueError):
                    continue
                if np.isfinite(x) and x > 0:
                    return x
        return None

    imu = sensors.get("imu") or {}
    for k in _IMU_KEYS:
        x = num(imu, k)
        if x is not None:
            out[k] = x
    att = sensors.get("attitude") or {}
    if isinstance(att.get("sigma_rpy"), (list, tuple)) and len(att["sigma_rpy"]) == 3:
        out["attitude_sigma_rpy"] = tuple(float(x) for x in att["sigma_rpy"])
    else:
        r, p, y = (num(att, "sigma_roll", "roll_sigma"), num(att, "sigma_pitch", "pitch_sigma"),
                   num(att, "sigma_yaw", "yaw_sigma", "heading_sigma"))
        if r or p or y:
            d = GraphConfig.attitude_sigma_rpy
            out["attitude_sigma_rpy"] = (r or d[0], p or d[1], y or d[2])
    depth = sensors.get("depth") or {}
    if (x := num(depth, "sigma_floor", "sigma", "sigma_min")) is not None:
        out["depth_sigma_min"] = x
    if (x := num(depth, "sigma_fraction", "fraction")) is not None:
        out["depth_sigma_fraction"] = x
    if (x := num(sensors.get("gps") or {}, "max_depth")) is not None:
        out["gps_max_depth_m"] = x
    dvl = sensors.get("dvl") or {}
    if (x := num(dvl, "sigma")) is not None:
        out["dvl_sigma"] = x
    if (x := num(dvl, "sigma_fraction", "fraction")) is not None:
        out["dvl_sigma_fraction"] = x
    if (x := num(sensors.get("water_track") or {}, "sigma")) is not None:
        out["water_track_sigma"] = x
    if (x := num(sensors.get("adcp") or {}, "sigma")) is not None:
        out["adcp_sigma"] = x
    return out
