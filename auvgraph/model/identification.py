"""Identification of the 3-DOF model from a mission with DVL lock (thesis §2.4–2.5).

Each axis is linear in its parameters, y(t) = H(t) Θ (eq 2.12, Table 2.2, see
:func:`auvgraph.model.hydrodynamics.regressors`), with y_u = u̇ − X_n RPM|RPM|,
y_v = v̇, y_w = ẇ. Three estimators:

* ``"ls"``: batch least squares Θ = (HᵀH)⁻¹ Hᵀ y (eq 2.13), solved by SVD on
  column-scaled H; covariance σ² (HᵀH)⁻¹ with σ² the residual variance;
* ``"rls"``: recursive least squares with forgetting factor λ (eq 2.14),
  started from Θ = 1 and P0 = 1e6 I as the thesis did (:class:`RecursiveLeastSquares`);
* ``"pem"``: prediction-error method (eq 2.15) read as the output error of the
  simulation model: Θ minimises Σ‖v_sim(Θ) − v_ref‖² with
  :func:`scipy.optimize.least_squares`, started from the LS solution; sway and heave
  are fitted on their own (they do not depend on u), surge with the simulated v, w.

The reference (decision)
------------------------
In calm water the DVL velocity over ground is the water-relative velocity. The DVL
is slow (1 Hz in the simulator), the model is fitted at ``rate_hz`` (10 Hz by
default), so the DVL is fused with the IMU (:func:`reference_body_velocity`): the
body-axes kinematic acceleration from the IMU,

    v̇_body = f + R_nbᵀ g − ω × v      (g = [0, 0, 9.81] NED)

is integrated (trapezoid) and the integral is pinned to the valid DVL fixes by a
piecewise-linear offset (which also absorbs the accelerometer bias). y is the IMU
acceleration plus the offset's slope; the regressors use the fused velocity.

y and every column of H are computed at the IMU rate and averaged over blocks of
1/``rate_hz`` s: the same linear filter on both sides keeps y = HΘ exact while the
noise is averaged. Samples with RPM outside ``model.rpm_range`` (negative RPM is the
e-brake) or without a DVL fix within ``max_dvl_gap`` s on both sides are dropped.

As in the thesis baseline (§2.5.1), the current and static-force terms α9–α11 and
β8–β10 are held at zero unless ``current_terms=True``; γ6 is always identified.
Standard errors assume independent block residuals, so they are optimistic when
the residuals are correlated; a parameter is marked unidentifiable when its
relative standard error exceeds 1 or its regressor column is ~zero.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from auvgraph.errors import InsufficientDataError, ModelFileError
from auvgraph.model.hydrodynamics import (
    ModelInputs,
    inputs_from_mission,
    regressors,
    simulate_water_velocity,
)
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.model.parameters import AXIS_NAMES, AXIS_PARAMETERS, HydroModel

GRAVITY = 9.81

#: Parameters held at zero in a baseline identification (thesis §2.5.1).
CURRENT_TERMS = {"surge": (8, 9, 10), "sway": (7, 8, 9), "heave": ()}


# --- reference velocity --------------------------------------------------------------------
def gravity_body(roll, pitch) -> np.ndarray:
    """R_nbᵀ [0, 0, g] in body axes (N, 3): g·(−sinθ, cosθ sinφ, cosθ cosφ)."""
    roll, pitch = np.asarray(roll, dtype=float), np.asarray(pitch, dtype=float)
    return GRAVITY * np.column_stack([-np.sin(pitch), np.cos(pitch) * np.sin(roll),
                                      np.cos(pitch) * np.cos(roll)])


def reject_spikes(f: np.ndarray, gate: float = 0.25, window: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Replace accelerometer spikes (N, 3) by interpolation of their neighbours.

    A sample is a spike when any axis differs from the running median over ``window``
    samples by more than ``gate`` m/s² (the thesis' OR-gate threshold, §5.3.3, used
    here against a median instead of the previous sample so that a spike does not
    also reject its successor). Returns the cleaned array and the spike mask.

    Not :func:`factors.imu.hampel_gate`: identification needs the whole sample
    replaced when any axis spikes, and a fixed floor rather than a MAD scale (with
    the Hampel gate the trevallyn-id heave fit RMS rose from 0.005 to 0.048 m/s).
    """
    from scipy.ndimage import median_filter

    med = median_filter(f, size=(window, 1), mode="nearest")
    bad = np.any(np.abs(f - med) > gate, axis=1)
    if not bad.any() or bad.all():
        return f, bad
    idx = np.arange(len(f))
    clean = f.copy()
    for j in range(f.shape[1]):
        clean[bad, j] = np.interp(idx[bad], idx[~bad], f[~bad, j])
    return clean, bad


def _cumulative_trapezoid(t, x):
    steps = 0.5 * (x[1:] + x[:-1]) * np.diff(t)[:, None]
    return np.vstack([np.zeros((1, x.shape[1])), np.cumsum(steps, axis=0)])


def reference_body_velocity(mission, max_dvl_gap: float = 2.5, rpm_jump: float = 20.0,
                            spike_gate: float = 0.25):
    """DVL-pinned IMU velocity and acceleration in body axes on the IMU times.

    Returns ``(t, uvw, uvw_dot, valid)``: (N,), (N, 3) m/s, (N, 3) m/s², bool (N,).
    ``valid`` is false where the nearest valid DVL fixes either side are more than
    ``max_dvl_gap`` s apart (or outside the DVL record), and over the DVL intervals
    around an RPM jump of more than ``rpm_jump`` between two samples: the surge
    transient of a step (milliseconds with the baseline's stiffness) is not resolved
    by the IMU samples, so the pinned velocity is wrong until the next DVL fix. Calm
    water is assumed, so the DVL velocity over ground is the water-relative velocity.
    Accelerometer spikes are removed first (:func:`reject_spikes`, gate ``spike_gate``).
    """
    if not mission.has("dvl"):
        raise InsufficientDataError(f"mission {mission.name} has no dvl.csv: identification "
                                    "needs DVL bottom lock")
    dvl = mission.dvl
    ok = dvl["valid"] > 0.5
    ok &= np.isfinite(dvl["vx"]) & np.isfinite(dvl["vy"]) & np.isfinite(dvl["vz"])
    if ok.sum() < 2:
        raise InsufficientDataError(f"mission {mission.name} has fewer than two valid DVL fixes")
    t_dvl = dvl.t[ok]
    v_dvl = np.column_stack([dvl["vx"][ok], dvl["vy"][ok], dvl["vz"][ok]])
    imu, att = mission.imu, mission.attitude
    t = imu.t
    roll = np.interp(t, att.t, att["roll"])
    pitch = np.interp(t, att.t, att["pitch"])
    f, _ = reject_spikes(imu.as_array("fx", "fy", "fz"), spike_gate)
    omega = imu.as_array("wx", "wy", "wz")
    g_b = gravity_body(roll, pitch)
    v = np.column_stack([np.interp(t, t_dvl, v_dvl[:, j]) for j in range(3)])
    for _ in range(2):  # ω × v with the current velocity estimate
        acc = f + g_b - np.cross(omega, v)
        v_imu = _cumulative_trapezoid(t, acc)
        offset_fix = v_dvl - np.column_stack([np.interp(t_dvl, t, v_imu[:, j]) for j in range(3)])
        offset = np.column_stack([np.interp(t, t_dvl, offset_fix[:, j]) for j in range(3)])
        v = v_imu + offset
    k = np.clip(np.searchsorted(t_dvl, t, side="right") - 1, 0, len(t_dvl) - 2)
    slope = (offset_fix[k + 1] - offset_fix[k]) / (t_dvl[k + 1] - t_dvl[k])[:, None]
    acc = acc + slope
    valid = (t >= t_dvl[0]) & (t <= t_dvl[-1]) & ((t_dvl[k + 1] - t_dvl[k]) <= max_dvl_gap)
    if mission.has("controls"):
        ctl = mission.controls
        jumps = ctl.t[1:][np.abs(np.diff(ctl["rpm"])) > rpm_jump]
        if len(jumps):
            j = np.searchsorted(t_dvl, jumps, side="right") - 1
            lo = t_dvl[np.clip(j - 1, 0, len(t_dvl) - 1)]
            hi = t_dvl[np.clip(j + 2, 0, len(t_dvl) - 1)]
            bad = np.zeros(len(t) + 1, dtype=int)
            np.add.at(bad, np.searchsorted(t, lo), 1)
            np.add.at(bad, np.searchsorted(t, hi, side="right"), -1)
            valid &= np.cumsum(bad)[:-1] == 0
    return t, v, acc, valid


# --- identification data -------------------------------------------------------------------
@dataclass
class IdentificationData:
    """Block-averaged y, H per axis, and the full-rate signals for simulation.

    ``h`` = (H_u, H_v, H_w) block means; ``acc`` (N, 3) block-mean reference
    accelerations; ``thrust`` block mean of RPM|RPM| (the thrust regressor);
    ``t`` block centre times; ``inputs``/``uvw``/``valid`` at the IMU rate;
    ``segments`` the contiguous valid (t0, t1) intervals.
    """

    t: np.ndarray
    h: tuple
    acc: np.ndarray
    thrust: np.ndarray
    uvw_blocks: np.ndarray
    inputs: ModelInputs
    uvw: np.ndarray
    valid: np.ndarray
    segments: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)


def _named_segments(mission, segments) -> list[tuple[float, float]] | None:
    if segments is None:
        return None
    known = {s["name"]: (float(s["t0"]), float(s["t1"]))
             for s in mission.manifest.extra.get("segments", []) if "name" in s}
    out = []
    for s in segments:
        if isinstance(s, str):
            if s not in known:
                raise InsufficientDataError(f"mission {mission.name} has no segment named {s!r} "
                                            f"(known: {', '.join(sorted(known)) or 'none'})")
            out.append(known[s])
        else:
            t0, t1 = s
            out.append((float(t0), float(t1)))
    return out


def _contiguous(t: np.ndarray, mask: np.ndarray, min_length: float) -> list[tuple[int, int]]:
    """Index ranges [i0, i1) of runs of true in ``mask`` lasting at least ``min_length`` s."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    runs = []
    for i0, i1 in zip(edges[::2], edges[1::2]):
        if t[i1 - 1] - t[i0] >= min_length:
            runs.append((int(i0), int(i1)))
    return runs


def identification_data(mission, model: HydroModel | None = None, rate_hz: float = 10.0,
                        segments=None, min_segment_s: float = 5.0,
                        max_dvl_gap: float = 2.5) -> IdentificationData:
    """y and H (Table 2.2) of a mission, block-averaged at ``rate_hz`` (see module doc).

    ``model`` supplies ``rpm_range`` (default the Gavia baseline's 450–975 RPM);
    ``segments`` restricts the data to named manifest segments or (t0, t1) pairs.
    """
    model = model or gavia_baseline()
    inputs = inputs_from_mission(mission)
    t, uvw, acc, valid = reference_body_velocity(mission, max_dvl_gap)
    valid = valid & (inputs.rpm >= model.rpm_range[0]) & (inputs.rpm <= model.rpm_range[1])
    ranges = _named_segments(mission, segments)
    if ranges is not None:
        inside = np.zeros(len(t), dtype=bool)
        for t0, t1 in ranges:
            inside |= (t >= t0) & (t <= t1)
        valid &= inside
    runs = _contiguous(t, valid, min_segment_s)
    if not runs:
        raise InsufficientDataError(
            f"mission {mission.name} has no stretch of {min_segment_s:g} s with DVL lock and RPM "
            f"in {model.rpm_range[0]:g}–{model.rpm_range[1]:g}")
    valid = np.zeros(len(t), dtype=bool)
    for i0, i1 in runs:
        valid[i0:i1] = True
    h_u, h_v, h_w = regressors(uvw, inputs)
    rpm2 = inputs.rpm * np.abs(inputs.rpm)
    dt = float(np.median(np.diff(t)))
    block = max(1, int(round(1.0 / (rate_hz * dt))))
    # Blocks inside each run (whole blocks only); the means of every signal.
    starts = np.concatenate([np.arange(i0, i1 - block + 1, block) for i0, i1 in runs])
    if len(starts) < 12:
        raise InsufficientDataError(f"mission {mission.name} has too little valid data "
                                    f"({len(starts)} blocks) to identify the model")

    def means(x):
        x2 = x.reshape(len(x), -1)
        c = np.vstack([np.zeros((1, x2.shape[1])), np.cumsum(x2, axis=0)])
        m = (c[starts + block] - c[starts]) / block
        return m if x.ndim > 1 else m[:, 0]

    return IdentificationData(
        t=means(t), h=(means(h_u), means(h_v), means(h_w)), acc=means(acc), thrust=means(rpm2),
        uvw_blocks=means(uvw), inputs=inputs, uvw=uvw, valid=valid,
        segments=[(float(t[i0]), float(t[i1 - 1])) for i0, i1 in runs])


# --- estimators ----------------------------------------------------------------------------
class RecursiveLeastSquares:
    """Recursive least squares with forgetting factor λ (thesis eq 2.14).

        ε = y − hᵀΘ,  P̃ = P − P h hᵀ P / (λ + hᵀ P h),  P ← P̃ / λ,  Θ ← Θ + P h ε

    started from Θ0 (thesis: all ones) and P0 = p0·I. λ = 1 − 1/T0 weighs the last
    T0 samples. Usable sample by sample: ``update(h, y)`` returns the new Θ.
    """

    def __init__(self, n: int, forgetting: float = 1.0, theta0=None, p0: float = 1e6):
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting factor must be in (0, 1], got {forgetting}")
        self.forgetting = float(forgetting)
        self.theta = np.ones(n) if theta0 is None else np.array(theta0, dtype=float)
        self.P = np.eye(n) * float(p0)
        self.n_updates = 0

    def update(self, h, y: float) -> np.ndarray:
        h = np.asarray(h, dtype=float)
        lam = self.forgetting
        ph = self.P @ h
        denom = lam + h @ ph
        gain = ph / denom
        self.theta = self.theta + gain * (float(y) - h @ self.theta)
        P = (self.P - np.outer(gain, ph)) / lam
        self.P = 0.5 * (P + P.T)
        self.n_updates += 1
        return self.theta

    def run(self, H, y) -> np.ndarray:
        """Update with every row of H; return the (N, n) history of Θ."""
        H = np.asarray(H, dtype=float)
        y = np.asarray(y, dtype=float)
        history = np.empty_like(H)
        for k in range(len(y)):
            history[k] = self.update(H[k], y[k])
        return history


def least_squares_fit(H, y, rcond: float = 1e-10):
    """Θ, covariance σ²(HᵀH)⁻¹ and residual RMS of y ≈ HΘ (eq 2.13), via SVD.

    Columns are scaled to unit RMS first; zero columns get Θ = 0 and infinite variance.
    """
    H = np.asarray(H, dtype=float)
    y = np.asarray(y, dtype=float)
    scale = np.sqrt(np.mean(H ** 2, axis=0))
    live = scale > 1e-12
    theta = np.zeros(H.shape[1])
    cov = np.full((H.shape[1], H.shape[1]), np.nan)
    Hs = H[:, live] / scale[live]
    u, s, vt = np.linalg.svd(Hs, full_matrices=False)
    keep = s > rcond * s[0]
    coef = vt[keep].T @ ((u[:, keep].T @ y) / s[keep])
    theta[live] = coef / scale[live]
    resid = y - H @ theta
    dof = max(1, len(y) - int(keep.sum()))
    sigma2 = float(resid @ resid) / dof
    inv = (vt[keep].T / s[keep] ** 2) @ vt[keep]
    cov_live = sigma2 * inv / np.outer(scale[live], scale[live])
    idx = np.flatnonzero(live)
    cov[np.ix_(idx, idx)] = cov_live
    np.fill_diagonal(cov, np.where(live, np.diag(cov), np.inf))
    condition = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return theta, cov, float(np.sqrt(np.mean(resid ** 2))), condition


# --- the report ----------------------------------------------------------------------------
@dataclass
class IdentificationReport:
    """Result of :func:`identify`.

    ``model`` the identified :class:`HydroModel`; ``standard_errors`` by thesis name
    (NaN for held parameters); ``identifiable`` by name (False for held or poorly
    excited parameters); ``fit_rms`` (u, v, w) m/s of the simulated velocity against
    the reference over the data segments; ``acceleration_rms`` per axis (m/s²) of the
    regression residual; ``condition`` per axis (scaled-H condition number).
    """

    model: HydroModel
    method: str
    standard_errors: dict
    identifiable: dict
    fit_rms: tuple
    acceleration_rms: tuple
    condition: dict
    n_samples: int
    segments: list
    held: tuple = ()
    notes: tuple = ()

    def text(self) -> str:
        """The printed summary: parameters, standard errors and fit per axis."""
        lines = [f"model {self.model.name}: method {self.method}, {self.n_samples} samples "
                 f"in {len(self.segments)} segment(s)"]
        params = self.model.parameter_dict()
        for axis in AXIS_NAMES:
            lines.append(f"{axis}: fit RMS {self.fit_rms[AXIS_NAMES.index(axis)]:.4f} m/s, "
                         f"acceleration residual RMS "
                         f"{self.acceleration_rms[AXIS_NAMES.index(axis)]:.4g} m/s², "
                         f"condition {self.condition.get(axis, float('nan')):.3g}")
            for name in AXIS_PARAMETERS[axis]:
                se = self.standard_errors.get(name, float("nan"))
                if name in self.held:
                    flag = "held"
                elif not self.identifiable.get(name, True):
                    flag = "unidentifiable"
                else:
                    flag = ""
                lines.append(f"  {name:<8s} {params[name]: .6g}  ± {se:.3g}  {flag}".rstrip())
        se = self.standard_errors.get("thrust_coefficient", float("nan"))
        lines.append(f"thrust_coefficient {self.model.thrust_coefficient:.6g}  ± {se:.3g}"
                     + ("  held" if "thrust_coefficient" in self.held else
                        ("" if self.identifiable.get("thrust_coefficient") else "  unidentifiable")))
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def fitted_lateral_limit(data: IdentificationData, margin: float = 1.5,
                         floor: float = 0.05) -> float:
    """|v|, |w| saturation of v|v|, w|w| for a model fitted on ``data``.

    ``margin`` × the largest |v| or |w| of the reference over the data segments (at
    least ``floor`` m/s): beyond the range they were fitted on the quadratic terms
    are held constant, so a poorly excited β3 or γ2 cannot destabilise the model.
    """
    lateral = np.abs(data.uvw[data.valid][:, 1:])
    return float(max(floor, margin * lateral.max())) if lateral.size else floor


def _simulate_segments(model: HydroModel, data: IdentificationData, stride: int = 1):
    """Simulated and reference velocity over the data segments (v0 from the reference).

    With ``stride`` > 1 the model is driven by every ``stride``-th input sample (the
    rate derivatives are already smoothed, so this only thins the grid).
    """
    sims, refs = [], []
    t = data.inputs.t
    for t0, t1 in data.segments:
        idx = np.flatnonzero((t >= t0) & (t <= t1))[::stride]
        if len(idx) < 2:
            continue
        seg = data.inputs.select(idx)
        sims.append(simulate_water_velocity(model, seg, v0=data.uvw[idx[0]]))
        refs.append(data.uvw[idx])
    return np.vstack(sims), np.vstack(refs)


def predicted_velocity(model: HydroModel, data: IdentificationData):
    """``(t, simulated, reference)`` body velocity (m/s) over the data segments, each
    segment simulated from the reference at its start (for plots and residuals)."""
    t = data.inputs.t
    inside = np.zeros(len(t), dtype=bool)
    for t0, t1 in data.segments:
        inside |= (t >= t0) & (t <= t1)
    sim, ref = _simulate_segments(model, data)
    return t[inside], sim, ref


def fit_rms(model: HydroModel, data: IdentificationData) -> tuple:
    """RMS (u, v, w) m/s of the simulated minus the reference velocity over the segments."""
    sim, ref = _simulate_segments(model, data)
    return tuple(float(x) for x in np.sqrt(np.mean((sim - ref) ** 2, axis=0)))


def _axis_problem(data: IdentificationData, axis: str, model: HydroModel, identify_thrust: bool,
                  free: np.ndarray):
    """(H, y) of one axis restricted to the free columns (thrust appended for surge)."""
    j = AXIS_NAMES.index(axis)
    H = data.h[j][:, free]
    y = data.acc[:, j].copy()
    if axis == "surge":
        if identify_thrust:
            H = np.column_stack([H, data.thrust])
        else:
            y = y - model.thrust_coefficient * data.thrust
    return H, y


def _free_mask(axis: str, current_terms: bool, extra_held=()) -> np.ndarray:
    n = len(AXIS_PARAMETERS[axis])
    free = np.ones(n, dtype=bool)
    if not current_terms:
        free[list(CURRENT_TERMS[axis])] = False
    free[list(extra_held)] = False
    return free


def _linear_fit(data: IdentificationData, start: HydroModel, method: str, forgetting: float,
                identify_thrust: bool, current_terms: bool, explicit_start: bool) -> dict:
    """LS or RLS on every axis; the parameters, standard errors and diagnostics."""
    out = {"theta": {}, "se": {}, "identifiable": {}, "condition": {}, "acc_rms": [], "held": [],
           "thrust": start.thrust_coefficient, "thrust_se": float("nan")}
    for axis in AXIS_NAMES:
        names = AXIS_PARAMETERS[axis]
        free = _free_mask(axis, current_terms)
        H, y = _axis_problem(data, axis, start, identify_thrust, free)
        theta_ls, cov, resid_rms, cond = least_squares_fit(H, y)
        se = np.sqrt(np.abs(np.diag(cov)))
        if method == "rls":
            theta = RecursiveLeastSquares(H.shape[1], forgetting).run(H, y)[-1]
            resid_rms = float(np.sqrt(np.mean((y - H @ theta) ** 2)))
        else:
            theta = theta_ls
        col_rms = np.sqrt(np.mean(H ** 2, axis=0))
        ok = (col_rms > 1e-9) & np.isfinite(se) & (se < np.abs(theta))
        full = np.array(start.axis_parameters(axis)) if explicit_start else np.zeros(len(names))
        full[free] = theta[: free.sum()]
        out["theta"][axis] = full
        for k, n in enumerate(n for n, f in zip(names, free) if f):
            out["se"][n] = float(se[k])
            out["identifiable"][n] = bool(ok[k])
        for n, f in zip(names, free):
            if not f:
                out["se"][n] = float("nan")
                out["identifiable"][n] = False
                out["held"].append(n)
        if axis == "surge" and identify_thrust:
            out["thrust"], out["thrust_se"] = float(theta[-1]), float(se[-1])
            out["identifiable"]["thrust_coefficient"] = bool(ok[-1])
        out["condition"][axis] = cond
        out["acc_rms"].append(resid_rms)
    if not identify_thrust:
        out["held"].append("thrust_coefficient")
        out["identifiable"]["thrust_coefficient"] = False
    out["se"]["thrust_coefficient"] = out["thrust_se"]
    return out


def _model_from_fit(start: HydroModel, fit: dict, data: IdentificationData, name: str) -> HydroModel:
    return start.replace(alpha=tuple(fit["theta"]["surge"]), beta=tuple(fit["theta"]["sway"]),
                         gamma=tuple(fit["theta"]["heave"]), thrust_coefficient=fit["thrust"],
                         name=name, standard_errors=None, velocity_rms=None,
                         lateral_limit=fitted_lateral_limit(data))


def identify(mission, method: str = "ls", forgetting: float = 1.0, identify_thrust: bool = False,
             segments=None, current_terms: bool = False, rate_hz: float = 10.0,
             start: HydroModel | None = None, name: str | None = None,
             data: IdentificationData | None = None,
             thrust_tolerance: float = 0.1) -> IdentificationReport:
    """Identify α, β, γ (and optionally X_n) from ``mission`` with DVL lock.

    ``method``: "ls" (eq 2.13), "rls" (eq 2.14, Θ0 = 1, forgetting λ) or "pem"
    (eq 2.15, output error started from LS). ``start`` supplies the fixed thrust
    coefficient and the RPM range (default the Gavia baseline). ``segments``: names
    of ``mission.manifest.extra["segments"]`` or (t0, t1) pairs. Held parameters
    (α9–α11, β8–β10 unless ``current_terms``) stay at the value of ``start`` when
    it is given explicitly, else zero.

    ``identify_thrust``: X_n RPM|RPM| becomes a regressor of the surge. With the
    baseline's stiffness (surge time constant ≈ 4 ms) the surge is quasi-static at
    the sample rate, so X_n and the drag terms are determined only up to a common
    scale, and the regression (whose u-columns carry the reference's error, amplified
    by ∂u̇/∂u ≈ −226 s⁻¹) shrinks that scale towards zero. The thrust-identified
    fit is therefore kept only if its simulated surge RMS is within
    ``thrust_tolerance`` (10 %) of the fixed-thrust fit and X_n > 0 with relative
    standard error < 0.5; otherwise X_n stays at ``start``'s value, is marked
    unidentifiable and ``report.notes`` says why. The fixed-thrust fit absorbs a
    wrong X_n into the drag terms (same quasi-static balance).
    """
    if method not in ("ls", "rls", "pem"):
        raise ValueError(f"unknown identification method {method!r} (ls, rls, pem)")
    explicit_start = start is not None
    start = start or gavia_baseline()
    data = data or identification_data(mission, start, rate_hz, segments)
    name = name or f"{mission.name}-{method}"
    notes = []
    fit = _linear_fit(data, start, method, forgetting, False, current_terms, explicit_start)
    model = _model_from_fit(start, fit, data, name)
    if identify_thrust:
        fit_t = _linear_fit(data, start, method, forgetting, True, current_terms, explicit_start)
        model_t = _model_from_fit(start, fit_t, data, name)
        surge_fixed = fit_rms(model, data)[0]
        surge_thrust = fit_rms(model_t, data)[0]
        rel_se = fit_t["thrust_se"] / abs(fit_t["thrust"]) if fit_t["thrust"] != 0 else np.inf
        if (fit_t["thrust"] > 0 and rel_se < 0.5
                and surge_thrust <= (1 + thrust_tolerance) * surge_fixed):
            fit, model = fit_t, model_t
        else:
            fit["identifiable"]["thrust_coefficient"] = False
            fit["se"]["thrust_coefficient"] = fit_t["thrust_se"]
            notes.append(
                f"thrust coefficient not identifiable: the fit with X_n free gave "
                f"X_n = {fit_t['thrust']:.3g} (± {fit_t['thrust_se']:.2g}) and surge RMS "
                f"{surge_thrust:.4f} m/s against {surge_fixed:.4f} m/s with X_n held at "
                f"{start.thrust_coefficient:.4g}; kept the held value (the drag terms absorb it)")
    if method == "pem":
        model = _pem(model, data, current_terms, identify_thrust and "thrust_coefficient" not in
                     fit["held"] and fit["identifiable"].get("thrust_coefficient", False),
                     fit["identifiable"], fit["se"])
    rms = fit_rms(model, data)
    speeds = np.abs(data.uvw[data.valid, 0])
    model = model.replace(
        velocity_rms=rms, standard_errors=fit["se"],
        description=f"identified from mission {mission.name} by {method}",
        speed_range=(float(np.floor(speeds.min() * 10) / 10), float(np.ceil(speeds.max() * 10) / 10)),
        provenance={"method": method, "forgetting": forgetting, "mission": mission.name,
                    "identify_thrust": identify_thrust, "current_terms": current_terms,
                    "rate_hz": rate_hz, "segments": [list(s) for s in data.segments],
                    "n_samples": len(data), "reference": "DVL-pinned IMU body velocity",
                    "notes": notes})
    return IdentificationReport(model=model, method=method, standard_errors=fit["se"],
                                identifiable=fit["identifiable"], fit_rms=rms,
                                acceleration_rms=tuple(fit["acc_rms"]), condition=fit["condition"],
                                n_samples=len(data), segments=data.segments,
                                held=tuple(fit["held"]), notes=tuple(notes))


# --- PEM -------------------------------------------------------------------------------------
def _pem(model: HydroModel, data: IdentificationData, current_terms: bool,
         identify_thrust: bool, identifiable: dict, standard_errors: dict,
         stride_hz: float = 10.0, max_nfev: int = 30, n_sigma: float = 3.0) -> HydroModel:
    """Output-error refinement of the LS model (eq 2.15 read as simulation error).

    Sway and heave first (they do not depend on u), then surge with the refined
    lateral model; residuals are the simulated minus reference velocities with the
    model driven at ``stride_hz`` over every segment. Only the parameters the LS fit
    found identifiable are refined (the others keep their LS values), each within
    ``n_sigma`` LS standard errors of its LS value: poorly excited directions (e.g.
    w|w| against w when |w| < 0.05 m/s) would otherwise wander to unstable values
    that the data cannot tell from the LS ones.
    """
    dt = float(np.median(np.diff(data.inputs.t)))
    stride = max(1, int(round(1.0 / (stride_hz * dt))))
    for axis in ("sway", "heave", "surge"):
        names = AXIS_PARAMETERS[axis]
        free = np.flatnonzero(_free_mask(axis, current_terms)
                              & np.array([identifiable.get(n, False) for n in names]))
        j = AXIS_NAMES.index(axis)
        x0 = np.array(model.axis_parameters(axis))[free]
        thrust = axis == "surge" and identify_thrust and identifiable.get("thrust_coefficient")
        if thrust:
            x0 = np.append(x0, model.thrust_coefficient)
        if len(x0) == 0:
            continue
        names_x = [names[k] for k in free] + (["thrust_coefficient"] if thrust else [])
        se = np.array([standard_errors.get(n, np.nan) for n in names_x])
        se = np.where(np.isfinite(se) & (se > 0), se, np.maximum(np.abs(x0), 1e-6))

        def build(x, axis=axis, free=free, thrust=thrust, model=model):
            theta = np.array(model.axis_parameters(axis))
            theta[free] = x[: len(free)]
            m = model.with_axis(axis, theta)
            if thrust:
                m = m.replace(thrust_coefficient=float(x[-1]))
            return m

        def residual(x, j=j, build=build):
            sim, ref = _simulate_segments(build(x), data, stride)
            r = sim[:, j] - ref[:, j]
            return np.where(np.isfinite(r), r, 1e3)

        sol = least_squares(residual, x0, x_scale=se, method="trf", max_nfev=max_nfev,
                            bounds=(x0 - n_sigma * se, x0 + n_sigma * se), diff_step=1e-4)
        if np.sum(sol.fun ** 2) <= np.sum(residual(x0) ** 2):
            model = build(sol.x)
    return model


# --- command line ---------------------------------------------------------------------------
def run_identify(args) -> int:
    """``auvgraph identify``: identify (or with --calibrate, calibrate) and write the model.

    Prints the parameters, their standard errors and the fit per axis; exit 0.
    ``args.segments`` (``--segments run1,run2``) restricts the data to
    named manifest segments, e.g. ``["run1", "run2", "run3", "run4"]``.
    """
    from auvgraph.io.mission import load_mission
    from auvgraph.model.modelfile import load_model, save_model

    out = args.out
    if out.exists() and not getattr(args, "force", False):
        raise ModelFileError(out, "already exists; pass --force to replace it")
    mission = load_mission(args.mission)
    if getattr(args, "calibrate", None) is not None:
        from auvgraph.model.calibration import calibrate

        base = load_model(args.calibrate)
        report = calibrate(base, mission, forgetting=args.forgetting,
                           segments=getattr(args, "segments", None))
    else:
        report = identify(mission, method=args.method, forgetting=args.forgetting,
                          identify_thrust=getattr(args, "thrust", False),
                          segments=getattr(args, "segments", None))
    print(report.text())
    save_model(report.model, out)
    print(f"wrote {out}", file=sys.stderr)
    return 0


__all__ = ["IdentificationData", "IdentificationReport", "RecursiveLeastSquares",
           "predicted_velocity",
           "fit_rms", "identification_data", "identify", "least_squares_fit",
           "reference_body_velocity", "run_identify"]
