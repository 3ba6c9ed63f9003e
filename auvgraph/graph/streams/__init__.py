"""One handler per sensor stream: which rows it accepts, its checks, the factors it makes.

Each module here owns one stream of the mission format (``imu``, ``attitude``,
``depth``, ``controls``, ``gps``, ``dvl``, ``water_track``, ``adcp``) and exposes

* its checks, as functions of the rows seen so far (causal; where a check needs a
  few samples after the one it judges, the module states that fixed latency);
* ``emit(book, layout, ...)``: the factors of the rows given, built by the
  :mod:`factors` module that owns the relation, each with its type name, time and
  availability step (the keyframe at which it is known onboard).

The batch assembly (:func:`auvgraph.graph.assembly.build_graph`) calls ``emit``
once per stream over whole arrays; the streaming navigator
(:class:`auvgraph.graph.navigator.Navigator`) calls the same ``emit`` with the rows
that have become complete at each new keyframe. A row at time t with
t_(k-1) < t ≤ t_k is emitted when keyframe k is committed, with the keyframes
0..k, so its nearest keyframe and its step are the ones the batch finds. Adding a
sensor (USBL ranges, say) means adding one module with its checks and ``emit``
and registering its name in :data:`STREAMS`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np

from auvgraph.graph.keyframes import nearest_keyframe, rotations_at
from factors.keys import A, V, W

#: Streams of the mission format with a handler, in the order their factors are emitted.
STREAMS = ("imu", "attitude", "depth", "gps", "dvl", "controls", "water_track", "adcp")


def valid_velocity_rows(valid: np.ndarray, vb: np.ndarray) -> np.ndarray:
    """(N,) bool: rows of a velocity stream (DVL, water track) flagged valid with a finite velocity."""
    return (np.asarray(valid) > 0.5) & np.all(np.isfinite(vb), axis=1)


class FactorBook:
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

    def __len__(self) -> int:
        return len(self.types)

    def items(self, start: int = 0):
        """(factor, type, time, step) of the factors from index ``start`` on."""
        for i in range(start, len(self.types)):
            yield self.graph.at(i), self.types[i], self.times[i], self.steps[i]


@dataclass
class Layout:
    """The keyframes the handlers attach their rows to (all of them in batch, those so far online).

    ``nav_p``/``nav_v``: the position and velocity guess at each keyframe (batch: the
    initial values; online: the smoother's prediction), used where a factor needs a
    linearisation-free value (the attitude prior's free translation, the GPS σ of a
    fix moved to its keyframe). ``state_of`` maps (epoch, layer) to the layer-state
    index; ``usage`` counts the model and water factors on each state;
    ``common_of_kf`` the block of the depth-uniform current T at each keyframe;
    ``calibration_of_kf`` the block of the model calibration A at each keyframe.
    """

    t_kf: np.ndarray
    R_kf: np.ndarray
    depth_kf: np.ndarray
    nav_p: np.ndarray
    nav_v: np.ndarray
    layer_state_kf: np.ndarray
    epoch_kf: np.ndarray
    bias_of_kf: np.ndarray
    attitude: tuple            # (t, roll, pitch, yaw) arrays of the INS attitude rows known
    config: object
    state_of: dict = field(default_factory=dict)
    usage: dict = field(default_factory=dict)
    common_of_kf: np.ndarray | None = None   # T block per keyframe (None: no depth-uniform current T)
    calibration_key: int | None = None        # A(0), the model calibration (None: the model as identified)
    calibration_of_kf: np.ndarray | None = None  # its block b per keyframe, key A(b) (None: A(0) throughout)

    @property
    def K(self) -> int:
        return len(self.t_kf)

    def step_at(self, t) -> np.ndarray:
        """First keyframe at or after each time (when a sample taken then has arrived)."""
        t = np.asarray(t, dtype=float)
        return np.minimum(np.searchsorted(self.t_kf, t - 1e-9), self.K - 1).astype(np.int64)

    def place(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where samples taken at ``t`` go: (nearest keyframe, t − its time, availability step)."""
        k_of, shift = nearest_keyframe(self.t_kf, t)
        return k_of, shift, np.maximum(k_of, self.step_at(t))

    def rotations(self, t) -> np.ndarray:
        """INS attitude R_nb (N,3,3) at times ``t`` (slerp of the attitude rows, :func:`rotations_at`)."""
        ta, roll, pitch, yaw = self.attitude
        return rotations_at(ta, roll, pitch, yaw, np.asarray(t, dtype=float))

    def water_key(self, k: int) -> int:
        """The velocity key the water-relative factors of keyframe ``k`` act on.

        V(k) over ground, or with the depth-uniform current T (``common_of_kf``)
        W(k) = V(k) − T(b(k)): the layer states then carry the current less T."""
        return W(k) if self.common_of_kf is not None else V(k)

    def calibration_key_of(self, k: int) -> int | None:
        """The calibration state A(b) keyframe ``k``'s model factor carries (None: no calibration)."""
        if self.calibration_key is None:
            return None
        return self.calibration_key if self.calibration_of_kf is None else A(int(self.calibration_of_kf[k]))

    def use(self, state: int, n: int = 1) -> None:
        self.usage[int(state)] = self.usage.get(int(state), 0) + n


def median_of(x: np.ndarray) -> float:
    """``float(np.median(x))`` of a 1-D array, by one partition when finite: the same number without
    np.median's overhead (~15 µs, most of the cost on the few hundred intervals of a keyframe's
    window, asked for several times per keyframe)."""
    n = len(x)
    if n == 0:
        return float("nan")
    if not np.isfinite(x).all():
        return float(np.median(x))   # (NaN: np.median's own answer)
    h = n // 2
    if n % 2:
        return float(np.partition(x, h)[h])
    part = np.partition(x, (h - 1, h))
    return float((part[h - 1] + part[h]) / 2)


def runs(times: np.ndarray, mask: np.ndarray, max_gap: float) -> list[tuple[float, float]]:
    """(t0, t1) of the runs of ``mask`` true, runs closer than ``max_gap`` merged."""
    from auvgraph.graph.keyframes import time_runs

    return time_runs(np.asarray(times)[np.asarray(mask, bool)], max_gap)
