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
    for i in range(len(t)):
        k = int(k_of[i])
        s = int(layout.layer_state_kf[k])
        layout.use(s)
        book.add(water.water_track_factor(layout.water_key(k), C(s), R_ping[i], vb[i], np.full(3, sig[i]),
                                          robust_kernel=config.robust_kernel),
                 "water_track", t[i], int(step[i]))
