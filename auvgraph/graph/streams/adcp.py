"""ADCP stream (``adcp.csv``: t, bin, range, ux, uy, uz, valid): water velocity of the layers around the vehicle.

Rows accepted: valid = 1, finite, within ``GraphConfig.adcp_max_range_m``. The bins
of a ping (rows less than 50 ms apart) are averaged per layer (:func:`groups`);
pings are thinned to one per ``adcp_ping_interval_s`` per head (and per
``adcp_ping_interval_locked_s`` within 1 s of a valid bottom-track ping), the
first ping of each slot kept, which is causal. The layers a ping sees create
layer states (they extend the profile). Factor: ``adcp``
(:func:`factors.water.adcp_bin_factor`, made in a batch) per (ping, layer) group on the keyframe's
velocity key (:meth:`Layout.water_key`: V_k, or W_k = V_k − T) and the layer's state.
"""

from __future__ import annotations

import numpy as np

from auvgraph.graph.keyframes import nearest_keyframe
from factors import current_layers, water
from factors.keys import C

NAME = "adcp"
COLUMNS = ("bin", "range", "ux", "uy", "uz", "valid")
#: bins of one ping differ in time by the echo delay only (2·range/c ≈ 13 ms over 10 m)
PING_GAP_S = 0.05


def groups(layout, t: np.ndarray, rng: np.ndarray, u: np.ndarray, valid: np.ndarray,
           dvl_t: np.ndarray | None = None, taken: set | None = None) -> dict | None:
    """Valid ADCP bins averaged per (ping, layer): time, keyframe, layer, body u_rel, σ, R_nb.

    ``dvl_t``: times of valid bottom-track pings (pings within 1 s of one are
    "locked"); ``taken``: thinning slots already used by earlier calls (the
    navigator passes its set, updated in place)."""
    config = layout.config
    t_kf = layout.t_kf
    ok = (valid > 0.5) & np.all(np.isfinite(u), axis=1) & (t >= t_kf[0]) & (t <= t_kf[-1])
    ok &= np.abs(rng) <= config.adcp_max_range_m
    if not ok.any():
        return None
    t, u, rng = t[ok], u[ok], rng[ok]
    if np.any(t[1:] < t[:-1]):   # (in time order already, as the navigator's rows: the stable sort keeps them)
        order = np.argsort(t, kind="stable")
        t, u, rng = t[order], u[order], rng[order]
    new_ping = t[1:] - t[:-1] > PING_GAP_S
    ping = np.zeros(t.size, np.int64)
    np.cumsum(new_ping, out=ping[1:])
    locked = np.zeros(t.size, bool)
    if dvl_t is not None and dvl_t.size:
        j = np.minimum(np.maximum(np.searchsorted(dvl_t, t), 1), dvl_t.size - 1)   # (np.clip's numbers)
        locked = np.minimum(np.abs(dvl_t[j] - t), np.abs(dvl_t[j - 1] - t)) <= 1.0
    if config.adcp_ping_interval_s > 0 or (config.adcp_ping_interval_locked_s > 0 and locked.any()):
        # thin the pings, each head separately (up and down see different layers):
        # ADCP rows dominate the QR elimination cost on long missions (4.4x on bluewater-500)
        head = (rng > 0).astype(int)
        interval = np.where(locked, config.adcp_ping_interval_locked_s, config.adcp_ping_interval_s)
        ping_t0 = t[np.flatnonzero(np.concatenate(([True], new_ping)))]   # each ping's first time (t is sorted)
        thin = interval > 0
        slot = np.where(thin, np.floor((ping_t0[ping] - t_kf[0]) / np.where(thin, interval, 1.0)), -1 - ping)
        key = (slot.astype(np.int64) * 2 + head) * 2 + locked.astype(int)
        # the first ping of each key: that of the key's first row (pings rise with the sorted rows)
        _, first_row, key_idx = np.unique(key, return_index=True, return_inverse=True)
        keep = ping == ping[first_row][key_idx.ravel()]
        if taken is not None:
            thinned = thin & keep
            slots = set(key[thinned].tolist())
            used = [x for x in slots if x in taken]   # slots of earlier calls (only thinned rows are looked up)
            if used:
                keep &= ~(thinned & (key[:, None] == np.array(used, dtype=np.int64)).any(axis=1))
            taken.update(slots)
        if not keep.all():
            t, u, rng, ping = t[keep], u[keep], rng[keep], ping[keep]
        if t.size == 0:
            return None
    # the attitude and layer of the rows kept only (each row's own: thinning needs neither)
    R = layout.rotations(t)
    d_vehicle = np.interp(t, t_kf, layout.depth_kf)
    d_bin = d_vehicle + R[:, 2, 2] * rng  # body z projected on down
    layer = current_layers.layer_of_depth(np.maximum(d_bin, 0.0), config.layer_thickness_m)
    # (ping, layer) groups in lexicographic order; layer ≥ 0 (depths clipped at the surface)
    n_layer = int(layer.max()) + 1
    gid, inv = np.unique(ping.astype(np.int64) * n_layer + layer, return_inverse=True)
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


def emit(book, layout, grp: dict | None) -> None:
    """ADCP factors of the (ping, layer) groups ``grp`` (:func:`groups`), made in one batch."""
    if grp is None or len(grp["k"]) == 0:
        return
    config = layout.config
    step = np.maximum(grp["k"], layout.step_at(grp["t"])).tolist()
    ks = grp["k"].tolist()
    epoch = layout.epoch_kf
    states = [layout.state_of[(int(epoch[k]), j)] for k, j in zip(ks, grp["layer"].tolist())]
    for s in states:
        layout.use(s)
    made = water.adcp_bin_factors([layout.water_key(k) for k in ks], [C(s) for s in states], grp["R"], grp["u"],
                                  grp["sigma"], robust_kernel=config.robust_kernel)
    for factor, t, st in zip(made, grp["t"].tolist(), step):
        book.add(factor, "adcp", t, st)
