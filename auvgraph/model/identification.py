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
noise is averaged.

Any vehicle (decision)
----------------------
Nothing here knows the Gavia. Every range is the run's own: all samples are used
except those without a DVL fix within ``max_dvl_gap`` s on both sides, with RPM ≤ 0
(e-brake, stopped), in the DVL interval of an RPM step (a step is a change larger
than 3 % of the run's median RPM) or outside the requested segments, and the report
counts each reason (:class:`DataUsage`). Regressor columns are scaled to unit RMS
(:func:`column_scale`) before LS and RLS, so a 200 rpm and a 2000 rpm propeller give
the same conditioning. The thrust coefficient is identified where the data excite
it (:class:`IdentificationConfig`, :func:`thrust_collinearity`) and otherwise held
(at ``--start``'s value or the output-error profile's, :func:`_thrust_profile`).
Before a model is written it is validated (:func:`validate_model`: open loop over
every segment, 4-fold cross-validation by time blocks, steady states over the RPM ×
pitch envelope seen) against thresholds relative to the run's median speed
(:class:`ValidationConfig`); ``auvgraph identify`` refuses a failed model (exit 2)
unless ``--accept-poor-fit``.

As in the thesis baseline (§2.5.1), the current and static-force terms α9–α11 and
β8–β10 are held at zero unless ``current_terms=True``; γ6 is always identified.
Standard errors assume independent block residuals, so they are optimistic when
the residuals are correlated; a parameter is marked unidentifiable when its
relative standard error exceeds 1 or its regressor column is ~zero.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from auvgraph.errors import AuvgraphError, InsufficientDataError, ModelFileError
from auvgraph.model.hydrodynamics import (
    ModelInputs,
    inputs_from_mission,
    regressors,
    simulate_water_velocity,
    steady_surge,
)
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


def _dvl_fixes(mission):
    if not mission.has("dvl"):
        raise InsufficientDataError(f"mission {mission.name} has no dvl.csv: identification "
                                    "needs DVL bottom lock")
    dvl = mission.dvl
    ok = dvl["valid"] > 0.5
    ok &= np.isfinite(dvl["vx"]) & np.isfinite(dvl["vy"]) & np.isfinite(dvl["vz"])
    if ok.sum() < 2:
        raise InsufficientDataError(f"mission {mission.name} has fewer than two valid DVL fixes")
    return dvl.t[ok], np.column_stack([dvl["vx"][ok], dvl["vy"][ok], dvl["vz"][ok]])


def _pinned_velocity(mission, t_dvl, v_dvl, spike_gate: float):
    """(t, v, acc, dvl_ok, n_spikes): the DVL-pinned IMU velocity (see the module doc)."""
    imu, att = mission.imu, mission.attitude
    t = imu.t
    roll = np.interp(t, att.t, att["roll"])
    pitch = np.interp(t, att.t, att["pitch"])
    f, spikes = reject_spikes(imu.as_array("fx", "fy", "fz"), spike_gate)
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
    return t, v, acc, k, int(np.count_nonzero(spikes))


def _dvl_covered(t, t_dvl, k, max_dvl_gap: float) -> np.ndarray:
    return (t >= t_dvl[0]) & (t <= t_dvl[-1]) & ((t_dvl[k + 1] - t_dvl[k]) <= max_dvl_gap)


def _transient_mask(mission, t, t_dvl, rpm_jump: float) -> np.ndarray:
    """True over the DVL intervals around an RPM change larger than ``rpm_jump``
    between two logged samples (see :func:`reference_body_velocity`)."""
    bad = np.zeros(len(t), dtype=bool)
    if not mission.has("controls"):
        return bad
    ctl = mission.controls
    jumps = ctl.t[1:][np.abs(np.diff(ctl["rpm"])) > rpm_jump]
    if len(jumps):
        j = np.searchsorted(t_dvl, jumps, side="right") - 1
        lo = t_dvl[np.clip(j - 1, 0, len(t_dvl) - 1)]
        hi = t_dvl[np.clip(j + 2, 0, len(t_dvl) - 1)]
        count = np.zeros(len(t) + 1, dtype=int)
        np.add.at(count, np.searchsorted(t, lo), 1)
        np.add.at(count, np.searchsorted(t, hi, side="right"), -1)
        bad = np.cumsum(count)[:-1] != 0
    return bad


def _rpm_jump(mission, config: "IdentificationConfig") -> float:
    """The RPM-step threshold of a run: ``rpm_step_fraction`` × its median positive RPM."""
    if not mission.has("controls"):
        return np.inf
    rpm = np.asarray(mission.controls["rpm"], dtype=float)
    positive = rpm[rpm > 0]
    return config.rpm_step_fraction * float(np.median(positive)) if positive.size else np.inf


def reference_body_velocity(mission, max_dvl_gap: float = 2.5, rpm_jump: float | None = None,
                            spike_gate: float = 0.25):
    """DVL-pinned IMU velocity and acceleration in body axes on the IMU times.

    Returns ``(t, uvw, uvw_dot, valid)``: (N,), (N, 3) m/s, (N, 3) m/s², bool (N,).
    ``valid`` is false where the nearest valid DVL fixes either side are more than
    ``max_dvl_gap`` s apart (or outside the DVL record), and over the DVL intervals
    around an RPM jump of more than ``rpm_jump`` between two logged samples (default
    ``IdentificationConfig.rpm_step_fraction`` × the run's median positive RPM, so the
    threshold scales with the vehicle's propeller): a fast surge transient is not
    resolved by the IMU samples, so the pinned velocity is wrong until the next DVL
    fix. Calm water is assumed, so the DVL velocity over ground is the water-relative
    velocity. Accelerometer spikes are removed first (:func:`reject_spikes`).
    """
    t_dvl, v_dvl = _dvl_fixes(mission)
    t, v, acc, k, _ = _pinned_velocity(mission, t_dvl, v_dvl, spike_gate)
    jump = _rpm_jump(mission, IdentificationConfig()) if rpm_jump is None else rpm_jump
    valid = _dvl_covered(t, t_dvl, k, max_dvl_gap) & ~_transient_mask(mission, t, t_dvl, jump)
    return t, v, acc, valid


# --- identification data -------------------------------------------------------------------
@dataclass(frozen=True)
class IdentificationConfig:
    """What :func:`identification_data` keeps, and the thrust identifiability test.

    No field is a vehicle constant: every range is taken from the run itself.

    ``rate_hz``: block-mean rate of y and H (Hz). ``max_dvl_gap``: longest interval
    between valid DVL fixes the pinned velocity bridges (s). ``min_segment_s``:
    shortest contiguous stretch kept (s). ``spike_gate``: accelerometer spike gate
    (m/s², :func:`reject_spikes`). ``rpm_step_fraction``: an RPM change between two
    logged samples larger than this fraction of the run's median RPM is a step whose
    DVL interval is left out (0.03: 21 rpm at 700 rpm, 60 rpm at 2000 rpm).

    Thrust (see :func:`thrust_identifiability`): X_n is identified when the free fit
    gives X_n > 0 with relative standard error ≤ ``thrust_max_relative_se``, the
    variance inflation factor of the RPM|RPM| column against the other surge columns
    is ≤ ``thrust_max_vif``, and the simulated surge RMS of the free fit is within
    ``thrust_tolerance`` of the held fit's. ``thrust_profile_tau``: surge time
    constants (s) whose thrust scales the held-X_n profile tries when no start model
    is given, ``thrust_profile_tolerance`` its plateau tolerance (:func:`_thrust_profile`).
    """

    rate_hz: float = 10.0
    max_dvl_gap: float = 2.5
    min_segment_s: float = 5.0
    spike_gate: float = 0.25
    rpm_step_fraction: float = 0.03
    thrust_max_relative_se: float = 0.1
    thrust_max_vif: float = 1000.0
    thrust_tolerance: float = 0.1
    thrust_profile_tau: tuple = tuple(float(x) for x in np.round(np.logspace(-3, 2, 11), 6))
    thrust_profile_tolerance: float = 0.01


#: Why samples are left out, in the order the reasons are assigned (each sample counts once).
LEFT_OUT_REASONS = (
    "no DVL fix within max_dvl_gap (DVL gap, or outside the DVL record)",
    "RPM <= 0 (e-brake, propeller stopped or reversed)",
    "RPM step transient (DVL interval around the step)",
    "outside the requested segments",
    "stretch shorter than min_segment_s",
    "incomplete block at a stretch end",
)


@dataclass
class DataUsage:
    """What :func:`identification_data` used and left out (IMU samples).

    ``total`` samples in the run, ``used`` in whole blocks of the kept stretches;
    ``left_out`` reason → count (:data:`LEFT_OUT_REASONS`, each sample counted under
    the first reason that applies); ``spikes_replaced`` accelerometer samples
    interpolated (still used); ``envelope`` the operating range of the used data
    (rpm, u, v, w, pitch, roll: [min, max]; p, q, r: max |.|) and ``rpm_step``
    the step threshold applied.
    """

    total: int
    used: int
    left_out: dict
    spikes_replaced: int
    envelope: dict
    rpm_step: float

    def as_dict(self) -> dict:
        return {"total": self.total, "used": self.used, "left_out": dict(self.left_out),
                "spikes_replaced": self.spikes_replaced, "rpm_step": self.rpm_step}

    def text(self) -> str:
        lines = [f"data: {self.used} of {self.total} samples used "
                 f"({100.0 * self.used / max(self.total, 1):.1f} %), "
                 f"{self.spikes_replaced} accelerometer spikes replaced"]
        for reason, n in self.left_out.items():
            if n:
                lines.append(f"  left out {n:7d}: {reason}")
        env = self.envelope
        lines.append("  envelope: " + ", ".join(
            f"{k} {v[0]:.4g}..{v[1]:.4g}" for k, v in env.items() if isinstance(v, list)))
        return "\n".join(lines)


@dataclass
class IdentificationData:
    """Block-averaged y, H per axis, and the full-rate signals for simulation.

    ``h`` = (H_u, H_v, H_w) block means; ``acc`` (N, 3) block-mean reference
    accelerations; ``thrust`` block mean of RPM|RPM| (the thrust regressor);
    ``t`` block centre times; ``inputs``/``uvw``/``valid`` at the IMU rate;
    ``segments`` the contiguous valid (t0, t1) intervals; ``usage`` the
    :class:`DataUsage` report.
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
    usage: DataUsage | None = None

    def __len__(self) -> int:
        return len(self.t)

    def blocks(self, mask) -> "IdentificationData":
        """The same data restricted to the blocks where ``mask`` is true (for
        cross-validation; the full-rate signals and segments are kept)."""
        mask = np.asarray(mask, dtype=bool)
        return dataclasses.replace(self, t=self.t[mask], h=tuple(x[mask] for x in self.h),
                                   acc=self.acc[mask], thrust=self.thrust[mask],
                                   uvw_blocks=self.uvw_blocks[mask])

    @property
    def speed_scale(self) -> float:
        """Median |u| (m/s) of the used data: the vehicle's own speed scale."""
        return float(np.median(np.abs(self.uvw[self.valid, 0]))) if self.valid.any() else 0.0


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


def _envelope(uvw, inputs: ModelInputs, used) -> dict:
    def span(x):
        return [float(np.min(x)), float(np.max(x))]

    return {"rpm": span(inputs.rpm[used]), "u": span(uvw[used, 0]), "v": span(uvw[used, 1]),
            "w": span(uvw[used, 2]), "pitch": span(inputs.pitch[used]),
            "roll": span(inputs.roll[used]),
            "p": float(np.max(np.abs(inputs.p[used]))), "q": float(np.max(np.abs(inputs.q[used]))),
            "r": float(np.max(np.abs(inputs.r[used])))}


def identification_data(mission, model: HydroModel | None = None, rate_hz: float | None = None,
                        segments=None, min_segment_s: float | None = None,
                        max_dvl_gap: float | None = None,
                        config: IdentificationConfig | None = None) -> IdentificationData:
    """y and H (Table 2.2) of a mission, block-averaged at ``rate_hz`` (see module doc).

    Every valid sample of the run is used: only samples without DVL support, with
    RPM ≤ 0, in an RPM step's DVL interval, outside ``segments`` or in stretches
    shorter than ``min_segment_s`` are left out, and ``usage`` counts each reason. No
    range comes from a model: ``model`` is accepted for compatibility and not used.
    ``segments`` restricts the data to named manifest segments or (t0, t1) pairs.
    ``rate_hz``, ``min_segment_s`` and ``max_dvl_gap`` override ``config``.
    """
    del model  # the data alone decide (no vehicle window)
    cfg = config or IdentificationConfig()
    cfg = dataclasses.replace(cfg, **{k: float(v) for k, v in
                                      (("rate_hz", rate_hz), ("min_segment_s", min_segment_s),
                                       ("max_dvl_gap", max_dvl_gap)) if v is not None})
    inputs = inputs_from_mission(mission)
    t_dvl, v_dvl = _dvl_fixes(mission)
    t, uvw, acc, k, n_spikes = _pinned_velocity(mission, t_dvl, v_dvl, cfg.spike_gate)
    jump = _rpm_jump(mission, cfg)
    ranges = _named_segments(mission, segments)
    inside = np.ones(len(t), dtype=bool)
    if ranges is not None:
        inside[:] = False
        for t0, t1 in ranges:
            inside |= (t >= t0) & (t <= t1)
    masks = (~_dvl_covered(t, t_dvl, k, cfg.max_dvl_gap), ~(inputs.rpm > 0),
             _transient_mask(mission, t, t_dvl, jump), ~inside)
    left_out = {}
    remaining = np.ones(len(t), dtype=bool)
    for reason, bad in zip(LEFT_OUT_REASONS, masks):
        left_out[reason] = int(np.count_nonzero(remaining & bad))
        remaining &= ~bad
    runs = _contiguous(t, remaining, cfg.min_segment_s)
    if not runs:
        raise InsufficientDataError(
            f"mission {mission.name} has no stretch of {cfg.min_segment_s:g} s with DVL lock "
            f"and positive RPM")
    valid = np.zeros(len(t), dtype=bool)
    for i0, i1 in runs:
        valid[i0:i1] = True
    left_out[LEFT_OUT_REASONS[4]] = int(np.count_nonzero(remaining & ~valid))
    h_u, h_v, h_w = regressors(uvw, inputs)
    rpm2 = inputs.rpm * np.abs(inputs.rpm)
    dt = float(np.median(np.diff(t)))
    block = max(1, int(round(1.0 / (cfg.rate_hz * dt))))
    # Blocks inside each run (whole blocks only); the means of every signal.
    starts = np.concatenate([np.arange(i0, i1 - block + 1, block) for i0, i1 in runs])
    if len(starts) < 12:
        raise InsufficientDataError(f"mission {mission.name} has too little valid data "
                                    f"({len(starts)} blocks) to identify the model")
    used = np.zeros(len(t), dtype=bool)
    for s in range(block):
        used[starts + s] = True
    left_out[LEFT_OUT_REASONS[5]] = int(np.count_nonzero(valid & ~used))
    usage = DataUsage(total=len(t), used=int(used.sum()), left_out=left_out,
                      spikes_replaced=n_spikes, envelope=_envelope(uvw, inputs, used),
                      rpm_step=float(jump))

    def means(x):
        x2 = x.reshape(len(x), -1)
        c = np.vstack([np.zeros((1, x2.shape[1])), np.cumsum(x2, axis=0)])
        m = (c[starts + block] - c[starts]) / block
        return m if x.ndim > 1 else m[:, 0]

    return IdentificationData(
        t=means(t), h=(means(h_u), means(h_v), means(h_w)), acc=means(acc), thrust=means(rpm2),
        uvw_blocks=means(uvw), inputs=inputs, uvw=uvw, valid=valid,
        segments=[(float(t[i0]), float(t[i1 - 1])) for i0, i1 in runs], usage=usage)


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
    regression residual; ``condition`` per axis (condition number of the
    column-scaled H, :func:`column_scale`); ``usage`` the :class:`DataUsage`;
    ``thrust`` the :class:`ThrustDecision`; ``validation`` the
    :class:`ValidationReport` (None when skipped).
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
    usage: "DataUsage | None" = None
    thrust: "ThrustDecision | None" = None
    validation: "ValidationReport | None" = None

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
        if self.usage is not None:
            lines.append(self.usage.text())
        if self.validation is not None:
            lines.append(self.validation.text())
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


def _simulate_ranges(model: HydroModel, data: IdentificationData, ranges, stride: int = 1):
    """Simulated and reference velocity over (t0, t1) ranges, each simulated open loop
    from the reference at its start. With ``stride`` > 1 the model is driven by every
    ``stride``-th input sample (the rate derivatives are already smoothed, so this only
    thins the grid)."""
    sims, refs = [], []
    t = data.inputs.t
    for t0, t1 in ranges:
        idx = np.flatnonzero((t >= t0) & (t <= t1))[::stride]
        if len(idx) < 2:
            continue
        seg = data.inputs.select(idx)
        try:
            sims.append(simulate_water_velocity(model, seg, v0=data.uvw[idx[0]]))
        except (OverflowError, FloatingPointError):   # a diverging candidate model
            sims.append(np.full((len(idx), 3), np.inf))
        refs.append(data.uvw[idx])
    if not sims:
        return np.empty((0, 3)), np.empty((0, 3))
    return np.vstack(sims), np.vstack(refs)


def _simulate_segments(model: HydroModel, data: IdentificationData, stride: int = 1):
    """Simulated and reference velocity over the data segments (v0 from the reference)."""
    return _simulate_ranges(model, data, data.segments, stride)


def _rms(sim: np.ndarray, ref: np.ndarray) -> tuple:
    """Per-axis RMS of sim − ref (inf where the simulation is not finite, NaN if empty)."""
    if len(sim) == 0:
        return (float("nan"),) * 3
    err = sim - ref
    rms = np.sqrt(np.mean(np.where(np.isfinite(err), err, 0.0) ** 2, axis=0))
    rms = np.where(np.all(np.isfinite(err), axis=0), rms, np.inf)
    return tuple(float(x) for x in rms)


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
    return _rms(*_simulate_segments(model, data))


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


def column_scale(H) -> np.ndarray:
    """RMS of each regressor column (1 for a zero column): the scaling of every fit.

    Dividing each column by its RMS makes the problem invariant to the units and size
    of the regressors: a propeller at 200 or 2000 rpm gives RPM|RPM| columns 100×
    apart, the scaled problem (and its condition number) is the same.
    """
    scale = np.sqrt(np.mean(np.asarray(H, dtype=float) ** 2, axis=0))
    return np.where(scale > 1e-12, scale, 1.0)


#: (quadratic, linear) damping columns of the lateral axes: v|v|, v (β3, β4); w|w|, w (γ2, γ3).
DAMPING_COLUMNS = {"sway": (2, 3), "heave": (1, 2)}


def anti_damped(linear: float, quadratic: float, limit: float) -> bool:
    """True when ẋ = linear·x + quadratic·x|x| + ... is not damped for some 0 < |x| ≤ limit
    (the saturation of the quadratic term): linear ≥ 0, or linear + quadratic·limit ≥ 0."""
    return linear >= 0 or linear + quadratic * limit >= 0


def _linear_fit(data: IdentificationData, start: HydroModel, method: str, forgetting: float,
                identify_thrust: bool, current_terms: bool, explicit_start: bool) -> dict:
    """LS or RLS on every axis; the parameters, standard errors and diagnostics.

    Both run on column-scaled regressors (:func:`column_scale`); RLS starts from the
    thesis' Θ = 1 (in physical units) with P0 = 1e6 I in the scaled units.

    Damping rule: a sway or heave fit whose quadratic term makes the axis anti-damped
    inside the fitted range (:func:`anti_damped` up to ``fitted_lateral_limit``) is
    refitted with that quadratic term held at zero (``out["stability_held"]``). A
    poorly excited v|v| or w|w| column (|v|, |w| of a few cm/s) otherwise takes a
    large positive value that the acceleration residual cannot refute, and the open
    loop diverges to the saturation (NPS AUV II heave: γ2 = +13.7 against γ3 = −0.44,
    simulated |w| 2.8 m/s where the run's stays below 0.05 m/s).
    """
    out = {"theta": {}, "se": {}, "identifiable": {}, "condition": {}, "acc_rms": [], "held": [],
           "thrust": start.thrust_coefficient, "thrust_se": float("nan"), "stability_held": []}
    limit = fitted_lateral_limit(data)
    for axis in AXIS_NAMES:
        names = AXIS_PARAMETERS[axis]
        free = _free_mask(axis, current_terms)

        def solve(free, axis=axis):
            H, y = _axis_problem(data, axis, start, identify_thrust, free)
            theta_ls, cov, resid_rms, cond = least_squares_fit(H, y)
            se = np.sqrt(np.abs(np.diag(cov)))
            if method == "rls":
                scale = column_scale(H)
                rls = RecursiveLeastSquares(H.shape[1], forgetting, theta0=scale.copy())
                theta = rls.run(H / scale, y)[-1] / scale
                resid_rms = float(np.sqrt(np.mean((y - H @ theta) ** 2)))
            else:
                theta = theta_ls
            return H, theta, se, resid_rms, cond

        H, theta, se, resid_rms, cond = solve(free)
        forced = np.zeros(len(names), dtype=bool)
        if axis in DAMPING_COLUMNS:
            kq, kl = DAMPING_COLUMNS[axis]
            full_theta = np.zeros(len(names))
            full_theta[free] = theta[: free.sum()]
            if free[kq] and full_theta[kq] > 0 and anti_damped(full_theta[kl], full_theta[kq], limit):
                free = free.copy()
                free[kq] = False
                forced[kq] = True
                out["stability_held"].append(names[kq])
                H, theta, se, resid_rms, cond = solve(free)
        col_rms = np.sqrt(np.mean(H ** 2, axis=0))
        ok = (col_rms > 1e-9) & np.isfinite(se) & (se < np.abs(theta))
        full = np.array(start.axis_parameters(axis)) if explicit_start else np.zeros(len(names))
        full[forced] = 0.0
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
                         name=name, standard_errors=None, velocity_rms=None, validation=None,
                         lateral_limit=fitted_lateral_limit(data))


def _neutral_start() -> HydroModel:
    """The start of an identification from the data alone: zeros, no ranges."""
    return HydroModel(alpha=(0.0,) * 11, beta=(0.0,) * 10, gamma=(0.0,) * 6,
                      thrust_coefficient=0.0, name="data-only start")


# --- the thrust coefficient ------------------------------------------------------------------
def thrust_collinearity(data: IdentificationData, current_terms: bool = False) -> float:
    """Variance inflation factor of the RPM|RPM| column against the other surge columns.

    VIF = 1 / (1 − R²), R² of the (scaled) RPM|RPM| block means regressed on the free
    surge columns and a constant. In a quasi-static surge (a surge time constant well
    below the block period) u follows the RPM, u|u| is nearly proportional to
    RPM|RPM| and the VIF is in the thousands (trevallyn-id: ≈ 3000); RPM steps that a
    slower vehicle's speed follows with a visible lag bring it down (≈ 500 at a 0.5 s
    time constant, ≈ 3 at 2 s in the same manoeuvre).
    """
    free = _free_mask("surge", current_terms)
    H = data.h[0][:, free]
    x = data.thrust / column_scale(data.thrust[:, None])[0]
    A = np.column_stack([H / column_scale(H), np.ones(len(x))])
    coef, *_ = np.linalg.lstsq(A, x, rcond=None)
    resid = x - A @ coef
    total = float(np.sum((x - x.mean()) ** 2))
    if total <= 0:
        return float("inf")
    r2 = 1.0 - float(resid @ resid) / total
    return float(1.0 / max(1.0 - r2, 1e-15))


def _surge_rms(model: HydroModel, data: IdentificationData, stride: int = 1) -> float:
    return _rms(*_simulate_segments(model, data, stride))[0]


def _stride(data: IdentificationData, rate_hz: float) -> int:
    dt = float(np.median(np.diff(data.inputs.t)))
    return max(1, int(round(1.0 / (rate_hz * dt))))


def _thrust_profile(data: IdentificationData, base: HydroModel, current_terms: bool,
                    explicit_start: bool, config: IdentificationConfig) -> tuple[float, list]:
    """Held X_n chosen by the output error when the data do not identify it.

    For each surge time constant τ of ``config.thrust_profile_tau`` the thrust scale
    X_n = ū / (2 τ RPM̄²) (quadratic drag: the thrust at the median RPM̄ balances the
    drag at the median speed ū, and ∂u̇/∂u = −2 X_n RPM̄² / ū), the other parameters
    are fitted by LS with that X_n held, and the surge is simulated over the segments
    (inputs thinned to ``config.rate_hz``).
    Returns the X_n of the smallest τ whose simulated surge RMS is within
    ``config.thrust_profile_tolerance`` (1 %) of the lowest, and the rows (τ, X_n,
    RMS). In a quasi-static surge the RMS is flat for every τ below the block period
    (the drag terms absorb the scale) and grows for slower ones; on trevallyn-id the
    plateau spans 1–10 ms within 0.02 %.
    """
    used = data.valid
    rpm = float(np.median(np.abs(data.inputs.rpm[used])))
    speed = max(data.speed_scale, 1e-3)
    rows = []
    stride = _stride(data, config.rate_hz)
    for tau in config.thrust_profile_tau:
        x_n = speed / (2.0 * tau * rpm ** 2)
        st = base.replace(thrust_coefficient=x_n)
        fit = _linear_fit(data, st, "ls", 1.0, False, current_terms, explicit_start)
        model = _model_from_fit(st, fit, data, "profile")
        rows.append((float(tau), float(x_n), _surge_rms(model, data, stride)))
    finite = [r for r in rows if np.isfinite(r[2])]
    if not finite:
        return rows[0][1], rows
    lowest = min(r[2] for r in finite)
    # On the quasi-static plateau the RMS differs by noise only: take the stiffest τ
    # within the tolerance (the data show no lag, the model should not add one).
    best = min((r for r in finite if r[2] <= (1 + config.thrust_profile_tolerance) * lowest),
               key=lambda r: r[0])
    return best[1], rows


@dataclass
class ThrustDecision:
    """How X_n was obtained: ``identified`` or held at ``value`` from ``source``;
    the free fit's value, standard error, relative standard error, the VIF
    (:func:`thrust_collinearity`), the simulated surge RMS of the free and held fits,
    the checks by name and the ``profile`` rows (τ, X_n, surge RMS) when one ran."""

    mode: str
    identified: bool
    value: float
    source: str
    free_value: float = float("nan")
    free_se: float = float("nan")
    relative_se: float = float("nan")
    vif: float = float("nan")
    surge_rms_free: float = float("nan")
    surge_rms_held: float = float("nan")
    checks: dict = field(default_factory=dict)
    profile: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"mode": self.mode, "identified": self.identified, "value": self.value,
                "source": self.source, "free_value": self.free_value, "free_se": self.free_se,
                "relative_se": self.relative_se, "vif": self.vif,
                "surge_rms_free": self.surge_rms_free, "surge_rms_held": self.surge_rms_held,
                "checks": dict(self.checks)}

    def note(self) -> str:
        if self.identified:
            return (f"thrust coefficient identified: X_n = {self.value:.4g} ± {self.free_se:.2g} "
                    f"(relative SE {self.relative_se:.3f}, VIF {self.vif:.3g}, surge RMS "
                    f"{self.surge_rms_free:.4f} m/s against {self.surge_rms_held:.4f} held)")
        if self.mode == "hold":
            return f"thrust coefficient held at {self.value:.4g} ({self.source}; --no-thrust)"
        failed = ", ".join(k for k, ok in self.checks.items() if not ok)
        return (f"thrust coefficient not identifiable ({failed} failed): the fit with X_n free "
                f"gave X_n = {self.free_value:.3g} (± {self.free_se:.2g}, VIF {self.vif:.3g}) "
                f"and surge RMS {self.surge_rms_free:.4f} m/s against "
                f"{self.surge_rms_held:.4f} m/s with X_n held at {self.value:.4g} "
                f"({self.source}); kept the held value (the drag terms absorb it)")


def _thrust_mode(identify_thrust) -> str:
    if identify_thrust in (None, "auto"):
        return "auto"
    if identify_thrust is True or identify_thrust == "force":
        return "force"
    if identify_thrust is False or identify_thrust == "hold":
        return "hold"
    raise ValueError(f"identify_thrust must be 'auto', True/'force' or False/'hold', "
                     f"got {identify_thrust!r}")


# --- validation ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ValidationConfig:
    """Thresholds of the validation an identified model must pass before it is written.

    Relative to the vehicle's own speed scale ū (median surge speed of the run), so no
    vehicle constant is needed: the simulated (open-loop) RMS in-sample and held out
    must not exceed ``surge_rms_fraction`` · ū in surge (5 %: 0.10 m/s at 2 m/s) and
    ``lateral_rms_fraction`` · ū in sway and heave (3 %: 0.06 m/s at 2 m/s).

    Cross-validation: the used blocks are cut into ``folds`` × ``blocks_per_fold``
    consecutive time blocks, dealt to the folds in turn (every fold sees every part of
    the run); each fold is simulated with the model fitted on the other folds.

    Boundedness: the model (without its surge clip) is run open loop at constant
    inputs on an ``envelope_points`` × ``envelope_points`` grid of the RPM and pitch
    range seen, for ``settle_time_constants`` × its slowest time constant (sway,
    heave, and the surge linearised at its steady state; between ``settle_min_s`` and
    ``settle_max_s`` s), from the level steady surge of that point; it is
    bounded when every run stays finite, |u| ≤ ``bound_factor`` × the largest |u| seen,
    |v|, |w| ≤ ``bound_factor`` × max(largest |v|, |w| seen, 5 % of ū), the final
    surge is positive, and the last 10 % of every run moves by less than
    ``settle_fraction`` · ū (a steady state, not a slow divergence).
    """

    surge_rms_fraction: float = 0.05
    lateral_rms_fraction: float = 0.03
    folds: int = 4
    blocks_per_fold: int = 5
    envelope_points: int = 4
    settle_time_constants: float = 5.0
    settle_min_s: float = 60.0
    settle_max_s: float = 600.0
    bound_factor: float = 2.0
    settle_fraction: float = 0.01


@dataclass
class ValidationReport:
    """Result of :func:`validate_model` (see :class:`ValidationConfig`); ``as_dict``
    is the model file's ``validation`` object."""

    speed_scale: float
    limits: tuple
    in_sample_rms: tuple
    held_out_rms: tuple
    segment_rms: list
    bounded: bool
    bounded_detail: str
    passed: bool
    reasons: list
    config: ValidationConfig
    samples: dict = field(default_factory=dict)
    envelope: dict = field(default_factory=dict)
    accepted_poor_fit: bool = False

    def as_dict(self) -> dict:
        return {"thresholds": {**dataclasses.asdict(self.config),
                               "surge_rms_limit": self.limits[0],
                               "lateral_rms_limit": self.limits[1]},
                "speed_scale": self.speed_scale, "in_sample_rms": list(self.in_sample_rms),
                "held_out_rms": list(self.held_out_rms), "segment_rms": self.segment_rms,
                "bounded": self.bounded, "bounded_detail": self.bounded_detail,
                "envelope": self.envelope, "samples": self.samples, "passed": self.passed,
                "reasons": list(self.reasons), "accepted_poor_fit": self.accepted_poor_fit}

    def text(self) -> str:
        f = lambda x: " / ".join(f"{v:.4f}" for v in x)  # noqa: E731
        lines = [f"validation (limits {self.limits[0]:.3f} m/s surge, {self.limits[1]:.3f} m/s "
                 f"sway/heave: {100 * self.config.surge_rms_fraction:g} % / "
                 f"{100 * self.config.lateral_rms_fraction:g} % of the median surge "
                 f"{self.speed_scale:.3f} m/s)",
                 f"  in-sample RMS u/v/w {f(self.in_sample_rms)} m/s over "
                 f"{len(self.segment_rms)} segment(s)",
                 f"  held-out RMS u/v/w  {f(self.held_out_rms)} m/s ({self.config.folds}-fold, "
                 f"time blocks)",
                 f"  bounded over the envelope: {'yes' if self.bounded else 'NO'} "
                 f"({self.bounded_detail})",
                 f"  verdict: {'passed' if self.passed else 'FAILED: ' + '; '.join(self.reasons)}"]
        return "\n".join(lines)

    def refusal(self) -> str:
        return ("model refused: " + "; ".join(self.reasons)
                + " (nothing written; --accept-poor-fit writes it anyway)")


def cv_folds(data: IdentificationData, folds: int, blocks_per_fold: int) -> np.ndarray:
    """Fold label (0..folds−1) of every block: consecutive time blocks dealt in turn."""
    n = len(data)
    chunks = max(1, folds * blocks_per_fold)
    chunk = np.minimum((np.arange(n) * chunks) // max(n, 1), chunks - 1)
    return chunk % folds, chunk


def _fold_ranges(data: IdentificationData, chunk: np.ndarray, members) -> list:
    """(t0, t1) ranges of the chunks in ``members`` intersected with the segments."""
    out = []
    for c in members:
        tc = data.t[chunk == c]
        if len(tc) < 2:
            continue
        for s0, s1 in data.segments:
            t0, t1 = max(s0, tc[0]), min(s1, tc[-1])
            if t1 - t0 > 1.0:
                out.append((float(t0), float(t1)))
    return out


def envelope_boundedness(model: HydroModel, data: IdentificationData,
                         config: ValidationConfig) -> tuple[bool, str]:
    """Steady states over the RPM × pitch range seen (see :class:`ValidationConfig`)."""
    env = data.usage.envelope if data.usage else _envelope(data.uvw, data.inputs, data.valid)
    speed = max(data.speed_scale, 1e-3)
    u_max = max(abs(env["u"][0]), abs(env["u"][1]), speed)
    lat_max = max(abs(env["v"][0]), abs(env["v"][1]), abs(env["w"][0]), abs(env["w"][1]),
                  0.05 * speed)
    n = max(2, config.envelope_points)
    rpms, pitches = np.meshgrid(np.linspace(env["rpm"][0], env["rpm"][1], n),
                                np.linspace(env["pitch"][0], env["pitch"][1], n), indexing="ij")
    a = model.alpha
    with np.errstate(all="ignore"):
        u_ss = steady_surge(model, rpms, pitches)
        slope = 3 * a[3] * u_ss ** 2 + 2 * a[4] * np.abs(u_ss) + a[5]   # ∂u̇/∂u there
    taus = [-1.0 / x for x in (model.beta[3], model.gamma[2]) if x < 0]
    taus += [float(-1.0 / x) for x in slope.ravel() if np.isfinite(x) and x < 0]
    duration = float(np.clip(config.settle_time_constants * max(taus, default=np.inf),
                             config.settle_min_s, config.settle_max_s))
    free = model.replace(speed_range=None)
    t = np.linspace(0.0, duration, 201)
    tail = t >= 0.9 * duration
    for (i, j), rpm in np.ndenumerate(rpms):
        pitch = pitches[i, j]
        u0 = u_ss[i, j] if np.isfinite(u_ss[i, j]) and 0 < u_ss[i, j] < 10 * u_max else speed
        try:
            sim = simulate_water_velocity(free, ModelInputs.constant(t, rpm=rpm, pitch=pitch),
                                          v0=(u0, 0.0, 0.0))
        except (OverflowError, FloatingPointError):
            sim = np.full((len(t), 3), np.inf)
        where = f"at {rpm:.0f} rpm, pitch {np.degrees(pitch):.1f} deg"
        if not np.all(np.isfinite(sim)):
            return False, f"not finite {where}"
        if np.abs(sim[:, 0]).max() > config.bound_factor * u_max:
            return False, f"|u| reaches {np.abs(sim[:, 0]).max():.2f} m/s {where}"
        if np.abs(sim[:, 1:]).max() > config.bound_factor * lat_max:
            return False, f"|v|, |w| reach {np.abs(sim[:, 1:]).max():.2f} m/s {where}"
        if sim[-1, 0] <= 0:
            return False, f"steady surge {sim[-1, 0]:.2f} m/s {where}"
        drift = np.ptp(sim[tail], axis=0).max()
        if drift > config.settle_fraction * speed:
            return False, f"no steady state after {duration:.0f} s {where}"
    return True, (f"{n}x{n} steady states, rpm {env['rpm'][0]:.0f}..{env['rpm'][1]:.0f}, pitch "
                  f"{np.degrees(env['pitch'][0]):.1f}..{np.degrees(env['pitch'][1]):.1f} deg, "
                  f"{duration:.0f} s")


def validate_model(model: HydroModel, data: IdentificationData, refit=None,
                   config: ValidationConfig | None = None) -> ValidationReport:
    """Open-loop validation of an identified model (see :class:`ValidationConfig`).

    ``refit(train_data) -> HydroModel`` fits the same model on a subset of the blocks
    (for the held-out RMS); without it the held-out RMS is NaN and not checked.
    """
    cfg = config or ValidationConfig()
    speed = data.speed_scale
    limits = (cfg.surge_rms_fraction * speed, cfg.lateral_rms_fraction * speed)
    segment_rms, sims, refs = [], [], []
    for t0, t1 in data.segments:
        sim, ref = _simulate_ranges(model, data, [(t0, t1)])
        if len(sim):
            sims.append(sim)
            refs.append(ref)
            segment_rms.append({"t0": t0, "t1": t1, "rms": list(_rms(sim, ref))})
    in_sample = _rms(np.vstack(sims), np.vstack(refs)) if sims else (float("nan"),) * 3
    held_out = (float("nan"),) * 3
    if refit is not None and cfg.folds >= 2:
        fold, chunk = cv_folds(data, cfg.folds, cfg.blocks_per_fold)
        sims, refs = [], []
        for k in range(cfg.folds):
            ranges = _fold_ranges(data, chunk, np.unique(chunk[fold == k]))
            if not ranges or np.count_nonzero(fold != k) < 12:
                continue
            sim, ref = _simulate_ranges(refit(data.blocks(fold != k)), data, ranges)
            sims.append(sim)
            refs.append(ref)
        if sims:
            held_out = _rms(np.vstack(sims), np.vstack(refs))
    bounded, detail = envelope_boundedness(model, data, cfg)
    reasons = []
    for label, values in (("in-sample", in_sample), ("held-out", held_out)):
        for j, axis in enumerate(AXIS_NAMES):
            limit = limits[0] if j == 0 else limits[1]
            frac = cfg.surge_rms_fraction if j == 0 else cfg.lateral_rms_fraction
            x = values[j]
            if np.isnan(x) and label == "held-out" and refit is None:
                continue
            if not np.isfinite(x) or x > limit:
                reasons.append(f"{label} {axis} RMS {x:.3g} m/s > {limit:.3g} m/s "
                               f"({100 * frac:g} % of the {speed:.3g} m/s median surge)")
    if not bounded:
        reasons.append(f"not bounded over the operating envelope ({detail})")
    samples = data.usage.as_dict() if data.usage else {}
    envelope = data.usage.envelope if data.usage else {}
    return ValidationReport(speed_scale=speed, limits=limits, in_sample_rms=in_sample,
                            held_out_rms=held_out, segment_rms=segment_rms, bounded=bounded,
                            bounded_detail=detail, passed=not reasons, reasons=reasons,
                            config=cfg, samples=samples, envelope=envelope)


# --- identify --------------------------------------------------------------------------------
def identify(mission, method: str = "ls", forgetting: float = 1.0, identify_thrust="auto",
             segments=None, current_terms: bool = False, rate_hz: float | None = None,
             start: HydroModel | None = None, name: str | None = None,
             data: IdentificationData | None = None,
             thrust_tolerance: float | None = None, config: IdentificationConfig | None = None,
             validation: ValidationConfig | None | bool = None) -> IdentificationReport:
    """Identify α, β, γ and X_n from ``mission`` with DVL lock, from the data alone.

    ``method``: "ls" (eq 2.13), "rls" (eq 2.14, Θ0 = 1, forgetting λ) or "pem"
    (eq 2.15, output error started from LS). Every range (RPM, speed, attitude,
    rates) is the run's own (:func:`identification_data`). ``start`` is an optional
    starting point: it supplies the held X_n and the held parameters (α9–α11,
    β8–β10 unless ``current_terms``), which are zero without it. ``segments``: names
    of ``mission.manifest.extra["segments"]`` or (t0, t1) pairs.

    ``identify_thrust``: "auto" (default) identifies X_n when the data excite it
    (:class:`IdentificationConfig`: X_n > 0, relative SE, the VIF of
    :func:`thrust_collinearity`, and the simulated surge of the free fit within
    ``thrust_tolerance`` of the held fit's); True ("force", ``--thrust``) keeps the
    free X_n whenever it is positive and passes the surge check, whatever its SE and
    VIF; False ("hold", ``--no-thrust``) holds it. A held X_n is ``start``'s or, from
    the data alone, the best of :func:`_thrust_profile`; ``report.notes`` say which
    and why. In a quasi-static surge (the Gavia: time constant ≈ 4 ms) the drag terms
    absorb any X_n, so holding it costs nothing in the fit.

    ``validation``: the :class:`ValidationConfig` of :func:`validate_model` (default
    thresholds), or False to skip it; the report and ``model.validation`` carry it.
    """
    if method not in ("ls", "rls", "pem"):
        raise ValueError(f"unknown identification method {method!r} (ls, rls, pem)")
    mode = _thrust_mode(identify_thrust)
    cfg = config or IdentificationConfig()
    overrides = {k: float(v) for k, v in (("rate_hz", rate_hz), ("thrust_tolerance",
                                                                thrust_tolerance)) if v is not None}
    cfg = dataclasses.replace(cfg, **overrides)
    explicit_start = start is not None
    base = start if explicit_start else _neutral_start()
    data = data or identification_data(mission, segments=segments, config=cfg)
    name = name or f"{mission.name}-{method}"
    notes = []

    # The held X_n: the start model's, or the best of the output-error profile.
    profile = []
    if explicit_start:
        held_value, source = start.thrust_coefficient, f"start model {start.name}"
    else:
        held_value, profile = _thrust_profile(data, base, current_terms, False, cfg)
        source = "output-error profile over the surge time constant"
    held_start = base.replace(thrust_coefficient=held_value)
    fit = _linear_fit(data, held_start, method, forgetting, False, current_terms, explicit_start)
    model = _model_from_fit(held_start, fit, data, name)
    decision = ThrustDecision(mode=mode, identified=False, value=held_value, source=source,
                              profile=profile)
    if mode != "hold":
        fit_t = _linear_fit(data, held_start, method, forgetting, True, current_terms,
                            explicit_start)
        model_t = _model_from_fit(held_start, fit_t, data, name)
        x_n, se = fit_t["thrust"], fit_t["thrust_se"]
        decision.free_value, decision.free_se = x_n, se
        decision.relative_se = se / abs(x_n) if x_n != 0 else np.inf
        decision.vif = thrust_collinearity(data, current_terms)
        decision.surge_rms_held = _surge_rms(model, data)
        decision.surge_rms_free = _surge_rms(model_t, data)
        decision.checks = {
            "X_n > 0": x_n > 0,
            "surge fit": decision.surge_rms_free <= (1 + cfg.thrust_tolerance) * decision.surge_rms_held}
        if mode == "auto":
            decision.checks["relative SE"] = decision.relative_se <= cfg.thrust_max_relative_se
            decision.checks["collinearity (VIF)"] = decision.vif <= cfg.thrust_max_vif
        if all(decision.checks.values()):
            fit, model = fit_t, model_t
            decision.identified, decision.value, decision.source = True, x_n, "identified"
        else:
            fit["identifiable"]["thrust_coefficient"] = False
            fit["se"]["thrust_coefficient"] = se
    notes.append(decision.note())
    if fit.get("stability_held"):
        notes.append(f"held at zero (anti-damped the axis inside the fitted range, see "
                     f"_linear_fit): {', '.join(fit['stability_held'])}")
    thrust_free = decision.identified
    if method == "pem":
        model = _pem(model, data, current_terms, thrust_free, fit["identifiable"], fit["se"])
    rms = fit_rms(model, data)
    env = data.usage.envelope
    speeds = np.abs(data.uvw[data.valid, 0])
    model = model.replace(
        velocity_rms=rms, standard_errors=fit["se"],
        description=f"identified from mission {mission.name} by {method}",
        speed_range=(float(np.floor(speeds.min() * 10) / 10), float(np.ceil(speeds.max() * 10) / 10)),
        rpm_range=(float(np.floor(env["rpm"][0])), float(np.ceil(env["rpm"][1]))),
        provenance={"method": method, "forgetting": forgetting, "mission": mission.name,
                    "identify_thrust": mode, "thrust": decision.as_dict(),
                    "start": start.name if explicit_start else None,
                    "current_terms": current_terms,
                    "rate_hz": cfg.rate_hz, "segments": [list(s) for s in data.segments],
                    "n_samples": len(data), "reference": "DVL-pinned IMU body velocity",
                    "notes": notes})

    report_validation = None
    if validation is not False:
        fold_method = "ls" if method == "pem" else method

        def refit(train: IdentificationData) -> HydroModel:
            st = held_start.replace(thrust_coefficient=decision.value)
            f = _linear_fit(train, st, fold_method, forgetting, thrust_free, current_terms,
                            explicit_start)
            return _model_from_fit(st, f, data, name).replace(speed_range=model.speed_range)

        vcfg = validation if isinstance(validation, ValidationConfig) else None
        report_validation = validate_model(model, data, refit, vcfg)
        model = model.replace(validation=report_validation.as_dict())
    return IdentificationReport(model=model, method=method, standard_errors=fit["se"],
                                identifiable=fit["identifiable"], fit_rms=rms,
                                acceleration_rms=tuple(fit["acc_rms"]), condition=fit["condition"],
                                n_samples=len(data), segments=data.segments,
                                held=tuple(fit["held"]), notes=tuple(notes),
                                usage=data.usage, thrust=decision, validation=report_validation)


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
class PoorFitError(AuvgraphError):
    """An identified model failed its validation (exit 2, nothing written)."""


def run_identify(args) -> int:
    """``auvgraph identify``: identify (or with --calibrate, calibrate) and write the model.

    Prints the parameters, their standard errors, the data used and left out and the
    validation. A model that fails its validation (:class:`ValidationConfig`) is not
    written: :class:`PoorFitError` (exit 2, one line) unless ``--accept-poor-fit``,
    which writes it with the failed figures in its ``validation`` field.
    ``args.segments`` (``--segments run1,run2``) restricts the data to named manifest
    segments; ``--start BASE.json`` is an optional starting point; ``--thrust`` /
    ``--no-thrust`` force or hold the thrust coefficient (default: identified where
    the data excite it).
    """
    from auvgraph.io.mission import load_mission
    from auvgraph.model.modelfile import load_model, save_model

    out = args.out
    if out.exists() and not getattr(args, "force", False):
        raise ModelFileError(out, "already exists; pass --force to replace it")
    start = getattr(args, "start", None)
    start = load_model(start) if start is not None else None
    mission = load_mission(args.mission)
    if getattr(args, "calibrate", None) is not None:
        from auvgraph.model.calibration import calibrate

        base = load_model(args.calibrate)
        report = calibrate(base, mission, forgetting=args.forgetting,
                           segments=getattr(args, "segments", None))
        print(report.text())
        save_model(report.model, out)
        print(f"wrote {out}", file=sys.stderr)
        return 0
    mode = getattr(args, "thrust_mode", None)
    if mode is None:
        mode = "force" if getattr(args, "thrust", False) else "auto"
    report = identify(mission, method=args.method, forgetting=args.forgetting,
                      identify_thrust=mode, segments=getattr(args, "segments", None), start=start)
    print(report.text())
    model = report.model
    if report.validation is not None and not report.validation.passed:
        if not getattr(args, "accept_poor_fit", False):
            raise PoorFitError(report.validation.refusal())
        report.validation.accepted_poor_fit = True
        model = model.replace(validation=report.validation.as_dict())
        print(f"warning: {'; '.join(report.validation.reasons)}; written anyway "
              "(--accept-poor-fit)", file=sys.stderr)
    save_model(model, out)
    print(f"wrote {out}", file=sys.stderr)
    return 0


__all__ = ["DataUsage", "IdentificationConfig", "IdentificationData", "IdentificationReport",
           "PoorFitError", "RecursiveLeastSquares", "ThrustDecision", "ValidationConfig",
           "ValidationReport", "column_scale", "predicted_velocity", "thrust_collinearity",
           "validate_model",
           "fit_rms", "identification_data", "identify", "least_squares_fit",
           "reference_body_velocity", "run_identify"]
