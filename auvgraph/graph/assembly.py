"""Graph assembly: which factor for which sample (thesis §5.3 as one factor graph).

Variables (keys in :mod:`factors.keys`): per keyframe k the pose X(k) (body FRD →
NED), the NED velocity over ground V(k) and the IMU bias B(b(k)) (one per keyframe,
or one per block of ``bias_block_s``); per current-layer state the NED water
velocity over ground C(s); per ``common_current_block_s`` the depth-uniform,
time-varying current [T, Ṫ](b) (:class:`CommonCurrent`), with W(k) = V(k) − T(b(k))
the velocity the water-relative factors act on.

The factors of each sensor are made by its stream handler
(:mod:`auvgraph.graph.streams`, one module per stream with its checks), which
builds them through the :mod:`factors` module that owns the relation:

* ``imu``: ImuFactor between consecutive keyframes (preintegrated specific force
  and rate, after the IMU outlier gate), bias random walk between bias states, a
  prior on the first bias;
* ``attitude``: attitude prior on every X(k) (INS attitude slerped to the keyframe);
* ``depth``: depth (Keller) on the nearest keyframe, shifted to the keyframe time by ḋ·δt;
* ``controls``: model velocity V_k − C_j − R_nb v_model (thesis eq 5.6; W_k with T)
  with the current of the keyframe's layer, σ inflated for the model error's time correlation;
* ``gps``, ``dvl``: GPS fixes at the surface, DVL bottom track where valid (both on
  keyframes placed at their own times);
* ``water_track``, ``adcp``: water track and ADCP bins (grouped per ping and layer)
  with the layer they see.

This module holds what is shared by every stream: the keyframes, the bias states
and the current layers (:class:`LayerStates`): a weak prior on each layer state, a
tight prior on the down component, a random walk in depth between neighbours,
and a random walk in time linking a layer's states when it is visited again after
``layer_revisit_gap_s`` or when the vehicle has stayed longer than
``layer_epoch_max_s`` (a tidal current changes in time; a state shared by
thousands of keyframes would also make it a hub that every clique of the
elimination carries). :func:`build_graph` drives the handlers over whole arrays;
the streaming navigator (:mod:`auvgraph.graph.navigator`) drives the same handlers
and the same :class:`LayerStates` keyframe by keyframe.

Every factor carries a type name, a time and the keyframe index at which it
becomes available onboard (``step``), so the online smoother can feed the same
factors in arrival order and residuals can be reported per type.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from auvgraph.errors import InsufficientDataError
from auvgraph.graph import initial as initial_values
from auvgraph.graph import model_check, verdict
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.keyframes import depth_rate, keyframe_times, rotations_at
from auvgraph.graph.streams import FactorBook, Layout
from auvgraph.graph.streams import adcp as adcp_stream
from auvgraph.graph.streams import attitude as attitude_stream
from auvgraph.graph.streams import controls as controls_stream
from auvgraph.graph.streams import depth as depth_stream
from auvgraph.graph.streams import dvl as dvl_stream
from auvgraph.graph.streams import gps as gps_stream
from auvgraph.graph.streams import imu as imu_stream
from auvgraph.graph.streams import runs as _runs
from auvgraph.graph.streams import water_track as water_track_stream
from factors import anchors, current_layers
from factors.keys import A, B, C, Q, T, V, W, X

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
    this far vertically is rejected.

    The DVL false-lock gate (:mod:`auvgraph.graph.false_lock`, which documents each
    term): ``dvl_gate_chi2`` None switches it off (the pre-pass is not run; any
    number: on; the name is that of the χ² gate it replaced, which scripts use to
    turn it off). A segment of valid pings is rejected when the evidence favours a
    false lock by ``dvl_gate_likelihood_ratio`` (ln LR summed over velocity,
    altitude and persistence, each clipped to ±``dvl_gate_evidence_cap``). How the
    ratio was chosen: 1000 : 1 (ln 6.9), the "decisive" grade of the usual
    evidence scale, lies on a plateau of the false-lock study (``python -m
    benchmarks false_lock``, 60 randomised descents; the gate's inputs captured
    once and the rule re-run with other values): from 300 to 1000 every mission
    kept every true ping and every false lock was caught whole; at 100 one mission
    lost true pings (0.6 % of all), at 30 two (1.1 %), at 10 six (3.4 %); at 3000
    the catch fell to 96.7 %, at 10 000 to 95 %.
    The other defaults, chosen on the same study: ``dvl_gate_layer_sigma_mps``
    0.02 m/s, how far a scattering layer's velocity may differ from the water at
    the vehicle (0.05 caught 96.7 %, no true ping lost either way);
    ``dvl_gate_current_floor_mps`` 0.05 and ``dvl_gate_current_spread`` 0.25, the
    inflation σ_q of the predicted current (0 and 0.5 gave the same figures: the
    broad alternative carries the true locks in unforeseen currents);
    ``dvl_gate_current_surprise`` 0.05 and ``dvl_gate_current_broad`` 0.5 (× the
    mission's speed envelope), the weight and σ of "a current the smoother did not
    foresee"; ``dvl_gate_seabed_slope`` 0.1 (a 6° bed; 0.05 also catches all, 0.2
    and 0.3 only 91.7 %: set it to the steepest slope of the survey area),
    ``dvl_gate_seabed_sigma_m`` 1 m (the bed's roughness under the beams) and
    ``dvl_gate_altitude_sigma_m`` 0.1 m for the altitude tests (the seabed the
    vehicle and the other locks imply, the slope of the implied seabed along the
    segment); ``dvl_gate_persistence_s`` 30 s and ``dvl_gate_dropout_probability``
    0.2 (a true lock rarely loses more than one ping in five while in range) for
    persistence; ``dvl_gate_max_range_m`` the DVL's range (None: the manifest's
    ``sensors.dvl.max_range``, else the 90th
    percentile of the valid altitudes).
    """

    imu_gap_s: float = 0.25
    gap_accel_noise_density: float = 0.1
    gap_gyro_noise_density: float = 1e-3
    controls_stale_s: float = 2.0
    stuck_depth_min_s: float = 3.0
    stuck_depth_min_motion_m: float = 0.3
    dvl_gate_chi2: float | None = 30.7    # None: the false-lock gate is off
    dvl_gate_likelihood_ratio: float = 1000.0
    dvl_gate_evidence_cap: float = 30.0
    dvl_gate_layer_sigma_mps: float = 0.02
    dvl_gate_current_floor_mps: float = 0.05
    dvl_gate_current_spread: float = 0.25
    dvl_gate_current_surprise: float = 0.05
    dvl_gate_current_broad: float = 0.5
    dvl_gate_seabed_slope: float = 0.1
    dvl_gate_seabed_sigma_m: float = 1.0
    dvl_gate_altitude_sigma_m: float = 0.1
    dvl_gate_persistence_s: float = 30.0
    dvl_gate_dropout_probability: float = 0.2
    dvl_gate_max_range_m: float | None = None
    dvl_gate_window_s: float = 30.0   # test the first this-many seconds of each bottom-lock run
    dvl_online_hold_pings: int = 3    # online: onset pings wait until this many are tested (the run test)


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
    common_of_keyframe: np.ndarray | None = None  # (K,) block of the depth-uniform current T (None: no T)
    report_keys: dict = field(default_factory=dict)  # layer state -> key of its reported current Q (with T)
    calibration_key: int | None = None    # A(0), the model calibration state (None: the model as identified)
    calibration_of_keyframe: np.ndarray | None = None  # (K,) its block b, key A(b) (None: A(0) throughout)
    dvl_factor_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # graph index of each DVL factor
    dvl_factor_row: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))    # its dvl.csv row

    @property
    def n_keyframes(self) -> int:
        return len(self.t_kf)




# The stream handlers' functions under their former names here.
model_velocity_at = controls_stream.velocity_at
controls_age = controls_stream.age
stuck_depth_rows = depth_stream.stuck_rows
imu_gaps = imu_stream.gaps
imu_noise = imu_stream.noise
gate_imu = imu_stream.gate


class LayerStates:
    """The current-layer states, created keyframe by keyframe as the layers are used.

    Per epoch (:func:`layer_epoch_step`) the states cover every layer between the
    shallowest and the deepest used so far (a fast descent does not skip layers);
    a layer's state appears at the first keyframe whose range reaches it. A new
    epoch's first keyframe also makes the states of the layers used in the last
    ``layer_epoch_carry_s`` (``GraphConfig``) that lie within a layer of the span of the
    newest ADCP layers above and below the vehicle (each head's last ping), so that the
    heads' first pings of the epoch find their layers' states made: the epoch's new
    states and their time walks then enter one update, not one per head (for an
    onboard smoother each is a reordering of the Bayes tree's root; docs/online.md,
    "What sets the p99"). Layers the vehicle has moved away from are not carried: an
    unused state would link the two epochs once more through its walk and smoothness
    (carrying every layer used in the 12 s, gavia-deep-shear's final error rose by
    0.04-0.06 points of distance on three seeds).
    Feeding the keyframes in order gives the batch and the navigator the same states,
    steps and factors: :meth:`add` returns the new states, :meth:`emit_new` their prior,
    smoothness and time-walk factors.
    """

    def __init__(self, config: GraphConfig) -> None:
        self.config = config
        self.state_of: dict[tuple[int, int], int] = {}
        self.states: list[int] = []
        self.layer: list[int] = []
        self.epoch: list[int] = []
        self.step: list[int] = []
        self.last_direct: dict[int, int] = {}   # state -> last keyframe whose factors use it
        self.range: dict[int, tuple[int, int]] = {}  # epoch -> (min, max) layer so far
        self.latest_of_layer: dict[int, int] = {}    # layer -> position of its newest state
        self.opens_epoch: set[int] = set()            # positions of the first state of each epoch
        self.used_at: dict[int, float] = {}           # layer -> time of the last keyframe that used it
        self.pinged: dict[int, tuple[float, set]] = {}  # -1 / +1: (time, layers) of the newest ADCP layers above / below

    def add(self, k: int, t: float, epoch: int, own_layer: int, other_layers=()) -> list[int]:
        """Layers used at keyframe k, at time t (its own first, then the ADCP ones): positions of
        the new states (with a new epoch's carried layers, see the class docstring)."""
        new = []
        own, used = int(own_layer), [int(own_layer), *[int(x) for x in other_layers]]
        wanted = list(used)
        if epoch not in self.range:
            carry = self.config.layer_epoch_carry_s
            newest = set().union(*[ls for tp, ls in self.pinged.values() if tp >= t - carry])
            if newest:   # the layers used lately within a layer of the newest pings' span
                lo, hi = min(newest) - 1, max(newest) + 1
                wanted += sorted(j for j, tj in self.used_at.items()
                                 if tj >= t - carry and lo <= j <= hi and j not in wanted)
        for j in wanted:
            lo, hi = self.range.get(epoch, (j, j))
            if epoch not in self.range:
                span = [j]
                self.opens_epoch.add(len(self.states))
            else:
                span = list(range(j, lo)) if j < lo else list(range(hi + 1, j + 1)) if j > hi else []
            self.range[epoch] = (min(lo, j), max(hi, j))
            for jj in sorted(span):
                s = int(epoch) * EPOCH_STRIDE + jj
                self.state_of[(int(epoch), jj)] = s
                new.append(len(self.states))
                self.states.append(s)
                self.layer.append(jj)
                self.epoch.append(int(epoch))
                self.step.append(int(k))
        for j in used:
            self.last_direct[self.state_of[(int(epoch), j)]] = int(k)
            self.used_at[j] = float(t)
        for side in (-1, 1):   # the newest ADCP layers above and below the vehicle's (one per head)
            seen = {j for j in used[1:] if (j - own) * side > 0}
            if seen:
                last = self.pinged.get(side)
                if last is not None and last[0] == float(t):
                    seen |= last[1]
                self.pinged[side] = (float(t), seen)
        return new

    def last_use(self, i: int) -> int:
        return self.last_direct.get(self.states[i], self.step[i])

    def emit_new(self, book: FactorBook, t_kf: np.ndarray, new: list[int], c_mean) -> None:
        """Prior, smoothness to existing neighbours and time walk of the states at ``new``.

        ``c_mean(step)``: the horizontal prior mean (NED m/s) for a state first used at ``step``."""
        links = {i: self._link(t_kf, i) for i in new}
        for i in new:
            self._prior(book, t_kf, i, c_mean, links[i][1] is not None)
        pos = {self.states[i]: i for i in new}
        for i in new:
            e, j = self.epoch[i], self.layer[i]
            for jj in (j - 1, j + 1):
                other = self.state_of.get((e, jj))
                if other is None or (other in pos and jj < j):
                    continue  # not there, or the pair is added from its lower member
                lo, hi = (other, self.states[i]) if jj < j else (self.states[i], other)
                i_other = pos.get(other, None)
                step = max(self.step[i], self.step[i_other] if i_other is not None else self._pos(other))
                self._smoothness(book, t_kf, lo, hi, step)
        for i in new:
            self._walk(book, t_kf, i, *links[i])

    def _prior(self, book, t_kf, i: int, c_mean, revisit: bool = False) -> None:
        """The prior on state ``i``: no vertical current; horizontally the weak mean ``c_mean(step)``,
        σ ``current_prior_sigma`` on the first state of each epoch and ``current_prior_linked_sigma``
        on the others (linked to it by the smoothness chain), ``current_prior_revisit_sigma`` where
        a time walk links the state to its layer's earlier state (``revisit``): that state already
        carries the layer's prior.

        Per-state priors act together as a measurement of the mean current at σ/√(number of
        states), biased to the surface current (docs/reliability.md, "Deep descents"); what
        loosening the linked ones does is measured in :class:`GraphConfig`."""
        cfg = self.config
        step = self.step[i]
        c = c_mean(step)
        horizontal = cfg.current_prior_sigma if i in self.opens_epoch else cfg.current_prior_linked_sigma
        if revisit and cfg.current_prior_revisit_sigma is not None:
            horizontal = cfg.current_prior_revisit_sigma
        book.add(current_layers.current_prior_factor(
            C(self.states[i]), np.array([c[0], c[1], 0.0]),
            np.array([horizontal, horizontal, cfg.current_vertical_sigma])),
            "current_prior", t_kf[step], step)

    def _pos(self, s: int) -> int:
        return self.step[self.states.index(s)]

    def _smoothness(self, book, t_kf, lo: int, hi: int, step: int) -> None:
        cfg = self.config
        book.add(current_layers.layer_smoothness_factor(
            C(lo), C(hi), cfg.current_smoothness_per_sqrt_m, cfg.layer_thickness_m,
            vertical_sigma=cfg.current_vertical_sigma), "current_smoothness", t_kf[step], step)

    def _link(self, t_kf, i: int) -> tuple[int | None, float | None]:
        """(state ``i``'s layer's state before it, the interval of the time walk between them or
        None: :meth:`_walk_interval`); ``i`` becomes its layer's newest state."""
        j = self.layer[i]
        prev = self.latest_of_layer.get(j)
        self.latest_of_layer[j] = i
        return prev, self._walk_interval(t_kf, i, prev)

    def _walk(self, book, t_kf, i: int, prev: int | None, dt: float | None) -> None:
        """The time walk from ``prev`` to state ``i`` over ``dt`` (none where ``dt`` is None)."""
        if dt is None:
            return
        cfg = self.config
        step = self.step[i]
        book.add(current_layers.current_time_walk_factor(
            C(self.states[prev]), C(self.states[i]), cfg.current_time_walk_per_sqrt_s, dt),
            "current_time_walk", t_kf[step], step)

    def _walk_interval(self, t_kf, i: int, prev: int | None) -> float | None:
        """The interval of the time walk from ``prev`` (its layer's state before it) to state ``i``:
        from the last use of the old state to the first use of the new one; None where no walk
        links them (no earlier state, or one so long ago that the walk's σ would exceed
        ``current_time_walk_max_sigma``)."""
        if prev is None:
            return None
        cfg = self.config
        dt = max(float(t_kf[self.step[i]] - t_kf[self.last_use(prev)]), 1.0 / cfg.keyframe_rate_hz)
        # After so long the old estimate says little about the new current, and
        # the link would tie an onboard smoother's newest keyframes to states
        # from long ago (every update then re-eliminates that path).
        return dt if cfg.current_time_walk_per_sqrt_s * np.sqrt(dt) <= cfg.current_time_walk_max_sigma else None

    def emit_all(self, book: FactorBook, t_kf: np.ndarray, c_mean) -> None:
        """Batch: every state's factors, in (epoch, layer) order."""
        order = sorted(range(len(self.states)), key=lambda i: (self.epoch[i], self.layer[i]))
        self.latest_of_layer = {}
        links = {i: self._link(t_kf, i) for i in order}
        for i in order:
            self._prior(book, t_kf, i, c_mean, links[i][1] is not None)
        for a, b in zip(order[:-1], order[1:]):
            if self.epoch[a] == self.epoch[b] and self.layer[b] == self.layer[a] + 1:
                self._smoothness(book, t_kf, self.states[a], self.states[b], max(self.step[a], self.step[b]))
        for i in order:
            self._walk(book, t_kf, i, *links[i])

    def arrays(self, order=None):
        """(states, layer, epoch, step) as arrays in (epoch, layer) order."""
        if order is None:
            order = sorted(range(len(self.states)), key=lambda i: (self.epoch[i], self.layer[i]))
        pick = lambda xs: np.asarray([xs[i] for i in order], dtype=np.int64)  # noqa: E731
        return pick(self.states), pick(self.layer), pick(self.epoch), pick(self.step)


class CommonCurrent:
    """The depth-uniform, time-varying part T of the current (:mod:`factors.current_layers`).

    One state T(b) = [T, Ṫ] per ``common_current_block_s`` from the first
    keyframe; the first gets a tight zero prior on T (the layer states carry the
    mean current) and ``common_current_rate_sigma`` on Ṫ, each next one the
    integrated random walk from the previous. At every keyframe that has water
    factors, V(k) = W(k) + T(b(k)) (the water-relative factors act on W(k), see
    :meth:`Layout.water_key`). Per reported layer state i, Q(i) = C(i) + T(b) at
    the middle of the state's use: the current the profile reports, whose
    marginal is a single key's. The batch calls :meth:`emit_all`, the navigator
    :meth:`emit_keyframe` per keyframe.
    """

    def __init__(self, config: GraphConfig, t0: float) -> None:
        self.config = config
        self.t0 = float(t0)
        self.blocks: list[int] = []        # T blocks emitted so far
        self.t_first: dict[int, float] = {}  # block -> time of its first keyframe

    def block(self, t) -> np.ndarray:
        return np.floor((np.asarray(t, dtype=float) - self.t0) / self.config.common_current_block_s
                        + 1e-9).astype(np.int64)

    def emit_keyframe(self, book: FactorBook, t: float, k: int, b: int, values: gtsam.Values | None = None,
                      guess_v=None, guess_t=None, split=None) -> None:
        """Keyframe k in block b: T(b)'s prior or walk when b is new, and V(k) = W(k) + T(b).

        With ``values``, the new variables' first guesses go in: W(k) = ``guess_v``
        (the velocity guess less T's), T(b) = ``guess_t`` ([T, Ṫ], default zero).
        ``split``: the V(k) = W(k) + T(b) factor already made (:meth:`emit_all` makes them in one batch)."""
        cfg = self.config
        if b not in self.t_first:
            if self.blocks:
                prev = self.blocks[-1]
                book.add(current_layers.common_current_transition_factor(
                    T(prev), T(b), max(float(t) - self.t_first[prev], 1e-3), cfg.common_current_rate_walk),
                    "common_current_walk", t, k)
            else:
                book.add(common_current_start(cfg, T(b)), "common_current_prior", t, k)
            self.blocks.append(int(b))
            self.t_first[int(b)] = float(t)
            if values is not None:
                values.insert(T(int(b)), np.zeros(6) if guess_t is None else np.asarray(guess_t, dtype=float))
        if split is None:
            split = current_layers.linear_sum_factor(V(k), [W(k), T(int(b))], cfg.common_current_split_sigma,
                                                     in_dims=(3, 6))
        book.add(split, "velocity_split", t, k)
        if values is not None:
            values.insert(W(k), np.zeros(3) if guess_v is None else np.asarray(guess_v, dtype=float))

    def emit_all(self, book: FactorBook, t_kf: np.ndarray, values: gtsam.Values, guess_v: np.ndarray,
                 key_step: dict) -> np.ndarray:
        """Batch: every keyframe's split and every block's prior or walk; the block per keyframe."""
        b_kf = self.block(t_kf)
        K = len(t_kf)
        inputs = np.array([[W(k) for k in range(K)], [T(int(b)) for b in b_kf.tolist()]], dtype=np.uint64).T
        splits = current_layers.linear_sum_factors(np.array([V(k) for k in range(K)], dtype=np.uint64), inputs,
                                                   self.config.common_current_split_sigma, in_dims=(3, 6))
        for k in range(K):
            new = int(b_kf[k]) not in self.t_first
            self.emit_keyframe(book, float(t_kf[k]), k, int(b_kf[k]), values, guess_v[k], split=splits[k])
            key_step[W(k)] = k
            if new:
                key_step[T(int(b_kf[k]))] = k
        return b_kf

    def emit_reported(self, book: FactorBook, t_kf: np.ndarray, b_kf: np.ndarray, layers: "LayerStates",
                      reported: np.ndarray, values: gtsam.Values, key_step: dict) -> None:
        """Q(s) = C(s) + T(b) for the layer states ``reported`` (positions in ``layers``)."""
        for i in np.asarray(reported, dtype=int).tolist():
            s = layers.states[i]
            k_ref = (layers.step[i] + layers.last_use(i)) // 2
            b = int(b_kf[k_ref])
            book.add(current_layers.linear_sum_factor(Q(s), [C(s), T(b)], self.config.common_current_split_sigma,
                                                      in_dims=(3, 6)),
                     "current_report", t_kf[k_ref], max(layers.last_use(i), layers.step[i]))
            values.insert(Q(s), np.zeros(3))
            key_step[Q(s)] = max(layers.last_use(i), layers.step[i])


def reported_states(layer_index: np.ndarray, usage: np.ndarray) -> np.ndarray:
    """Per visited layer (increasing depth), the position of its state used by the most factors
    (the state ``currents.csv`` reports for the layer; positions in (epoch, layer) order)."""
    out = []
    for j in np.unique(layer_index):
        cand = np.flatnonzero(layer_index == j)
        out.append(cand[np.argmax(usage[cand])])
    return np.asarray(out, dtype=int)


def layer_epoch_step(state: dict, t: float, j: int, gap_s: float, max_s: float) -> int:
    """The epoch of a keyframe at time ``t`` in layer ``j`` (``state`` carries the walk).

    A new epoch starts when the vehicle re-enters a layer it last occupied more than
    ``gap_s`` ago (the current there may have changed), or when the current epoch
    has lasted ``max_s``."""
    last_seen = state.setdefault("last_seen", {})
    if "epoch" not in state:
        state["epoch"], state["t_epoch"] = 0, t
    if (j in last_seen and t - last_seen[j] > gap_s) or t - state["t_epoch"] >= max_s:
        state["epoch"] += 1
        state["last_seen"] = last_seen = {}
        state["t_epoch"] = t
    last_seen[j] = t
    return state["epoch"]


def _layer_epochs(t_kf: np.ndarray, layer_kf: np.ndarray, gap_s: float, max_s: float = np.inf) -> np.ndarray:
    """Epoch number per keyframe (:func:`layer_epoch_step` over the keyframes)."""
    state: dict = {}
    # one dictionary look-up per keyframe (K ≤ ~10⁴): not per IMU sample
    return np.array([layer_epoch_step(state, t, j, gap_s, max_s)
                     for t, j in zip(t_kf.tolist(), layer_kf.tolist())], dtype=np.int64)


def bias_blocks(t_kf: np.ndarray, config: GraphConfig) -> np.ndarray:
    """Bias-state index per keyframe (one per ``bias_block_s``, or one per keyframe)."""
    if config.bias_block_s > 0:
        b = np.floor((t_kf - t_kf[0]) / config.bias_block_s).astype(int)
        return np.unique(b, return_inverse=True)[1]
    return np.arange(len(t_kf))


def _require(mission, stream: str, what: str) -> None:
    if not mission.has(stream) or len(mission.streams[stream]) == 0:
        raise InsufficientDataError(f"mission {mission.name!r} has no {stream} samples; {what}")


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
    pre-pass of :mod:`auvgraph.graph.smoother`), reported by ``dvl_exclude_reports``:
    they get no factor and are not seen by the model check, the initial velocity or
    the ADCP thinning, but their keyframes stay (keyframes are placed at every usable
    ping, so the graph built with and without ``dvl_exclude`` has the same keyframes
    and the pre-pass solution, computed on the graph without the exclusion, maps key
    by key). Each DVL factor's graph index and ``dvl.csv`` row are kept in
    ``GraphProblem.dvl_factor_index`` / ``dvl_factor_row``.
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
    if _has_rows(mission, "gps"):
        g = mission.gps
        in_span = (g.t >= t_start) & (g.t <= t_end)
        deep = in_span & gps_stream.deep(np.interp(g.t, depth_t, depth), config)
        rejected += [{"stream": "gps", "t0": t0, "t1": t1, "reason": gps_stream.deep_reason(config)}
                     for t0, t1 in _runs(g.t, deep, 5.0)]
        gps_rows = np.flatnonzero(in_span & ~deep)
    dvl_rows = np.zeros(0, int)
    anchor_rows = np.zeros(0, int)   # keyframes at every usable ping, an excluded one too
    if _has_rows(mission, "dvl"):
        d = mission.dvl
        usable = (d.t >= t_start) & (d.t <= t_end) & dvl_stream.usable(d["valid"], d.as_array("vx", "vy", "vz"))
        anchor_rows = np.flatnonzero(usable)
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

    anchor_t = np.concatenate([mission.gps.t[gps_rows], mission.dvl.t[anchor_rows] if anchor_rows.size else []])
    t_kf = keyframe_times(t_start, t_end, config.keyframe_rate_hz, anchor_t)
    K = len(t_kf)
    R_kf = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], t_kf)
    bias_of_kf = bias_blocks(t_kf, config)

    # ---- model velocity (controls) -------------------------------------------
    if model_velocity_body is None:
        v_model = controls_stream.velocity_at(mission, model, t_kf)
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
        if _has_rows(mission, "controls"):
            t_ctl = mission.controls.t
            limit = controls_stream.stale_limit(t_ctl, checks)
            stale = controls_stream.age(t_ctl, t_kf) > limit
            rejected += [{"stream": "controls", "t0": t0, "t1": t1, "reason": controls_stream.stale_reason(limit)}
                         for t0, t1 in _runs(t_kf, stale & model_ok, 2.0 / config.keyframe_rate_hz)]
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
        stuck = depth_stream.stuck_rows(depth_t, depth, t_kf, v_down_kf, checks)
        depth_step = float(np.median(np.diff(depth_t))) if len(depth_t) > 1 else 1.0
        rejected += [{"stream": "depth", "t0": t0, "t1": t1, "reason": depth_stream.stuck_reason(checks)}
                     for t0, t1 in _runs(depth_t, stuck, 2.5 * depth_step)]
        if stuck.any():
            depth_t, depth = depth_t[~stuck], depth[~stuck]
    depth_kf = np.interp(t_kf, depth_t, depth)

    # ---- current-layer states (epochs for revisits) -------------------------
    layer_kf = current_layers.layer_of_depth(np.maximum(depth_kf, 0.0), config.layer_thickness_m)
    epoch_kf = _layer_epochs(t_kf, layer_kf, config.layer_revisit_gap_s, config.layer_epoch_max_s)
    uses_current = has_model or _has_rows(mission, "water_track") or _has_rows(mission, "adcp")
    attitude = (att.t, att["roll"], att["pitch"], att["yaw"])
    layout = Layout(t_kf=t_kf, R_kf=R_kf, depth_kf=depth_kf, nav_p=np.zeros((K, 3)), nav_v=np.zeros((K, 3)),
                    layer_state_kf=np.full(K, -1, dtype=np.int64), epoch_kf=epoch_kf, bias_of_kf=bias_of_kf,
                    attitude=attitude, config=config)

    # ADCP groups (ping, layer) are computed early: their layers extend the ranges.
    adcp_groups = None
    if _has_rows(mission, "adcp"):
        a = mission.adcp
        adcp_groups = adcp_stream.groups(layout, a.t, a["range"], a.as_array("ux", "uy", "uz"), a["valid"],
                                         mission.dvl.t[dvl_rows] if dvl_rows.size else None)
    layers = LayerStates(config)
    if uses_current:
        extra_at = {}
        if adcp_groups is not None:
            order = np.argsort(adcp_groups["k"], kind="stable")
            for k, j in zip(adcp_groups["k"][order].tolist(), adcp_groups["layer"][order].tolist()):
                extra_at.setdefault(k, []).append(j)
        for k in range(K):
            layers.add(k, float(t_kf[k]), int(epoch_kf[k]), int(layer_kf[k]), extra_at.get(k, ()))
        layout.layer_state_kf[:] = [layers.state_of[(int(e), int(j))] for e, j in zip(epoch_kf, layer_kf)]
    layout.state_of = layers.state_of

    # ---- IMU outlier gate (its clean specific force also feeds the initial values) ----
    f_raw = mission.imu.as_array("fx", "fy", "fz")
    w_raw = mission.imu.as_array("wx", "wy", "wz")
    rate = 1.0 / float(np.median(np.diff(imu_t)))
    f_clean, imu_rej = imu_stream.gate(f_raw, rate, config)

    # ---- initial values (bounded dead reckoning: model, DVL, water track, GPS, INS) ---
    v_model_kf = v_model
    g = mission.gps
    c_surface = gps_stream.surface_current(g.t[gps_rows], g["north"][gps_rows], g["east"][gps_rows],
                                           t_kf, R_kf, v_model_kf) if gps_rows.size else np.zeros(2)
    envelope = check.envelope if check is not None else verdict.speed_envelope(mission, model)
    top = verdict.model_speed_bound(envelope, model)
    init_v = initial_values.initial_velocity(mission, t_kf, R_kf, depth_kf, v_model, v_model_use, c_surface, dvl_rows,
                                      f_clean, config.gravity, max_speed=verdict.DEFAULT.model_speed_factor * top)
    init_p = _initial_position(mission, gps_rows, t_kf, init_v, depth_kf)
    layout.nav_p, layout.nav_v = init_p, init_v
    initial = gtsam.Values()
    key_step: dict[int, int] = {}
    for k in range(K):
        initial.insert(X(k), gtsam.Pose3(gtsam.Rot3(R_kf[k]), init_p[k]))
        initial.insert(V(k), init_v[k])
        key_step[X(k)] = k
        key_step[V(k)] = k
    for b in np.unique(bias_of_kf):
        initial.insert(B(int(b)), gtsam.imuBias.ConstantBias())
        key_step[B(int(b))] = int(np.argmax(bias_of_kf == b))
    for s, step in zip(layers.states, layers.step):
        initial.insert(C(int(s)), np.array([c_surface[0], c_surface[1], 0.0]))
        key_step[C(int(s))] = int(step)

    book = FactorBook()
    common = None
    if uses_current and config.common_current_block_s > 0:
        common = CommonCurrent(config, t_kf[0])
        layout.common_of_kf = common.emit_all(book, t_kf, initial, init_v, key_step)
    # ---- IMU ----------------------------------------------------------------
    pre = imu_stream.Preintegration(config, checks)
    imu_rej = np.asarray(imu_rej, bool)
    rejected += imu_stream.gate_reports(imu_t, imu_rej, config)
    gap_after = imu_stream.gaps(imu_t, imu_stream.gap_limit(imu_t, checks))
    rejected += imu_stream.gap_reports(imu_t, gap_after, checks)
    pims: list = []
    imu_stream.emit_start(book, layout, pre)
    imu_stream.emit(book, layout, pre, imu_t, f_clean, w_raw, gap_after, 0, K - 1, pims)

    # ---- weak start priors: keep every incremental system determined ---------
    emit_start_priors(book, layout)
    if has_model and config.model_calibration:   # the model calibrated on the mission itself
        layout.calibration_key = A(0)
        controls_stream.emit_calibration_prior(book, layout, initial, key_step)
        layout.calibration_of_kf = controls_stream.calibration_blocks(t_kf, config)
        blocks, first = np.unique(layout.calibration_of_kf, return_index=True)
        for b_prev, b, k in zip(blocks[:-1].tolist(), blocks[1:].tolist(), first[1:].tolist()):
            controls_stream.emit_calibration_walk(book, layout, b_prev, b, k, values=initial, key_step=key_step)

    # ---- attitude, depth, GPS, DVL -------------------------------------------
    attitude_stream.emit(book, layout, 0, K)
    half = 0.5 / config.keyframe_rate_hz
    rows = np.flatnonzero((depth_t >= t_kf[0] - half) & (depth_t <= t_kf[-1] + half))
    depth_stream.emit(book, layout, depth_t[rows], depth[rows], depth_rate(depth_t, depth)[rows])
    if gps_rows.size:
        gps_stream.emit(book, layout, g.t[gps_rows], g["north"][gps_rows], g["east"][gps_rows], g["sigma"][gps_rows])
    dvl_index = np.zeros(0, np.int64)
    if _has_rows(mission, "dvl"):
        d = mission.dvl
        invalid = (d.t >= t_start) & (d.t <= t_end) & (d["valid"] <= 0.5)
        if invalid.any() and dvl_rows.size:
            notes.append(f"DVL bottom track: {int(invalid.sum())} pings flagged invalid (no lock) not used")
        if dvl_rows.size:
            dvl_index = dvl_stream.emit(book, layout, d.t[dvl_rows], d.as_array("vx", "vy", "vz")[dvl_rows])

    # ---- model velocity ---------------------------------------------------------
    if has_model:
        finite = np.all(np.isfinite(v_model), axis=1)
        rejected += [{"stream": "controls", "t0": t0, "t1": t1, "reason": controls_stream.NOT_FINITE_REASON}
                     for t0, t1 in _runs(t_kf, ~finite, 2.0 / config.keyframe_rate_hz)]
        ks = np.flatnonzero(model_ok)
        controls_stream.emit(book, layout, ks, v_model[ks],
                             controls_stream.sigma(config, float(np.median(np.diff(t_kf)))))

    # ---- water track, ADCP ---------------------------------------------------------
    if _has_rows(mission, "water_track"):
        wt = mission.water_track
        vb = wt.as_array("vx", "vy", "vz")
        rows = np.flatnonzero((wt.t >= t_start) & (wt.t <= t_end) & water_track_stream.usable(wt["valid"], vb))
        water_track_stream.emit(book, layout, wt.t[rows], vb[rows])
    adcp_stream.emit(book, layout, adcp_groups)

    # ---- current layers: priors, smoothness in depth, walk in time ------------------
    layers.emit_all(book, t_kf, lambda step: c_surface)

    states, st_layer, st_epoch, _ = layers.arrays()
    usage = np.array([layout.usage.get(int(s), 0) for s in states], dtype=int)
    report_keys: dict[int, int] = {}
    if common is not None and len(states):
        order = sorted(range(len(layers.states)), key=lambda i: (layers.epoch[i], layers.layer[i]))
        reported = [order[i] for i in reported_states(st_layer, usage)]
        common.emit_reported(book, t_kf, layout.common_of_kf, layers, np.asarray(reported), initial, key_step)
        report_keys = {int(layers.states[i]): int(Q(layers.states[i])) for i in reported}
    return GraphProblem(
        graph=book.graph, initial=initial, t_kf=t_kf, R_nb=R_kf, bias_of_keyframe=bias_of_kf,
        layer_state_of_keyframe=layout.layer_state_kf, layer_states=states, layer_index=st_layer,
        layer_epoch=st_epoch, layer_depths=current_layers.layer_centre_depth(st_layer, config.layer_thickness_m),
        layer_usage=usage, factor_type=book.types, factor_time=np.asarray(book.times),
        factor_step=np.asarray(book.steps, dtype=np.int64), key_step=key_step, rejected=rejected,
        imu_outliers_t=imu_t[imu_rej], notes=notes, config=config, has_model=has_model,
        imu_pims=pims, c_surface=c_surface, model_check=check,
        common_of_keyframe=layout.common_of_kf, report_keys=report_keys, calibration_key=layout.calibration_key,
        calibration_of_keyframe=layout.calibration_of_kf,
        dvl_factor_index=dvl_index, dvl_factor_row=np.asarray(dvl_rows, dtype=np.int64)[:len(dvl_index)])


def common_current_start(cfg: GraphConfig, key: int):
    """The prior of T's first block (``key``): T near zero (``common_current_start_sigma``), its rate
    within ``common_current_rate_sigma`` (a hundredth of it vertically)."""
    rate = cfg.common_current_rate_sigma
    return current_layers.common_current_start_factor(int(key), cfg.common_current_start_sigma,
                                                      [rate, rate, 1e-2 * rate])


def emit_start_priors(book: FactorBook, layout: Layout) -> None:
    """Weak start priors that keep every incremental system determined.

    1 km on the first position, 5 m/s on the first velocity: far below what any
    measurement says, so the batch solution does not feel them."""
    t0 = layout.t_kf[0]
    for f in start_prior_factors(0, layout.nav_p[0], layout.nav_v[0]):
        book.add(f, "start_prior", t0, 0)


def start_prior_factors(k: int, position, velocity) -> tuple:
    """The weak start priors of keyframe ``k`` (1 km on X(k)'s position, 5 m/s on V(k)): a mission's
    first keyframe (:func:`emit_start_priors`), or a sub-graph's that starts later (the pre-pass)."""
    return (anchors.position_prior_factor(X(k), np.asarray(position, dtype=float), np.full(3, 1e3)),
            gtsam.PriorFactorVector(V(k), np.asarray(velocity, dtype=float), gtsam.noiseModel.Isotropic.Sigma(3, 5.0)))


def _has_rows(mission, stream: str) -> bool:
    return mission.has(stream) and len(mission.streams[stream]) > 0


def _initial_position(mission, gps_rows, t_kf, v, depth_kf) -> np.ndarray:
    """Integrate the initial velocity (trapezoid), shifted to pass through the first fix."""
    steps = 0.5 * (v[1:, :2] + v[:-1, :2]) * np.diff(t_kf)[:, None]
    ne = np.vstack([np.zeros(2), np.cumsum(steps, axis=0)])
    g = mission.gps
    t0 = g.t[gps_rows[0]]
    ne_at_fix = np.column_stack([np.interp(t0, t_kf, ne[:, 0]), np.interp(t0, t_kf, ne[:, 1])])[0]
    ne += np.array([g["north"][gps_rows[0]], g["east"][gps_rows[0]]]) - ne_at_fix
    return np.column_stack([ne, depth_kf])
