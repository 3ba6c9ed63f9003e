"""The streaming navigator: sensor rows in as they arrive, the onboard estimate out at any moment.

    nav = Navigator(model, config)               # GraphConfig (None: the defaults)
    nav.push("imu", t, [fx, fy, fz, wx, wy, wz])  # rows of any stream, in arrival order
    nav.estimate()                               # position, velocity, current, covariances, health
    result = nav.finish()                        # the smoothed solution (an auvgraph Result)

Rows are those of the mission format (FORMAT.md; ``values`` in the columns of
``STREAM_COLUMNS`` after ``t``). The navigator keeps every stream in a buffer and
commits keyframes (the batch's grid at ``keyframe_rate_hz`` with the GPS and DVL
times inserted) once the IMU and the attitude have arrived ``latency_s`` past them;
at each commit the stream handlers of :mod:`auvgraph.graph.streams` emit the
factors of the rows that have become complete, exactly the functions the batch
assembly calls over whole arrays, and one iSAM2 update (the machinery of
:mod:`auvgraph.graph.online`: relinearisation thresholds, the re-weighting of
robust factors, the layers at the root, the handover fixed lag, the recovery from
a failed update) gives the causal estimate.

Latency and tolerance. ``latency_s`` (:data:`LATENCY_S`, 1.1 s) is the fixed delay
between a keyframe's time and its commit; it covers the IMU gate's half window
(0.25 s), the anchors that may still move a grid point (0.375 s at 2 Hz), the next
reading of a 1 Hz depth sensor and rows of other streams up to 0.1 s late. A row older than the last committed keyframe arrives
too late for the graph: it is dropped and reported (``rejected``). A row whose
time repeats or goes back within its own stream (a logger or sensor restart
replaying rows) is dropped and counted.

Causal checks, each reported when decided (``rejected`` entries carry
``"decided_t"``): IMU outliers (Hampel over the samples so far, with the latency),
IMU gaps, stale RPM (the age of the latest controls row), stuck depth (the run so
far, :func:`auvgraph.graph.streams.depth.stuck_rows` with ``causal=True``), GPS fixes
taken deep, the DVL false lock (each onset ping against the navigator's own
prediction of the velocity and its covariance, and its run's means so far) and the
surface current (from the fixes so far). What the batch decides differently with
hindsight is listed in docs/online.md.

``finish()``: with full iSAM2 the smoothed solution is the batch smoother
(:func:`auvgraph.graph.smoother.solve`) on every row received, i.e. with the
hindsight checks (false-lock pre-pass, model check); its ``causal.csv`` is the
navigator's estimate at each keyframe. With a fixed lag the buffers are trimmed
to the window and the result is each keyframe's estimate when it left the window.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace

import gtsam
import numpy as np

from auvgraph.errors import InsufficientDataError
from auvgraph.graph import false_lock
from auvgraph.graph import online as online_solver
from auvgraph.graph.assembly import CommonCurrent, FaultChecks, LayerStates, emit_start_priors, layer_epoch_step
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.keyframes import nearest_keyframe
from auvgraph.graph.streams import FactorBook, Layout, median_of
from auvgraph.graph.streams import adcp as adcp_stream
from auvgraph.graph.streams import attitude as attitude_stream
from auvgraph.graph.streams import controls as controls_stream
from auvgraph.graph.streams import depth as depth_stream
from auvgraph.graph.streams import dvl as dvl_stream
from auvgraph.graph.streams import gps as gps_stream
from auvgraph.graph.streams import imu as imu_stream
from auvgraph.graph.streams import water_track as water_track_stream
from auvgraph.io.tables import CURRENT_COLUMNS, STREAM_COLUMNS, Manifest, Mission, Table
from factors import current_layers
from factors.keys import A, B, C, T, V, X

#: Seconds between a keyframe's time and its commit (see the module docstring): the IMU gate's
#: half window (0.25 s), the anchors that may still move a grid point (0.375 s at 2 Hz), the next
#: reading of a 1 Hz depth sensor (the keyframe's depth is interpolated between two readings, and
#: a reading's rate is a central difference) and 0.1 s for rows that arrive late.
LATENCY_S = 1.1
#: Streams the navigator takes (truth and current_truth are for evaluation only).
INPUT_STREAMS = ("imu", "attitude", "controls", "depth", "gps", "dvl", "water_track", "adcp")
#: Streams whose rows must be finite throughout (a row with a NaN or infinite value is dropped and
#: reported); DVL, water track and ADCP rows carry their own validity, controls a NaN RPM.
FINITE_STREAMS = ("imu", "attitude", "depth", "gps")
#: Readings no vehicle on Earth can make (physical bounds, not a vehicle's): a depth outside the
#: oceans (the deepest is ~11 km; a 1e12 m reading would otherwise ask for 1e12 current layers),
#: a fix farther from the origin than half the Earth's circumference, a fix σ that is not positive,
#: a roll outside ±π or a pitch outside ±π/2 (the Z-Y-X Euler convention's own ranges).
PHYSICAL_DEPTH_M = (-100.0, 11_000.0)
PHYSICAL_HORIZONTAL_M = 2.0e7
#: Seconds of history the fixed-lag navigator keeps beyond the lag (gate windows, model inputs).
HISTORY_MARGIN_S = 30.0
#: iSAM2 checks which rotations to relinearise every this many updates (GTSAM's default; the
#: per-type thresholds of :data:`auvgraph.graph.online.RELINEARIZE_THRESHOLDS` apply then). Checking
#: at every update cost ~1 ms of CPU per keyframe (median; p99 ~2.5 ms) on bluewater-1h, and the
#: causal error against truth moved by 3 mm (first 1500 s: mean 1.584 → 1.587 m, max 4.21 m both).
RELINEARIZE_SKIP = 10
#: The live health verdict (:meth:`Navigator.health`) looks back this many seconds: rejections
#: decided or still running, the residual gate of the newest GPS, DVL and water-track factors.
HEALTH_RECENT_S = 60.0
#: Bins (m/s) of the speeds the navigator has received, for the envelope's 99th percentile.
SPEED_BIN_MPS = 0.01
SPEED_BINS = 5000
#: Rejections that are routine cleaning rather than a sign of a fault (not part of the health).
ROUTINE_REJECTIONS = ("specific-force outlier",)
#: Handover period of the fixed-lag engine (as :func:`auvgraph.graph.online.solve_online`).
HANDOVER_PERIOD_S = 120.0


class _Buffer:
    """Rows of one stream: (n, 1 + columns) float array, ``t`` increasing.

    ``data`` is a view of the rows held from the first one not trimmed: trimming the
    front (fixed lag) moves that start, and the array is compacted or doubled only when
    the rows reach its end (copying the whole buffer at every keyframe's trim cost
    ~0.17 ms per keyframe of bluewater-1h's 30 s fixed lag, its 60 s of IMU rows)."""

    def __init__(self, width: int) -> None:
        self._rows = np.empty((256, width))
        self._start = 0   # first row held (rows before it are trimmed)
        self.n = 0
        self.offset = 0  # rows trimmed from the front (fixed lag)
        self.vis: int | None = None  # rows visible to the keyframe being committed (None: all)

    @property
    def data(self) -> np.ndarray:
        return self._rows[self._start:]

    def append(self, row: np.ndarray) -> None:
        end = self._start + self.n
        if end == len(self._rows):
            if 2 * self._start >= len(self._rows):   # at least half trimmed: compact in place
                self._rows[:self.n] = self._rows[self._start:end]
            else:
                grown = np.empty((2 * len(self._rows), self._rows.shape[1]))
                grown[:self.n] = self._rows[self._start:end]
                self._rows = grown
            self._start, end = 0, self.n
        self._rows[end] = row
        self.n += 1

    def insert(self, row: np.ndarray) -> None:
        i = int(np.searchsorted(self.data[:self.n, 0], row[0]))
        self.append(row)
        data = self.data
        data[i + 1:self.n] = data[i:self.n - 1].copy()
        data[i] = row

    @property
    def m(self) -> int:
        return self.n if self.vis is None else self.vis

    @property
    def t(self) -> np.ndarray:
        return self.data[:self.m, 0]

    @property
    def last_t(self) -> float:
        return float(self.data[self.n - 1, 0]) if self.n else -np.inf

    def col(self, j: int) -> np.ndarray:
        return self.data[:self.m, j]

    def between(self, t0: float, t1: float, before: int = 0, after: int = 0) -> slice:
        """Rows with t0 < t ≤ t1, widened by ``before``/``after`` rows."""
        a, b = np.searchsorted(self.data[:self.m, 0], (t0, t1), side="right").tolist()
        return slice(max(a - before, 0), min(b + after, self.m))

    def trim_before(self, t0: float) -> None:
        i = int(np.searchsorted(self.t, t0)) - 2
        if i > 0:
            self._start += i
            self.n -= i
            self.offset += i
            if self.vis is not None:   # (trimmed during a commit: the rows it sees, less those trimmed)
                self.vis -= i


@dataclass
class Estimate:
    """What the navigator knows now (NED metres, m/s; covariances NED)."""

    t: float
    position: np.ndarray
    velocity: np.ndarray
    position_cov: np.ndarray
    velocity_cov: np.ndarray
    current: np.ndarray                     # (3,) NED water velocity at the vehicle's layer
    current_cov: np.ndarray
    # [(depth, cn, ce, sigma_cn, sigma_ce)] per layer state of the current epoch (NED m/s, m/s 1-σ),
    # shallowest first
    profile: list = field(default_factory=list)
    status: str = "ok"                      # ok / suspect / failed: the live health verdict (Navigator.health)
    reasons: list = field(default_factory=list)  # its reasons, verdict records {"code", "level", "message", ...}
    keyframe: int = -1


class Navigator:
    """Incremental onboard smoother fed row by row (see the module docstring)."""

    def __init__(self, model, config: GraphConfig | None = None, *, checks: FaultChecks = FaultChecks(),
                 lag_s: float | None = None, latency_s: float = LATENCY_S, sigma_every: int = 1,
                 name: str = "live", manifest: Manifest | None = None, options=None,
                 model_velocity_body=None) -> None:
        self.model = model
        self.model_velocity_body = model_velocity_body  # callable t -> (N,3), replaces the model (tests)
        self.config = config or GraphConfig()
        self.checks = checks
        self.lag_s = lag_s
        self.latency_s = float(latency_s)
        self.sigma_every = int(sigma_every)
        self.manifest = manifest or Manifest(name=name, streams={})
        self.options = options
        self.buffers: dict[str, _Buffer] = {}
        self.rejected: list[dict] = []
        self.dropped_rows: dict[str, int] = {}
        self.late_rows: dict[str, int] = {}
        self.bad_rows: dict[str, int] = {}       # rows dropped for a non-finite value
        self._started = False
        self.K = 0
        cap = 1024
        self._t_kf = np.empty(cap)
        self._R = np.empty((cap, 3, 3))
        self._depth = np.empty(cap)
        self._vdown = np.full(cap, np.nan)      # the model's NED down velocity at each keyframe
        self._p = np.empty((cap, 3))
        self._v = np.empty((cap, 3))
        self._state = np.empty(cap, dtype=np.int64)
        self._layer = np.empty(cap, dtype=np.int64)
        self._epoch = np.empty(cap, dtype=np.int64)
        self._bias = np.empty(cap, dtype=np.int64)
        self._common = np.full(cap, -1, dtype=np.int64)   # block of the depth-uniform current T (-1: none)
        self._calib = np.zeros(cap, dtype=np.int64)        # block b of the model calibration A(b)
        self.causal_p = np.empty((cap, 3))
        self.causal_v = np.empty((cap, 3))
        self.causal_s = np.empty((cap, 3))
        self.latency_ms = np.empty(cap)     # wall time of each keyframe's commit
        self.status_level = np.zeros(cap, dtype=np.int8)   # the live verdict at each keyframe (index in verdict.LEVELS)
        self.health_reasons: list[dict] = []         # its reasons at the newest keyframe
        # (keyframe, level, its reasons) at the first keyframe and wherever the level changes
        self.status_changes: list[tuple[int, int, list[dict]]] = []
        self._speed_hist = np.zeros(SPEED_BINS, dtype=np.int64)   # valid DVL / water-track speeds received
        self._gps_speed = 0.0               # the fastest surface GPS run so far (verdict.gps_run_speed's rule)
        self._envelope: float | None | bool = False   # envelope() until a speed arrives (False: to compute)
        self._distance = 0.0                # horizontal distance of the causal track so far
        self._gated: deque = deque()        # (t, type, squared whitened residual) of recent gated factors
        self._gated_count: dict[str, list[int]] = {}   # type -> [factors in _gated, those above its χ² 95 %]
        self.cpu_ms = np.empty(cap)         # its CPU time (this thread; what a loaded machine does not inflate)
        self.final_p = np.full((cap, 3), np.nan)   # fixed lag: each keyframe's estimate when it left the window
        self.final_v = np.full((cap, 3), np.nan)
        self._vm = np.full((cap, 3), np.nan)   # the model's body velocity at each keyframe (NaN: none)
        self._n_vm = 0
        self.book = FactorBook()
        self.pims: list = []
        self._engine_state: dict = {}
        self._next_grid = 0
        self._last_anchor = -np.inf
        self._newest_anchor_row = -np.inf
        self._due = -np.inf   # no keyframe can be committed before this time (see _advance_view)
        self._open: dict[str, dict] = {}
        self._last_emitted_t = -np.inf
        self._usage: dict = {}
        self.calibration_key: int | None = None   # A(0) once started with a model (see _start)
        self._last_estimate: Estimate | None = None
        self._gate_run: tuple | None = None   # the IMU gate's last run (see _gate)
        self._stuck_rows: set[int] = set()    # depth rows (counted from the first ever) found stuck
        self._cov_p: np.ndarray | None = None  # the newest keyframe's NED position covariance, if computed
        self._surface_seen: tuple | None = None   # (what it saw, the surface current) of _surface_current
        # loaded before the first keyframe: the compiled slerp, the model's inputs and its compiled ODE, the
        # compiled IMU gate
        from auvgraph.graph import slerp
        slerp.load()
        if model is not None:
            from auvgraph.model import integrator
            integrator.load()
        if self.config.imu_gate == "robust":
            from factors import hampel
            hampel.load()

    # ---- input ---------------------------------------------------------------
    def push(self, stream: str, t: float, values) -> None:
        """One row of ``stream`` at time ``t`` (``values`` in the stream's columns after t)."""
        if stream not in INPUT_STREAMS:
            if stream in STREAM_COLUMNS:
                return  # truth / current_truth: not an input
            raise ValueError(f"unknown stream {stream!r}")
        row = np.empty(len(STREAM_COLUMNS[stream]))
        row[0] = float(t)
        row[1:] = np.asarray(values, dtype=float)[:len(row) - 1]
        if not np.isfinite(row[0]) or (stream in FINITE_STREAMS and not np.all(np.isfinite(row))):
            # a NaN or infinite reading of a stream every factor of which would carry it (the
            # velocity streams flag their own invalid rows; a NaN RPM leaves the model out)
            self.bad_rows[stream] = self.bad_rows.get(stream, 0) + 1
            if np.isfinite(row[0]):
                self._condition(f"bad_{stream}", True, stream, float(row[0]), "row with a non-finite value dropped "
                                "(counted in summary.bad_rows)", merge_s=5.0)
            return
        if (stream == "depth" and not PHYSICAL_DEPTH_M[0] <= row[1] <= PHYSICAL_DEPTH_M[1]) or \
                (stream == "gps" and (max(abs(row[1]), abs(row[2])) > PHYSICAL_HORIZONTAL_M or row[3] <= 0)) or \
                (stream == "attitude" and (abs(row[1]) > np.pi or abs(row[2]) > 0.5 * np.pi)):
            self.bad_rows[stream] = self.bad_rows.get(stream, 0) + 1
            self._condition(f"bad_{stream}", True, stream, float(row[0]), "row with a physically impossible value "
                            "dropped (counted in summary.bad_rows)", merge_s=5.0)
            return
        buf = self.buffers.get(stream)
        if buf is None:
            buf = self.buffers[stream] = _Buffer(len(row))
            self.manifest.streams.setdefault(stream, f"{stream}.csv")
        committed = self._t_kf[self.K - 1] if self.K else -np.inf
        if row[0] <= buf.last_t:
            t_all = buf.data[:buf.n, 0]
            i = int(np.searchsorted(t_all, row[0]))
            if i < buf.n and t_all[i] == row[0]:
                # a repeated row (a restarted logger replaying what it wrote): dropped, counted
                self.dropped_rows[stream] = self.dropped_rows.get(stream, 0) + 1
                return
            if row[0] <= committed:
                self.late_rows[stream] = self.late_rows.get(stream, 0) + 1
                if self.late_rows[stream] == 1:
                    self._reject(stream, row[0], row[0], "row arrived after its keyframe was committed "
                                 f"(later than the {self.latency_s:g} s latency): dropped (counted in summary)")
                return
            buf.insert(row)  # late within the tolerance: in time order
            if stream == "imu":
                self._gate_run = None   # the gate's kept verdicts are of the rows as they were
        else:
            buf.append(row)
        if stream in ("dvl", "water_track"):
            self._note_speed(row, 5 if stream == "dvl" else 4)
        if stream in ("gps", "dvl"):
            self._newest_anchor_row = max(self._newest_anchor_row, float(row[0]))
            if row[0] < self._due:
                self._due = -np.inf  # an anchor earlier than the keyframe expected next
        if stream in ("imu", "attitude"):
            self._trigger = (float(row[0]), INPUT_STREAMS.index(stream))
            self._advance()

    def _reject(self, stream: str, t0: float, t1: float, reason: str) -> None:
        """A rejection, with ``decided_t``: the mission time of the newest row when it was decided."""
        trig = getattr(self, "_trigger", None)
        decided = max(float(t1), float(trig[0]) if trig is not None else -np.inf)
        self.rejected.append({"stream": stream, "t0": float(t0), "t1": float(t1), "reason": reason,
                              "decided_t": decided})

    def _horizon(self) -> float:
        if "imu" not in self.buffers or "attitude" not in self.buffers:
            return -np.inf
        return min(self.buffers["imu"].last_t, self.buffers["attitude"].last_t)

    # ---- keyframes ----------------------------------------------------------------
    def _anchor_times(self, t0: float, t1: float) -> np.ndarray:
        out = []
        if "gps" in self.buffers:
            g = self.buffers["gps"]
            out.append(g.t[g.between(t0, t1)])
        if "dvl" in self.buffers:
            d = self.buffers["dvl"]
            s = d.between(t0, t1)
            ok = dvl_stream.usable(d.data[s, 5], d.data[s, 1:4])
            out.append(d.t[s][ok])
        return np.unique(np.concatenate(out)) if out else np.zeros(0)

    def _advance(self, final: bool = False) -> None:
        """Commit the keyframes whose time is ``latency_s`` behind the IMU and attitude.

        The batch rule (:func:`auvgraph.graph.keyframes.keyframe_times`) one keyframe at
        a time: the next keyframe is the earlier of the next kept anchor (a GPS fix or
        usable DVL ping at least 0.75/rate after the previous kept anchor) and the
        next grid point not within 0.75/rate of a kept anchor."""
        h = self._horizon()
        if not np.isfinite(h):
            return
        if self._started and not final:
            limit, t_last = h - self.latency_s, self._t_kf[self.K - 1]
            if limit < t_last + 0.75 / self.config.keyframe_rate_hz:
                return  # keyframes are at least 0.75/rate apart: nothing to commit yet
            if limit < self._t0 + (1.0 / self.config.keyframe_rate_hz) * self._next_grid and \
                    self._newest_anchor_row <= t_last:
                return  # before the next grid point, and no GPS / DVL row since the last keyframe
            if limit < self._due:
                return  # before the next keyframe found by the last search
        try:
            self._limit_view(final)
            self._advance_view(h, final)
        finally:
            for b in self.buffers.values():
                b.vis = None

    def _limit_view(self, final: bool) -> None:
        """What a keyframe committed now may see: the rows that precede the row that triggered it.

        In a log's arrival order (time, then stream order) that is everything pushed
        so far; a reader that got some files ahead of others (``auvgraph follow``)
        sees exactly the same rows, so its estimates equal those of the same rows
        pushed in time order."""
        if final or getattr(self, "_trigger", None) is None:
            return
        tau, order = self._trigger
        for name, b in self.buffers.items():
            side = "right" if INPUT_STREAMS.index(name) <= order else "left"
            b.vis = int(np.searchsorted(b.data[:b.n, 0], tau, side=side))

    def _advance_view(self, h: float, final: bool) -> None:
        if not self._started:
            t_start = max(self.buffers["imu"].t[0], self.buffers["attitude"].t[0])
            ready = all(s in self.buffers and self.buffers[s].m > 0 for s in ("depth", "gps"))
            if not ready or h < t_start + self.latency_s:
                if not final:
                    return
                if not ready:
                    raise InsufficientDataError("the navigator needs depth and at least one GPS fix to start")
            self._start(t_start)
        dt = 1.0 / self.config.keyframe_rate_hz
        gap = 0.75 * dt
        limit = h if final else h - self.latency_s
        if not final and limit < self._t_kf[self.K - 1] + gap:
            return  # keyframes are at least 0.75/rate apart
        while True:
            t_last = float(self._t_kf[self.K - 1])
            anchor = None
            for x in self._anchor_times(t_last, t_last + dt + gap):
                if x - self._last_anchor >= gap and x > self._t0 + gap:
                    anchor = float(x)
                    break
            grid = self._t0 + dt * self._next_grid
            while (grid <= t_last + 1e-9 or abs(grid - self._last_anchor) < gap
                   or (anchor is not None and abs(grid - anchor) < gap)):
                self._next_grid += 1
                grid = self._t0 + dt * self._next_grid
            nxt = min(grid, anchor) if anchor is not None else grid
            if nxt > limit + 1e-12:
                if final and limit - t_last > 1e-9:
                    self._commit(limit)  # the end of the span is a keyframe
                # nothing is due before nxt unless an anchor row arrives before it; rows already
                # held but not visible to this commit (later than its trigger) count as arrivals
                self._due = min([nxt] + [float(b.data[b.vis, 0]) for name, b in self.buffers.items()
                                         if name in ("gps", "dvl") and b.vis is not None and b.vis < b.n])
                return
            if anchor is not None and nxt == anchor:
                self._last_anchor = anchor
            self._commit(nxt)

    def _start(self, t_start: float) -> None:
        self._started = True
        self._t0 = float(t_start)
        cfg = self.config
        self.layers = LayerStates(cfg)
        self.common = CommonCurrent(cfg, self._t0) if cfg.common_current_block_s > 0 else None
        self.common_guess = np.zeros(6)   # the newest estimate of [T, Ṫ] (the next block's first guess)
        self.common_seen: dict[int, np.ndarray] = {}   # block -> its last estimate while current
        has_model = self.model is not None or self.model_velocity_body is not None
        self.calibration_key = A(0) if has_model and cfg.model_calibration else None
        self.calibration_guess = np.zeros(3)   # the newest estimate of the current block's A(b)
        self.pre = imu_stream.Preintegration(cfg, self.checks)
        self._model_sigma = controls_stream.sigma(cfg, 1.0 / cfg.keyframe_rate_hz)   # the model factor's σ
        params = online_solver.isam2_params(None, RELINEARIZE_SKIP, online_solver.WILDFIRE_THRESHOLD_FULL)
        engine = "isam2" if self.lag_s is None else "handover"
        self.smoother = online_solver._Smoother(params, self.lag_s, engine, HANDOVER_PERIOD_S if self.lag_s else 0.0)
        self.step = online_solver.OnlineStep(self.smoother, self.sigma_every, self.rejected)
        self.gain = None
        self.epoch_state: dict = {}
        self.current_guess: dict[int, np.ndarray] = {}
        self.adcp_taken: set = set()
        self._adcp_slot_t: dict[int, float] = {}   # thinning slot -> keyframe time it was first used
        self._adcp_forget_t = -np.inf
        self.dvl_run: dict = {"t_start": None, "t_last": -np.inf, "pings": []}
        self.oldest_kept = 0
        self.left_currents: dict[int, tuple] = {}   # fixed lag: layer states marginalised, (estimate, covariance)
        self.prev_nav = None
        self.prev_bias = gtsam.imuBias.ConstantBias()
        self._commit(self._t0)

    def _grow(self) -> None:
        if self.K < len(self._t_kf):
            return
        for name in ("final_p", "final_v", "_vm", "_vdown", "_t_kf", "_R", "_depth", "_p", "_v", "_state", "_layer", "_epoch", "_bias", "_common", "_calib", "causal_p", "causal_v",
                     "causal_s", "latency_ms", "cpu_ms", "status_level"):
            a = getattr(self, name)
            b = np.full((2 * len(a),) + a.shape[1:], np.nan) if a.dtype.kind == "f" else \
                np.empty((2 * len(a),) + a.shape[1:], dtype=a.dtype)
            b[:len(a)] = a
            setattr(self, name, b)

    def layout(self) -> Layout:
        """The keyframes so far, with the attitude rows around the newest one (what its rows need)."""
        K = self.K
        att = self.buffers["attitude"]
        t_prev = self._t_kf[K - 2] if K > 1 else self._t_kf[0] - 1.0
        s = att.between(t_prev - 1.0, self._t_kf[K - 1] + 1.0, before=2, after=2)
        return Layout(t_kf=self._t_kf[:K], R_kf=self._R[:K], depth_kf=self._depth[:K], nav_p=self._p[:K],
                      nav_v=self._v[:K], layer_state_kf=self._state[:K], epoch_kf=self._epoch[:K],
                      bias_of_kf=self._bias[:K],
                      attitude=(att.t[s], att.data[s, 1], att.data[s, 2], att.data[s, 3]),
                      config=self.config, state_of=self.layers.state_of, usage=self._usage,
                      common_of_kf=self._common[:K] if self.common is not None else None,
                      calibration_key=self.calibration_key,
                      calibration_of_kf=self._calib[:K] if self.calibration_key is not None else None)

    # ---- one keyframe --------------------------------------------------------------
    def _commit(self, t_k: float) -> None:
        start, cpu_start = time.perf_counter(), time.thread_time()
        cfg = self.config
        self._grow()
        k = self.K
        t_prev = self._t_kf[k - 1] if k else -np.inf
        dep = self.buffers["depth"]
        d_rows = dep.between(t_prev if k else t_k - 0.5 / cfg.keyframe_rate_hz - 1e-9, t_k)
        d_ok = self._depth_checks(d_rows, t_k)
        dt_, dd_ = dep.t, dep.col(1)
        if self._stuck_rows:
            keep = self._depth_keep(dep.m)
            depth_k = float(np.interp(t_k, dt_[keep], dd_[keep])) if keep.any() else float(np.interp(t_k, dt_, dd_))
        else:   # no stuck reading so far: every reading is kept
            depth_k = float(np.interp(t_k, dt_, dd_))
        layer = int(current_layers.layer_of_depth(np.array([max(depth_k, 0.0)]), cfg.layer_thickness_m)[0])
        epoch = layer_epoch_step(self.epoch_state, t_k, layer, cfg.layer_revisit_gap_s, cfg.layer_epoch_max_s)
        bias = int(np.floor((t_k - self._t0) / cfg.bias_block_s)) if cfg.bias_block_s > 0 else k
        self._t_kf[k], self._depth[k], self._epoch[k], self._bias[k] = t_k, depth_k, epoch, bias
        if self.common is not None:
            self._common[k] = int(self.common.block(t_k))
        if self.calibration_key is not None:
            self._calib[k] = int(controls_stream.calibration_blocks(np.array([self._t0, t_k]), cfg)[1])
        self._layer[k] = layer
        self._state[k] = -1
        self.K = k + 1
        lay = self.layout()   # its arrays are views: R_k written below is in lay.R_kf
        R_k = self._R[k] = lay.rotations(np.array([t_k]))[0]
        values = gtsam.Values()
        mark = len(self.book)

        # model velocity at the keyframe (controls), then the prediction of X(k), V(k)
        v_m = self._model_velocity(k, t_k)
        if k == 0:
            g = self.buffers["gps"]
            p0 = np.array([g.col(1)[0], g.col(2)[0], depth_k])
            v0 = R_k @ v_m if v_m is not None else np.zeros(3)
            self._p[0], self._v[0] = p0, v0
            values.insert(X(0), gtsam.Pose3(gtsam.Rot3(R_k), p0))
            values.insert(V(0), v0)
            values.insert(B(0), gtsam.imuBias.ConstantBias())
            imu_stream.emit_start(self.book, lay, self.pre)
            emit_start_priors(self.book, lay)
            controls_stream.emit_calibration_prior(self.book, lay, values)
        else:
            self._imu_interval(lay, k)
            nav = self.pims[-1].predict(self.prev_nav, self.prev_bias)  # interval k−1 → k
            if self.gain is None:
                self.gain = online_solver.steady_attitude_gain(cfg, 1.0 / cfg.keyframe_rate_hz)
            innovation = gtsam.Rot3.Logmap(nav.attitude().between(gtsam.Rot3(R_k)))
            pose = gtsam.Pose3(nav.attitude().compose(gtsam.Rot3.Expmap(self.gain * innovation)), nav.position())
            self._p[k], self._v[k] = nav.position(), nav.velocity()
            values.insert(X(k), pose)
            values.insert(V(k), nav.velocity())
            if bias != self._bias[k - 1]:
                values.insert(B(bias), self.prev_bias)
            if self.calibration_key is not None and self._calib[k] != self._calib[k - 1]:
                # a new calibration block: A(b) walks on from the newest estimate of A(b − 1)
                controls_stream.emit_calibration_walk(self.book, lay, int(self._calib[k - 1]), int(self._calib[k]), k,
                                                      guess=self.calibration_guess, values=values)

        # current layers used at k: its own and the ADCP ones
        grp = None
        if "adcp" in self.buffers:
            a = self.buffers["adcp"]
            sl = a.between(t_prev, t_k)
            if sl.stop > sl.start:
                dvl_t = self._dvl_valid_t(t_k)
                grp = adcp_stream.groups(lay, a.t[sl], a.data[sl, 2], a.data[sl, 3:6], a.data[sl, 6], dvl_t,
                                         self.adcp_taken)
                self._forget_adcp_slots(t_prev, t_k)
        uses_current = v_m is not None or "water_track" in self.buffers or "adcp" in self.buffers
        if uses_current:
            new = []
            if grp is not None and k > 0 and np.any(grp["k"] < k):
                # pings nearest the previous keyframe: their layers belong to its epoch and step (as in batch)
                prev = grp["k"] < k
                new += self.layers.add(k - 1, float(self._t_kf[k - 1]), int(self._epoch[k - 1]), int(self._layer[k - 1]),
                                       grp["layer"][prev].tolist())
            extra = grp["layer"][grp["k"] == k].tolist() if grp is not None else []
            new += self.layers.add(k, t_k, epoch, layer, extra)
            self._state[k] = self.layers.state_of[(epoch, layer)]
            c_surf = self._surface_current(t_k) if new else np.zeros(2)
            self.layers.emit_new(self.book, self._t_kf[:self.K], new, lambda step: c_surf)
            prev_state = int(self._state[k - 1]) if k else -1
            for i in new:
                sk = self.layers.states[i]
                guess = np.array(self.current_guess.get(prev_state, np.array([c_surf[0], c_surf[1], 0.0])))
                values.insert(C(sk), guess)
                self.current_guess[sk] = guess
            if self.common is not None:   # V(k) = W(k) + T(b): the water factors below act on W(k)
                self.common.emit_keyframe(self.book, t_k, k, int(self._common[k]), values,
                                          guess_v=values.atVector(V(k)) - self.common_guess[:3],
                                          guess_t=self.common_guess)

        attitude_stream.emit(self.book, lay, k, k + 1)
        if d_rows.stop > d_rows.start:   # (a 1 Hz depth log: every other keyframe has no reading)
            depth_stream.emit(self.book, lay, dep.t[d_rows][d_ok], dep.col(1)[d_rows][d_ok],
                              self._depth_rate(d_rows)[d_ok])
        self._gps(lay, t_prev, t_k)
        self._dvl(lay, t_prev, t_k)
        if v_m is not None and self._model_usable(t_k, v_m):
            controls_stream.emit(self.book, lay, np.array([k]), v_m[None, :], self._model_sigma)
        if "water_track" in self.buffers and self._state[k] >= 0:
            w = self.buffers["water_track"]
            sl = w.between(t_prev, t_k)
            if sl.stop > sl.start:
                vb = w.data[sl, 1:4]
                ok = water_track_stream.usable(w.data[sl, 4], vb)
                water_track_stream.emit(self.book, lay, w.t[sl][ok], vb[ok])
        adcp_stream.emit(self.book, lay, grp)
        self._update(k, t_k, values, mark)
        self._judge_health(k, t_k)
        self.latency_ms[k] = 1e3 * (time.perf_counter() - start)
        self.cpu_ms[k] = 1e3 * (time.thread_time() - cpu_start)
        if self.lag_s is not None:
            # bounded memory: the rows, factors and preintegrations of the past are not kept
            for b in self.buffers.values():
                b.trim_before(t_k - self.lag_s - HISTORY_MARGIN_S)
            self.book = FactorBook()
            del self.pims[:-1]

    def _forget_adcp_slots(self, t_prev: float, t_k: float) -> None:
        """Bounded memory and cost: the ADCP thinning slots that no later ping can fall in.

        A slot is one ping interval of time (:func:`auvgraph.graph.streams.adcp.groups`),
        and the pings come in time order, so a slot first used more than the longest
        interval before this keyframe's rows is over; the set is searched at every
        keyframe with ADCP rows (bluewater-1h held 494 after 1600 s, and kept growing)."""
        taken, first_used = self.adcp_taken, self._adcp_slot_t
        if len(taken) != len(first_used):
            for slot in taken.difference(first_used):
                first_used[slot] = t_k
        if t_k - self._adcp_forget_t < 60.0:
            return
        self._adcp_forget_t = t_k
        cfg = self.config
        horizon = t_prev - 2.0 * max(cfg.adcp_ping_interval_s, cfg.adcp_ping_interval_locked_s) - 1.0
        for slot in [slot for slot, t in first_used.items() if t < horizon]:
            del first_used[slot]
            taken.discard(slot)

    # ---- stream pieces ----------------------------------------------------------------
    def _imu_interval(self, lay: Layout, k: int) -> None:
        """The ImuFactor of interval k−1 → k; the gate sees the samples up to its half window after t_k."""
        cfg = self.config
        imu = self.buffers["imu"]
        t0, t1 = self._t_kf[k - 1], self._t_kf[k]
        half_w = imu_stream.gate_latency_s(cfg) + 0.1
        # the samples of the interval and the gate's half window on either side (all it needs)
        win = imu.between(t0 - half_w, t1 + half_w, before=1, after=1)
        t = imu.t[win]
        rate = 1.0 / median_of(t[1:] - t[:-1])
        w = imu.data[win, 4:7]
        seg = imu.between(t0, t1, before=1)
        a, b = seg.start - win.start, seg.stop - win.start
        f_clean, rej = self._gate(imu, win, seg, rate)   # of the rows seg (a:b of win)
        gap_all = imu_stream.gaps(t, imu_stream.gap_limit(t, self.checks, rate=rate))
        fresh = (t[a:b] > t0) & rej
        if fresh.any():   # (the reports of no sample are none: the common case skips building them)
            for r in imu_stream.gate_reports(t[a:b], fresh, cfg):
                self._condition("imu_gate", True, "imu", r["t0"], r["reason"], t1=r["t1"], merge_s=1.0)
        if gap_all[a:b].any():
            report = gap_all.copy()
            report[:a] = False
            report[b:] = False
            if k > 1:
                report &= t > t0
            for r in imu_stream.gap_reports(t, report, self.checks):
                self._reject(r["stream"], r["t0"], r["t1"], r["reason"])
        imu_stream.emit(self.book, lay, self.pre, t[a:b], f_clean, w[a:b], gap_all[a:b], k - 1, k, self.pims)

    def _gate(self, imu: _Buffer, win: slice, seg: slice, rate: float) -> tuple[np.ndarray, np.ndarray]:
        """The gate's clean specific force and rejections of the rows ``seg``: ``imu_stream.gate``
        on the rows ``win`` (which hold ``seg``), taken at ``seg``.

        With the Hampel gate and its median fill a sample's verdict and value depend on the
        samples of its own window only. So when every sample of ``seg`` has its whole window
        inside ``win`` (not in the padded ends), they are those of any run of the gate over
        rows that hold those windows: the gate runs once over the rows visible now and the
        samples whose windows they hold are kept for the next keyframes (at 2 Hz the latency
        leaves ~0.85 s of decided samples beyond t_k, so one run serves two keyframes). Kept
        runs are used only with the same window length; a late IMU row inserted in the buffer
        drops them (:meth:`push`). Other gates, fills or windows: the gate on ``win``."""
        cfg = self.config
        a, b = seg.start - win.start, seg.stop - win.start
        window = imu_stream.gate_window(rate, cfg)
        half = window // 2
        if (cfg.imu_gate != "robust" or cfg.imu_gate_fill != "median" or a < half
                or (seg.stop - 1) + half > win.stop - 1):
            f, rej = imu_stream.gate(imu.data[win, 1:4], rate, cfg)
            return f[a:b], rej[a:b]
        lo, hi = imu.offset + seg.start, imu.offset + seg.stop   # rows counted from the first ever
        run = self._gate_run
        if run is None or run[0] != window or lo < run[1] or hi > run[2]:
            r0, r1 = seg.start - half, imu.m
            f, rej = imu_stream.gate(imu.data[r0:r1, 1:4], rate, cfg)
            run = self._gate_run = (window, imu.offset + r0 + half, imu.offset + r1 - half,
                                    f[half:r1 - r0 - half], rej[half:r1 - r0 - half])
        i = lo - run[1]
        return run[3][i:i + hi - lo], run[4][i:i + hi - lo]

    def _depth_keep(self, n: int) -> np.ndarray:
        keep = np.ones(n, bool)
        for i in self._stuck_rows:
            j = i - self.buffers["depth"].offset
            if 0 <= j < n:
                keep[j] = False
        return keep

    def _depth_checks(self, rows: slice, t_k: float) -> np.ndarray:
        """Causal stuck-depth check of the readings ``rows`` (needs the model's vertical velocity)."""
        n = rows.stop - rows.start
        ok = np.ones(n, bool)
        if n == 0 or not self._n_vm:
            return ok
        dep = self.buffers["depth"]
        d = dep.col(1)[max(rows.start - 1, 0):rows.stop]
        if not np.any(d[1:] == d[:-1]):
            return ok   # no reading repeats the one before it: none is in a run of identical readings
        back = dep.between(t_k - 3.0 * self.checks.stuck_depth_min_s - 30.0, t_k)
        lo = min(back.start, rows.start)
        ks = np.arange(max(self.K - 1 - int(120 * self.config.keyframe_rate_hz), 0), self.K - 1)
        ks = ks[np.isfinite(self._vdown[ks])] if ks.size else ks
        if ks.size < 2:
            return ok
        v_down = self._vdown[ks]
        t_kf = self._t_kf[ks]
        stuck = depth_stream.stuck_rows(dep.t[lo:rows.stop], dep.col(1)[lo:rows.stop], t_kf, v_down, self.checks,
                                        causal=True)
        mine = stuck[rows.start - lo:]
        if mine.any():
            idx = np.arange(rows.start, rows.stop)[mine]
            self._stuck_rows.update(int(i + dep.offset) for i in idx)
            self._condition("depth_stuck", True, "depth", float(dep.t[idx[0]]), depth_stream.stuck_reason(self.checks),
                            t1=float(dep.t[idx[-1]]), merge_s=2.5 * float(np.median(np.diff(dep.t[lo:rows.stop]))))
        return ~mine

    def _depth_rate(self, rows: slice) -> np.ndarray:
        dep = self.buffers["depth"]
        lo, hi = max(rows.start - 1, 0), min(rows.stop + 1, dep.m)
        if hi - lo < 2:
            return np.zeros(rows.stop - rows.start)
        # np.gradient(depth[lo:hi], t[lo:hi]) at the rows only (its formulas, _gradient_rows)
        d = dep.t[lo + 1:hi] - dep.t[lo:hi - 1]
        return _gradient_rows(dep.col(1)[lo:hi, None], d, rows.start - lo, rows.stop - lo, bool((d == d[0]).all()))[:, 0]

    def _gps(self, lay: Layout, t0: float, t1: float) -> None:
        g = self.buffers["gps"]
        sl = g.between(t0, t1) if self.K > 1 else g.between(t1 - 1e-9, t1)
        if sl.stop <= sl.start:
            return
        t = g.t[sl]
        dep = self.buffers["depth"]
        d_at = np.interp(t, dep.t, dep.col(1))
        deep = gps_stream.deep(d_at, self.config)
        if deep.any():
            self._reject("gps", float(t[deep][0]), float(t[deep][-1]), gps_stream.deep_reason(self.config))
        ok = ~deep
        gps_stream.emit(self.book, lay, t[ok], g.col(1)[sl][ok], g.col(2)[sl][ok], g.col(3)[sl][ok])
        if ok.any():
            self._note_gps_run()

    def _dvl_valid_t(self, t_k: float) -> np.ndarray | None:
        if "dvl" not in self.buffers:
            return None
        d = self.buffers["dvl"]
        sl = d.between(t_k - 5.0, t_k)
        ok = dvl_stream.usable(d.data[sl, 5], d.data[sl, 1:4])
        return d.t[sl][ok] if ok.any() else None

    def _dvl(self, lay: Layout, t0: float, t1: float) -> None:
        """Bottom track with the causal false-lock test at the onset of each lock run."""
        if "dvl" not in self.buffers:
            return
        d = self.buffers["dvl"]
        sl = d.between(t0, t1)
        if sl.stop <= sl.start:
            return
        t = d.t[sl]
        vb = d.data[sl, 1:4]
        ok = dvl_stream.usable(d.data[sl, 5], vb)
        t, vb = t[ok], vb[ok]
        if t.size == 0:
            return
        chk = self.checks
        run = self.dvl_run
        keep = np.ones(t.size, bool)
        if chk.dvl_gate_chi2 is not None:
            # the rule of auvgraph.graph.false_lock on the run's pings so far
            for i in range(t.size):
                if run["t_start"] is None or t[i] - run["t_last"] > 5.0:
                    run.update(t_start=float(t[i]), pings=[])
                run["t_last"] = float(t[i])
                if t[i] > run["t_start"] + chk.dvl_gate_window_s:
                    continue
                run["pings"].append(self._dvl_ping(lay, float(t[i]), vb[i], float(d.data[sl, 4][ok][i])))
                pings = false_lock.stack(run["pings"])
                judged = false_lock.judge(pings, self._seabed_bounds(), chk, self._broad_current_sigma())
                if judged.rejected[-1]:
                    keep[i] = False
                    e = next(e for e in judged.evidence if e["t0"] <= t[i] <= e["t1"])
                    self._condition("dvl_false_lock", True, "dvl", float(t[i]),
                                    false_lock.reason(e, "the navigator's prediction without them",
                                                      chk.dvl_gate_likelihood_ratio), merge_s=5.0)
        dvl_stream.emit(self.book, lay, t[keep], vb[keep])

    def _dvl_ping(self, lay: Layout, t: float, vb: np.ndarray, altitude: float) -> dict:
        """One ping with the navigator's causal prediction (inputs of :class:`false_lock.Pings`)."""
        k = self.K - 1
        R = lay.rotations(np.array([t]))[0]
        kk = k - 1 if k > 0 else 0
        engine = self.smoother.engine
        try:
            P = np.asarray(engine.marginalCovariance(V(kk)))
        except (RuntimeError, ValueError, IndexError):
            P = np.full((3, 3), np.nan)
        P = P + np.eye(3) * (self.config.alignment_accel_mps2 * (t - self._t_kf[kk])) ** 2
        s = int(self._state[k])
        c = np.asarray(self.current_guess.get(s, np.zeros(3)) if s >= 0 else np.zeros(3), dtype=float)
        try:
            P_c = np.asarray(engine.marginalCovariance(C(s))) if s >= 0 else np.eye(3) * self._broad_current_sigma() ** 2
        except (RuntimeError, ValueError, IndexError):
            P_c = np.eye(3) * self._broad_current_sigma() ** 2
        if s >= 0:
            c, P_c = self._plus_common(c, P_c, int(self._common[kk]))
        if self.model is not None or self.model_velocity_body is not None:
            rms = np.asarray(self.config.model_velocity_rms, dtype=float)
            rel = R @ np.diag(rms ** 2) @ R.T
        else:
            rel = P + P_c
        _, shift = nearest_keyframe(lay.t_kf, np.array([t]))
        sig = dvl_stream.sigma(self.config, vb[None, :], shift)[0]
        dep = self.buffers["depth"]
        depth = float(np.interp(t, dep.t, dep.col(1))) if dep.m else np.nan
        water, water_cov = np.full(3, np.nan), np.full((3, 3), np.nan)
        if "water_track" in self.buffers:
            w = self.buffers["water_track"]
            sw = w.between(t - 0.6, t + 0.6)
            if sw.stop > sw.start:
                j = sw.start + int(np.argmin(np.abs(w.t[sw] - t)))
                if dvl_stream.usable(w.data[j:j + 1, 4], w.data[j:j + 1, 1:4])[0]:
                    water, water_cov = R @ w.data[j, 1:4], np.eye(3) * self.config.water_track_sigma ** 2
        guesses = np.array([g[:2] for g in self.current_guess.values()]).reshape(-1, 2)
        spread = float(np.sqrt(np.mean(np.sum((guesses - c[:2]) ** 2, axis=1)))) if len(guesses) else 0.0
        return {"t": t, "velocity": R @ vb, "velocity_cov": R @ np.diag(sig ** 2) @ R.T,
                "bottom": depth + altitude if altitude > 0 else np.nan, "position": self._p[k][:2].copy(),
                "water": water, "water_cov": water_cov, "v_hat": self._v[k].copy(), "v_cov": P, "c_hat": c,
                "c_cov": P_c, "model_cov": rel, "current_spread": spread,
                "bottom_sigma": float(self.config.depth_sigma(np.array([depth]))[0]) if np.isfinite(depth) else 0.0}

    def _seabed_bounds(self):
        """The vehicle's depths and the invalid DVL pings so far (the altitude and persistence cues)."""
        K = self.K
        d = self.buffers["dvl"]
        inv = d.col(5) <= 0.5
        k_inv, _ = nearest_keyframe(self._t_kf[:K], d.t[inv])
        return false_lock.SeabedBounds(
            position=self._p[:K, :2], depth=self._depth[:K], invalid_t=d.t[inv],
            invalid_position=self._p[k_inv, :2], invalid_depth=self._depth[k_inv],
            max_range=self.checks.dvl_gate_max_range_m or float("inf"))

    def _broad_current_sigma(self) -> float:
        """σ of "a current the navigator did not foresee": a share of the fastest speed so far."""
        speed = float(np.max(np.linalg.norm(self._v[:self.K, :2], axis=1))) if self.K else 0.0
        return self.checks.dvl_gate_current_broad * max(0.5, speed)

    def _surface_current(self, t_k: float) -> np.ndarray:
        g = self.buffers["gps"]
        sl = g.between(-np.inf, t_k)
        if sl.stop - sl.start < 3 or not self._n_vm:
            return np.zeros(2)
        # the keyframes during the fixes (the fit uses the model there only)
        k0 = int(np.searchsorted(self._t_kf[:self.K], g.t[sl.start]))
        # the fit sees the fixes and the keyframes up to the last fix only (their model velocities
        # are set once): the same fixes and keyframes, the same current (asked at each new layer state)
        k1 = int(np.searchsorted(self._t_kf[:self.K], g.t[sl.stop - 1], side="right"))
        key = (g.offset + sl.start, g.offset + sl.stop, k1)
        if self._surface_seen is not None and self._surface_seen[0] == key:
            return self._surface_seen[1].copy()
        ks = k0 + np.flatnonzero(np.all(np.isfinite(self._vm[k0:self.K]), axis=1))
        c = gps_stream.surface_current(g.t[sl], g.col(1)[sl], g.col(2)[sl], self._t_kf[ks], self._R[ks],
                                       self._vm[ks])
        self._surface_seen = (key, c.copy())
        return c

    # ---- the model ------------------------------------------------------------------
    def _model_velocity(self, k: int, t_k: float) -> np.ndarray | None:
        """The model's body water-relative velocity at t_k, its ODE carried from the previous keyframe."""
        if self.model_velocity_body is not None:
            v = np.asarray(self.model_velocity_body(np.array([t_k])), dtype=float).reshape(3)
            self._keep_model(k, v)
            return v
        if self.model is None or "controls" not in self.buffers or self.buffers["controls"].m < 1:
            return None
        from auvgraph.model import hydrodynamics

        imu, att, ctl = self.buffers["imu"], self.buffers["attitude"], self.buffers["controls"]
        t_prev = self._t_kf[k - 1] if k else t_k - 1.0
        sc = ctl.between(-np.inf, t_k)
        if sc.stop == 0:
            return None
        si = imu.between(t_prev - 0.5, t_k + 0.25, before=1, after=1)
        sa = att.between(t_prev - 1.0, t_k + 0.5, before=2, after=2)
        try:
            # the ODE from the previous keyframe to this one: inputs to the first sample at or after t_k
            inputs = _model_inputs(imu.data[si], att.data[sa], ctl.data[max(sc.stop - 2, 0):sc.stop], t_prev, t_k)
            v0 = self._vm[k - 1] if k and np.all(np.isfinite(self._vm[k - 1])) else None
            v = np.asarray(hydrodynamics.simulate_water_velocity(self.model, inputs, np.array([t_k]), v0=v0),
                           dtype=float)[0]
        except (InsufficientDataError, ValueError, FloatingPointError):
            return None
        self._keep_model(k, v)
        return v

    def _keep_model(self, k: int, v: np.ndarray) -> None:
        if np.all(np.isfinite(v)):
            self._vm[k] = v
            self._vdown[k] = self._R[k][2] @ v
            self._n_vm += 1

    def _model_usable(self, t_k: float, v_m: np.ndarray) -> bool:
        """Causal controls checks at keyframe time t_k: finite model velocity, fresh RPM, not diverging."""
        ctl = self.buffers["controls"]
        finite = bool(np.all(np.isfinite(v_m)))
        self._condition("controls_nan", not finite, "controls", t_k, controls_stream.NOT_FINITE_REASON)
        sc = ctl.between(-np.inf, t_k)
        tc = ctl.t[max(sc.stop - 2000, 0):sc.stop]
        limit = controls_stream.stale_limit(tc, self.checks)
        stale = controls_stream.age(tc[-1:], np.array([t_k]))[0] > limit
        self._condition("controls_stale", finite and stale, "controls", t_k,
                        controls_stream.stale_reason(limit) if finite and stale else "")
        fast = False
        if finite and self.model is not None:
            # the model check's divergence rule (docs/reliability.md), keyframe by keyframe: a model
            # velocity above model_speed_factor × the envelope so far (which holds the model's top speed)
            from auvgraph.graph.verdict import DEFAULT

            top = DEFAULT.model_speed_factor * self.envelope()
            speed = math.sqrt(float(v_m.dot(v_m)))   # np.linalg.norm of a vector, without its overhead
            fast = speed > top
            self._condition("model_diverges", fast, "controls", t_k,
                            f"model velocity {speed:.3g} m/s, above {DEFAULT.model_speed_factor:g}× the envelope "
                            f"and the model's top speed ({top:.2f} m/s): the model prior is left out (the model "
                            "diverges or is of another vehicle)" if fast else "")
        return finite and not stale and not fast

    def _condition(self, key: str, active: bool, stream: str, t: float, reason: str, t1: float | None = None,
                   merge_s: float = 0.0) -> None:
        """One ``rejected`` entry per run of a condition, reported when it starts and extended while it lasts."""
        entry = self._open.get(key)
        if not active:
            if merge_s <= 0:
                self._open.pop(key, None)
            return
        t1 = float(t if t1 is None else t1)
        if entry is not None and (merge_s <= 0 or float(t) - entry["t1"] <= merge_s):
            entry["t1"] = max(entry["t1"], t1)
            return
        self._reject(stream, t, t1, reason)
        self._open[key] = self.rejected[-1]

    # ---- the smoother --------------------------------------------------------------------
    def _update(self, k: int, t_k: float, values: gtsam.Values, mark: int) -> None:
        """The keyframe's factors through the one online step (:class:`auvgraph.graph.online.OnlineStep`)."""
        items = [(f, kind, t) for f, kind, t, _ in self.book.items(mark)]
        pose, vel, cov = self.step.step(k, t_k, values, items, on_handover=lambda: self._record_left(k))
        est = self.smoother.engine
        self.prev_nav = gtsam.NavState(pose, vel)
        self.prev_bias = est.calculateEstimateConstantBias(B(int(self._bias[k])))
        self.causal_p[k] = pose.translation()
        self.causal_v[k] = vel
        self._cov_p = cov
        self.causal_s[k] = np.sqrt(np.maximum(np.diag(cov), 0.0)) if cov is not None else np.nan
        if k:
            p, q = self.causal_p[k], self.causal_p[k - 1]
            self._distance += float(np.hypot(float(p[0] - q[0]), float(p[1] - q[1])))
        self._gate_residuals(items, t_k)
        s = int(self._state[k])
        if s >= 0:
            self.current_guess[s] = est.calculateEstimateVector(C(s))
        if self.calibration_key is not None and est.valueExists(A(int(self._calib[k]))):
            self.calibration_guess = est.calculateEstimateVector(A(int(self._calib[k])))
        if self.common is not None and est.valueExists(T(int(self._common[k]))):
            self.common_guess = est.calculateEstimateVector(T(int(self._common[k])))
            self.common_seen[int(self._common[k])] = self.common_guess

    # ---- the live health verdict ------------------------------------------------------
    def _note_speed(self, row: np.ndarray, valid_col: int) -> None:
        """A valid DVL / water-track row's speed into the envelope's histogram (as verdict.valid_speeds)."""
        if row[valid_col] > 0.5:
            speed = float(np.sqrt(row[1] * row[1] + row[2] * row[2] + row[3] * row[3]))
            if np.isfinite(speed):
                self._speed_hist[min(int(speed / SPEED_BIN_MPS), SPEED_BINS - 1)] += 1
                self._envelope = False   # recomputed when next asked for

    def _note_gps_run(self) -> None:
        """The speed of the run of fixes ending with the newest one (verdict.gps_run_speed's rule)."""
        g = self.buffers["gps"]
        t = g.t
        start = int(np.flatnonzero(np.r_[True, np.diff(t) > 5.0])[-1])
        if len(t) - start < 3 or t[-1] - t[start] < 10.0:
            return
        tr = t[start:]
        A = np.column_stack([np.ones_like(tr), tr - tr.mean()])
        slope = np.linalg.lstsq(A, np.column_stack([g.col(1)[start:], g.col(2)[start:]]), rcond=None)[0][1]
        speed = max(self._gps_speed, float(np.hypot(*slope)))
        if speed != self._gps_speed:
            self._gps_speed, self._envelope = speed, False

    def envelope(self) -> float | None:
        """The mission's speed envelope V so far (:func:`auvgraph.graph.verdict.speed_envelope`'s
        rule on the rows received: the model's top speed, the 99th percentile of the valid DVL
        and water-track speeds, the surface GPS run; at least 0.5 m/s), None while nothing
        has measured a speed (no model, no velocity rows, no GPS run of 10 s yet). Kept until a
        speed arrives (it is asked for twice per keyframe)."""
        if self._envelope is False:
            self._envelope = self._speed_envelope()
        return self._envelope

    def _speed_envelope(self) -> float | None:
        if self._gps_speed <= 0 and self.model is None and self._speed_hist.sum() < 3:
            return None
        from auvgraph.graph.verdict import model_speed_bound

        speeds = [0.5, self._gps_speed]
        n = int(self._speed_hist.sum())
        if n >= 3:
            i = int(np.searchsorted(np.cumsum(self._speed_hist), 0.99 * n))
            speeds.append((i + 1) * SPEED_BIN_MPS)
        return model_speed_bound(max(speeds), self.model)

    def _gate_residuals(self, items: list, t_k: float) -> None:
        """Squared whitened residuals of the keyframe's GPS, DVL and water-track factors at the
        causal estimate (the verdict's residual gate, applied to the newest factors)."""
        from auvgraph.graph.verdict import CHI2_95, FACTOR_DOF, GATED_TYPES

        engine = self.smoother.engine
        newest = {X(self.K - 1), V(self.K - 1)}
        for factor, kind, t in items:
            if kind not in GATED_TYPES:
                continue
            keys = factor.keys()
            if not any(key in newest for key in keys):
                # on an older keyframe: the wildfire leaves its estimate stale between full
                # back-substitutions (online.WILDFIRE_THRESHOLD_FULL), the newest one is exact
                continue
            try:
                vals = gtsam.Values()
                for key in keys:
                    vals.insert(key, online_solver._estimate(engine, key))
                noise = factor.noiseModel()
                base = noise.noise() if isinstance(noise, gtsam.noiseModel.Robust) else noise
                r = np.asarray(base.whiten(np.asarray(factor.unwhitenedError(vals), dtype=float)))
            except online_solver.UPDATE_ERRORS:  # a key left out by a recovery: not judged
                continue
            d2 = float(r @ r)
            self._gated.append((float(t), kind, d2))
            count = self._gated_count.setdefault(kind, [0, 0])
            count[0] += 1
            count[1] += d2 > CHI2_95[FACTOR_DOF[kind]]
        while self._gated and self._gated[0][0] < t_k - HEALTH_RECENT_S:
            _, kind, d2 = self._gated.popleft()
            count = self._gated_count[kind]
            count[0] -= 1
            count[1] -= d2 > CHI2_95[FACTOR_DOF[kind]]

    def health(self, k: int | None = None) -> list[dict]:
        """The live health verdict at keyframe ``k`` (the newest): reasons in the verdict's records.

        The rules of :mod:`auvgraph.graph.verdict` that apply causally, with its thresholds
        (:data:`auvgraph.graph.verdict.DEFAULT`): the causal state finite; its horizontal
        speed and the current at the vehicle against the envelope so far (:meth:`envelope`;
        not judged before anything has measured a speed); the causal 1-σ against the distance
        travelled so far (failed level only); the residual gate of the GPS,
        DVL and water-track factors of the last :data:`HEALTH_RECENT_S` seconds at the causal
        estimate (failed level only). Besides, every fault the navigator's checks decided (stuck depth, stale RPM,
        false lock, a GPS fix taken deep, an IMU gap, a failed update, rows too late) makes it
        suspect while it lasts and for :data:`HEALTH_RECENT_S` seconds after. What needs the
        whole mission (the model check, the total graph cost, the solver's convergence) is
        left to the smoothed solution's verdict.
        """
        from auvgraph.graph import verdict

        cfg = verdict.DEFAULT
        k = self.K - 1 if k is None else int(k)
        t_k = float(self._t_kf[k])
        out: list[dict] = []
        p, v = self.causal_p[k], self.causal_v[k]
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return [verdict.reason("non_finite_state", "failed", "live: the causal position or velocity is not finite")]
        env = self.envelope()
        speed = float(np.hypot(v[0], v[1]))
        for level, factor in (("failed", cfg.speed_failed_factor), ("suspect", cfg.speed_suspect_factor)):
            if env is not None and speed > factor * env:
                out.append(verdict.reason("implausible_speed", level, f"live: horizontal speed {speed:.2f} m/s, more "
                                          f"than {factor:g}× the envelope of {env:.2f} m/s", speed, factor * env))
                break
        c = self._current_at(k)
        if c is not None and env is not None:
            cs = float(np.hypot(c[0], c[1]))
            for level, factor in (("failed", cfg.current_failed_factor), ("suspect", cfg.current_suspect_factor)):
                if not cs <= factor * env:
                    out.append(verdict.reason("implausible_current", level, f"live: current at the vehicle "
                                              f"{cs:.2f} m/s, more than {factor:g}× the envelope of {env:.2f} m/s",
                                              cs, factor * env))
                    break
        sig = self.causal_s[k, :2]
        if np.all(np.isfinite(sig)):
            # the failed level only: a causal σ of 10-20 % of the distance is honest in an unaided
            # descent (the suspect level is the smoothed solution's)
            s, limit = float(np.hypot(*sig)), max(cfg.sigma_floor_m, cfg.sigma_failed_fraction * self._distance)
            if s > limit:
                out.append(verdict.reason("absurd_sigma", "failed", f"live: horizontal 1-σ {s:.3g} m, above "
                                          f"{cfg.sigma_failed_fraction:g}× the {self._distance:.0f} m travelled",
                                          s, limit))
        by_type: dict[str, list[float]] = {}
        if any(n >= cfg.gate_min_count and above / n > cfg.gate_fraction_failed
               for n, above in self._gated_count.values() if n):
            # (a type fails the gate: its reason, in the order the types come in _gated)
            for _, kind, d2 in self._gated:
                by_type.setdefault(kind, []).append(d2)
        for kind, d2 in by_type.items():
            # the failed level only: at a lock onset the causal estimate still carries the bias and
            # the robust weights of the prediction, so its residuals exceed their χ² quantile more
            # often than the smoothed ones (clean tamar-m5: up to 24 % of the DVL factors, batch 0 %)
            threshold = verdict.CHI2_95[verdict.FACTOR_DOF[kind]]
            frac = float(np.mean(np.asarray(d2) > threshold))
            if len(d2) >= cfg.gate_min_count and frac > cfg.gate_fraction_failed:
                out.append(verdict.reason(f"{kind}_inconsistent", "failed",
                                          f"live: {100 * frac:.0f} % of the {len(d2)} {kind} factors of the last "
                                          f"{HEALTH_RECENT_S:g} s disagree with the causal estimate (squared "
                                          f"Mahalanobis distance above {threshold:g}, χ² 95 %)",
                                          frac, cfg.gate_fraction_failed))
        seen = set()
        recent = list(self._open.values()) + self.rejected[-50:]
        for r in recent:
            # (an entry that is not recent is not, the second time it is listed, either)
            if id(r) in seen or not max(r.get("decided_t", r["t1"]), r["t1"]) >= t_k - HEALTH_RECENT_S:
                continue
            seen.add(id(r))
            if not any(x in r["reason"] for x in ROUTINE_REJECTIONS):
                out.append(verdict.reason(f"rejected_{r['stream']}", "suspect",
                                          f"live: {r['stream']} {r['t0']:.1f}–{r['t1']:.1f} s: {r['reason']}",
                                          r["t0"], r["t1"]))
        return out

    def _current_at(self, k: int) -> np.ndarray | None:
        """The causal current at keyframe ``k``'s layer (None: no layer state there): C + T."""
        s = int(self._state[k])
        c = self.current_guess.get(s) if s >= 0 else None
        if c is None:
            return None
        return self._plus_common(c, None, int(self._common[k]))[0]

    def _common_at(self, b: int, with_cov: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """T(b)'s current, the same at every depth (zeros without T), and its marginal covariance
        (None unless ``with_cov`` and the smoother holds block ``b``). T(b) is the smoother's if
        it holds the block, else its last estimate seen."""
        if self.common is None:
            return np.zeros(3), None
        engine = self.smoother.engine
        held = engine.valueExists(T(b))
        t = np.asarray(engine.calculateEstimateVector(T(b))) if held else self.common_seen.get(b, np.zeros(6))
        cov = None
        if with_cov and held:
            try:
                cov = np.asarray(engine.marginalCovariance(T(b)))[:3, :3]
            except (RuntimeError, ValueError, IndexError):
                pass
        return t[:3], cov

    def _plus_common(self, c, cov, b: int, common: tuple | None = None):
        """A layer current C (and its covariance, or None) made the current there, C + T(b).

        The covariance adds T's marginal (iSAM2 gives single-key marginals, so the C–T
        correlation is left out, docs/design.md). ``common``: :meth:`_common_at` of ``b``
        when already read. Without T, ``c`` and ``cov`` unchanged."""
        c = np.asarray(c, dtype=float)
        if self.common is None:
            return c, cov
        t, cov_t = common if common is not None else self._common_at(b, cov is not None)
        if cov is not None and cov_t is not None and np.all(np.isfinite(cov)):
            cov = cov + cov_t
        return c + t, cov

    def _layer_current(self, key: int, b: int, common: tuple | None = None,
                       with_cov: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The current of layer state ``key`` with T(b) (:meth:`_plus_common`) and its covariance
        (NaN where the smoother cannot give the marginal; None unless ``with_cov``)."""
        cov = None
        if with_cov:
            try:
                cov = np.asarray(self.smoother.engine.marginalCovariance(key))
            except RuntimeError:
                cov = np.full((3, 3), np.nan)
        return self._plus_common(self.smoother.engine.calculateEstimateVector(key), cov, b, common)

    def _judge_health(self, k: int, t_k: float) -> None:
        from auvgraph.graph.verdict import LEVELS as levels
        from auvgraph.graph.verdict import status_of

        self.health_reasons = self.health(k)
        level = levels.index(status_of(self.health_reasons))
        self.status_level[k] = level
        if k == 0 or level != self.status_level[k - 1]:
            self.status_changes.append((k, level, list(self.health_reasons)))

    def _record_left(self, k: int) -> None:
        sm = self.smoother
        while self.oldest_kept < k and not sm.engine.valueExists(X(self.oldest_kept)):
            self.final_p[self.oldest_kept] = sm.last_estimate.atPose3(X(self.oldest_kept)).translation()
            self.final_v[self.oldest_kept] = sm.last_estimate.atVector(V(self.oldest_kept))
            self.oldest_kept += 1
        # the layer states the handover marginalised, as they left the window (fixed lag's currents.csv)
        self.left_currents.update(sm.left_currents)
        sm.left_currents.clear()

    def layer_currents(self, epoch: int | None = None, sigmas: bool = True) -> list[tuple]:
        """[(depth, cn, ce, sigma_cn, sigma_ce)] per layer used so far, shallowest first.

        Per layer its state used by the most factors (as the batch reports it; ``epoch``: the
        states of that epoch only), read from the smoother if it still holds the state, else
        as it left the fixed-lag window. ``sigmas`` False: NaN sigmas (no marginals computed)."""
        if not self._started:
            return []
        engine = self.smoother.engine
        best: dict[int, int] = {}
        pos: dict[int, int] = {}
        for i, st in enumerate(self.layers.states):
            if epoch is not None and self.layers.epoch[i] != epoch:
                continue
            j = self.layers.layer[i]
            if j not in best or self._usage.get(st, 0) > self._usage.get(best[j], 0):
                best[j], pos[j] = st, i
        out = []
        nan3 = np.full((3, 3), np.nan)
        for j in sorted(best):
            key = C(best[j])
            i = pos[j]
            b = int(self._common[(self.layers.step[i] + self.layers.last_use(i)) // 2])  # T mid-use
            if engine.valueExists(key):
                c, cov = self._layer_current(key, b, with_cov=sigmas)
            elif key in self.left_currents:
                c, cov = self.left_currents[key]
                c, cov = self._plus_common(c, cov if sigmas else None, b)
            else:
                continue
            cov = nan3 if cov is None else cov
            sig = np.sqrt(np.maximum(np.diag(cov)[:2], 0.0)) if np.all(np.isfinite(cov)) else np.full(2, np.nan)
            depth = float(current_layers.layer_centre_depth(np.array([j]), self.config.layer_thickness_m)[0])
            out.append((depth, float(c[0]), float(c[1]), float(sig[0]), float(sig[1])))
        return out

    # ---- output ---------------------------------------------------------------------
    def estimate(self, profile: bool = True) -> Estimate | None:
        """The causal estimate at the newest keyframe (None before the first).

        ``profile`` False: without the current epoch's profile (its per-layer marginals are
        most of the call's cost, see docs/online.md)."""
        if not self._started or self.K == 0:
            return None
        k = self.K - 1
        est = self.smoother.engine
        nan3 = np.full((3, 3), np.nan)
        try:
            Pv = np.asarray(est.marginalCovariance(V(k)))
        except RuntimeError:
            Pv = nan3
        s = int(self._state[k])
        c, Pc = np.full(3, np.nan), nan3
        layers = []
        if s >= 0:
            b = int(self._common[k])
            common = self._common_at(b)
            c, Pc = self._layer_current(C(s), b, common)
            e = int(self._epoch[k])
            for (ee, j), st in (sorted(self.layers.state_of.items()) if profile else ()):
                if ee == e and est.valueExists(C(st)):
                    cj, Pj = (c, Pc) if st == s else self._layer_current(C(st), b, common)
                    sig = np.sqrt(np.maximum(np.diag(Pj)[:2], 0.0))
                    layers.append((float(current_layers.layer_centre_depth(np.array([j]),
                                                                            self.config.layer_thickness_m)[0]),
                                    float(cj[0]), float(cj[1]), float(sig[0]), float(sig[1])))
        Pp = self._cov_p if self._cov_p is not None else nan3
        from auvgraph.graph.verdict import LEVELS as levels

        status = levels[int(self.status_level[k])]
        return Estimate(t=float(self._t_kf[k]), position=self.causal_p[k].copy(), velocity=self.causal_v[k].copy(),
                        position_cov=Pp, velocity_cov=Pv, current=np.asarray(c), current_cov=Pc, profile=layers,
                        status=status, reasons=list(self.health_reasons), keyframe=k)

    def truth_metrics(self, mission: Mission) -> dict:
        """Causal horizontal error just before bottom lock (what the vehicle knew then), if truth is there."""
        from auvgraph.graph.smoother import causal_truth_metrics

        K = self.K
        return causal_truth_metrics(mission, self._t_kf[:K], self.causal_p[:K], self.causal_s[:K])

    def causal_table(self) -> Table:
        from auvgraph.graph.smoother import trajectory_table

        K = self.K
        return trajectory_table(self._t_kf[:K], self.causal_p[:K], self.causal_v[:K], None,
                                sigma=self.causal_s[:K], name="causal")

    def received(self) -> Mission:
        """The rows received so far as a Mission (in time order)."""
        streams = {}
        for name, buf in self.buffers.items():
            cols = STREAM_COLUMNS[name]
            streams[name] = Table.from_arrays(name, **{c: buf.data[:buf.n, j].copy() for j, c in enumerate(cols)})
        return Mission(self.manifest, streams)

    def flush(self) -> None:
        """Commit every keyframe up to the end of the IMU and attitude rows (the end of the log)."""
        self._advance(final=True)

    def finish(self, mission: Mission | None = None):
        """The smoothed solution: a Result with ``causal.csv`` (see the module docstring)."""
        from auvgraph.graph import smoother

        self.flush()
        if not self._started:
            raise InsufficientDataError("the navigator received no keyframe (IMU, attitude, depth and GPS needed)")
        K = self.K
        lat = self.latency_ms[:K]
        online_summary = {
            "update_latency_ms": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                                  "max": float(lat.max())},
            "fixed_lag_s": self.lag_s, "online_keyframes": int(K),
            "late_rows": dict(self.late_rows), "repeated_rows_dropped": dict(self.dropped_rows),
            "bad_rows": dict(self.bad_rows),
        }
        if self.lag_s is None:
            if mission is None:
                mission = self.received()
            opts = self.options or _Options()
            opts = replace(opts, online=False) if hasattr(opts, "__dataclass_fields__") else _Options()
            if self.model_velocity_body is not None:  # a model evaluated elsewhere (no false-lock pre-pass)
                from auvgraph.graph.assembly import build_graph

                problem = build_graph(mission, None, self.config, checks=self.checks,
                                      model_velocity_body=self.model_velocity_body)
                result = smoother.solve_problem(mission, problem)
            else:
                result = smoother.solve(mission, self.model, opts, self.checks)
            result.summary.update(self.truth_metrics(mission))
        else:
            self._record_left(K)
            vals = self.smoother.engine.calculateBestEstimate()
            for kk in range(self.oldest_kept, K):
                if vals.exists(X(kk)):
                    self.final_p[kk] = vals.atPose3(X(kk)).translation()
                    self.final_v[kk] = vals.atVector(V(kk))
            ks = np.flatnonzero(np.all(np.isfinite(self.final_p[:K]), axis=1))
            from auvgraph.io.results import Result

            P, Vv = self.final_p[ks], self.final_v[ks]
            cov = np.zeros((len(ks), 3, 3))
            cov[:, [0, 1, 2], [0, 1, 2]] = self.causal_s[ks] ** 2
            summary = {"method": "graph-online", "keyframes": int(K), "notes": [], "rejected": list(self.rejected),
                       "status": "ok", "reasons": []}
            result = Result(trajectory=smoother.trajectory_table(self._t_kf[ks], P, Vv, cov),
                            currents=_currents_table(self.layer_currents()),
                            summary=summary, diagnostics={})
            if mission is not None:
                # the verdict's trajectory checks (finite states, plausible speeds, sane sigmas)
                from auvgraph.graph import verdict

                envelope = verdict.speed_envelope(mission, self.model)
                reasons = verdict.trajectory_checks(mission, result, envelope, expects_sigmas=True)
                dropped = [r for r in self.rejected if r["reason"].startswith("model velocity")]
                if dropped:  # the causal divergence rule left the model prior out
                    reasons.append(verdict.reason("model_diverges", "suspect",
                                                  f"the model diverged from {dropped[0]['t0']:.1f} s on: its prior "
                                                  "was left out there (live)", dropped[0]["t0"]))
                verdict.apply(summary, reasons)
                summary.update(self.truth_metrics(mission))
        result.summary["method"] = "graph-online"
        if self.lag_s is None:
            # the onboard decisions (each with the keyframe time it was decided at) beside the
            # hindsight ones of the smoothed solution
            result.summary.setdefault("rejected", []).extend({**r, "online": True} for r in self.rejected)
        result.summary.update(online_summary)
        result.extra_tables["causal.csv"] = self.causal_table()
        result.diagnostics["latency_ms"] = lat.copy()
        return result


def _currents_table(rows: list[tuple]) -> Table:
    arr = np.array(rows, dtype=float).reshape(-1, 5)
    return Table.from_arrays("currents", **dict(zip(CURRENT_COLUMNS, arr.T)))


@dataclass
class _Options:
    online: bool = False
    fixed_lag_s: float | None = None


def _gradient_rows(f: np.ndarray, d: np.ndarray, r0: int, r1: int, uniform: bool) -> np.ndarray:
    """Rows r0:r1 of ``np.gradient(f, t, axis=0)`` (edge order 1), ``d = np.diff(t)``, ``uniform``:
    ``(d == d[0]).all()``.

    NumPy's own formulas, element by element the same operations, on those rows only: its
    scalar-spacing form where the spacing is exactly constant (as np.gradient reduces it),
    else the second-order non-uniform one; first-order differences at the two ends."""
    n = len(f)
    out = np.empty((r1 - r0, f.shape[1]))
    i0, i1 = max(r0, 1), min(r1, n - 1)   # the interior rows
    if i1 > i0:
        if uniform:
            out[i0 - r0:i1 - r0] = (f[i0 + 1:i1 + 1] - f[i0 - 1:i1 - 1]) / (2. * d[0])
        else:
            dx1, dx2 = d[i0 - 1:i1 - 1, None], d[i0:i1, None]
            a = -(dx2) / (dx1 * (dx1 + dx2))
            b = (dx2 - dx1) / (dx1 * dx2)
            c = dx1 / (dx2 * (dx1 + dx2))
            out[i0 - r0:i1 - r0] = a * f[i0 - 1:i1 - 1] + b * f[i0:i1] + c * f[i0 + 1:i1 + 1]
    if r0 == 0 < r1:
        out[0] = (f[1] - f[0]) / d[0]
    if r0 < n == r1:
        out[-1] = (f[n - 1] - f[n - 2]) / (d[0] if uniform else d[n - 2])
    return out


_SAVGOL: dict = {}


def _model_inputs(imu_rows: np.ndarray, att_rows: np.ndarray, ctl_rows: np.ndarray, t_from: float,
                  t_to: float | None = None):
    """The model's inputs on the IMU samples from the last one at or before ``t_from`` on, to the
    first one at or after ``t_to`` (and two samples at least; None: to the window's end).

    As :func:`auvgraph.model.hydrodynamics.inputs_from_mission` (RPM held, attitude
    interpolated, IMU rates, their Savitzky–Golay derivative over 0.25 s), on a window of
    rows: the derivative of a sample needs the samples 0.125 s after it, inside the latency.
    Only the samples from ``t_from`` to ``t_to`` are computed (the rows around them are the
    filter's); each has the value it has in the whole window's inputs.
    """
    from auvgraph.frames import interpolate_euler, wrap_angle
    from auvgraph.model import hydrodynamics as hd

    t = imu_rows[:, 0]
    n = len(t)
    if n < 3 or len(att_rows) < 2:
        raise InsufficientDataError("too few IMU / attitude rows for the model")
    d = t[1:] - t[:-1]
    dt = median_of(d)
    window = max(hd.DERIVATIVE_POLYORDER + 1 + (hd.DERIVATIVE_POLYORDER % 2 == 0),
                 int(round(hd.DERIVATIVE_WINDOW_S / dt)) | 1)
    rates = imu_rows[:, 4:7]
    first = max(int(np.searchsorted(t, t_from, side="right")) - 1, 0)
    # (two samples at least: the ODE's interval, when the log starts at t_to)
    stop = n if t_to is None else min(max(int(np.searchsorted(t, t_to, side="left")) + 1, first + 2), n)
    uniform = np.abs(d - dt).max() < 1e-6 * max(dt, 1e-12)
    if uniform and window <= n:
        key = (window, round(dt, 12))
        if key not in _SAVGOL:
            # made for the key's own spacing, not the first dt that rounds to it: the same
            # coefficients whatever ran before in the process (deterministic)
            _SAVGOL[key] = hd.savgol_derivative_weights(window, hd.DERIVATIVE_POLYORDER, key[1])
        h = window // 2
        # the filter on the rows [h, n - h), np.gradient's differences on the rest (rows first:stop)
        dots = np.empty((stop - first, 3))
        lo = min(max(first, h), stop)
        hi = min(n - h, stop)
        if hi > lo:
            # sliding_window_view(rates[lo - h:hi + h], window, axis=0), the same view without its checks
            x = rates[lo - h:hi + h]
            view = np.lib.stride_tricks.as_strided(x, shape=(len(x) - window + 1, 3, window),
                                                   strides=(x.strides[0], x.strides[1], x.strides[0]), writeable=False)
            dots[lo - first:hi - first] = view @ _SAVGOL[key]
        spaced = bool((d == d[0]).all())
        if lo > first:
            dots[:lo - first] = _gradient_rows(rates, d, first, lo, spaced)
        tail = max(n - h, first)
        if stop > tail:
            dots[tail - first:] = _gradient_rows(rates, d, tail, stop, spaced)
    else:
        dots = np.column_stack([hd.smoothed_derivative(t, rates[:, i]) for i in range(3)])[first:stop]
    tt = t[first:stop]
    euler = interpolate_euler(att_rows[:, 0], att_rows[:, 1], att_rows[:, 2], att_rows[:, 3], tt)
    return hd.ModelInputs(t=tt, rpm=hd.hold_previous(ctl_rows[:, 0], ctl_rows[:, 1], tt),
                          roll=euler[:, 0], pitch=euler[:, 1], yaw=wrap_angle(euler[:, 2]),
                          p=rates[first:stop, 0], q=rates[first:stop, 1], r=rates[first:stop, 2],
                          p_dot=dots[:, 0], q_dot=dots[:, 1], r_dot=dots[:, 2])


def mission_rows(mission: Mission):
    """Every input row of ``mission`` as (t, stream, values), in time order (a logger's arrival order)."""
    ts, names, idx = [], [], []
    arrays = {}
    for name in INPUT_STREAMS:
        if not mission.has(name) or len(mission.streams[name]) == 0:
            continue
        tab = mission.streams[name]
        arrays[name] = np.column_stack([tab[c] for c in STREAM_COLUMNS[name]])
        ts.append(tab.t)
        names.append(np.full(len(tab), len(arrays) - 1))
        idx.append(np.arange(len(tab)))
    keys = list(arrays)
    t = np.concatenate(ts)
    n = np.concatenate(names)
    i = np.concatenate(idx)
    order = np.lexsort((n, t))
    for o in order:
        name = keys[int(n[o])]
        row = arrays[name][int(i[o])]
        yield float(row[0]), name, row[1:]


def run_mission(mission: Mission, model, options=None, *, checks: FaultChecks = FaultChecks(),
                lag_s: float | None = None, config: GraphConfig | None = None) -> tuple[Navigator, object]:
    """Push a whole mission through a navigator in time order; returns (navigator, finish())."""
    if config is None:
        config = GraphConfig.from_mission(mission, options, model) if options is not None else GraphConfig()
    nav = Navigator(model, config, checks=checks, lag_s=lag_s, manifest=mission.manifest, options=options)
    for t, name, values in mission_rows(mission):
        nav.push(name, t, values)
    return nav, nav.finish(mission)
