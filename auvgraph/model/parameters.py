"""The parameter set of the 3-DOF hydrodynamic model (thesis §2.3, eqs 2.9–2.11, 5.1–5.3).

Body axes (FRD), velocities relative to the water, SI units::

    u̇ = α1 ṙ + α2 q̇ + α3 sinθ + α4 u³ + α5 u|u| + α6 u + α7 w q + α8 v r
        + α9 ψ|ψ| + α10 ψ + α11 + X_n RPM|RPM|                       (2.9)
    v̇ = β1 ṙ + β2 ṗ + β3 v|v| + β4 v + β5 p + β6 q + β7 r
        + β8 ψ|ψ| + β9 ψ + β10                                        (2.10)
    ẇ = γ1 q̇ + γ2 w|w| + γ3 w + γ4 q + γ5 r + γ6                      (2.11)

``alpha[0]`` is α1, ..., ``alpha[10]`` is α11; likewise ``beta[0..9]`` and
``gamma[0..5]``. ψ is the yaw (heading) wrapped to (−π, π]. Thrust is written
``X_n RPM|RPM|`` so that a negative RPM (e-brake) brakes; for RPM > 0 it is the
thesis' ``X_n RPM²``.

The thrust-scaling decision
---------------------------
Taken literally, α4–α6 of Table 5.3 with the published ``X_n = 95e-6``
(Thorgilsson 2006, eq 5.1) settle at only 0.82 m/s at 700 RPM, while the thesis
reports ≈ 2.04 m/s at 700 RPM and 1.43–2.46 m/s over 525–825 RPM (§4.3.2, §5.2).
The published parameter set therefore carries a scaling the text does not state.
:func:`auvgraph.model.modelfile.gavia_baseline` keeps α, β, γ of Table 5.3 and
uses an *effective* thrust coefficient chosen so that the level steady surge at
700 RPM is 2.04 m/s:

    X_n,eff = −(α4 u³ + α5 u² + α6 u) / RPM²  at u = 2.04, RPM = 700
            = 232.558 / 490000 = 4.7461e-4  (m/s² per RPM²)

With that value the level steady surge is 1.52 m/s at 525 RPM and 2.39 m/s at
825 RPM (1.28 at 450, 2.79 at 975) (checked in ``tests/test_model_hydrodynamics.py``), inside the thesis'
1.43–2.46 m/s band. The published 95e-6 is kept in the baseline's description.

Sway stability
--------------
With β3 > 0 and β4 < 0 the sway damping ``β3 v|v| + β4 v`` changes sign at
|v| = −β4/β3 = 0.82 m/s: beyond it the fitted model is unstable. The fit is only
meaningful inside the range it was identified on, so the quadratic terms v|v| and
w|w| are evaluated with v and w saturated at ``lateral_limit`` (0.5 m/s by
default): beyond it the damping is the linear term plus a constant, which is
stable whenever β4 < 0 (γ3 < 0). The surge state is clipped to
``speed_range`` widened by 1 m/s on each side in the integrator (when the model
has a ``speed_range``).

No vehicle constant lives here: the ranges default to None (unknown); an
identified model takes them from its identification run, and the Gavia baseline's
450–975 RPM and 0–2.8 m/s are in its model file (``auvgraph/model/data/``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

N_ALPHA, N_BETA, N_GAMMA = 11, 10, 6

#: Thesis names of the parameters, in array order (used by the model file and reports).
ALPHA_NAMES = tuple(f"alpha{i}" for i in range(1, N_ALPHA + 1))
BETA_NAMES = tuple(f"beta{i}" for i in range(1, N_BETA + 1))
GAMMA_NAMES = tuple(f"gamma{i}" for i in range(1, N_GAMMA + 1))
AXIS_NAMES = ("surge", "sway", "heave")
AXIS_PARAMETERS = {"surge": ALPHA_NAMES, "sway": BETA_NAMES, "heave": GAMMA_NAMES}


@dataclass(frozen=True)
class HydroModel:
    """One parameter set of the 3-DOF model of eqs 2.9–2.11 (see the module docstring).

    Attributes
    ----------
    alpha, beta, gamma:
        α1..α11, β1..β10, γ1..γ6 (thesis Table 2.2 order), as tuples of floats.
    thrust_coefficient:
        X_n in m/s² per RPM² (thrust acceleration ``X_n RPM|RPM|``).
    rpm_range:
        RPM range (min, max) the model was fitted on, from the identification run
        itself (the Gavia baseline file says 450–975); None when unknown.
    speed_range:
        Surge speed range (min, max, m/s) the model was fitted on; None when unknown
        (the integrator then does not clip the surge).
    lateral_limit:
        |v|, |w| (m/s) beyond which the quadratic terms v|v|, w|w| are saturated.
    velocity_rms:
        Fit RMS of u, v, w (m/s) against the reference; the smoothers use it as the
        model's velocity noise. None when unknown.
    standard_errors:
        ``{"alpha1": se, ...}`` standard errors of the identified parameters, or None.
    provenance:
        Free-form dict describing how the set was obtained (method, mission, ...).
    validation:
        The identification's validation figures (in-sample and held-out RMS per axis,
        boundedness over the operating envelope, samples used and left out; see
        :mod:`auvgraph.model.identification`), or None (models not identified here).
    """

    alpha: tuple
    beta: tuple
    gamma: tuple
    thrust_coefficient: float
    rpm_range: tuple | None = None
    speed_range: tuple | None = None
    name: str = "unnamed"
    description: str = ""
    velocity_rms: tuple | None = None
    standard_errors: dict | None = None
    lateral_limit: float = 0.5
    provenance: dict | None = None
    validation: dict | None = None

    def __post_init__(self) -> None:
        for attr, n in (("alpha", N_ALPHA), ("beta", N_BETA), ("gamma", N_GAMMA)):
            values = tuple(float(x) for x in getattr(self, attr))
            if len(values) != n:
                raise ValueError(f"HydroModel.{attr} needs {n} values, got {len(values)}")
            object.__setattr__(self, attr, values)
        object.__setattr__(self, "thrust_coefficient", float(self.thrust_coefficient))
        for attr in ("rpm_range", "speed_range"):
            value = getattr(self, attr)
            if value is not None:
                value = tuple(float(x) for x in value)
                if len(value) != 2:
                    raise ValueError(f"HydroModel.{attr} needs (min, max), got {value!r}")
                object.__setattr__(self, attr, value)
        if self.velocity_rms is not None:
            object.__setattr__(self, "velocity_rms", tuple(float(x) for x in self.velocity_rms))

    @property
    def fitted_top_speed(self) -> float:
        """The top surge speed of the identification data (m/s): ``speed_range[1]``, 0 when the
        model file does not record it (``speed_range`` is optional, docs/model.md)."""
        return float(self.speed_range[1]) if self.speed_range is not None else 0.0

    # --- array views -------------------------------------------------------------
    @property
    def alpha_array(self) -> np.ndarray:
        return np.asarray(self.alpha, dtype=float)

    @property
    def beta_array(self) -> np.ndarray:
        return np.asarray(self.beta, dtype=float)

    @property
    def gamma_array(self) -> np.ndarray:
        return np.asarray(self.gamma, dtype=float)

    def axis_parameters(self, axis: str) -> np.ndarray:
        """Θ of one axis ("surge", "sway" or "heave") as an array (Table 2.2)."""
        return {"surge": self.alpha_array, "sway": self.beta_array,
                "heave": self.gamma_array}[axis]

    def parameter_dict(self) -> dict[str, float]:
        """``{"alpha1": .., ..., "gamma6": .., "thrust_coefficient": ..}``."""
        out = dict(zip(ALPHA_NAMES, self.alpha))
        out.update(zip(BETA_NAMES, self.beta))
        out.update(zip(GAMMA_NAMES, self.gamma))
        out["thrust_coefficient"] = self.thrust_coefficient
        return out

    def replace(self, **changes) -> "HydroModel":
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def with_axis(self, axis: str, theta) -> "HydroModel":
        """A copy with the Θ of one axis replaced."""
        field = {"surge": "alpha", "sway": "beta", "heave": "gamma"}[axis]
        return self.replace(**{field: tuple(np.asarray(theta, dtype=float))})

    def with_parameters(self, **named: float) -> "HydroModel":
        """A copy with parameters changed by thesis name, e.g. ``with_parameters(alpha11=-1.9)``."""
        alpha, beta, gamma = list(self.alpha), list(self.beta), list(self.gamma)
        thrust = self.thrust_coefficient
        for key, value in named.items():
            if key == "thrust_coefficient":
                thrust = float(value)
            elif key in ALPHA_NAMES:
                alpha[ALPHA_NAMES.index(key)] = float(value)
            elif key in BETA_NAMES:
                beta[BETA_NAMES.index(key)] = float(value)
            elif key in GAMMA_NAMES:
                gamma[GAMMA_NAMES.index(key)] = float(value)
            else:
                raise KeyError(f"unknown model parameter {key!r}")
        return self.replace(alpha=tuple(alpha), beta=tuple(beta), gamma=tuple(gamma),
                            thrust_coefficient=thrust)
