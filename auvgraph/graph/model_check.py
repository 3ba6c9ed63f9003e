"""The mission checks the model before the graph trusts it.

The model's water-relative body velocity v_m (at the keyframes) is compared with
what the mission itself measures of the same quantity:

* water track: v_wt − v_m directly (body axes, relative to the water);
* DVL bottom track: R_nbᵀ (R_nb v_dvl − ĉ) − v_m, with ĉ the horizontal current
  of each lock run and 2 m depth band taken as the median of R_nb v_dvl − R_nb v_m
  there (so a bias that is constant in NED is absorbed into ĉ, and so is a shear
  the lock run descends through: this source measures the part of the model error
  that varies, a lower bound);
* the surface GPS run: the ground velocity of each window of fixes (least-squares
  slope) minus the model's horizontal NED velocity, less the run's median (the
  surface current), a lower bound on the horizontal error, counted on surge.

Residuals are averaged over windows of the model error's correlation time τ
(``GraphConfig.model_error_correlation_s``), which keeps the slowly varying model
error and averages the sensor's white noise down; the measured RMS per axis is
sqrt(max(0, mean(window mean²) − mean(σ²/n))) with σ the sensor's 1-σ and n the
samples of a window. A source *resolves* a model error on an axis only when the
window means are inconsistent with the sensor's noise alone: T = Σ_w m_w² / (σ²/n)_w
against the χ² quantile of probability 1 − ``RESOLVE_P`` (a test per source and axis,
so windows of unequal length, such as a short last window of a surface run, weigh
by their own noise); the noise floor reported beside it is the RMS that equal
windows would need to pass that test. Of the resolving sources, the largest
estimate counts. (With "above a floor of about 2.8 σ of the RMS estimator", the
earlier rule, a 63 s surface run of 2 m GPS fixes measured 0.64 m/s of "model
error" on a model whose true surge error there was 0.024 m/s.)

Decisions (thresholds in :class:`auvgraph.graph.verdict.VerdictConfig`):
the model-velocity σ is inflated to the measured level; keyframes whose RPM lies
far outside the model's fitted range get no model prior; the whole prior is
dropped when the model diverges open loop or its measured error is comparable to
the speed itself. Each decision is a reason of the verdict.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from auvgraph.graph import verdict
from auvgraph.graph.keyframes import rotations_at, run_labels


@dataclass
class ModelCheck:
    """What the mission says about the model, and what the graph does about it."""

    credible: bool                      # False: the model prior is dropped
    keyframe_ok: np.ndarray             # (K,) bool: the model may be used at this keyframe
    stated_rms: np.ndarray              # (3,) m/s, body u, v, w (the model's or the config's)
    sigma_rms: np.ndarray               # (3,) m/s, what the graph uses (inflated where measured higher)
    measured_rms: np.ndarray            # (3,) m/s, NaN where no source measured the axis
    noise_floor: np.ndarray             # (3,) m/s
    envelope: float                     # m/s, the mission's measured speed envelope
    reasons: list[dict] = field(default_factory=list)
    record: dict = field(default_factory=dict)

    def graph_config(self, config):
        """``config`` with the model-velocity σ this check decided."""
        return replace(config, model_velocity_rms=tuple(float(x) for x in self.sigma_rms))


#: False-alarm probability of the per-source, per-axis test that a model error is resolved
#: (the quantile is :func:`auvgraph.graph.verdict.chi2_quantile`'s default).
RESOLVE_P = 1e-3
#: Depth band (m) within which a bottom-lock run's current is taken as one value.
DVL_DEPTH_BAND_M = 2.0


def window_rms(t: np.ndarray, e: np.ndarray, sigma: np.ndarray, window_s: float,
               dof_per_sample: int = 1) -> tuple:
    """(measured RMS (D,), noise floor (D,), windows W, resolved (D,) bool) of residuals ``e``
    (N,D) with 1-σ ``sigma`` (N,) or (N,D) (module docstring). ``dof_per_sample``: the
    degrees of freedom of one residual (2 for the magnitude of a 2-D error, whose squared
    noise ``sigma²`` is then the sum over both axes)."""
    e = np.atleast_2d(np.asarray(e, dtype=float))
    sigma = np.broadcast_to(np.asarray(sigma, dtype=float).reshape(len(e), -1), e.shape)
    w = np.floor((t - t[0]) / window_s).astype(np.int64)
    w = np.unique(w, return_inverse=True)[1].ravel()
    n = np.bincount(w).astype(float)
    W = n.size
    mean = np.column_stack([np.bincount(w, weights=e[:, i]) / n for i in range(e.shape[1])])
    noise = np.column_stack([np.bincount(w, weights=sigma[:, i] ** 2) / n ** 2 for i in range(e.shape[1])])
    noise2 = noise.mean(axis=0)
    rms = np.sqrt(np.maximum(0.0, np.mean(mean ** 2, axis=0) - noise2))
    dof = dof_per_sample * W
    statistic = dof_per_sample * np.sum(mean ** 2 / np.where(noise > 0, noise, np.inf), axis=0)
    quantile = verdict.chi2_quantile(dof)
    resolved = statistic > quantile
    floor = np.sqrt(max(quantile / dof - 1.0, 0.0) * noise2)
    return rms, floor, W, resolved


def rpm_at(mission, t: np.ndarray) -> np.ndarray | None:
    """The logged RPM held at times ``t`` (None without controls)."""
    if not mission.has("controls") or len(mission.controls) == 0:
        return None
    c = mission.controls
    i = np.clip(np.searchsorted(c.t, t, side="right") - 1, 0, len(c) - 1)
    return np.asarray(c["rpm"], dtype=float)[i]


def check_model(mission, model, t_kf: np.ndarray, R_kf: np.ndarray, v_model: np.ndarray, config,
                model_ok: np.ndarray, *, dvl_rows: np.ndarray | None = None,
                gps_rows: np.ndarray | None = None,
                vconfig: verdict.VerdictConfig = verdict.DEFAULT) -> ModelCheck:
    """Compare the model with the mission's own measurements (module docstring) and decide."""
    K = len(t_kf)
    reasons: list[dict] = []
    stated = np.asarray(config.model_velocity_rms, dtype=float)
    envelope = verdict.speed_envelope(mission, None)
    top = verdict.model_speed_bound(envelope, model)
    keyframe_ok = np.ones(K, bool)
    record: dict = {"stated_rms": stated.tolist()}

    # RPM outside the fitted range (the model may be of another vehicle)
    rpm = rpm_at(mission, t_kf)
    if model is not None and rpm is not None and model.rpm_range is None:
        record["rpm_range_model"] = None
        reasons.append(verdict.reason(
            "rpm_range_unknown", "ok",
            "the model file records no rpm_range (the RPM of its identification data): the mission's RPM "
            f"{np.min(rpm):.0f}–{np.max(rpm):.0f} could not be checked against it"))
    elif model is not None and rpm is not None:
        lo, hi = (float(x) for x in model.rpm_range)
        f = vconfig.rpm_outside_factor
        outside = (np.abs(rpm) > hi * f) | (np.abs(rpm) < lo / f)
        frac = float(outside.mean())
        record["rpm_outside_fraction"] = frac
        record["rpm_range_model"] = [lo, hi]
        record["rpm_range_mission"] = [float(np.min(rpm)), float(np.max(rpm))]
        if outside.any():
            keyframe_ok &= ~outside
            level = "suspect" if frac > vconfig.rpm_outside_suspect_fraction else "ok"
            reasons.append(verdict.reason(
                "rpm_outside_fitted_range", level,
                f"RPM {np.min(rpm):.0f}–{np.max(rpm):.0f} lies beyond the model's fitted range {lo:.0f}–{hi:.0f} "
                f"(by more than {f:g}×) at {100 * frac:.0f} % of the keyframes: no model prior there"
                + (" (is the model of this vehicle?)" if level == "suspect" else ""),
                frac, vconfig.rpm_outside_suspect_fraction))

    # open-loop divergence: the model's own speed against the envelope
    use = model_ok & keyframe_ok
    finite = np.all(np.isfinite(v_model), axis=1)
    speed = np.linalg.norm(np.where(finite[:, None], v_model, 0.0), axis=1)
    top_speed = float(speed[use].max()) if use.any() else 0.0
    record["open_loop_max_speed"] = top_speed if np.isfinite(top_speed) else None
    limit = vconfig.model_speed_factor * top
    diverges = bool(np.any(use & ~finite)) or top_speed > limit
    if diverges:
        reasons.append(verdict.reason(
            "model_diverges", "suspect",
            f"the model's open-loop speed reaches {top_speed:.3g} m/s, more than {vconfig.model_speed_factor:g}× the "
            f"speed envelope of {top:.2f} m/s: model prior dropped, initial values from the sensors",
            top_speed, limit))

    measured = np.full(3, np.nan)
    floor = np.full(3, np.nan)
    resolved = np.zeros(3, bool)
    sources: dict = {}
    if not diverges and use.any():
        for name, (rms, fl, W, n, res_new) in _sources(mission, t_kf, R_kf, v_model, use, config,
                                                       dvl_rows, gps_rows).items():
            res_new = np.isfinite(rms) & res_new
            sources[name] = {"samples": n, "windows": W, "rms": [None if not np.isfinite(x) else float(x) for x in rms],
                             "resolved": [bool(x) for x in res_new]}
            # per axis the largest resolved estimate; where none resolves the axis, the source that
            # bounds it most tightly (the lowest noise floor: tamar-m6's surge is 0.004 m/s by the DVL,
            # floor 0.004, not the 0.36 m/s of a GPS run whose floor is 0.52)
            better = np.isfinite(rms) & ((res_new & (~resolved | (rms > measured)))
                                         | (~res_new & ~resolved & ~(fl >= np.nan_to_num(floor, nan=np.inf))))
            measured[better] = rms[better]
            floor[better] = fl[better]
            resolved[better] = res_new[better]
    record.update({"measured_rms": [None if not np.isfinite(x) else float(x) for x in measured],
                   "noise_floor": [None if not np.isfinite(x) else float(x) for x in floor],
                   "resolved": [bool(x) for x in resolved],
                   "sources": sources, "speed_envelope": envelope})

    sigma = stated.copy()
    credible = not diverges
    if credible and resolved.any():
        horiz = float(np.hypot(*np.nan_to_num(measured[:2])))
        ref_speed = _measured_speed(mission)
        if ref_speed is not None and horiz > vconfig.model_drop_error_fraction * ref_speed:
            credible = False
            reasons.append(verdict.reason(
                "model_not_credible", "suspect",
                f"the model's measured horizontal error {horiz:.2f} m/s exceeds "
                f"{vconfig.model_drop_error_fraction:g}× the measured speed of {ref_speed:.2f} m/s: model prior dropped",
                horiz, vconfig.model_drop_error_fraction * ref_speed))
        else:
            inflate = resolved & (measured > vconfig.model_inflate_ratio * stated)
            sigma[inflate] = measured[inflate]
            if inflate.any():
                ratio = float(np.max(measured[inflate] / stated[inflate]))
                level = "suspect" if ratio > vconfig.model_suspect_ratio else "ok"
                axes = ", ".join(a for a, on in zip("uvw", inflate) if on)
                reasons.append(verdict.reason(
                    "model_error_above_stated", level,
                    f"the mission measures a model error of {_fmt3(measured)} m/s (u, v, w) against a stated "
                    f"{_fmt3(stated)}: model-velocity σ inflated on {axes} ({ratio:.1f}× the stated RMS)",
                    ratio, vconfig.model_suspect_ratio if level == "suspect" else vconfig.model_inflate_ratio))
    if not credible:
        keyframe_ok[:] = False
    record["sigma_used"] = sigma.tolist()
    record["prior"] = "dropped" if not credible else ("partial" if not keyframe_ok.all() else "kept")
    return ModelCheck(credible=credible, keyframe_ok=keyframe_ok, stated_rms=stated, sigma_rms=sigma,
                      measured_rms=measured, noise_floor=floor, envelope=envelope, reasons=reasons, record=record)


def _fmt3(x: np.ndarray) -> str:
    return "(" + ", ".join("–" if not np.isfinite(v) else f"{v:.3f}" for v in x) + ")"


def _measured_speed(mission) -> float | None:
    """Median water-track or bottom-track speed (m/s), or the GPS run's speed."""
    for stream in ("water_track", "dvl"):
        v = verdict.valid_speeds(mission, stream)
        if v.size >= 5:
            return float(np.median(v))
    return verdict.gps_run_speed(mission)


def _sources(mission, t_kf, R_kf, v_model, use, config, dvl_rows, gps_rows) -> dict:
    """{source: (rms (3,), floor (3,), windows, samples, resolved (3,))} of the measurable sources."""
    out = {}
    tau = max(float(config.model_error_correlation_s), 2.0 / config.keyframe_rate_hz)
    att = mission.attitude
    t_use = t_kf[use]

    def model_at(t):
        return np.column_stack([np.interp(t, t_use, v_model[use, i]) for i in range(3)])

    def near_use(t):
        j = np.clip(np.searchsorted(t_use, t), 1, max(len(t_use) - 1, 1))
        lo = t_use[np.clip(j - 1, 0, len(t_use) - 1)]
        hi = t_use[np.clip(j, 0, len(t_use) - 1)]
        return np.minimum(np.abs(t - lo), np.abs(hi - t)) <= 1.0 / config.keyframe_rate_hz + 1e-9

    if mission.has("water_track") and len(mission.water_track):
        wt = mission.water_track
        vb = wt.as_array("vx", "vy", "vz")
        ok = (wt["valid"] > 0.5) & np.all(np.isfinite(vb), axis=1) & (wt.t >= t_kf[0]) & (wt.t <= t_kf[-1])
        ok &= near_use(wt.t)
        if ok.sum() >= 10:
            e = vb[ok] - model_at(wt.t[ok])
            rms, fl, W, res = window_rms(wt.t[ok], e, np.full(int(ok.sum()), config.water_track_sigma), tau)
            out["water_track"] = (rms, fl, W, int(ok.sum()), res)
    if dvl_rows is not None and len(dvl_rows) >= 10:
        d = mission.dvl
        t = d.t[dvl_rows]
        keep = near_use(t)
        if keep.sum() >= 10:
            rows = np.asarray(dvl_rows)[keep]
            t = d.t[rows]
            vb = d.as_array("vx", "vy", "vz")[rows]
            R = rotations_at(att.t, att["roll"], att["pitch"], att["yaw"], t)
            ground = np.einsum("kij,kj->ki", R, vb)
            vm = model_at(t)
            diff = ground - np.einsum("kij,kj->ki", R, vm)
            # The current of a lock run changes with depth when the lock comes during the
            # descent through a shear: one median per run and depth band (delphin2-shear: a
            # single median per run read 0.05 m/s of sway "model error" where the true one was 0.001).
            band = np.floor(np.interp(t, mission.depth.t, mission.depth["depth"]) / DVL_DEPTH_BAND_M)
            run = np.unique(run_labels(t, 5.0) * 100_000 + band.astype(np.int64), return_inverse=True)[1].ravel()
            c = np.zeros_like(ground)
            counts = np.bincount(run)
            for r in np.flatnonzero(counts >= 5):  # a few lock runs and bands: one median each
                sel = run == r
                c[sel, :2] = np.median(diff[sel, :2], axis=0)
            good = counts[run] >= 5
            if good.sum() >= 10:
                e = np.einsum("kji,kj->ki", R[good], ground[good] - c[good]) - vm[good]
                sig = config.dvl_sigma_body(vb[good])
                rms, fl, W, res = window_rms(t[good], e, sig, tau)
                out["dvl"] = (rms, fl, W, int(good.sum()), res)
    if gps_rows is not None and len(gps_rows) >= 6:
        g = mission.gps
        t = g.t[gps_rows]
        runs = np.split(np.arange(t.size), np.flatnonzero(np.diff(t) > 5.0) + 1)
        run = max(runs, key=len)
        tr = t[run]
        if tr.size >= 6 and tr[-1] - tr[0] >= 2 * tau:
            ne = np.column_stack([g["north"][gps_rows][run], g["east"][gps_rows][run]])
            sig = np.where(g["sigma"][gps_rows][run] > 0, g["sigma"][gps_rows][run], config.gps_sigma_default)
            win = np.floor((tr - tr[0]) / tau).astype(int)
            res, s_res = [], []
            for w in np.unique(win):  # a few windows of one surface run
                sel = win == w
                if sel.sum() < 3 or not near_use(np.array([tr[sel].mean()]))[0]:
                    continue
                ts = tr[sel] - tr[sel].mean()
                sxx = float(np.sum(ts ** 2))
                if sxx <= 0:
                    continue
                slope = ts @ ne[sel] / sxx
                k = (t_kf >= tr[sel][0]) & (t_kf <= tr[sel][-1]) & use
                if not k.any():
                    continue
                vm = np.einsum("kij,kj->ki", R_kf[k], v_model[k])[:, :2].mean(axis=0)
                res.append(slope - vm)
                s_res.append(float(np.sqrt(np.mean(sig[sel] ** 2) / sxx)))
            if len(res) >= 3:
                res = np.asarray(res)
                res -= np.median(res, axis=0)
                h = np.hypot(res[:, 0], res[:, 1])[:, None]
                s = np.asarray(s_res) * np.sqrt(2.0)
                rms, fl, W, ok2 = window_rms(np.arange(len(h), dtype=float), h, s, 1.0, dof_per_sample=2)
                out["gps"] = (np.array([rms[0], np.nan, np.nan]), np.array([fl[0], np.nan, np.nan]), W,
                              int(tr.size), np.array([ok2[0], False, False]))
    return out
