"""Water-track stream (``water_track.csv``: t, vx, vy, vz, valid): velocity relative to the vehicle's layer.

Rows accepted: valid = 1 and a finite velocity; no further check (the robust
kernel carries single bad pings). Factor: ``water_track``
(:func:`factors.water.water_track_factor`) on the keyframe's water-relative velocity
key (:meth:`Layout.water_key`: V_k, or W_k = V_k − T with the depth-uniform current)
and the current state of the keyframe's layer, σ inflated by the acceleration bound times the time shift.
"""

from __future__ import annotations

import numpy as np

from auvgraph.graph.streams import valid_velocity_rows
from factors import water
from factors.keys import C

NAME = "water_track"
COLUMNS = ("vx", "vy", "vz", "valid")


usable = valid_velocity_rows


def emit(book, layout, t: np.ndarray, vb: np.ndarray) -> None:
    if len(t) == 0:
        return
    config = layout.config
    R_ping = layout.rotations(t)
    k_of, shift, step = layout.place(t)
    sig = np.hypot(config.water_track_sigma, config.alignment_accel_mps2 * np.abs(shift))
    ks = k_of.tolist()
    states = [int(layout.layer_state_kf[k]) for k in ks]
    for s in states:
        layout.use(s)
    made = water.water_track_factors([layout.water_key(k) for k in ks], [C(s) for s in states], R_ping, vb,
                                     np.repeat(sig[:, None], 3, axis=1), robust_kernel=config.robust_kernel)
    for factor, ti, st in zip(made, np.asarray(t, dtype=float).tolist(), step.tolist()):
        book.add(factor, "water_track", ti, st)
