"""Graph assembly: which factor for which sample (thesis §5.3 as one factor graph).

Variables (keys in :mod:`factors.keys`): per keyframe k the pose X(k) (body FRD →
NED), the NED velocity over ground V(k) and the IMU bias B(b(k)) (one per keyframe,
or one per block of ``bias_block_s``); per current-layer state the NED water
velocity over ground C(s).

Factors, each built by the :mod:`factors` module that owns the relation:

* ImuFactor between consecutive keyframes (preintegrated specific force and rate,
  after the IMU outlier gate), bias random walk between bias states, a prior on the
  first bias;
* attitude prior on every X(k) (INS attitude slerped to the keyframe);
* depth (Keller) on the nearest keyframe, shifted to the keyframe time by ḋ·δt;
* model velocity V_k − C_j − R_nb v_model (thesis eq 5.6) with the current of the
  keyframe's layer, σ inflated for the model error's time correlation;
* GPS fixes at the surface, DVL bottom track where valid (both on keyframes
  placed at their own times), water track and ADCP bins (grouped per ping and
  layer) with the layer they see;
* current layers: a weak prior on each, a tight prior on the down component, a
  random walk in depth between neighbours, and a random walk in time linking a
  layer's states when it is visited again after ``layer_revisit_gap_s`` or when
  the vehicle has stayed longer than ``layer_epoch_max_s`` (a tidal current
  changes in time; a state shared by thousands of keyframes would also make it a
  hub that every clique of the elimination carries).

Every factor carries a type name, a time and the keyframe index at which it
becomes available onboard (``step``), so the online smoother can feed the same
factors in arrival order and residuals can be reported per type.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation

from auvgraph.errors import InsufficientDataError
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.keyframes import depth_rate, keyframe_times, nearest_keyframe, rotations_at, split_imu, time_runs
from auvgraph.graph import initial as initial_values
from auvgraph.graph import model_check, verdict
from factors import anchors, current_layers, imu, model_velocity, water
from factors.keys import B, C, V, X

#: Layer-state index = epoch · EPOCH_STRIDE + layer index.
EPOCH_STRIDE = 100_000


@dataclass(frozen=True)
class FaultChecks:
    """Thresholds of the fault checks (docs/reliability.md), SI units.

    ``imu_gap_s``: an IMU sample interval longer than this (and longer than 10
    median intervals) is a gap; it is bridged by a zero-acceleration segment
    preintegrated with ``gap_accel_noise_density`` (m/s/√s) and
    ``gap_gyro_noise_density`` (rad/√s) instead of holding the last sample.
    ``controls_stale_s``: a keyframe whose latest controls sample is older (and
    older than 10 median intervals of the log) gets no model-velocity prior.
    ``stuck_depth_min_s`` / ``stuck_depth_min_motion_m``: a run of identical depth
    readings at least this long while the model says the vehicle moved at least
    this far vertically is rejected. ``dvl_gate_chi2``: bottom-track
    pings whose innovation against the smoother's prediction without DVL exceeds
    this squared Mahalanobis distance (3 dof; 30.7 is p ≈ 1e-6) are rejected as a
    false lock; None disables the pre-pass. ``dvl_gate_chi2_water`` (11.3, p ≈ 0.01)
    and ``dvl_gate_separation`` (9, the hypotheses 3 σ apart): beyond the lower
    bound a ping is also rejected when it fits the water-relative velocity
    ``dvl_gate_water_ratio`` times better (in d²) than the ground velocity
    (``auvgraph.graph.smoother.dvl_false_lock_gate``). ``dvl_gate_run_chi2`` /
    ``dvl_gate_run_ratio`` / ``dvl_gate_run_separation``: a whole run of pings is
    rejected when its mean d²_g exceeds the first, is that many times its mean d²_w,
    and the hypotheses are on average that far apart (in d²).
    """

    imu_gap_s: float = 0.25
    gap_accel_noise_density: float = 0.1
    gap_gyro_noise_density: float = 1e-3
    controls_stale_s: float = 2.0
    stuck_depth_min_s: float = 3.0
    stuck_depth_min_motion_m: float = 0.3
    dvl_gate_chi2: float | None = 30.7
    dvl_gate_chi2_water: float = 11.3
    dvl_gate_separation: float = 9.0
    dvl_gate_water_ratio: float = 4.0
    dvl_gate_run_chi2: float = 4.0
    dvl_gate_run_ratio: float = 2.0
    dvl_gate_run_separation: float = 3.0
    dvl_gate_window_s: float = 30.0   # test the first this-many seconds of each bottom-lock run


@dataclass
class GraphProblem:
    """A built graph with everything needed to solve it and to report on it."""

    graph: gtsam.NonlinearFactorGraph
    initial: gtsam.Values
    t_kf: np.ndarray                      # keyframe times (s)
    R_nb: np.ndarray                      # (K,3,3) INS attitude at keyframes, body → NED
    bias_of_keyframe: np.ndarray          # (K,) bias-state index used by each keyframe
    layer_state_of_keyframe: np.ndarray   # (K,) current-layer state of each keyframe (-1: none)
    layer_states: np.ndarray              # (S,) layer-state indices (key = C(index))
    layer_index: np.ndarray               # (S,) layer number j of each state
    layer_epoch: np.ndarray               # (S,) epoch of each state
    layer_depths: np.ndarray              # (S,) centre depth of each state's layer (m)
    layer_usage: np.ndarray               # (S,) number of keyframes whose model/water factors use the state
    factor_type: list[str]                # per graph factor index
    factor_time: np.ndarray               # per graph factor index (s)
    factor_step: np.ndarray               # keyframe index at which the factor is available
    key_step: dict[int, int]              # key -> keyframe index at which the variable appears
    rejected: list[dict] = field(default_factory=list)
    imu_outliers_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    notes: list[str] = field(default_factory=list)
    config: GraphConfig | None = None
    has_model: bool = False
    imu_pims: list = field(default_factory=list)  # pim of interval k (keyframe k → k+1)
    c_surface: np.ndarray = field(default_factory=lambda: np.zeros(2))  # initial current guess (NED m/s)
    model_check: object | None = None     # auvgraph.graph.model_check.ModelCheck (None without a model)

    @property
    def n_keyframes(self) -> int:
        return len(self.t_kf)


class _FactorBook:
    """Collects factors with their type, time and availability step."""

    def __init__(self) -> None:
        self.graph = gtsam.NonlinearFactorGraph()
        self.types: list[str] = []
        self.times: list[float] = []
        self.steps: list[int] = []

    def add(self, factor, kind: str, t: float, step: int) -> None:
        self.graph.add(factor)
        self.types.append(kind)
        self.times.append(float(t))
        self.steps.append(int(step))


def _require(mission, stream: str, what: str) -> None:
    if not mission.has(stream) or len(mission.streams[stream]) == 0:
        raise InsufficientDataError(f"mission {mission.name!r} has no {stream} samples; {what}")


def model_velocity_at(mission, model, t: np.ndarray) -> np.ndarray | None:
    """The model's water-relative body-axes velocity (N,3) at times ``t``, or None without controls."""
    if model is None or not mission.has("controls") or len(mission.controls) < 2:
        return None
    from auvgraph.model import hydrodynamics

    inputs = hydrodynamics.inputs_from_mission(mission)
    return np.asarray(hydrodynamics.simulate_water_velocity(model, inputs, t), dtype=float)


def _runs(times: np.ndarray, mask: np.ndarray, max_gap: float) -> list[tuple[float, float]]:
    """(t0, t1) of the runs of ``mask`` true, runs closer than ``max_gap`` merged."""
    return time_runs(times[mask], max_gap)


def controls_age(t_controls: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Seconds since the latest controls sample at each time ``t`` (inf before the first)."""
    i = np.searchsorted(t_controls, t, side="right") - 1
    age = np.full(len(t), np.inf)
    seen = i >= 0
    age[seen] = t[seen] - t_controls[i[seen]]
    return age


def stuck_depth_rows(depth_t: np.ndarray, depth: np.ndarray, t_kf: np.ndarray, v_down_kf: np.ndarray,
                     checks: FaultChecks) -> np.ndarray:
    """(N,) bool: depth readings of a stuck sensor.

    A run of identical consecutive readings lasting at least ``stuck_depth_min_s``
    is stuck when the predicted vertical motion over it, |∫ v_down dt| with v_down
    the model's NED down velocity at the keyframes, is at least
    ``stuck_depth_min_motion_m``. The run's first reading is genuine and kept.
    """
    n = len(depth)
    out = np.zeros(n, bool)
    if n < 3:
        return out
    same = np.r_[False, depth[1:] == depth[:-1]]      # reading equals the previous one
    start = np.flatnonzero(~same)                      # each run begins at a False
    stop = np.r_[start[1:], n] - 1
    long = (depth_t[stop] - depth_t[start] >= checks.stuck_depth_min_s) & (stop - start >= 2)
    if not long.any():
        return out
    # predicted vertical displacement over each long run (trapezoid of v_down at the keyframes)
    cum = np.r_[0.0, np.cumsum(0.5 * (v_down_kf[1:] + v_down_kf[:-1]) * np.diff(t_kf))]
    moved = np.abs(np.interp(depth_t[stop[long]], t_kf, cum) - np.interp(depth_t[start[long]], t_kf, cum))
    for a, b in zip(start[long][moved >= checks.stuck_depth_min_motion_m],
                    stop[long][moved >= checks.stuck_depth_min_motion_m]):
        out[a + 1:b + 1] = True
    return out


def imu_gaps(t_imu: np.ndarray, min_gap_s: float) -> np.ndarray:
    """(N,) bool: sample i is followed by a gap longer than ``min_gap_s`` (the last sample: False)."""
    return np.r_[np.diff(t_imu) > min_gap_s, False]


def gap_bridge(att, t0: np.ndarray, dt: np.ndarray, gravity: float) -> tuple[np.ndarray, np.ndarray]:
    """Synthetic IMU samples (N,3) specific force and (N,3) angular rate, body axes, for gap segments.

    Zero acceleration over each segment [t0, t0 + dt]: f_b = R_nbᵀ (0 − g) with
    g = [0, 0, gravity] NED, R_nb the INS attitude at the segment's middle; the
    angular rate is the attitude change, ω_b = log(R_nb(t0)ᵀ R_nb(t0 + dt)) / dt.
    The unknown acceleration is carried by the inflated noise of the segment's
    preintegration (:class:`FaultChecks`), the velocity by the model prior.
    """
    roll, pitch, yaw = att["roll"], att["pitch"], att["yaw"]
    R0 = rotations_at(att.t, roll, pitch, yaw, t0)
    R1 = rotations_at(att.t, roll, pitch, yaw, t0 + dt)
    Rm = rotations_at(att.t, roll, pitch, yaw, t0 + 0.5 * dt)
    f = np.einsum("kji,j->ki", Rm, np.array([0.0, 0.0, -gravity]))
    w = Rotation.from_matrix(np.einsum("kji,kjl->kil", R0, R1)).as_rotvec() / dt[:, None]
    return f, w


def imu_noise(config: GraphConfig) -> imu.ImuNoise:
    return imu.ImuNoise(
        accel_noise_density=config.accel_noise_density, gyro_noise_density=config.gyro_noise_density,
        accel_bias_rw=config.accel_bias_rw, gyro_bias_rw=config.gyro_bias_rw,
        accel_bias_sigma=config.accel_bias_sigma, gyro_bias_sigma=config.gyro_bias_sigma,
        integration_sigma=config.integration_sigma)


def gate_imu(specific_force: np.ndarray, rate_hz: float, config: GraphConfig) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``config.imu_gate`` to the specific force: (clean (N,3), rejected (N,) bool)."""
    if config.imu_gate == "none":
        return specific_force, np.zeros(len(specific_force), bool)
    if config.imu_gate == "thesis":
        return imu.or_gate(specific_force, threshold=config.imu_gate_threshold)
    window = max(5, int(round(config.imu_gate_window_s * rate_hz)) | 1)
    return imu.hampel_gate(specific_force, window=window, n_sigmas=config.imu_gate_n_sigmas,
                           min_scale=config.imu_gate_floor_mps2 / config.imu_gate_n_sigmas)


def build_graph(mission, model, config: GraphConfig, *,
                model_velocity_body: np.ndarray | None = None,
                checks: FaultChecks = FaultChecks(),
                dvl_exclude: np.ndarray | None = None,
                dvl_exclude_reports: list[dict] | None = None) -> GraphProblem:
    """Assemble the factor graph of ``mission`` (see the module docstring).

    ``model_velocity_body``, if given, replaces the model's prediction: a callable
    t -> (N,3) body-axes water-relative velocity (tests, or a model evaluated
    elsewhere) or a (K,3) array at the keyframe times; normally left None and
    computed from ``model`` and ``controls.csv``.
    ``checks`` are the fault checks' thresholds; ``dvl_exclude`` (bool per
    ``dvl.csv`` row) marks bottom-track pings already rejected (the false-lock
    pre-pass of :mod:`auvgraph.graph.smoother`), reported by ``dvl_exclude_reports``.
    Raises InsufficientDataError when the data cannot support a solution.
    """
    _require(mission, "imu", "the graph needs the IMU to connect keyframes")
    _require(mission, "attitude", "the graph needs the INS attitude")
    _require(mission, "depth", "the graph needs depth to fix the vertical")
    imu_t = mission.imu.t
    att = mission.attitude
    t_start = max(imu_t[0], att.t[0])
    t_end = min(imu_t[-1], att.t[-1])
    if len(imu_t) < 2 or not t_end - t_start > 1.0 / config.keyframe_rate_hz:
        raise InsufficientDataError(
            f"mission {mission.name!r}: IMU and attitude overlap for less than one keyframe interval")
    depth_t, depth = mission.depth.t, mission.depth["depth"]
    in_span_depth = (depth_t >= t_start - 1.0) & (depth_t <= t_end + 1.0)
    if not np.any(in_span_depth):
        raise InsufficientDataError(f"mission {mission.name!r}: no depth samples during the IMU span")

    rejected: list[dict] = []
    notes: list[str] = []

    # ---- anchors whose times become keyframes ------------------------------
    gps_rows = np.zeros(0, int)
    if mission.has("gps") and len(mission.gps):
        g = mission.gps
        gt = g.t
        in_span = (gt >= t_start) & (gt <= t_end)
        d_at_fix = np.interp(gt, depth_t, depth)
        deep = in_span & (d_at_fix > config.gps_max_depth_m)
        for t0, t1 in _runs(gt, deep, 5.0):
            rejected.append({"stream": "gps", "t0": t0, "t1": t1,
                             "reason": f"fix taken deeper than {config.gps_max_depth_m} m (antenna submerged)"})
        gps_rows = np.flatnonzero(in_span & ~deep)
    dvl_rows = np.zeros(0, int)
    if mission.has("dvl") and len(mission.dvl):
        d = mission.dvl
        in_span = (d.t >= t_start) & (d.t <= t_end)
        finite = np.all(np.isfinite(d.as_array("vx", "vy", "vz")), axis=1)
        usable = in_span & (d["valid"] > 0.5) & finite
        if dvl_exclude is not None:
            usable &= ~np.asarray(dvl_exclude, bool)
            rejected.extend(dvl_exclude_reports or [])
        dvl_rows = np.flatnonzero(usable)
    if gps_rows.size == 0 and dvl_rows.size == 0:
        raise InsufficientDataError(
            f"mission {mission.name!r} has no GPS fix at the surface and no valid DVL bottom track "
            "during the IMU span, so nothing anchors the horizontal position")
    if gps_rows.size == 0:
        raise InsufficientDataError(
            f"mission {mission.name!r} has no GPS fix during the IMU span; velocity alone "
            "(DVL) leaves the horizontal position unanchored")

    anchor_t = np.concatenate([mission.gps.t[gps_rows], mission.dvl.t[dvl_rows] if dvl_rows.size else []])
    t_kf = keyframe_times(t_start, t_end, config.keyframe_rate_hz, anchor_t)
    K = len(t_kf)
    R_kf = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], t_kf)

    # ---- bias states --------------------------------------------------------
    if config.bias_block_s > 0:
        bias_of_kf = np.floor((t_kf - t_kf[0]) / config.bias_block_s).astype(int)
        bias_of_kf = np.unique(bias_of_kf, return_inverse=True)[1]
    else:
        bias_of_kf = np.arange(K)

    # ---- model velocity -----------------------------------------------------
    if model_velocity_body is None:
        v_model = model_velocity_at(mission, model, t_kf)
    elif callable(model_velocity_body):
        v_model = np.asarray(model_velocity_body(t_kf), dtype=float).reshape(K, 3)
    else:
        v_model = np.asarray(model_velocity_body, dtype=float).reshape(K, 3)
    has_model = v_model is not None
    if not has_model:
        notes.append("no controls.csv (or no model): no model-velocity prior; currents only from "
                     "water track / ADCP where present")
    model_ok = np.zeros(K, bool)
    if has_model:
        model_ok = np.all(np.isfinite(v_model), axis=1)
        if mission.has("controls") and len(mission.controls):
            t_ctl = mission.controls.t
            # a log written only on change has long intervals by design: 10 of its own intervals
            limit = max(checks.controls_stale_s, 10.0 * float(np.median(np.diff(t_ctl)))) if len(t_ctl) > 1 \
                else checks.controls_stale_s
            stale = controls_age(t_ctl, t_kf) > limit
            for t0, t1 in _runs(t_kf, stale & model_ok, 2.0 / config.keyframe_rate_hz):
                rejected.append({"stream": "controls", "t0": t0, "t1": t1,
                                 "reason": f"controls (RPM) log stale for more than {limit:g} s: "
                                           "no model-velocity prior there"})
            model_ok &= ~stale

    # ---- the mission checks the model: σ inflated, prior dropped where not credible ----
    check = None
    if has_model:
        check = model_check.check_model(mission, model, t_kf, R_kf, v_model, config, model_ok,
                                        dvl_rows=dvl_rows, gps_rows=gps_rows)
        config = check.graph_config(config)
        model_ok &= check.keyframe_ok
        if not check.credible:
            notes.append("model prior dropped: the mission says the model is not credible (see the verdict)")
            v_model, has_model = None, False
            model_ok = np.zeros(K, bool)
    v_model_use = check.keyframe_ok if check is not None else np.ones(K, bool)

    # ---- depth: a stuck sensor's repeated readings are rejected -------------------
    if has_model:
        v_down_kf = np.einsum("kj,kj->k", R_kf[:, 2, :], np.nan_to_num(v_model))
        stuck = stuck_depth_rows(depth_t, depth, t_kf, v_down_kf, checks)
        depth_step = float(np.median(np.diff(depth_t))) if len(depth_t) > 1 else 1.0
        for t0, t1 in _runs(depth_t, stuck, 2.5 * depth_step):
            rejected.append({"stream": "depth", "t0": t0, "t1": t1,
                             "reason": f"depth sensor stuck (identical readings for at least "
                                       f"{checks.stuck_depth_min_s:g} s while the model says the vehicle moved "
                                       f"at least {checks.stuck_depth_min_motion_m:g} m vertically): rejected"})
        if stuck.any():
            depth_t, depth = depth_t[~stuck], depth[~stuck]
    depth_kf = np.interp(t_kf, depth_t, depth)

    # ---- current-layer states (epochs for revisits) -------------------------
    thickness = config.layer_thickness_m
    layer_kf = current_layers.layer_of_depth(np.maximum(depth_kf, 0.0), thickness)
    epoch_kf = _layer_epochs(t_kf, layer_kf, config.layer_revisit_gap_s, config.layer_epoch_max_s)

    uses_current = has_model or _has_rows(mission, "water_track") or _has_rows(mission, "adcp")
    book = _FactorBook()
    key_step: dict[int, int] = {}

    # ADCP groups (ping, layer) are computed early: their layers extend the ranges.
    dvl_valid_t = mission.dvl.t[dvl_rows] if dvl_rows.size else None
    adcp_groups = (_adcp_groups(mission, t_kf, R_kf, depth_kf, config, dvl_valid_t)
                   if _has_rows(mission, "adcp") else None)

    # the layers each keyframe's factors touch: its own (model, water track) and ADCP ones
    used_k = [np.arange(K)]
    used_j = [layer_kf]
    if adcp_groups is not None:
        used_k.append(adcp_groups["k"])
        used_j.append(adcp_groups["layer"])
    used_k = np.concatenate(used_k)
    used_j = np.concatenate(used_j)
    state_of = {}  # (epoch, j) -> state index
    states, st_layer, st_epoch, st_step, st_last = [], [], [], [], []
    if uses_current:
        order = np.argsort(used_k, kind="stable")
        used_k, used_j = used_k[order], used_j[order]
        used_e = epoch_kf[used_k]
        for e in np.unique(used_e):
            sel = used_e == e
            kk, jj = used_k[sel], used_j[sel]
            run_min = np.minimum.accumulate(jj)
            run_max = np.maximum.accumulate(jj)
            for j in range(int(jj.min()), int(jj.max()) + 1):
                first = int(np.argmax((run_min <= j) & (run_max >= j)))
                direct = np.flatnonzero(jj == j)
                st_last.append(int(kk[direct[-1]]) if direct.size else int(kk[first]))
                s = int(e) * EPOCH_STRIDE + j
                state_of[(int(e), j)] = s
                states.append(s)
                st_layer.append(j)
                st_epoch.append(int(e))
                st_step.append(int(kk[first]))
    states = np.asarray(states, dtype=np.int64)
    st_layer = np.asarray(st_layer, dtype=np.int64)
    st_epoch = np.asarray(st_epoch, dtype=np.int64)
    st_step = np.asarray(st_step, dtype=np.int64)
    st_last = np.asarray(st_last, dtype=np.int64)
    st_pos = {int(s): i for i, s in enumerate(states)}
    layer_state_kf = np.array([state_of.get((int(e), int(j)), -1) for e, j in zip(epoch_kf, layer_kf)])
    usage = np.zeros(len(states), int)

    # ---- IMU outlier gate (its clean specific force also feeds the initial values) ----
    f_raw = mission.imu.as_array("fx", "fy", "fz")
    w_raw = mission.imu.as_array("wx", "wy", "wz")
    rate = 1.0 / float(np.median(np.diff(imu_t)))
    f_clean, imu_rej = gate_imu(f_raw, rate, config)

    # ---- initial values (bounded dead reckoning: model, DVL, water track, GPS, INS) ---
    c_surface = _surface_current(mission, gps_rows, t_kf, R_kf, v_model)
    envelope = check.envelope if check is not None else verdict.speed_envelope(mission, model)
    init_v = initial_values.initial_velocity(mission, t_kf, R_kf, depth_kf, v_model, v_model_use, c_surface, dvl_rows,
                                      f_clean, config.gravity,
                                      max_speed=verdict.DEFAULT.model_speed_factor * max(envelope, _top_speed(model)))
    init_p = _initial_position(mission, gps_rows, t_kf, init_v, depth_kf)
    initial = gtsam.Values()
    for k in range(K):
        initial.insert(X(k), gtsam.Pose3(gtsam.Rot3(R_kf[k]), init_p[k]))
        initial.insert(V(k), init_v[k])
        key_step[X(k)] = k
        key_step[V(k)] = k
    for b in np.unique(bias_of_kf):
        initial.insert(B(int(b)), gtsam.imuBias.ConstantBias())
        key_step[B(int(b))] = int(np.argmax(bias_of_kf == b))
    for s, step in zip(states, st_step):
        initial.insert(C(int(s)), np.array([c_surface[0], c_surface[1], 0.0]))
        key_step[C(int(s))] = int(step)

    # ---- IMU ----------------------------------------------------------------
    noise = imu_noise(config)
    params = imu.preintegration_params(noise, config.gravity)
    imu_rej = np.asarray(imu_rej, bool)
    if imu_rej.any():
        for t0, t1 in _runs(imu_t, imu_rej, 1.0):  # spikes less than 1 s apart: one entry
            rejected.append({"stream": "imu", "t0": t0, "t1": t1,
                             "reason": f"specific-force outlier ({config.imu_gate} gate)"})
    split = split_imu(imu_t, t_kf)
    f_seg, w_seg = f_clean[split.sample], w_raw[split.sample]
    gap_after = imu_gaps(imu_t, max(checks.imu_gap_s, 10.0 / rate))
    gap_seg = gap_after[split.sample]
    if gap_seg.any():
        f_seg, w_seg = f_seg.copy(), w_seg.copy()
        seg_t0 = t_kf[0] + np.cumsum(split.dt) - split.dt
        f_seg[gap_seg], w_seg[gap_seg] = gap_bridge(att, seg_t0[gap_seg], split.dt[gap_seg], config.gravity)
        for i in np.flatnonzero(gap_after):
            rejected.append({"stream": "imu", "t0": float(imu_t[i]), "t1": float(imu_t[i + 1]),
                             "reason": f"IMU gap of {imu_t[i + 1] - imu_t[i]:.2f} s bridged by a zero-acceleration "
                                       "segment (angular rate from the INS attitude, accelerometer noise "
                                       f"{checks.gap_accel_noise_density:g} m/s/√s)"})
        gap_params = imu.preintegration_params(dataclasses.replace(
            noise, accel_noise_density=max(noise.accel_noise_density, checks.gap_accel_noise_density),
            gyro_noise_density=max(noise.gyro_noise_density, checks.gap_gyro_noise_density)), config.gravity)
    zero_bias = gtsam.imuBias.ConstantBias()
    pims = []
    book.add(imu.bias_prior_factor(int(bias_of_kf[0]), noise), "bias_prior", t_kf[0], 0)
    for k in range(K - 1):
        seg = slice(split.start[k], split.start[k + 1])
        dts = split.dt[seg]
        keep = dts > 1e-9
        in_gap = bool(gap_seg[seg].any())
        pim = imu.preintegrate(gap_params if in_gap else params, zero_bias, f_seg[seg][keep],
                               w_seg[seg][keep], dts[keep])
        pims.append(pim)
        factor = gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(int(bias_of_kf[k])), pim)
        book.add(factor, "imu", t_kf[k + 1], k + 1)
        b0, b1 = int(bias_of_kf[k]), int(bias_of_kf[k + 1])
        if b1 != b0:
            dt_b = config.bias_block_s if config.bias_block_s > 0 else t_kf[k + 1] - t_kf[k]
            book.add(imu.bias_random_walk_factor(b0, b1, dt_b, noise), "bias_walk", t_kf[k + 1], k + 1)

    # ---- weak start priors: keep every incremental system determined ---------
    # (1 km on the first position, 5 m/s on the first velocity: far below what any
    # measurement says, so the batch solution does not feel them)
    book.add(anchors.position_prior_factor(X(0), init_p[0], np.full(3, 1e3)), "start_prior", t_kf[0], 0)
    book.add(gtsam.PriorFactorVector(V(0), init_v[0], gtsam.noiseModel.Isotropic.Sigma(3, 5.0)),
             "start_prior", t_kf[0], 0)

    # ---- attitude -------------------------------------------------------------
    sig_rpy = np.asarray(config.attitude_sigma_rpy, dtype=float)
    for k in range(K):
        book.add(anchors.attitude_factor(X(k), R_kf[k], sig_rpy, position=init_p[k]), "attitude", t_kf[k], k)

    # ---- depth: each sample on its nearest keyframe, shifted by ḋ·δt ----------
    kern = config.robust_kernel
    rows = np.flatnonzero((depth_t >= t_kf[0] - 0.5 / config.keyframe_rate_hz)
                          & (depth_t <= t_kf[-1] + 0.5 / config.keyframe_rate_hz))
    k_of, shift = nearest_keyframe(t_kf, depth_t[rows])
    d_at_kf = depth[rows] + depth_rate(depth_t, depth)[rows] * shift
    sig_d = config.depth_sigma(d_at_kf)
    for k, d, s, t in zip(k_of.tolist(), d_at_kf.tolist(), sig_d.tolist(), depth_t[rows].tolist()):
        book.add(anchors.depth_factor(X(k), d, s, robust_kernel=kern), "depth", t, max(k, _step_at(t_kf, t)))

    # ---- GPS fixes (keyframes are at the fix times, or nearest with σ inflated) -
    if gps_rows.size:
        g = mission.gps
        k_of, shift = nearest_keyframe(t_kf, g.t[gps_rows])
        speed = np.linalg.norm(init_v[k_of, :2], axis=1)
        sigma = np.where(g["sigma"][gps_rows] > 0, g["sigma"][gps_rows], config.gps_sigma_default)
        sigma = np.hypot(sigma, speed * shift)
        for k, n, e, s, t in zip(k_of.tolist(), g["north"][gps_rows].tolist(), g["east"][gps_rows].tolist(),
                                 sigma.tolist(), g.t[gps_rows].tolist()):
            book.add(anchors.gps_factor(X(k), n, e, s, robust_kernel=kern), "gps", t, max(k, _step_at(t_kf, t)))

    # ---- DVL bottom track (valid pings only) ---------------------------------
    if mission.has("dvl") and len(mission.dvl):
        d = mission.dvl
        invalid = (d.t >= t_start) & (d.t <= t_end) & (d["valid"] <= 0.5)
        if invalid.any() and dvl_rows.size:
            notes.append(f"DVL bottom track: {int(invalid.sum())} pings flagged invalid (no lock) not used")
        if dvl_rows.size:
            vb = d.as_array("vx", "vy", "vz")[dvl_rows]
            R_ping = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], d.t[dvl_rows])
            k_of, shift = nearest_keyframe(t_kf, d.t[dvl_rows])
            sig = config.dvl_sigma_body(vb)
            sig = np.hypot(sig, config.alignment_accel_mps2 * np.abs(shift)[:, None])
            for i in range(dvl_rows.size):
                book.add(anchors.dvl_velocity_factor(V(int(k_of[i])), R_ping[i], vb[i], sig[i], robust_kernel=kern),
                         "dvl", d.t[dvl_rows[i]], max(int(k_of[i]), _step_at(t_kf, d.t[dvl_rows[i]])))

    # ---- model velocity ---------------------------------------------------------
    if has_model:
        dt_kf = float(np.median(np.diff(t_kf)))
        sig_model = model_velocity.correlated_sigma(np.asarray(config.model_velocity_rms, dtype=float),
                                                    config.model_error_correlation_s, dt_kf)
        finite = np.all(np.isfinite(v_model), axis=1)
        if (~finite).any():
            for t0, t1 in _runs(t_kf, ~finite, 2.0 / config.keyframe_rate_hz):
                rejected.append({"stream": "controls", "t0": t0, "t1": t1,
                                 "reason": "model velocity not finite (inputs missing)"})
        for k in np.flatnonzero(model_ok):
            s = int(layer_state_kf[k])
            usage[st_pos[s]] += 1
            book.add(model_velocity.model_velocity_factor(V(int(k)), C(s), R_kf[k], v_model[k], sig_model),
                     "model_velocity", t_kf[k], int(k))

    # ---- water track ----------------------------------------------------------
    if _has_rows(mission, "water_track"):
        wt = mission.water_track
        rows = np.flatnonzero((wt.t >= t_start) & (wt.t <= t_end) & (wt["valid"] > 0.5)
                              & np.all(np.isfinite(wt.as_array("vx", "vy", "vz")), axis=1))
        if rows.size:
            vb = wt.as_array("vx", "vy", "vz")[rows]
            R_ping = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], wt.t[rows])
            k_of, shift = nearest_keyframe(t_kf, wt.t[rows])
            sig = np.hypot(config.water_track_sigma, config.alignment_accel_mps2 * np.abs(shift))
            for i in range(rows.size):
                k = int(k_of[i])
                s = int(layer_state_kf[k])
                usage[st_pos[s]] += 1
                book.add(water.water_track_factor(V(k), C(s), R_ping[i], vb[i], np.full(3, sig[i]),
                                                  robust_kernel=kern),
                         "water_track", wt.t[rows[i]], max(k, _step_at(t_kf, wt.t[rows[i]])))

    # ---- ADCP bins, grouped per ping and layer ------------------------------------
    if adcp_groups is not None:
        for i in range(len(adcp_groups["k"])):
            k = int(adcp_groups["k"][i])
            s = state_of[(int(epoch_kf[k]), int(adcp_groups["layer"][i]))]
            usage[st_pos[s]] += 1
            book.add(water.adcp_bin_factor(V(k), C(s), adcp_groups["R"][i], adcp_groups["u"][i],
                                           adcp_groups["sigma"][i], robust_kernel=kern),
                     "adcp", adcp_groups["t"][i], max(k, _step_at(t_kf, adcp_groups["t"][i])))

    # ---- current layers: priors, smoothness in depth, walk in time ------------------
    for i, s in enumerate(states):
        step = int(st_step[i])
        book.add(current_layers.current_prior_factor(
            C(int(s)), np.array([c_surface[0], c_surface[1], 0.0]),
            np.array([config.current_prior_sigma, config.current_prior_sigma, config.current_vertical_sigma])),
            "current_prior", t_kf[step], step)
    for i in range(len(states) - 1):
        if st_epoch[i] == st_epoch[i + 1] and st_layer[i + 1] == st_layer[i] + 1:
            step = int(max(st_step[i], st_step[i + 1]))
            book.add(current_layers.layer_smoothness_factor(
                C(int(states[i])), C(int(states[i + 1])), config.current_smoothness_per_sqrt_m, thickness,
                vertical_sigma=config.current_vertical_sigma), "current_smoothness", t_kf[step], step)
    last_of_layer: dict[int, int] = {}
    for i in np.argsort(st_epoch, kind="stable"):
        j = int(st_layer[i])
        if j in last_of_layer:
            prev = last_of_layer[j]
            # from the last use of the old state to the first use of the new one
            dt = max(float(t_kf[st_step[i]] - t_kf[st_last[prev]]), 1.0 / config.keyframe_rate_hz)
            step = int(st_step[i])
            if config.current_time_walk_per_sqrt_s * np.sqrt(dt) > config.current_time_walk_max_sigma:
                # After so long the old estimate says little about the new current, and
                # the link would tie an onboard smoother's newest keyframes to states
                # from long ago (every update then re-eliminates that path).
                last_of_layer[j] = int(i)
                continue
            book.add(current_layers.current_time_walk_factor(
                C(int(states[prev])), C(int(states[i])), config.current_time_walk_per_sqrt_s, dt),
                "current_time_walk", t_kf[step], step)
        last_of_layer[j] = int(i)

    return GraphProblem(
        graph=book.graph, initial=initial, t_kf=t_kf, R_nb=R_kf, bias_of_keyframe=bias_of_kf,
        layer_state_of_keyframe=layer_state_kf, layer_states=states, layer_index=st_layer,
        layer_epoch=st_epoch, layer_depths=current_layers.layer_centre_depth(st_layer, thickness),
        layer_usage=usage, factor_type=book.types, factor_time=np.asarray(book.times),
        factor_step=np.asarray(book.steps, dtype=np.int64), key_step=key_step, rejected=rejected,
        imu_outliers_t=imu_t[imu_rej], notes=notes, config=config, has_model=has_model,
        imu_pims=pims, c_surface=c_surface, model_check=check)


def _top_speed(model) -> float:
    """The model's fitted top speed (m/s), 0 without a model."""
    return float(model.speed_range[1]) if model is not None and hasattr(model, "speed_range") else 0.0


def _has_rows(mission, stream: str) -> bool:
    return mission.has(stream) and len(mission.streams[stream]) > 0


def _step_at(t_kf: np.ndarray, t: float) -> int:
    """First keyframe at or after time ``t`` (when a sample taken at t has arrived)."""
    return int(min(np.searchsorted(t_kf, t - 1e-9), len(t_kf) - 1))


def _layer_epochs(t_kf: np.ndarray, layer_kf: np.ndarray, gap_s: float, max_s: float = np.inf) -> np.ndarray:
    """Epoch number per keyframe. A new epoch starts when the vehicle re-enters a layer
    it last occupied more than ``gap_s`` ago (the current there may have changed), or
    when the current epoch has lasted ``max_s``."""
    epoch = np.zeros(len(t_kf), dtype=np.int64)
    last_seen: dict[int, float] = {}
    e = 0
    t_epoch = t_kf[0]
    # one dictionary look-up per keyframe (K ≤ ~10⁴): not per IMU sample
    for k, (t, j) in enumerate(zip(t_kf.tolist(), layer_kf.tolist())):
        if (j in last_seen and t - last_seen[j] > gap_s) or t - t_epoch >= max_s:
            e += 1
            last_seen = {}
            t_epoch = t
        last_seen[j] = t
        epoch[k] = e
    return epoch


def _adcp_groups(mission, t_kf, R_kf, depth_kf, config, dvl_t=None) -> dict | None:
    """Valid ADCP bins averaged per (ping, layer): time, keyframe, layer, body u_rel, σ, R_nb.

    ``dvl_t``: times of valid bottom-track pings (pings within 1 s of one are "locked"
    and thinned to ``adcp_ping_interval_locked_s``)."""
    a = mission.adcp
    u = a.as_array("ux", "uy", "uz")
    ok = (a["valid"] > 0.5) & np.all(np.isfinite(u), axis=1) & (a.t >= t_kf[0]) & (a.t <= t_kf[-1])
    ok &= np.abs(a["range"]) <= config.adcp_max_range_m
    if not ok.any():
        return None
    t = a.t[ok]
    u = u[ok]
    rng = a["range"][ok]
    att = mission.attitude
    R = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], t)
    d_vehicle = np.interp(t, t_kf, depth_kf)
    d_bin = d_vehicle + R[:, 2, 2] * rng  # body z projected on down
    layer = current_layers.layer_of_depth(np.maximum(d_bin, 0.0), config.layer_thickness_m)
    # group by (ping, layer): a ping's bins differ in time only by the echo delay
    # (2·range/c ≈ 13 ms over 10 m), so a gap over 50 ms starts a new ping
    order = np.argsort(t, kind="stable")
    t, u, rng, R, d_vehicle, layer = t[order], u[order], rng[order], R[order], d_vehicle[order], layer[order]
    ping = np.concatenate([[0], np.cumsum(np.diff(t) > 0.05)])
    locked = np.zeros(t.size, bool)
    if dvl_t is not None and dvl_t.size:
        j = np.clip(np.searchsorted(dvl_t, t), 1, dvl_t.size - 1)
        locked = np.minimum(np.abs(dvl_t[j] - t), np.abs(dvl_t[j - 1] - t)) <= 1.0
    if config.adcp_ping_interval_s > 0 or (config.adcp_ping_interval_locked_s > 0 and locked.any()):
        # thin the pings, each head separately (up and down see different layers):
        # ADCP rows dominate the QR elimination cost on long missions (4.4x on bluewater-500)
        head = (rng > 0).astype(int)
        interval = np.where(locked, config.adcp_ping_interval_locked_s, config.adcp_ping_interval_s)
        ping_t0 = np.full(ping.max() + 1, np.inf)
        np.minimum.at(ping_t0, ping, t)
        thin = interval > 0
        slot = np.where(thin, np.floor((ping_t0[ping] - t_kf[0]) / np.where(thin, interval, 1.0)), -1 - ping)
        key = (slot.astype(np.int64) * 2 + head) * 2 + locked.astype(int)
        uniq, key_idx = np.unique(key, return_inverse=True)
        first_ping = np.full(uniq.size, np.iinfo(np.int64).max)
        np.minimum.at(first_ping, key_idx.ravel(), ping)
        keep = ping == first_ping[key_idx.ravel()]
        t, u, rng, R, d_vehicle, layer, ping = (x[keep] for x in (t, u, rng, R, d_vehicle, layer, ping))
    gid, inv = np.unique(np.column_stack([ping, layer]), axis=0, return_inverse=True)
    inv = inv.ravel()
    n = np.bincount(inv)
    u_mean = np.column_stack([np.bincount(inv, weights=u[:, i]) / n for i in range(3)])
    first = np.full(len(gid), -1)
    first[inv[::-1]] = np.arange(len(inv))[::-1]
    tg = t[first]
    k_of, shift = nearest_keyframe(t_kf, tg)
    sig = np.hypot(config.adcp_sigma / np.sqrt(n), config.alignment_accel_mps2 * np.abs(shift))
    return {"t": tg, "k": k_of, "layer": layer[first], "u": u_mean,
            "sigma": np.repeat(sig[:, None], 3, axis=1), "R": R[first]}


def _surface_current(mission, gps_rows, t_kf, R_kf, v_model) -> np.ndarray:
    """Horizontal current at the surface (NED m/s): GPS ground velocity minus the model's.

    The ground velocity is the least-squares slope of the fixes in the longest run of
    fixes (no gap over 5 s); without a model or with fewer than 3 fixes, zero.
    """
    if v_model is None or len(gps_rows) < 3:
        return np.zeros(2)
    g = mission.gps
    t = g.t[gps_rows]
    runs = np.split(np.arange(t.size), np.flatnonzero(np.diff(t) > 5.0) + 1)
    run = max(runs, key=len)
    if run.size < 3 or t[run[-1]] - t[run[0]] < 2.0:
        return np.zeros(2)
    tr = t[run]
    ne = np.column_stack([g["north"][gps_rows][run], g["east"][gps_rows][run]])
    A = np.column_stack([np.ones_like(tr), tr - tr.mean()])
    slope = np.linalg.lstsq(A, ne, rcond=None)[0][1]
    inside = (t_kf >= tr[0]) & (t_kf <= tr[-1])
    if not inside.any():
        return np.zeros(2)
    v_water_ned = np.einsum("kij,kj->ki", R_kf[inside], np.nan_to_num(v_model[inside]))
    return slope - v_water_ned[:, :2].mean(axis=0)


def _initial_position(mission, gps_rows, t_kf, v, depth_kf) -> np.ndarray:
    """Integrate the initial velocity (trapezoid), shifted to pass through the first fix."""
    steps = 0.5 * (v[1:, :2] + v[:-1, :2]) * np.diff(t_kf)[:, None]
    ne = np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])
    g = mission.gps
    t0 = g.t[gps_rows[0]]
    ne_at_fix = np.column_stack([np.interp(t0, t_kf, ne[:, 0]), np.interp(t0, t_kf, ne[:, 1])])[0]
    ne += np.array([g["north"][gps_rows[0]], g["east"][gps_rows[0]]]) - ne_at_fix
    return np.column_stack([ne, depth_kf])
