"""Controls stream (``controls.csv``: t, rpm, …): the hydrodynamic model's velocity prior.

The model (:mod:`auvgraph.model.hydrodynamics`) turns the RPM, the INS attitude and
the IMU rates into the water-relative body velocity v_m; the factor is thesis eq
5.6, V_k − C_j − R_nb v_m = 0 on the keyframe's layer state (W_k in place of V_k
with the depth-uniform current T, :meth:`Layout.water_key`), σ inflated for the
model error's time correlation (:func:`factors.model_velocity.correlated_sigma`).

Checks:

* stale RPM: a keyframe whose latest controls sample is older than
  ``FaultChecks.controls_stale_s`` (and 10 median intervals of the log, a log
  written on change only has long intervals by design) gets no prior. Causal by
  construction (the age of the latest sample); online the median interval is that
  of the samples so far.
* a non-finite model velocity (inputs missing) gets no prior.
* the model check (:mod:`auvgraph.graph.model_check`): batch only, because it
  compares the model with the whole mission's DVL, water track and GPS. The
  navigator uses the model's stated σ and its per-keyframe RPM range during the
  run; the smoothed solution of ``finish()`` is assembled with the check.

Factor: ``model_velocity`` (Gaussian, not robust). With ``GraphConfig.model_calibration``
the factor also carries the calibration state A(b) (a surge scale and sway/heave
offsets, :func:`factors.model_velocity.calibration_matrix`), one per
``model_calibration_block_s`` with a prior of ``model_calibration_sigma`` on A(0) and a
slow random walk between blocks (``model_calibration_walk``), estimated with everything else.
"""

from __future__ import annotations

import numpy as np

from auvgraph.graph.streams import median_of
from factors import model_velocity
from factors.keys import A, C

NAME = "controls"
COLUMNS = ("rpm",)


def velocity_at(mission, model, t: np.ndarray) -> np.ndarray | None:
    """The model's water-relative body-axes velocity (N,3) at times ``t``, or None without controls."""
    if model is None or not mission.has("controls") or len(mission.controls) < 2:
        return None
    from auvgraph.model import hydrodynamics

    inputs = hydrodynamics.inputs_from_mission(mission)
    return np.asarray(hydrodynamics.simulate_water_velocity(model, inputs, t), dtype=float)


def age(t_controls: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Seconds since the latest controls sample at each time ``t`` (inf before the first)."""
    i = np.searchsorted(t_controls, t, side="right") - 1
    out = np.full(len(t), np.inf)
    seen = i >= 0
    out[seen] = t[seen] - t_controls[i[seen]]
    return out


def stale_limit(t_controls: np.ndarray, checks) -> float:
    """The age beyond which the RPM is stale (s): the check's or 10 median intervals of the log."""
    if len(t_controls) > 1:
        d = np.diff(t_controls)
        if 10.0 * d.max() <= checks.controls_stale_s:
            return checks.controls_stale_s   # (no interval, so not the median either, reaches a tenth of it)
        return max(checks.controls_stale_s, 10.0 * median_of(d))
    return checks.controls_stale_s


def stale_reason(limit: float) -> str:
    return f"controls (RPM) log stale for more than {limit:g} s: no model-velocity prior there"


NOT_FINITE_REASON = "model velocity not finite (inputs missing)"


def sigma(config, dt_kf: float) -> np.ndarray:
    return model_velocity.correlated_sigma(np.asarray(config.model_velocity_rms, dtype=float),
                                           config.model_error_correlation_s, dt_kf)


def emit(book, layout, ks: np.ndarray, v_model: np.ndarray, sig_model: np.ndarray) -> None:
    """Model-velocity priors on keyframes ``ks`` with body velocities ``v_model`` (len(ks),3)
    (with the calibration: made in one batch, :func:`factors.model_velocity.calibrated_model_velocity_factors`)."""
    ks = np.asarray(ks, dtype=int).tolist()
    states = [int(layout.layer_state_kf[k]) for k in ks]
    for s in states:
        layout.use(s)
    if layout.calibration_key is None:
        made = [model_velocity.model_velocity_factor(layout.water_key(k), C(s), layout.R_kf[k], v, sig_model)
                for k, s, v in zip(ks, states, v_model)]
    else:
        made = model_velocity.calibrated_model_velocity_factors(
            [layout.water_key(k) for k in ks], [C(s) for s in states], [layout.calibration_key_of(k) for k in ks],
            layout.R_kf[ks], v_model, sig_model)
    t_kf = layout.t_kf
    for k, f in zip(ks, made):
        book.add(f, "model_velocity", t_kf[k], k)


def calibration_blocks(t_kf, config) -> np.ndarray:
    """Calibration block b per keyframe time: one per ``model_calibration_block_s`` from the first (0: one)."""
    t = np.asarray(t_kf, dtype=float)
    if config.model_calibration_block_s <= 0 or t.size == 0:
        return np.zeros(t.size, dtype=np.int64)
    return np.floor((t - t[0]) / config.model_calibration_block_s).astype(np.int64)


def emit_calibration_prior(book, layout, values=None, key_step=None) -> None:
    """The calibration state A(0) (when ``layout.calibration_key``): its prior and first guess (zero)."""
    if layout.calibration_key is None:
        return
    book.add(model_velocity.calibration_prior_factor(layout.calibration_key,
                                                     layout.config.model_calibration_sigma),
             "model_calibration_prior", layout.t_kf[0], 0)
    if values is not None:
        values.insert(layout.calibration_key, np.zeros(3))
    if key_step is not None:
        key_step[layout.calibration_key] = 0


def emit_calibration_walk(book, layout, b_prev: int, b: int, k: int, guess=None, values=None,
                          key_step=None) -> None:
    """A(b) = A(b_prev) + w, w ~ N(0, walk² · Δt), Δt = (b − b_prev) blocks: a calibration that drifts
    slowly (trim, buoyancy) and stays out of all but its own block's cliques; first guess ``guess``
    (default zero), A(b) first used at keyframe ``k``."""
    cfg = layout.config
    dt = (int(b) - int(b_prev)) * cfg.model_calibration_block_s
    book.add(model_velocity.calibration_walk_factor(A(int(b_prev)), A(int(b)), cfg.model_calibration_walk, dt),
             "model_calibration_walk", layout.t_kf[k], k)
    if values is not None:
        values.insert(A(int(b)), np.zeros(3) if guess is None else np.asarray(guess, dtype=float))
    if key_step is not None:
        key_step[A(int(b))] = int(k)
