"""The thesis' descent localisation pipeline (§5.3, Figure 5.3 blocks 1–5, Algorithm 1).

1. Model velocity relative to the water (block 1): the calm-water model driven by
   the logged commands (:func:`auvgraph.model.hydrodynamics.model_velocity`),
   body axes, rotated to NED with the attitude.
2. OR gate on the INS accelerations (block 2, §5.3.3): :func:`factors.imu.or_gate`
   on body x and y at 25 Hz, threshold 0.25 m/s².
3. Kalman fusion with the model as aiding (block 3, §5.3.4): the "OR filtered
   model-aided INS" (:func:`auvgraph.baselines.comparison.solve_model_aided`).
4. Flow-profile smoother (block 4, §5.3.5, Algorithm 1, :func:`flow_profile_smoother`).
   The water velocity over ground is eq 5.6,

       v_water,ground(t) = v_AUV,ground(t) − v_AUV,water(t),

   with v_AUV,water the model velocity and v_AUV,ground: at the surface the
   GPS-derived ground velocity at the start of the descent (Algorithm 1 line 1);
   during the descent the block-3 velocity ("the vehicle velocity from OR
   filtered model-aided INS is used as v_AUV,ground"); at bottom lock the DVL
   bottom track. A "step" is one sample of the thesis' 25 Hz INS log (0.04 s; at
   a 25° dive and 2 m/s that is the thesis' 0.03 m of depth per sample), so the
   limit is 0.001 m/s per 0.04 s step, and scales with the step if the filter
   rate is changed.
5. Ground velocity = model velocity + smoothed current, fused again with the
   OR-gated INS (block 5, §5.3.6), and integrated to position.

Our readings, where the thesis leaves room:

* The current is estimated and smoothed in NED (north, east), not in body axes
  as eq 5.6 is written: a current fixed in the earth then stays fixed when the
  vehicle turns, and the step limit acts on the water's change, not on a change
  of heading (identical for the thesis' straight descents).
* Algorithm 1's lines 5 and 7 (and 20, 22) as printed add the threshold when the
  estimate *fell* by more than it; the prose ("replaced with either
  v(t−1) + threshold or v(t−1) − threshold, depending on the sign of the
  difference") and the purpose (limiting the step) mean a clamp:
  v(t) ← v(t−1) + clip(v(t) − v(t−1), −threshold, +threshold). We clamp.
* The back correction starts at bottom lock n from the DVL-derived current and
  runs down to n/2 (integer division); the profile is the forward pass before
  n/2 and the backward pass from n/2 on. It is valid when, on both axes, the two
  passes at n/2 differ by no more than the threshold; otherwise the thesis falls
  back to block 3, which we do (summary ``flow_profile`` = "fallback-block3").
  Without bottom lock only the forward pass exists and is used over the whole
  trajectory ("forward-only", as the thesis prescribes during the descent).
* After bottom lock the ground velocity is the bottom track where valid (eq 5.6
  with the DVL: model + (DVL − model)), else model + the current at lock.
* The aiding σ of block 3 is the model's velocity accuracy (its surge fit RMS,
  0.13 m/s for the baseline), optionally widened by
  ``BaselineConfig.sigma_current_prior`` (see :mod:`.comparison`); that of
  block 5 is the model's alone (the current is now estimated).

currents.csv holds the smoothed profile between t_d and bottom lock, averaged in
1 m depth bins (``options.layer_thickness_m``; depth = bin centre; sigma NaN). On
fallback it holds the current the block-3 solution implies (block-3 velocity −
model), the one actually used.

Checked against the thesis line by line (§5.3.5, Algorithm 1; the numbers are
the thesis' lines):

* step: one 25 Hz INS sample (§5.2.1, 0.03 m of depth at 25°, §5.3.5); the
  filter grid is that rate, so the threshold is 0.001 m/s per step as printed.
* lines 4–7 and 19–22: the ±threshold limit, read as a clamp (above).
* line 1 / eq 5.6 at the surface: GPS ground velocity at t_d (the surface fit of
  :func:`.common.surface_start`) minus the model at t_d. Same information as
  "GPS − model during the surface run": the fit already carries every fix of
  the window to t_d with the INS, and the model is paired with the ground
  velocity at the same instant (its spread over the window, 0.01–0.04 m/s on
  tamar-m3..m6, is below the fit's σ of 0.07 m/s).
* §5.3.5 "after beginning the descent": block-3 velocity − model, as above.
* line 17 / eq 5.6 at lock: DVL bottom track − model at step n.
* lines 16–27: from n down to n/2, each step limited against the forward-pass
  value (the loop overwrote v(t) in the forward pass), which is what
  :func:`rate_limit_backward` does; the profile from n/2 on is the back pass.
* validity (§5.3.5): both passes at n/2 within the threshold, per axis;
  otherwise block 3 is the final solution ("the AUV velocity from the OR
  filtered model-aided INS is used", §5.3.5). No line departs.

What this gives on the simulated Tamar missions (measured, ``python -m
auvgraph.experiments`` and ``python -m benchmarks.thesis_ordering``). σ_INS is
the accelerometer's noise per 25 Hz sample from the mission's sensors block
(0.0051 m/s² for the simulated unit, :func:`.common.config_for_mission`); with
the thesis' Q = 1e-8 and the model's own σ (0.13 m/s) the block-3 filter then
gives up a constant current offset with a half-time of ~16 s, so during a Tamar
descent it keeps much of the surface current and eq 5.6 yields it. With the
§5.3.3 fluctuation 0.025 m/s² as σ_INS (the fallback without a sensors block,
or ``BaselineConfig(sigma_ins_from_sensors=False)``) the half-time is ~4 s:
eq 5.6 during the descent yields a current near zero, the forward pass decays
from the surface value and the backward pass rises to the bottom-lock value,
both at the step limit, the profile is V-shaped between the two anchors, and
whether the passes meet at n/2 depends on (|c_surface| + |c_lock|) / 0.025 m/s²
against the descent time (the shipped tamar-m4 then falls back, and 9 of 60
independently seeded draws of tamar-m3..m6 did). The thesis' ordering (thesis <
model-aided and water-track < unaided) held on 45 of those 60 draws with the
sensor σ_INS against 40 of 60 with 0.025 m/s², and Algorithm 1 never fell back
with the sensor σ_INS (benchmarks/thesis_ordering.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvgraph.baselines.common import (
    BaselineConfig,
    base_summary,
    config_for_mission,
    currents_by_depth,
    gate_for,
    model_sigma,
    model_velocity_ned,
    prepare_descent,
    run_filter,
    trajectory_table,
    water_relative_sigma,
)
from auvgraph.baselines.comparison import bottom_track_aiding, with_bottom_lock
from auvgraph.io.results import Result


@dataclass(frozen=True)
class FlowProfile:
    """Result of Algorithm 1 on steps 0..n (rows), K axes (columns)."""

    current: np.ndarray      # (n+1, K) the smoothed profile used
    forward: np.ndarray      # (n+1, K) forward pass alone
    valid: bool              # passes met at n/2 within the threshold (True without back pass)
    mode: str                # "forward-backward", "forward-only" or "fallback-block3"
    mismatch: float          # max over axes of |backward − forward| at n/2 (0 without back pass)
    triggered_fraction: float  # share of steps where a limit was applied (thesis: 1.5–11.5 %)


def rate_limit_forward(raw: np.ndarray, start: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward pass (Algorithm 1 lines 1–15): c_0 = start, c_k = c_{k−1} + clip(raw_k − c_{k−1}, ±threshold).

    raw (n+1, K); raw[0] is ignored. Returns (c (n+1, K), triggered (n+1,) bool).
    """
    raw = np.asarray(raw, dtype=float)
    c = np.empty_like(raw)
    trig = np.zeros(len(raw), dtype=bool)
    prev = np.asarray(start, dtype=float).copy()
    c[0] = prev
    for k in range(1, len(raw)):  # a rate limiter is sequential; n is the descent's 25 Hz steps
        step = raw[k] - prev
        limited = np.clip(step, -threshold, threshold)
        trig[k] = bool(np.any(limited != step))
        prev = prev + limited
        c[k] = prev
    return c, trig


def rate_limit_backward(profile: np.ndarray, end: np.ndarray, threshold: float,
                        stop: int) -> tuple[np.ndarray, np.ndarray]:
    """Back correction (Algorithm 1 lines 16–28) from step n = len − 1 down to ``stop``.

    b_n = end; for t = n … stop+1: b_{t−1} = b_t + clip(c_{t−1} − b_t, ±threshold).
    Returns (b (n+1, K) with rows < stop equal to ``profile``, triggered (n+1,) bool).
    """
    b = np.array(profile, dtype=float)
    trig = np.zeros(len(b), dtype=bool)
    n = len(b) - 1
    b[n] = np.asarray(end, dtype=float)
    for t in range(n, stop, -1):
        step = profile[t - 1] - b[t]
        limited = np.clip(step, -threshold, threshold)
        trig[t - 1] = bool(np.any(limited != step))
        b[t - 1] = b[t] + limited
    return b, trig


def flow_profile_smoother(raw: np.ndarray, surface: np.ndarray, lock: np.ndarray | None,
                          threshold: float) -> FlowProfile:
    """Algorithm 1 on the raw water velocities of steps 0..n (rows; n = bottom lock).

    ``surface`` is v_water,ground(0) from GPS, ``lock`` v_water,ground(n) from the DVL
    (None: no bottom lock, forward pass only).
    """
    raw = np.atleast_2d(np.asarray(raw, dtype=float))
    forward, trig_f = rate_limit_forward(raw, surface, threshold)
    n = len(raw) - 1
    if lock is None or n < 2:
        return FlowProfile(forward, forward, True, "forward-only", 0.0, float(np.mean(trig_f[1:])) if n else 0.0)
    half = n // 2
    backward, trig_b = rate_limit_backward(forward, lock, threshold, half)
    mismatch = float(np.max(np.abs(backward[half] - forward[half])))
    valid = mismatch <= threshold * (1 + 1e-9)
    current = np.vstack([forward[:half], backward[half:]])
    triggered = np.concatenate([trig_f[:half], (trig_f | trig_b)[half:]])
    return FlowProfile(current, forward, valid, "forward-backward" if valid else "fallback-block3",
                       mismatch, float(np.mean(triggered[1:])))


def solve(mission, model, options, config: BaselineConfig | None = None) -> Result:
    """The thesis' proposed technique (Figure 5.3) on a mission; see the module docstring."""
    config = config_for_mission(mission, config)
    data = prepare_descent(mission, config, or_gate=gate_for(options, True))
    n_rows = len(data.t)
    sigma_m = model_sigma(model, config)

    # Block 1 and block 3.
    model_ned = model_velocity_ned(mission, model, data)[:, :2]
    aid3, sig3 = with_bottom_lock(mission, data, config, model_ned,
                                  np.full(n_rows, water_relative_sigma(sigma_m, config)))
    v_block3 = run_filter(data, config, aid3, sig3)

    # Block 4: Algorithm 1 between t_d (step 0) and bottom lock (step n).
    dvl, dvl_sig = bottom_track_aiding(mission, data, config)
    n = n_rows - 1 if data.t_lock is None else int(np.searchsorted(data.t, data.t_lock - 1e-9))
    n = min(n, n_rows - 1)
    lock_current = None
    if data.t_lock is not None and np.isfinite(dvl_sig[n]):
        lock_current = dvl[n] - model_ned[n]
    surface_current = data.start_velocity - model_ned[0]
    raw = v_block3[: n + 1] - model_ned[: n + 1]
    threshold = config.flow_threshold * data.dt / config.flow_step_s
    profile = flow_profile_smoother(raw, surface_current, lock_current, threshold)
    thickness = float(getattr(options, "layer_thickness_m", None) or config.layer_thickness_m)

    if profile.valid:
        # Block 5: ground velocity = model + current; after lock the bottom track.
        current = np.empty((n_rows, 2))
        current[: n + 1] = profile.current
        current[n + 1:] = profile.current[-1]
        aid5 = model_ned + current
        sig5 = np.full(n_rows, sigma_m)
        after = (np.arange(n_rows) > n) & np.isfinite(dvl_sig)
        aid5[after] = dvl[after]
        sig5[after] = dvl_sig[after]
        velocity = run_filter(data, config, aid5, sig5)
        layers = currents_by_depth(data.depth[: n + 1], profile.current, thickness)
    else:
        velocity = v_block3
        layers = currents_by_depth(data.depth[: n + 1], raw, thickness)

    summary = base_summary("thesis", mission, data, {
        "flow_profile": profile.mode,
        "flow_profile_mismatch_mps": profile.mismatch,
        "flow_profile_triggered_fraction": profile.triggered_fraction,
        "surface_current_ne": list(map(float, surface_current)),
        "lock_current_ne": None if lock_current is None else list(map(float, lock_current)),
    }, config)
    return Result(trajectory=trajectory_table(data, config, velocity), currents=layers,
                  summary=summary,
                  diagnostics={"imu_outliers_t": data.t[data.rejected],
                               "block3_velocity": v_block3, "flow_profile_t": data.t[: n + 1],
                               "flow_profile": profile.current, "flow_forward": profile.forward})
