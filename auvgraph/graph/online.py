"""Online smoother: iSAM2 (or a fixed-lag iSAM2) fed keyframe by keyframe.

One step per keyframe, :class:`OnlineStep` (screening, stamps, handover, update or
recovery, the causal read-out), shared by the two drivers: the streaming navigator
(:class:`auvgraph.graph.navigator.Navigator`, which assembles each keyframe from
the rows that have arrived; ``smooth --online`` and ``auvgraph follow`` run it) and
:func:`solve_online`, which feeds an already built batch graph: a graph built from
the whole mission, so its causal estimate is not the onboard one (the DVL
pre-pass, the surface current and the IMU gate have seen the future); it is the
bench of this module's machinery, for its tests and experiments. The rest of this
docstring describes that machinery.

At keyframe k the update adds exactly the factors that would have arrived
onboard by then (``GraphProblem.factor_step == k``) and the variables first seen
at k. New states are initialised from the smoother's own prediction: the pose and
velocity by the preintegrated IMU from the previous keyframe's current estimate
(``pim.predict``), its rotation pulled towards the INS attitude by the
steady-state gain (:func:`attitude_gain`), a new current layer from the estimate
of the layer the vehicle is leaving. An independent dead reckoning would push
every velocity over the relinearisation threshold and make each update
re-eliminate the whole chain (GTSAM-NOTES.md). Robust factors that arrive
down-weighted at that prediction are re-weighted at the estimate over the next
few updates (:func:`robust_weight`), and the current layers in use are kept at
the root of the Bayes tree (:class:`_Smoother`); :func:`solve_online` lists what
each costs and saves.

ADCP pings as layer chains (``adcp="chain"``, an option; the default feeds the
bins unchanged, ``adcp="bins"``). A ping's bins give C_ji − V_k = R u_i for ~20
layers j_i at once, which ties the keyframe velocity to every one of them. The
chain option feeds each ping instead as its anchor bin (the layer nearest the
vehicle's own, normally the vehicle's layer itself) on V_k, plus the differences
between consecutive bins of the ping,

    C_j(i+1) − C_j(i) = R (u_(i+1) − u_i),   Σ = Σ_i + Σ_(i+1)      (NED, m/s)

(BetweenFactorVector on two current states: the vehicle velocity cancels). The
differences are treated as independent, which drops their ∓σ² correlation with
their neighbours and with the anchor: the chain carries less information than the
bins (each difference at half weight, only one bin on V_k). Measured on
bluewater-500 (full iSAM2, per-type thresholds below): bins median 3.8 ms, p99
12.4 ms, causal error at bottom lock 21 m; chain 5.8 / 18.4 ms and 81 m — the
velocity information of the far bins matters more than the coupling costs once
only rotations are relinearised. (With the earlier thresholds the chain did help:
first 600 s of bluewater-1h, p99 113 → 64 ms.) Either way the final estimate is
the exact batch solution (below).

At the end (full iSAM2 only) the exact graph is solved by Gauss–Newton
(:func:`auvgraph.graph.batch.solve_batch`) started at the online estimate,
because the per-type relinearisation thresholds leave stale IRLS weights on
robust factors and the online ADCP chains are an approximation (tamar-m1 with
Huber: 0.08 m from batch before, 5 mm after; bluewater-500 with the per-type
thresholds below: one relinearisation step left the final estimate 0.14 m from
batch, Gauss–Newton to convergence 0.010–0.012 m). The online final estimate
is therefore the batch solution reached from the online one; it costs one to
three batch iterations. ``OnlineSolution.incremental_position`` keeps the
estimate before that step.

After each update the causal estimate of X(k), V(k) — what the vehicle knew at
t_k — is recorded; its 1-σ comes from ``marginalCovariance`` every
``sigma_every`` updates (the call costs more than the update itself on long
chains). Per-update latency (ADCP regrouping + update + estimate) is recorded.

Fixed-lag (``lag_s``): variables whose last timestamp is older than ``lag``
seconds are marginalised, so memory and latency stay flat — by default every
``handover_period_s`` in one step (a fresh iSAM2 on the last ``lag`` seconds with
the exact marginal prior of the rest, see :meth:`_Smoother.handover`), or at every
update by ``gtsam.IncrementalFixedLagSmoother`` (``fixed_lag_engine="gtsam"``,
which re-eliminates ~170 variables per update here against ~30). Every variable touched by a step's factors gets that step's timestamp (a current
layer in use stays in the window). Factors that would touch an already
marginalised variable (a layer revisited after the lag) are dropped and counted.
The "final" fixed-lag estimate of a keyframe is its estimate when it leaves the
window.

One bad update never ends the run. Before an update each new factor is checked at
the smoother's prediction: a factor whose error is not finite (a NaN measurement)
is left out and recorded in ``OnlineSolution.rejected``. If GTSAM still throws
(e.g. an indeterminate linear system from a degenerate factor), the smoother is
rebuilt from the factors it held before that update, the keyframe's measurement
factors are deferred — recorded as rejected with the exception's first line —
and the keyframe is fed again with its structural factors only (IMU, bias walk,
attitude, current-layer priors), which always determine the new variables.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from auvgraph.graph.assembly import EPOCH_STRIDE, GraphProblem
from auvgraph.graph.batch import marginal_covariances as batch_marginals
from auvgraph.graph.batch import qr_tree, solve_batch
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.heap import release_freed_memory
from factors.keys import B, C, V, X

#: Factor types that only relate states to each other (no measurement that can be wrong).
STRUCTURAL_TYPES = frozenset({"imu", "bias_walk", "bias_prior", "attitude", "start_prior", "current_prior",
                              "current_smoothness", "current_time_walk"})
#: What GTSAM raises from a failed update: IndeterminantLinearSystemException and other C++
#: exceptions arrive as RuntimeError, std::invalid_argument as ValueError, std::out_of_range
#: as IndexError (pybind11's translation).
UPDATE_ERRORS = (RuntimeError, ValueError, IndexError)
#: ADCP bins of one ping differ in time by the echo delay only (assembly groups pings the same way).
PING_GAP_S = 0.05


@dataclass
class OnlineSolution:
    """What the online smoother knew at each keyframe, and at the end."""

    causal_position: np.ndarray       # (K,3) NED, estimate of X(k) right after update k
    causal_velocity: np.ndarray       # (K,3)
    causal_sigma: np.ndarray          # (K,3) 1-σ NED (NaN where not computed)
    final_values: gtsam.Values        # estimate after the last update (window only for fixed lag)
    final_position: np.ndarray        # (K,3)
    final_velocity: np.ndarray        # (K,3)
    latency_ms: np.ndarray            # (K,) wall time of each update step
    dropped_factors: int = 0
    lag_s: float | None = None
    extra_updates: int = 0
    final_current: dict = field(default_factory=dict)  # layer state -> (3,) estimate
    incremental_position: np.ndarray | None = None  # (K,3) before the final relinearisation step
    rejected: list[dict] = field(default_factory=list)  # {"stream", "t0", "t1", "reason"} per left-out factor group
    adcp: str = "bins"
    handover_keyframes: list[int] = field(default_factory=list)  # fixed lag "handover": where it restarted


#: Per-type relinearisation thresholds, used when the online run relinearises
#: (``solve_online(relinearize=True)``; tangent-space units; Pose3 is [rotation,
#: translation], the bias [accelerometer, gyro]). Only the rotation would be relinearised:
#: given the rotation, position, velocity and current enter every factor linearly, so a
#: relinearisation there changes nothing but costs a re-elimination (see :func:`isam2_params`).
RELINEARIZE_THRESHOLDS = {
    "x": [1e-4, 1e-4, 1e-4, 1e3, 1e3, 1e3],
    "v": [1e3, 1e3, 1e3],
    "b": [1e-2, 1e-2, 1e-2, 1e-4, 1e-4, 1e-4],
    "c": [1e3, 1e3, 1e3],
    "t": [1e3] * 6,         # the depth-uniform current [T, Ṫ] and its split (linear, as the layers)
    "w": [1e3, 1e3, 1e3],
    "q": [1e3, 1e3, 1e3],
    "a": [1e3, 1e3, 1e3],   # the model calibration (enters the model-velocity factor linearly)
}
#: Wildfire threshold of the back-substitution (tangent units: m, m/s, rad) for GTSAM's
#: fixed lag, whose window estimates are read as keyframes leave it. The newest keyframe
#: sits at the root and is always solved exactly; older states are refreshed only when
#: their correction exceeds this.
WILDFIRE_THRESHOLD = 0.01
#: The same for the full iSAM2 and the handover fixed lag, which during the run read only
#: root states (the causal estimate, the current layer in use, the bias) and take a full
#: back-substitution where they need older ones (the end of the run, each handover):
#: older states are left stale until then (bluewater-1h, full iSAM2 relinearising at every
#: update, p99 58 → 22 ms against 0.01).
WILDFIRE_THRESHOLD_FULL = 1.0
#: Online re-weighting of robust factors (see :func:`robust_weight`): how many updates after
#: its arrival a down-weighted factor's weight is re-evaluated at the estimate, and by how
#: much the weight must move for the factor to be replaced.
REWEIGH_PASSES = 4
REWEIGH_TOLERANCE = 0.05
#: Current layers touched in the last this-many seconds stay at the root of the Bayes tree
#: (see :class:`_Smoother`).
ROOT_LAYERS_S = 3.0
#: At a new layer epoch, the previous epoch's layers touched in the last this-many seconds that have
#: no successor yet stay in the root until their successor's time walk arrives (at most this long;
#: about the ADCP's ping cycle; see :class:`_Smoother`).
EPOCH_HOLD_S = 6.0
#: A Symbol key's character (its top 8 bits) for the layer states and the depth-uniform current, and
#: the mask of its index.
_C_CHAR, _T_CHAR = ord("c"), ord("t")
_INDEX_MASK = (1 << 56) - 1


def isam2_params(relinearize_threshold: float | dict | None = None, relinearize_skip: int = 1,
                 wildfire_threshold: float | None = None, relinearize: bool = True,
                 partial_check: bool = True) -> gtsam.ISAM2Params:
    """iSAM2 with QR factorisation (GTSAM-NOTES: Cholesky fails on these chains).

    ``relinearize`` False: no relinearisation at all, every factor stays linearised
    where it was added. Otherwise thresholds per variable type (``relinearize_threshold`` None,
    :data:`RELINEARIZE_THRESHOLDS`). The nonlinearity of this graph is the
    rotation, through R_0ᵀ in the ImuFactor: a rotation change δθ moves the
    predicted velocity by δθ·gΔt (0.5 mm/s per 1e-4 rad at Δt = 0.5 s), so
    rotations relinearise at 1e-4 rad (about the INS attitude σ). Positions,
    velocities and currents enter linearly given the rotation (ImuFactor, GPS,
    depth, DVL, model velocity, water track, ADCP are all linear in them), so
    relinearising them gains nothing; their thresholds are set out of reach
    (1e3). With 0.5 m / 0.1 m/s a bottom lock moved the whole descent over the
    threshold and one update relinearised 1 300 variables (bluewater-1h first
    600 s, full iSAM2: p99 64 ms, max 130 ms); the bias enters through the
    preintegration's first-order correction, so its thresholds are loose too
    (1e-2 m/s², 1e-4 rad/s). A float sets one threshold for all.
    ``wildfire_threshold`` (None: :data:`WILDFIRE_THRESHOLD`) bounds how stale the
    back-substituted estimate of old states may be. ``partial_check``: GTSAM's
    relinearisation check descends from the root only, through the cliques that
    hold a variable over its threshold, instead of visiting every variable.
    """
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    if relinearize_threshold is None:
        relinearize_threshold = RELINEARIZE_THRESHOLDS
    if isinstance(relinearize_threshold, dict):
        thresholds = gtsam.ISAM2ThresholdMap()
        for symbol, value in relinearize_threshold.items():
            thresholds.insert((symbol, np.asarray(value, dtype=float)))
        params.setRelinearizeThreshold(thresholds)
    else:
        params.setRelinearizeThreshold(float(relinearize_threshold))
    params.relinearizeSkip = int(relinearize_skip)
    params.enableRelinearization = bool(relinearize)
    params.enablePartialRelinearizationCheck = bool(partial_check)
    if wildfire_threshold is None:
        wildfire_threshold = WILDFIRE_THRESHOLD
    if wildfire_threshold > 0:
        gn = gtsam.ISAM2GaussNewtonParams()
        gn.setWildfireThreshold(float(wildfire_threshold))
        params.setOptimizationParams(gn)
    return params


def _step_slices(problem: GraphProblem) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(problem.factor_step, kind="stable")
    bounds = np.searchsorted(problem.factor_step[order], np.arange(problem.n_keyframes + 1))
    return order, bounds


def adcp_layer_chain(factors: list, layers: list[int], anchor_layer: int) -> list:
    """One ping's ADCP bin factors as its anchor bin plus consecutive-bin differences.

    ``factors``: BetweenFactorVector(V_k, C_j, R u) of one ping (error C_j − V_k − R u),
    ``layers``: their layer numbers j, ``anchor_layer``: the vehicle's own layer.
    Returns the anchor's factor unchanged (the bin whose layer is nearest
    ``anchor_layer``) and, walking away from it up and down the water column,
    BetweenFactorVector(C_a, C_b, R u_b − R u_a) with covariance Σ_a + Σ_b and the
    bins' robust kernel (see the module docstring for what this approximation drops).
    """
    if len(factors) <= 1:
        return list(factors)
    layers = np.asarray(layers)
    order = np.argsort(layers, kind="stable")
    a = int(order[np.argmin(np.abs(layers[order] - anchor_layer))])
    pos = int(np.flatnonzero(order == a)[0])
    out = [factors[a]]
    for side in (order[pos + 1:], order[:pos][::-1]):
        prev = a
        for i in side:
            out.append(_bin_difference(factors[int(prev)], factors[int(i)]))
            prev = int(i)
    return out


def _bin_difference(f_a, f_b) -> gtsam.BetweenFactorVector:
    """BetweenFactorVector(C_a, C_b, m_b − m_a) from bins (V, C_a, m_a) and (V, C_b, m_b)."""
    noise_a, noise_b = f_a.noiseModel(), f_b.noiseModel()
    kernel = None
    if isinstance(noise_a, gtsam.noiseModel.Robust):
        kernel = noise_a.robust()
        noise_a, noise_b = noise_a.noise(), noise_b.noise()
    cov = np.asarray(noise_a.covariance()) + np.asarray(noise_b.covariance())
    noise = gtsam.noiseModel.Gaussian.Covariance(cov)
    if kernel is not None:
        noise = gtsam.noiseModel.Robust.Create(kernel, noise)
    return gtsam.BetweenFactorVector(f_a.keys()[1], f_b.keys()[1],
                                     np.asarray(f_b.measured()) - np.asarray(f_a.measured()), noise)


def _layer_of_key(key: int) -> int:
    return int(gtsam.Symbol(key).index()) % EPOCH_STRIDE


def _epoch_of_key(key: int) -> int:
    """The layer epoch of a layer-state key C(epoch · EPOCH_STRIDE + layer) (from its index bits)."""
    return (key & _INDEX_MASK) // EPOCH_STRIDE


def _regroup_adcp(items: list, problem: GraphProblem) -> list:
    """Replace the ADCP bin factors among ``items`` (factor, type, time) by layer chains per ping."""
    bins = [it for it in items if it[1] == "adcp"]
    if len(bins) < 2:
        return items
    out = [it for it in items if it[1] != "adcp"]
    bins.sort(key=lambda it: (it[0].keys()[0], it[2]))
    ping: list = []
    for it in bins + [None]:
        if ping and (it is None or it[0].keys()[0] != ping[0][0].keys()[0] or it[2] - ping[-1][2] > PING_GAP_S):
            k = int(gtsam.Symbol(ping[0][0].keys()[0]).index())
            own = int(problem.layer_state_of_keyframe[k]) if 0 <= k < problem.n_keyframes else -1
            anchor = own % EPOCH_STRIDE if own >= 0 else _layer_of_key(ping[0][0].keys()[1])
            chain = adcp_layer_chain([p[0] for p in ping], [_layer_of_key(p[0].keys()[1]) for p in ping], anchor)
            out.extend((f, "adcp", ping[0][2]) for f in chain)
            ping = []
        if it is not None:
            ping.append(it)
    return out


class _Smoother:
    """The iSAM2 or fixed-lag smoother with what is needed to rebuild it after a failed update.

    ``engine`` "isam2" (full), "gtsam" (``IncrementalFixedLagSmoother``) or "handover"
    (an iSAM2 restarted on its last ``lag`` seconds every ``period`` seconds; see
    :func:`solve_online`).

    Ordering (iSAM2 engines): each update re-eliminates the cliques holding the
    variables its factors touch and every clique above them. GTSAM orders the
    touched variables last, at the root; a ping's bins touch ~10 layers (one ADCP
    head per keyframe, the heads alternate), so the layers of the other head, seen
    by the previous keyframe, sink below the root, and the next ping re-eliminates
    the path back up to them. ``root_layers_s`` > 0 keeps every current layer
    touched in the last that-many seconds in the last ordering group with the
    update's own variables, so each ping's layers are already in the root clique.
    The estimate does not depend on the ordering. First measured on bluewater-1h
    (30 s fixed lag, 10 s of layers, same run otherwise): per-update p99 23 →
    6.4 ms, variables re-eliminated p99 159 → 86, causal error mean 1.73 m both;
    :func:`solve_online` has the figures of the chosen 3 s.

    A new layer epoch (:func:`auvgraph.graph.assembly.layer_epoch_step`): its states
    appear at its first keyframe (with the layers used in the seconds before it,
    :class:`auvgraph.graph.assembly.LayerStates`), each linked by a time walk to the
    previous epoch's state of its layer, and from then on only the new states are
    touched. The old states are therefore never put in the last group (nor kept there
    as recently touched): in the update that adds the walk they are eliminated first,
    below their successors. Left in the last group with the new ones, they were ordered
    above them (COLAMD within the group) and stayed there: the next ping onto the new
    states re-eliminated both epochs' layers (bluewater-1h: 84 variables against ~55 for
    a ping, a 6.5 ms update). A previous epoch's layer in use up to the change that has
    no successor yet (a layer the epoch's first keyframe did not carry) waits in the last
    group for ``hold_s`` (:data:`EPOCH_HOLD_S`, about a ping cycle), so that the walk of
    its first ping finds it at the root. The figures are in docs/online.md, "What sets
    the p99".

    The fixed lag (``handover``, ``epoch_restart``) restarts its window at the keyframe
    that opens an epoch, before that keyframe's update, when the window then spans at
    least lag + period / 2 (otherwise at the period, as always). The change's update
    then lands on the restarted tree, whose root holds the layers in use, and its cost
    falls in the keyframe that pays the restart. Left to a running tree, the change
    leaves the new layers at the root and the old ones below it eliminated one by one, a
    staircase of single-layer cliques (each old layer linked to the next by the
    smoothness and to its successor by the walk) with ~29 root variables as separator
    (bluewater-1h: 14-22 cliques of ~100 columns), which the next updates re-eliminated
    (6-12 ms each). When the window restarts changes the estimate only through the point
    the marginal prior is linearised at (exact there); the figures
    are in docs/online.md.
    """

    def __init__(self, params: gtsam.ISAM2Params, lag_s: float | None, engine: str = "isam2",
                 period_s: float = 0.0, root_layers_s: float = ROOT_LAYERS_S,
                 reweigh_passes: int = REWEIGH_PASSES, epoch_restart: bool = True) -> None:
        self.params = params
        self.root_layers_s = float(root_layers_s)
        self.layer_touch: dict[int, float] = {}       # current-layer key -> last time a factor touched it
        self.layer_epoch = 0                          # the newest layer epoch the updates have touched
        self.layer_seen: dict[int, float] = {}        # layer key -> last touch, over the last hold_s
        self.waiting: set[int] = set()                # old-epoch layers in use at the change, without successor
        self.epoch_t0 = 0.0                           # time of the newest epoch's first update
        self.epoch_restart = bool(epoch_restart) and engine == "handover"
        self.hold_s = EPOCH_HOLD_S
        self.reweigh_passes = int(reweigh_passes) if engine != "gtsam" else 0
        self.reweigh: list[list] = []                 # [engine factor index, robust factor, weight held, passes left]
        self.lag_s = lag_s
        self.kind = engine
        self.period_s = period_s
        self.accepted = gtsam.NonlinearFactorGraph()  # isam2 / handover: every factor the engine holds
        self.last_result = None                        # ISAM2Result of the last update
        self.t_start: float | None = None              # handover: time the engine's window starts
        self.handovers = 0
        self.last_estimate: gtsam.Values | None = None  # handover: the estimate the window was restarted at
        # handover: the current-layer states the restart dropped, {key: (estimate, marginal covariance)}
        # (the driver takes them, e.g. the fixed-lag navigator's currents.csv)
        self.left_currents: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.last_keys: set[int] = set()   # the variables the last update's own factors touched
        self.engine = self._new()

    def _new(self):
        return (gtsam.IncrementalFixedLagSmoother(float(self.lag_s), self.params) if self.kind == "gtsam"
                else gtsam.ISAM2(self.params))

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamps: dict,
               track: bool = True, weights: list | None = None, root: set | None = None) -> None:
        """One engine update; ``track`` False: no re-weighting (a restart of the engine).

        ``weights``: the robust weight of each factor of ``graph`` at the prediction
        (:func:`_screen`); those that entered down-weighted are re-weighted later.
        ``root``: variables to order last, in the root clique (a restart: see :meth:`_root_keys`)."""
        if self.kind == "gtsam":
            self.engine.update(graph, values, stamps)
            self.last_result = self.engine.getISAM2Result()
        else:
            n_own = graph.size()
            remove, clones = self._reweighed() if track and self.reweigh_passes else ([], [])
            for clone in clones:
                graph.add(clone[0])
            params = self._ordering(graph, stamps) if root is None else self._restart_ordering(root)
            if track:
                self.last_keys = set(graph.keyVector()) if graph.size() else set()
            if remove:
                params.removeFactorIndices = remove
            self.last_result = self.engine.update(graph, values, params)
            index = self.last_result.getNewFactorsIndices()
            self.accepted.push_back(graph)
            for i in remove:
                self.accepted.remove(i)
            for j, (_, entry) in enumerate(clones):
                entry[0] = int(index[n_own + j])
            if track and self.reweigh_passes and weights is not None:
                for j, w in enumerate(weights[:n_own]):
                    if w is not None and w < 1.0 - REWEIGH_TOLERANCE:
                        self.reweigh.append([int(index[j]), graph.at(j), w, self.reweigh_passes])

    def _reweighed(self) -> tuple[list[int], list]:
        """Factors whose robust weight at the estimate moved: (indices to remove, [(clone, entry)])."""
        remove, clones, keep = [], [], []
        estimate = gtsam.Values()  # the estimates read so far (ADCP bins of one ping share V_k)
        for entry in self.reweigh:
            index, factor, held, left = entry
            try:
                for key in factor.keys():
                    if not estimate.exists(key):
                        estimate.insert(key, _estimate(self.engine, key))
                w = robust_weight(factor, estimate)
            except UPDATE_ERRORS:  # a key no longer held (marginalised): stop tracking
                continue
            entry[3] = left - 1
            if abs(w - held) > REWEIGH_TOLERANCE:
                remove.append(index)
                entry[2] = w
                clones.append((reweighted(factor, w), entry))
            if entry[3] > 0:
                keep.append(entry)
        self.reweigh = keep
        return remove, clones

    def _ordering(self, graph: gtsam.NonlinearFactorGraph, stamps: dict) -> gtsam.ISAM2UpdateParams:
        """The update's own variables and the recently touched layers in the last group (a previous
        epoch's layers only while they wait for their successor: see the class docstring)."""
        params = gtsam.ISAM2UpdateParams()
        if self.root_layers_s <= 0 or not stamps or graph.size() == 0:
            return params  # GTSAM's default: the update's own variables last
        t_now = max(stamps.values())
        groups = gtsam.KeyGroupMap()
        keys = graph.keyVector()
        newest = self._newest_epoch(keys)
        if newest > self.layer_epoch:
            self.waiting = {key for key, t in self.layer_seen.items()
                            if t >= t_now - self.hold_s and _epoch_of_key(key) < newest}
            self.epoch_t0 = t_now
            self.layer_epoch = newest
        for key in keys:
            ch = key >> 56
            if ch == _C_CHAR and _epoch_of_key(key) < newest:
                self.waiting.discard(key)   # the far end of its successor's time walk: eliminated first
                continue
            groups.insert2(key, 1)
            if ch == _C_CHAR or ch == _T_CHAR:   # layers and the depth-uniform current: hubs
                self.layer_touch[key] = t_now
                self.layer_seen[key] = t_now
        for key, t in list(self.layer_touch.items()):
            if t < t_now - self.root_layers_s or (key >> 56 == _C_CHAR and _epoch_of_key(key) < newest):
                del self.layer_touch[key]
            elif self.engine.valueExists(key):  # not marginalised (a lag shorter than root_layers_s)
                groups.insert2(key, 1)
        if self.waiting:
            if t_now - self.epoch_t0 > self.hold_s:
                self.waiting = set()
            for key in self.waiting:
                if self.engine.valueExists(key):
                    groups.insert2(key, 1)
        if len(self.layer_seen) > 64:
            self.layer_seen = {key: t for key, t in self.layer_seen.items() if t >= t_now - self.hold_s}
        params.constrainedKeys = groups
        return params

    def _root_keys(self, kept: set) -> set:
        """A restart's root: what the next updates will touch again, as in the running engine.

        The variables of the last update's own factors (the newest keyframe, its bias,
        layer, current and calibration blocks) and the layers touched in the last
        ``root_layers_s``, among those ``kept``. Left to COLAMD, the restarted window put
        them anywhere, and the next updates re-eliminated the paths from them to the root:
        bluewater-1h, 30 s lag, first 1200 s, the two updates after each of the first five
        handovers re-eliminated 64-145 variables (6-26 ms CPU; ~46 and ~2.5 ms otherwise),
        with this root 27-85 (1.8-8.8 ms). The estimate is the same (to 1e-9 m).
        The layers of the current epoch seen in the last ``hold_s`` (both ADCP heads' last
        pings, not only the last ``root_layers_s``) are in it as well: the whole hour, the
        first and second updates after a handover re-eliminated 77-86 variables with the
        3 s of layers (5.7-10.3 ms CPU for the update, 11-15 ms for the keyframe) and
        63-66 with these (4.5 ms, 8.5-9.4 ms), and the 30 s fixed lag's p99 went
        12.33 -> 10.87 ms CPU (quiet host, one run each)."""
        t_now = max(self.layer_seen.values(), default=-np.inf)
        seen = {key for key, t in self.layer_seen.items() if t >= t_now - self.hold_s
                and (key >> 56 != _C_CHAR or _epoch_of_key(key) >= self.layer_epoch)}
        return {key for key in set(self.last_keys) | set(self.layer_touch) | seen if key in kept}

    @staticmethod
    def _restart_ordering(root: set) -> gtsam.ISAM2UpdateParams:
        params = gtsam.ISAM2UpdateParams()
        if root:
            groups = gtsam.KeyGroupMap()
            for key in root:
                groups.insert2(key, 1)
            params.constrainedKeys = groups
        return params

    def due(self, t_k: float, graph: gtsam.NonlinearFactorGraph | None = None) -> bool:
        """Handover before the update of ``graph``: has the engine's window grown to lag + period,
        or does ``graph`` open a new layer epoch in a window of at least lag + period / 2 (see the
        class docstring)?"""
        if self.kind != "handover":
            return False
        if self.t_start is None:
            self.t_start = t_k
        span = t_k - self.t_start
        if (self.epoch_restart and graph is not None and span >= self.lag_s + 0.5 * self.period_s
                and self._newest_epoch(graph.keyVector()) > self.layer_epoch):
            return True
        return span >= self.lag_s + self.period_s

    def _newest_epoch(self, keys) -> int:
        """The newest layer epoch among the updates so far and the layer states of ``keys``."""
        newest = self.layer_epoch
        for key in keys:
            if key >> 56 == _C_CHAR:   # a Symbol's character is its key's top 8 bits
                newest = max(newest, _epoch_of_key(key))
        return newest

    def handover(self, t_k: float, last_touch: dict) -> None:
        """Restart the engine on the variables touched in the last ``lag`` seconds.

        The factors on older variables are linearised at the current estimate and
        those variables eliminated (QR): the remaining Gaussian factors on the
        boundary variables are the exact marginal prior at that linearisation point
        (LinearContainerFactor). The new engine gets that prior, every factor among
        the kept variables, and the current estimate: the estimate is unchanged,
        the window (and memory) shrinks back to ``lag``. The current-layer states it
        drops go to ``left_currents`` with their marginal covariance in the window,
        all from one elimination and one square-root pass (:func:`marginal_covariances`); then the old engine
        is freed and the heap's free pages handed back (:func:`auvgraph.graph.heap.release_freed_memory`).
        """
        t_keep = t_k - self.lag_s
        estimate = self.engine.calculateBestEstimate()  # the wildfire leaves old states stale
        self.last_estimate = estimate
        held = set(estimate.keys())
        kept = {key for key in held if last_touch.get(key, -np.inf) >= t_keep}
        refeed, old = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
        position: dict[int, int] = {}  # engine factor index -> its position in the refeed graph
        for i in range(self.accepted.size()):
            f = self.accepted.at(i)
            if f is None:
                continue
            if all(key in kept for key in f.keys()):
                position[i] = refeed.size()
                refeed.add(f)
            else:
                old.add(f)
        dropped = sorted(held - kept)
        graph = gtsam.NonlinearFactorGraph(refeed)
        marginal = None
        if dropped and old.size():
            old_keys = set(old.keyVector())
            # eliminate the dropped variables in a COLAMD order (keys sorted by symbol would be a
            # disastrous order: 0.1 s for 20 s of a descent, minutes for 2 min)
            # (linearize and the container factor read only their own keys' values from the estimate)
            marginal = old.linearize(estimate).eliminatePartialMultifrontal(
                [k for k in dropped if k in old_keys], gtsam.EliminateQR)[1]
            for i in range(marginal.size()):
                g = marginal.at(i)
                if g is not None and not g.empty():
                    graph.add(gtsam.LinearContainerFactor(g, estimate))
        layers = [key for key in dropped if chr(gtsam.Symbol(key).chr()) == "c"]
        if layers:
            # their marginal covariances in the window, all from one elimination (one call per layer
            # cost ~3-7 ms each, ~0.5 s for the 124 layers of a deep descent's handover; their joint
            # as one dense root block: 100-230 ms)
            graph_all = gtsam.NonlinearFactorGraph(refeed)
            graph_all.push_back(old)
            covs = marginal_covariances(graph_all, self.engine.getLinearizationPoint(), layers)
            for key in layers:
                self.left_currents[key] = (np.asarray(estimate.atVector(key)), covs[key])
        # the old engine and the dropped part's elimination go before the new engine is built
        # (the peak of resident memory is the handover's)
        del old, refeed, marginal
        self.engine = None
        self.engine = gtsam.ISAM2(self.params)
        self.accepted = gtsam.NonlinearFactorGraph()
        self.update(graph, _subset(estimate, kept), {}, track=False, root=self._root_keys(kept))
        # the factors still being re-weighted keep their passes under their new indices
        index = self.last_result.getNewFactorsIndices()
        self.reweigh = [[int(index[position[e[0]]])] + e[1:] for e in self.reweigh if e[0] in position]
        self.t_start = t_keep
        self.handovers += 1
        release_freed_memory()

    def rebuild(self, n_failed: int, values: gtsam.Values, stamps: dict) -> None:
        """A fresh smoother holding what this one held before the update that added ``n_failed`` factors."""
        old = self.engine
        theta = gtsam.Values(old.getLinearizationPoint())
        if self.kind == "gtsam":
            held = old.getFactors()
            graph = gtsam.NonlinearFactorGraph()
            for i in range(held.size() - n_failed):
                f = held.at(i)
                if f is not None:
                    graph.add(f)
        else:
            graph = gtsam.NonlinearFactorGraph()
            for i in range(self.accepted.size()):
                if self.accepted.at(i) is not None:  # removed by a re-weighting
                    graph.add(self.accepted.at(i))
        self.reweigh = []
        keys = set(graph.keyVector())
        start = _subset(theta, keys)
        self.engine = self._new()
        if self.kind == "gtsam":
            self.engine.update(graph, start, {k: v for k, v in stamps.items() if k in keys})
        else:
            self.accepted = gtsam.NonlinearFactorGraph()
            self.update(graph, start, {}, track=False)


def marginal_covariances(graph: gtsam.NonlinearFactorGraph, theta: gtsam.Values, keys: list) -> dict:
    """{key: marginal covariance} of several vector ``keys`` of ``graph`` at ``theta``, in one pass.

    The graph linearised at ``theta`` (what iSAM2's ``marginalCovariance`` uses: its
    linearisation point) is eliminated by QR in a COLAMD order, and the batch
    smoother's square-root pass over that tree (:func:`auvgraph.graph.batch.marginal_covariances`)
    gives every key's block (equal to one ``marginalCovariance`` call per key, tested).
    A key the graph does not determine gets NaN."""
    keys = list(keys)
    try:
        covs = batch_marginals(qr_tree(graph.linearize(theta)), keys)
    except UPDATE_ERRORS:
        covs = {}
    out = {}
    for key in keys:
        if key in covs:
            out[key] = np.asarray(covs[key])
        else:
            dim = theta.atVector(key).size if theta.exists(key) else 3
            out[key] = np.full((dim, dim), np.nan)
    return out


def _subset(values: gtsam.Values, keys: set) -> gtsam.Values:
    """The values of ``keys`` held in ``values`` (walking the smaller of the two: a handover
    takes a marginal factor's few keys out of a window of ~1000)."""
    out = gtsam.Values()
    if len(keys) < values.size():
        for key in keys:
            if values.exists(key):
                out.insert(key, _value(values, key))
    else:
        for key in values.keys():
            if key in keys:
                out.insert(key, _value(values, key))
    return out


_TYPE_NAMES = {"x": "Pose3", "b": "ConstantBias"}


def _type_name(key: int) -> str:
    """GTSAM's name of the value type of a key (pose X, bias B, vectors V and C)."""
    return _TYPE_NAMES.get(chr(key >> 56), "Vector")   # a Symbol's character: its key's top 8 bits


def _value(values: gtsam.Values, key: int):
    return getattr(values, "at" + _type_name(key))(key)


def _estimate(engine, key: int):
    """The engine's current estimate of one variable."""
    return getattr(engine, "calculateEstimate" + _type_name(key))(key)


def robust_weight(factor, values: gtsam.Values) -> float:
    """IRLS weight w(‖Σ^-½ e‖) of a factor with a robust noise model at ``values``.

    GTSAM fixes a robust factor's weight when it linearises it, at the variables'
    linearisation point. Online that point is the prediction the variables were
    added at; positions, velocities and currents never cross their thresholds
    (:func:`isam2_params`), and a pose is relinearised only when its rotation
    does, which the blended attitude guess makes rare, so a measurement that disagrees with
    the prediction by more than the kernel's k (a bottom lock after a long
    descent: the DVL is 0.004 m/s against a prediction off by 0.1 m/s) would keep
    the small weight of an outlier for good. The online smoother therefore
    re-evaluates, for :data:`REWEIGH_PASSES` updates, the weight of every robust
    factor that entered down-weighted, at the current estimate, and replaces the
    factor by its Gaussian equivalent at the new weight (:func:`reweighted`): one
    IRLS step per update, on the recent factors only. With Gaussian noise models
    the online causal estimate equals the exact causal (batch) solution; with
    Huber the difference is the IRLS state of the recent factors. Measured on the
    synthetic descent of tests/test_graph_online.py (largest difference from the
    exact causal solution, north): no re-weighting 0.62 m, 4 passes 0.31 m, 10
    passes 0.17 m; relinearising rotations at every update (the earlier design)
    gave 0.20 m. On bluewater-1h (full iSAM2) the causal error against truth is
    mean / max 2.04 / 7.73 m without, 1.58 / 3.75 m with 4 passes (p99 8 ms;
    10 passes: 13 ms, as the replaced factors' variables sink deeper).
    """
    noise = factor.noiseModel()
    e = noise.noise().whiten(np.asarray(factor.unwhitenedError(values), dtype=float))
    r = math.sqrt(float(e.dot(e)))   # np.linalg.norm of a vector (its own sum), without its overhead
    return float(noise.robust().weight(r)) if math.isfinite(r) else float("nan")


def reweighted(factor, weight: float):
    """The factor with its robust noise model replaced by the base Gaussian at IRLS weight ``weight``."""
    base = factor.noiseModel().noise()
    return factor.cloneWithNewNoiseModel(gtsam.noiseModel.Gaussian.SqrtInformation(np.sqrt(weight) * base.R()))


class OnlineStep:
    """One keyframe's update, the same for every online driver.

    The drivers (:func:`solve_online`, which feeds an already built graph, and the
    streaming :class:`auvgraph.graph.navigator.Navigator`, which assembles it row by
    row) make the keyframe's new values (the prediction) and its factors; this step
    does the rest, in this order: with a fixed lag, leave out the factors that touch a
    variable already marginalised (counted in ``dropped``); screen the measurements at
    the prediction (:func:`_screen`); stamp every variable touched; hand the window
    over when due (``on_handover`` then records the keyframes leaving it); update,
    or recover from a failed update (:func:`_recover`); read the causal pose, velocity
    and, every ``sigma_every`` keyframes, the NED position covariance.
    """

    def __init__(self, smoother: _Smoother, sigma_every: int = 1, rejected: list | None = None) -> None:
        self.smoother = smoother
        self.sigma_every = int(sigma_every)
        self.rejected = rejected if rejected is not None else []  # shared with the driver's own reports
        self.guesses = gtsam.Values()       # the prediction of every variable fed so far (screening)
        self.last_touch: dict[int, float] = {}
        self.dropped = 0
        self.handover_at: list[int] = []

    def step(self, k: int, t_k: float, values: gtsam.Values, items: list, on_handover=None):
        """Feed keyframe ``k``: returns (pose, velocity, NED position covariance or None)."""
        sm = self.smoother
        lag = sm.lag_s
        if lag is not None:
            touch, oldest = self.last_touch, t_k - lag

            def gone(key: int) -> bool:
                # last touched before the lag; a key no longer stamped (the handover forgot it, below)
                # that neither this step nor the engine holds has left the window for good (GTSAM's
                # fixed lag has no handover: every key it held is stamped)
                t = touch.get(key)
                if t is not None:
                    return t < oldest
                return sm.kind == "handover" and not (values.exists(key) or sm.engine.valueExists(key))

            kept = [it for it in items if not any(gone(key) for key in it[0].keys())]
            self.dropped += len(items) - len(kept)
            items = kept
        self.guesses.insert(values)
        items, weights = _screen(items, self.guesses, self.rejected)
        graph = gtsam.NonlinearFactorGraph()
        stamps: dict[int, float] = {}
        for factor, _, _ in items:
            graph.add(factor)
        for key in graph.keyVector():
            stamps[key] = t_k
        if lag is not None:
            self.last_touch.update(stamps)
            if sm.due(t_k, graph):
                sm.handover(t_k, self.last_touch)
                self.handover_at.append(k)
                # bounded memory: the stamps and predictions of the variables it marginalised go
                # (a factor on one of them is still left out, by gone() above)
                t_keep = t_k - lag
                for key in [key for key, t in self.last_touch.items() if t < t_keep]:
                    del self.last_touch[key]
                for key in [key for key in self.guesses.keys()
                            if not (sm.engine.valueExists(key) or values.exists(key))]:
                    self.guesses.erase(key)
                if on_handover is not None:
                    on_handover()
        try:
            sm.update(graph, values, stamps, weights=weights)
            pose = sm.engine.calculateEstimatePose3(X(k))
            if not np.all(np.isfinite(pose.translation())):
                raise RuntimeError("the update gave a non-finite pose estimate")
        except UPDATE_ERRORS as exc:
            pose = _recover(sm, graph.size(), items, values, stamps, self.last_touch, t_k, exc, self.rejected)
        vel = sm.engine.calculateEstimateVector(V(k))
        cov = None
        if self.sigma_every and k % self.sigma_every == 0:
            try:
                R = pose.rotation().matrix()
                cov = R @ np.asarray(sm.engine.marginalCovariance(X(k)))[3:6, 3:6] @ R.T
            except RuntimeError:  # nearly indeterminate at this step: no sigma
                cov = None
        if lag is not None and k % 20 == 0:  # predictions of variables that left the window are not needed
            for key in list(_marginalised(self.guesses, self.last_touch, t_k - lag)):
                self.guesses.erase(key)
        return pose, vel, cov


def solve_online(problem: GraphProblem, lag_s: float | None = None, sigma_every: int = 1,
                 final_iterations: int = 5, relinearize_threshold: float | dict | None = None,
                 final_relinearize: bool = True, adcp: str | None = None, relinearize_skip: int = 1,
                 wildfire_threshold: float | None = None,
                 fixed_lag_engine: str = "handover", handover_period_s: float = 120.0,
                 relinearize: bool = True, root_layers_s: float = ROOT_LAYERS_S,
                 partial_check: bool = True, reweigh_passes: int = REWEIGH_PASSES) -> OnlineSolution:
    """Feed ``problem`` to iSAM2 (``lag_s`` None) or a fixed-lag smoother, keyframe by keyframe.

    What keeps each update small (each measured on bluewater-1h, 7201 keyframes,
    full iSAM2, the rest unchanged; figures are per-update latency p99):

    * the layers in the root (``root_layers_s``, see :class:`_Smoother`; 0 is
      GTSAM's own ordering): 11.9 → 5.7 ms at 3 s (6.3 ms at 5 s, 13.1 ms at 20 s:
      a larger root costs more than it saves);
    * the blended attitude guess (:func:`attitude_gain`): with the INS attitude
      as the guess, the previous pose crossed the 1e-4 rad threshold at every
      update, and each relinearisation costs GTSAM a walk over the whole tree and
      every value; the per-update cost grew with the mission (update median in
      the ascent 5.5 → 2.6 ms, whole-run p99 13.3 → 6.5 ms);
    * ``partial_check``: GTSAM's relinearisation check descends from the root
      only (``enablePartialRelinearizationCheck``) instead of visiting every
      variable;
    * the wildfire of the full iSAM2 (:data:`WILDFIRE_THRESHOLD_FULL`; None
      gives it to the full iSAM2 and the handover fixed lag, whose window
      estimates are read by a full back-substitution at each handover, and
      :data:`WILDFIRE_THRESHOLD` to GTSAM's fixed lag).

    ``relinearize`` False switches GTSAM's relinearisation off altogether;
    ``relinearize_threshold`` (None: :data:`RELINEARIZE_THRESHOLDS`) applies every
    ``relinearize_skip`` updates otherwise. Robust factors are re-weighted for
    ``reweigh_passes`` updates after they arrive (:func:`robust_weight`; 0: never,
    GTSAM's weight at the prediction is kept).

    ``adcp``: "chain" (per ping: anchor bin + consecutive-bin differences) or "bins"
    (the assembler's factors unchanged, the default: see the module docstring).
    The fixed lag accepts "bins" only: GTSAM 4.3.0's IncrementalFixedLagSmoother
    throws "Asking to remove variables from the variable index that are not
    unused" when it marginalises a chain of current states (bluewater-1h, ~200 s).

    Fixed lag (``lag_s``): ``fixed_lag_engine`` "handover" (default) runs a plain
    iSAM2 and, every ``handover_period_s``, restarts it on the last ``lag_s``
    seconds with the exact marginal of everything older as a prior
    (:meth:`_Smoother.handover`), so the window holds between lag and lag + period
    seconds; "gtsam" uses ``gtsam.IncrementalFixedLagSmoother``, which
    marginalises at every update. Measured on the first 600 s of bluewater-1h
    (30 s lag): gtsam median 11.8 ms, p99 35 ms (it re-eliminates ~170 variables
    per update, against ~30 for plain iSAM2); see benchmarks/smoothing.py for the
    handover figures. The handover update itself is one batch update of the
    window (recorded in that keyframe's latency).
    """
    if adcp is None:
        adcp = "bins"
    if adcp not in ("chain", "bins"):
        raise ValueError(f"adcp must be 'chain' or 'bins', not {adcp!r}")
    if fixed_lag_engine not in ("handover", "gtsam"):
        raise ValueError(f"fixed_lag_engine must be 'handover' or 'gtsam', not {fixed_lag_engine!r}")
    if adcp == "chain" and lag_s is not None and fixed_lag_engine == "gtsam":
        raise ValueError("adcp='chain' is not available with a fixed lag (GTSAM 4.3.0 fails to marginalise it)")
    K = problem.n_keyframes
    fixed_lag = lag_s is not None
    if wildfire_threshold is None:
        wildfire_threshold = WILDFIRE_THRESHOLD if fixed_lag_engine == "gtsam" and fixed_lag else WILDFIRE_THRESHOLD_FULL
    params = isam2_params(relinearize_threshold, relinearize_skip, wildfire_threshold, relinearize, partial_check)
    engine_kind = "isam2" if lag_s is None else fixed_lag_engine
    smoother = _Smoother(params, lag_s, engine_kind, handover_period_s, root_layers_s, reweigh_passes)
    step = OnlineStep(smoother, sigma_every=sigma_every)
    order, bounds = _step_slices(problem)
    gain = attitude_gain(problem)
    new_keys_at: dict[int, list[int]] = {}
    for key, k_new in problem.key_step.items():
        new_keys_at.setdefault(int(k_new), []).append(int(key))
    init = problem.initial
    t_kf = problem.t_kf
    bias_of = problem.bias_of_keyframe
    layer_of = problem.layer_state_of_keyframe
    types = problem.factor_type
    f_time = problem.factor_time

    causal_p = np.full((K, 3), np.nan)
    causal_v = np.full((K, 3), np.nan)
    causal_s = np.full((K, 3), np.nan)
    final_p = np.full((K, 3), np.nan)
    final_v = np.full((K, 3), np.nan)
    latency = np.zeros(K)
    prev_nav: gtsam.NavState | None = None
    prev_bias = gtsam.imuBias.ConstantBias()
    current_guess: dict[int, np.ndarray] = {}
    oldest_kept = 0  # fixed lag: keyframes before this have left the window

    for k in range(K):
        start = time.perf_counter()
        values = gtsam.Values()
        for key in new_keys_at.get(k, []):
            values.insert(key, _initial_guess(key, k, init, prev_nav, prev_bias, problem, current_guess, gain))
        items = [(problem.graph.at(int(i)), types[int(i)], float(f_time[int(i)])) for i in order[bounds[k]:bounds[k + 1]]]
        if adcp == "chain":
            items = _regroup_adcp(items, problem)

        def left(k=k):
            nonlocal oldest_kept
            oldest_kept = _record_left(smoother, oldest_kept, k, final_p, final_v)

        pose, vel, cov = step.step(k, float(t_kf[k]), values, items, on_handover=left)
        est = smoother.engine
        prev_bias = est.calculateEstimateConstantBias(B(int(bias_of[k])))
        prev_nav = gtsam.NavState(pose, vel)
        causal_p[k] = pose.translation()
        causal_v[k] = vel
        if cov is not None:
            causal_s[k] = np.sqrt(np.maximum(np.diag(cov), 0.0))
        if layer_of[k] >= 0:
            current_guess[int(layer_of[k])] = est.calculateEstimateVector(C(int(layer_of[k])))
        if fixed_lag and smoother.kind == "gtsam":
            # keyframes about to leave the window (the handover engine records them as it drops them)
            while oldest_kept < k and t_kf[oldest_kept] < t_kf[k] - 0.9 * lag_s:
                final_p[oldest_kept] = est.calculateEstimatePose3(X(oldest_kept)).translation()
                final_v[oldest_kept] = est.calculateEstimateVector(V(oldest_kept))
                oldest_kept += 1
        latency[k] = 1e3 * (time.perf_counter() - start)
    rejected, dropped, handover_at, last_touch = step.rejected, step.dropped, step.handover_at, step.last_touch

    extra = 0
    incremental_values = None
    if fixed_lag and smoother.kind == "handover" and K:
        smoother.handover(float(t_kf[-1]), last_touch)  # the window ends holding the last lag seconds
        oldest_kept = _record_left(smoother, oldest_kept, K, final_p, final_v)
    engine = smoother.engine
    if not fixed_lag:
        for _ in range(final_iterations):
            engine.update()
            extra += 1
        if final_relinearize:
            # End of mission: Gauss-Newton on the exact graph (ADCP bins, not the online
            # chains; less the factors the run rejected) started at the online estimate.
            # Needed with robust kernels: iSAM2 keeps each factor's IRLS weight from its
            # linearisation point, and the thresholds leave most of them stale.
            incremental_values = engine.calculateBestEstimate()  # full back-substitution (wildfire)
            polished = solve_batch(_without_rejected(problem, rejected), incremental_values)
            extra += polished.iterations
            engine = _Fixed(polished.values)
    # the whole back-substitution once (the wildfire left old states stale during the run)
    values = engine.calculateBestEstimate() if isinstance(engine, gtsam.ISAM2) else engine.calculateEstimate()
    for k in range(oldest_kept, K):
        final_p[k] = values.atPose3(X(k)).translation()
        final_v[k] = values.atVector(V(k))
    incremental_p = None
    if incremental_values is not None:
        incremental_p = np.array([incremental_values.atPose3(X(k)).translation() for k in range(K)])
    currents = {}
    for s in problem.layer_states:
        if values.exists(C(int(s))):
            currents[int(s)] = values.atVector(C(int(s)))
    return OnlineSolution(causal_position=causal_p, causal_velocity=causal_v, causal_sigma=causal_s,
                          final_values=values, final_position=final_p, final_velocity=final_v,
                          latency_ms=latency, dropped_factors=dropped, lag_s=lag_s,
                          extra_updates=extra, final_current=currents, incremental_position=incremental_p,
                          rejected=rejected, adcp=adcp, handover_keyframes=handover_at)


def _record_left(smoother: _Smoother, oldest_kept: int, k_end: int, final_p: np.ndarray,
                 final_v: np.ndarray) -> int:
    """Handover: the final estimate of the keyframes the restart dropped (the estimate it restarted at)."""
    while oldest_kept < k_end and not smoother.engine.valueExists(X(oldest_kept)):
        final_p[oldest_kept] = smoother.last_estimate.atPose3(X(oldest_kept)).translation()
        final_v[oldest_kept] = smoother.last_estimate.atVector(V(oldest_kept))
        oldest_kept += 1
    return oldest_kept


class _Fixed:
    """A solved estimate with the smoother's ``calculateEstimate`` interface."""

    def __init__(self, values: gtsam.Values) -> None:
        self.values = values

    def calculateEstimate(self) -> gtsam.Values:
        return self.values


def _marginalised(guesses: gtsam.Values, last_touch: dict, t_oldest: float):
    for key in guesses.keys():
        if last_touch.get(key, np.inf) < t_oldest:
            yield key


def _screen(items: list, guesses: gtsam.Values, rejected: list) -> tuple[list, list]:
    """Leave out the measurement factors whose error at the prediction is not finite.

    Returns the kept items and, for each, the robust weight at the prediction
    (:func:`robust_weight`; None for a factor without a robust noise model or whose
    error could not be evaluated), which the smoother's re-weighting starts from.
    """
    kept, weights = [], []
    for item in items:
        factor, kind, t = item
        weight = None
        if kind not in STRUCTURAL_TYPES:
            try:
                if isinstance(getattr(factor, "noiseModel", lambda: None)(), gtsam.noiseModel.Robust):
                    weight = robust_weight(factor, guesses)
                    ok = np.isfinite(weight)
                else:
                    ok = np.isfinite(factor.error(guesses))
            except UPDATE_ERRORS:  # a key the prediction lacks, or a failing factor: let the update decide
                ok, weight = True, None
            if not ok:
                rejected.append({"stream": kind, "t0": t, "t1": t,
                                 "reason": "online: measurement not finite at the prediction (left out)"})
                continue
        kept.append(item)
        weights.append(weight)
    return kept, weights


def _recover(smoother: _Smoother, n_failed: int, items: list, values: gtsam.Values, stamps: dict,
             last_touch: dict, t_k: float, exc: Exception, rejected: list):
    """Rebuild the smoother without the failed update and feed its structural factors only."""
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    by_type: dict[str, list[float]] = {}
    structural = gtsam.NonlinearFactorGraph()
    for factor, kind, t in items:
        if kind in STRUCTURAL_TYPES:
            structural.add(factor)
        else:
            by_type.setdefault(kind, []).append(t)
    for kind, times in by_type.items():
        rejected.append({"stream": kind, "t0": float(min(times)), "t1": float(max(times)),
                         "reason": f"online update failed ({reason[:120]}); the keyframe's measurements were deferred"})
    touch = dict(last_touch) if smoother.lag_s is not None else {}
    touch.update({key: stamp for key, stamp in stamps.items()})
    smoother.rebuild(n_failed, values, touch)
    new_keys = set(values.keys())
    held = set(smoother.engine.getLinearizationPoint().keys())
    fresh = _subset(values, new_keys - held)
    keys_used = set(structural.keyVector())
    smoother.update(structural, fresh, {key: t_k for key in keys_used})
    return smoother.engine.calculateEstimatePose3(X(int(gtsam.Symbol(_first_pose(values, items)).index())))


def _first_pose(values: gtsam.Values, items: list) -> int:
    for key in values.keys():
        if chr(gtsam.Symbol(key).chr()) == "x":
            return key
    for factor, _, _ in items:
        for key in factor.keys():
            if chr(gtsam.Symbol(key).chr()) == "x":
                return key
    raise RuntimeError("no pose in the failed update")


def _without_rejected(problem: GraphProblem, rejected: list) -> gtsam.NonlinearFactorGraph:
    """problem.graph less the measurement factors the online run left out (same type and time)."""
    if not rejected:
        return problem.graph
    spans = [(r["stream"], r["t0"], r["t1"]) for r in rejected]
    graph = gtsam.NonlinearFactorGraph()
    for i in range(problem.graph.size()):
        kind, t = problem.factor_type[i], problem.factor_time[i]
        if any(kind == s and t0 - 1e-9 <= t <= t1 + 1e-9 for s, t0, t1 in spans):
            continue
        graph.add(problem.graph.at(i))
    return graph


def attitude_gain(problem: GraphProblem) -> np.ndarray:
    """(3,) steady-state weight of the INS attitude against the gyro prediction, per body axis.

    The graph sees the attitude as a random walk driven by the gyro (variance
    q = σ_g²·Δt per keyframe interval) and observed at every keyframe by the INS
    (variance r = σ_rpy², treated per body axis). The causal estimate of the newest
    rotation is then R_pred·Exp(K·Log(R_predᵀ R_INS)) with the steady-state Kalman
    gain K = P⁻/(P⁻ + r), P⁻ = (q + √(q² + 4qr))/2. A new pose initialised there
    starts where its own update puts it, so that it does not cross the rotation's
    relinearisation threshold (1e-4 rad) at the next update: every relinearisation
    costs GTSAM a walk over the whole Bayes tree and all values (findFluid,
    retractMasked). With the INS attitude alone as the guess (K = 1) the estimate
    moved by ~(1 − K)·1e-4 rad and relinearised the previous pose at every update
    (bluewater-1h, full iSAM2: K = 0.23 roll/pitch, 0.12 heading).
    """
    cfg = problem.config or GraphConfig()
    dt = float(np.median(np.diff(problem.t_kf))) if problem.n_keyframes > 1 else 1.0 / cfg.keyframe_rate_hz
    return steady_attitude_gain(cfg, dt)


def steady_attitude_gain(cfg: GraphConfig, dt: float) -> np.ndarray:
    """(3,) the steady-state gain of :func:`attitude_gain` for keyframes ``dt`` seconds apart."""
    q = cfg.gyro_noise_density ** 2 * dt
    r = np.asarray(cfg.attitude_sigma_rpy, dtype=float) ** 2
    p_prior = 0.5 * (q + np.sqrt(q * q + 4.0 * q * r))
    return p_prior / (p_prior + r)


def _initial_guess(key: int, k: int, init: gtsam.Values, prev_nav, prev_bias, problem: GraphProblem,
                   current_guess: dict, gain: np.ndarray):
    """The smoother's own prediction for a variable first seen at keyframe k."""
    sym = gtsam.Symbol(key)
    ch = chr(sym.chr())
    if ch == "x" or ch == "v":
        if prev_nav is None or k == 0:
            return init.atPose3(key) if ch == "x" else init.atVector(key)
        nav = problem.imu_pims[k - 1].predict(prev_nav, prev_bias)
        if ch == "x":
            # gyro prediction corrected towards the INS attitude by the steady-state gain
            predicted = nav.attitude()
            innovation = gtsam.Rot3.Logmap(predicted.between(gtsam.Rot3(problem.R_nb[k])))
            return gtsam.Pose3(predicted.compose(gtsam.Rot3.Expmap(gain * innovation)), nav.position())
        return nav.velocity()
    if ch == "b":
        return prev_bias
    if ch == "c":
        # the layer the vehicle is leaving (or any estimated one) is the best guess
        prev_state = int(problem.layer_state_of_keyframe[k - 1]) if k > 0 else -1
        if prev_state in current_guess:
            return np.array(current_guess[prev_state])
        return init.atVector(key)
    if ch in ("w", "t", "q", "a"):  # the current's split (assembly.CommonCurrent), the calibration: batch guess
        return init.atVector(key)
    raise ValueError(f"unexpected key {sym}")
