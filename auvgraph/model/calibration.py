"""Field calibration of a baseline model (thesis §2.5.2, eqs 2.16–2.17) and its
real-time form with a forgetting factor (§2.6).

The baseline's prediction F (the right-hand side of eqs 2.9–2.11 with the baseline
Θ, at the reference velocity) is taken from the measured acceleration and the rest
is fitted by recursive least squares on a reduced parameter set:

    y(t) − F = H_alt(t) Θ_alteration                                    (2.16)
    Θ_calibrated = Θ_baseline + Θ_alteration                            (2.17)

The mass and hydrostatic terms α1–α3, β1–β2, γ1 are held (same vehicle, same
configuration); the current and static-force terms α9–α11, β8–β10 are added. So
Θ_alt is α4..α11 (surge), β3..β10 (sway), γ2..γ6 (heave). The alteration starts
at zero (no correction). RLS runs on regressor columns scaled to unit size (the larger of
their RMS over the calibration data and the nominal Gavia size ``NOMINAL_SCALE``; the
nominal size alone in real time)
with P0 = p0·I, p0 = 1: a weak prior that the correction is small. It is negligible
in every direction the data excites (weight 1 against N samples) but keeps the
collinear ones from wandering: on a straight run at constant RPM, u³, u|u|, u and 1
are almost the same column, and an unregularised fit bends the drag curve until the
surge has a second, unstable equilibrium.

As in identification, the calibrated model saturates v|v| and w|w| beyond 1.5 × the
largest |v|, |w| of the calibration data (``fitted_lateral_limit``).

The reference velocity and y are those of :mod:`auvgraph.model.identification`
(DVL-pinned IMU velocity, block means at ``rate_hz``). The DVL measures velocity
over ground, so in a current the calibrated model absorbs the current's effect as
forces (the thesis' reading of α9–α11, β8–β10). ``segments`` names the runs used
(``mission.manifest.extra["segments"]``, e.g. ``["run1", "run2", "run3", "run4"]``).

Real time (:class:`RealTimeCalibration`): the same RLS with forgetting factor
λ = 1 − 1/T0 (T0 in samples: at the default 1 Hz sample rate λ = 0.95 and 0.90 are
the thesis' 20 s and 10 s) updated one sample at a time. With λ < 1 the covariance
grows without bound in directions the data does not excite (e.g. ψ|ψ|, ψ and 1 on a
straight run); its eigenvalues are clipped at ``p_max`` = 10·p0 (anti-windup), which
leaves the gain in the excited directions alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvgraph.model.hydrodynamics import regressors
from auvgraph.model.identification import (
    IdentificationData,
    RecursiveLeastSquares,
    fit_rms,
    fitted_lateral_limit,
    identification_data,
    least_squares_fit,
)
from auvgraph.model.parameters import AXIS_NAMES, AXIS_PARAMETERS, HydroModel

#: Indices of the alteration parameters per axis (0-based: alpha[3] is α4).
ALTERATION = {"surge": (3, 4, 5, 6, 7, 8, 9, 10), "sway": (2, 3, 4, 5, 6, 7, 8, 9),
              "heave": (1, 2, 3, 4, 5)}

#: Typical size of each alteration regressor for the Gavia (u ≈ 2 m/s, |v|, |w| ≈ 0.05
#: m/s, rates ≈ 0.05 rad/s, |ψ| ≈ 1.5 rad), used to scale the real-time RLS.
NOMINAL_SCALE = {
    "surge": (8.0, 4.0, 2.0, 0.0025, 0.0025, 2.0, 1.5, 1.0),   # u³ u|u| u wq vr ψ|ψ| ψ 1
    "sway": (0.0025, 0.05, 0.05, 0.05, 0.05, 2.0, 1.5, 1.0),  # v|v| v p q r ψ|ψ| ψ 1
    "heave": (0.0025, 0.05, 0.05, 0.05, 1.0),                   # w|w| w q r 1
}


def alteration_problem(baseline: HydroModel, data: IdentificationData, axis: str):
    """(H_alt, y − F) of one axis (eq 2.16) from block-averaged identification data."""
    j = AXIS_NAMES.index(axis)
    H = data.h[j]
    y = data.acc[:, j].copy()
    if axis == "surge":
        y -= baseline.thrust_coefficient * data.thrust
    residual = y - H @ baseline.axis_parameters(axis)
    return H[:, list(ALTERATION[axis])], residual


def apply_alteration(baseline: HydroModel, alteration: dict, name: str | None = None,
                     description: str | None = None) -> HydroModel:
    """Θ_calibrated = Θ_baseline + Θ_alteration (eq 2.17); ``alteration[axis]`` arrays."""
    model = baseline
    for axis in AXIS_NAMES:
        theta = np.array(baseline.axis_parameters(axis))
        theta[list(ALTERATION[axis])] += np.asarray(alteration[axis], dtype=float)
        model = model.with_axis(axis, theta)
    return model.replace(name=name or f"{baseline.name}-calibrated",
                         description=description or f"{baseline.name} calibrated (eqs 2.16–2.17)")


@dataclass
class CalibrationReport:
    """Result of :func:`calibrate`: the calibrated model and its alteration.

    ``fit_rms_baseline`` and ``fit_rms`` are the (u, v, w) RMS (m/s) of the simulated
    minus the reference velocity over the calibration segments, before and after.
    """

    model: HydroModel
    baseline: HydroModel
    alteration: dict
    standard_errors: dict
    fit_rms_baseline: tuple
    fit_rms: tuple
    n_samples: int
    segments: list
    forgetting: float

    @property
    def method(self) -> str:
        return "calibration"

    def text(self) -> str:
        lines = [f"calibrated {self.baseline.name} -> {self.model.name}: RLS λ = {self.forgetting:g}, "
                 f"{self.n_samples} samples in {len(self.segments)} segment(s)"]
        params = self.model.parameter_dict()
        base = self.baseline.parameter_dict()
        for j, axis in enumerate(AXIS_NAMES):
            lines.append(f"{axis}: fit RMS {self.fit_rms_baseline[j]:.4f} -> {self.fit_rms[j]:.4f} m/s")
            for k in ALTERATION[axis]:
                n = AXIS_PARAMETERS[axis][k]
                lines.append(f"  {n:<8s} {base[n]: .6g} -> {params[n]: .6g}  "
                             f"± {self.standard_errors.get(n, float('nan')):.3g}")
        return "\n".join(lines)


def calibrate(baseline: HydroModel, mission, segments=None, forgetting: float = 1.0,
              rate_hz: float = 10.0, p0: float = 1.0,
              data: IdentificationData | None = None) -> CalibrationReport:
    """Calibrate ``baseline`` on ``mission`` (eqs 2.16–2.17) by RLS with forgetting λ.

    ``segments``: manifest segment names or (t0, t1) pairs (default: all valid data).
    Standard errors are those of the batch LS solution of the same problem.
    """
    data = data or identification_data(mission, baseline, rate_hz, segments)
    alteration, ses = {}, {}
    for axis in AXIS_NAMES:
        H, y = alteration_problem(baseline, data, axis)
        scale = np.maximum(np.sqrt(np.mean(H ** 2, axis=0)), NOMINAL_SCALE[axis])
        rls = RecursiveLeastSquares(H.shape[1], forgetting, theta0=np.zeros(H.shape[1]), p0=p0)
        alteration[axis] = rls.run(H / scale, y)[-1] / scale
        _, cov, _, _ = least_squares_fit(H, y)
        for k, se in zip(ALTERATION[axis], np.sqrt(np.abs(np.diag(cov)))):
            ses[AXIS_PARAMETERS[axis][k]] = float(se)
    model = apply_alteration(baseline, alteration,
                             description=f"{baseline.name} calibrated on mission {mission.name} "
                                         f"(RLS, forgetting {forgetting:g}; eqs 2.16–2.17)")
    model = model.replace(lateral_limit=fitted_lateral_limit(data))
    before = fit_rms(baseline, data)
    after = fit_rms(model, data)
    model = model.replace(
        velocity_rms=after, standard_errors=ses,
        provenance={"method": "calibration", "baseline": baseline.name, "mission": mission.name,
                    "forgetting": forgetting, "rate_hz": rate_hz,
                    "segments": [list(s) for s in data.segments],
                    "alteration": {a: [float(x) for x in v] for a, v in alteration.items()}})
    return CalibrationReport(model=model, baseline=baseline, alteration=alteration,
                             standard_errors=ses, fit_rms_baseline=before, fit_rms=after,
                             n_samples=len(data), segments=data.segments, forgetting=forgetting)


class RealTimeCalibration:
    """Sample-by-sample calibration with forgetting factor λ (thesis §2.6).

    ``update(uvw, uvw_dot, inputs)`` takes one reference velocity (u, v, w), its
    acceleration (m/s², body axes) and one sample of the model inputs (a mapping with
    rpm, pitch, yaw, p, q, r, p_dot, q_dot, r_dot) and returns the current calibrated
    model; ``update_regressors`` does the same from precomputed rows. Regressors are
    divided by ``scale`` (default ``NOMINAL_SCALE``) and P0 = p0·I in those units; see
    the module docstring for the anti-windup bound.
    """

    def __init__(self, baseline: HydroModel, forgetting: float = 0.95, p0: float = 1.0,
                 scale: dict | None = None, p_max: float | None = None):
        self.baseline = baseline
        self.p0 = float(p0)
        self.p_max = 10.0 * self.p0 if p_max is None else float(p_max)
        self.scale = {axis: np.asarray((scale or NOMINAL_SCALE)[axis], dtype=float)
                      for axis in ALTERATION}
        self.rls = {axis: RecursiveLeastSquares(len(idx), forgetting, theta0=np.zeros(len(idx)),
                                                p0=p0)
                    for axis, idx in ALTERATION.items()}

    @property
    def alteration(self) -> dict:
        return {axis: rls.theta / self.scale[axis] for axis, rls in self.rls.items()}

    @property
    def model(self) -> HydroModel:
        return apply_alteration(self.baseline, self.alteration,
                                name=f"{self.baseline.name}-realtime")

    def update_regressors(self, h_rows, acc, thrust_regressor: float) -> dict:
        """One RLS step per axis from full Table 2.2 rows ``h_rows`` = (h_u, h_v, h_w),
        the measured accelerations ``acc`` (3,) and RPM|RPM|; returns the alteration."""
        for j, axis in enumerate(AXIS_NAMES):
            h = np.asarray(h_rows[j], dtype=float)
            y = float(acc[j])
            if axis == "surge":
                y -= self.baseline.thrust_coefficient * thrust_regressor
            y -= h @ self.baseline.axis_parameters(axis)
            rls = self.rls[axis]
            rls.update(h[list(ALTERATION[axis])] / self.scale[axis], y)
            if np.max(np.diag(rls.P)) > self.p_max:
                values, vectors = np.linalg.eigh(rls.P)
                rls.P = (vectors * np.minimum(values, self.p_max)) @ vectors.T
        return self.alteration

    def update(self, uvw, uvw_dot, inputs) -> HydroModel:
        h_u, h_v, h_w = regressors(np.asarray(uvw, dtype=float)[None, :], inputs)
        rpm = float(np.asarray(inputs["rpm"] if isinstance(inputs, dict) else inputs.rpm).ravel()[0])
        self.update_regressors((h_u[0], h_v[0], h_w[0]), uvw_dot, rpm * abs(rpm))
        return self.model

    def run(self, data: IdentificationData) -> dict:
        """Feed every block of ``data``; return the per-axis (N, n) alteration history and
        the (N, 3) predicted accelerations of the model *before* each update."""
        n = len(data)
        history = {axis: np.empty((n, len(idx))) for axis, idx in ALTERATION.items()}
        predicted = np.empty((n, 3))
        for k in range(n):
            rows = (data.h[0][k], data.h[1][k], data.h[2][k])
            for j, axis in enumerate(AXIS_NAMES):
                theta = np.array(self.baseline.axis_parameters(axis))
                theta[list(ALTERATION[axis])] += self.rls[axis].theta / self.scale[axis]
                predicted[k, j] = rows[j] @ theta
            predicted[k, 0] += self.baseline.thrust_coefficient * data.thrust[k]
            self.update_regressors(rows, data.acc[k], data.thrust[k])
            for axis in AXIS_NAMES:
                history[axis][k] = self.rls[axis].theta / self.scale[axis]
        return {"alteration": history, "predicted_acceleration": predicted}


__all__ = ["ALTERATION", "NOMINAL_SCALE", "CalibrationReport", "RealTimeCalibration", "alteration_problem",
           "apply_alteration", "calibrate"]
