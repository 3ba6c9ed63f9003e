"""Model files (format ``auvgraph-model/1``) and the shipped Gavia baseline.

A model file is one JSON object::

    {"format": "auvgraph-model/1",
     "name": "gavia-baseline",
     "description": "...",
     "alpha": [α1, ..., α11],          (11 numbers, thesis order)
     "beta":  [β1, ..., β10],          (10 numbers)
     "gamma": [γ1, ..., γ6],           (6 numbers)
     "thrust_coefficient": X_n,        (m/s² per RPM²; thrust X_n RPM|RPM|)
     "rpm_range": [450.0, 975.0],
     "speed_range": [0.0, 2.8],        (surge range of the fit, m/s)
     "lateral_limit": 0.5,             (optional; |v|, |w| saturation of v|v|, w|w|)
     "velocity_rms": [u, v, w] | null, (fit RMS, m/s)
     "standard_errors": {"alpha1": se, ...} | null,
     "provenance": {...} | null}       (how the set was identified)

Parameters are stored as arrays by thesis name (``alpha[0]`` is α1). Files are
written atomically (temp file beside, then rename) with sorted keys and ``repr``
floats, so the same model gives the same bytes.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

from auvgraph.errors import ModelFileError
from auvgraph.model.parameters import N_ALPHA, N_BETA, N_GAMMA, HydroModel

MODEL_FORMAT = "auvgraph-model/1"

#: Published thrust coefficient of the Gavia (Thorgilsson 2006; thesis eq 5.1).
PUBLISHED_THRUST_COEFFICIENT = 95e-6

#: Table 5.3 / Table 2.3 (RLS, ID manoeuvre 1). α9–α11 and β8–β10 are zero in the baseline.
BASELINE_ALPHA = (0.5294, 0.0909, -2.5098, -8.5937, -22.3129, -32.7171, -7.1061, -13.5405,
                  0.0, 0.0, 0.0)
BASELINE_BETA = (0.0133, 0.0029, 0.0444, -0.0364, 0.0005, -0.0001, 0.0008, 0.0, 0.0, 0.0)
BASELINE_GAMMA = (-0.0059, -0.0138, -0.0347, -0.0011, 0.0001, 0.0016)

#: Table 2.5, the Lake Ohau calibrated set (for reference and tests).
OHAU_CALIBRATED_ALPHA = (0.5294, 0.0909, -2.5098, -8.4707, -22.1499, -31.7411, -6.7996,
                         -12.7575, 0.0001, -1.0225, -1.8920)
OHAU_CALIBRATED_BETA = (0.0133, 0.0029, 0.0415, -0.0603, 0.0007, 0.0001, 0.0009, 0.0,
                        -0.6001, 1.0064)
OHAU_CALIBRATED_GAMMA = (-0.0059, -0.0283, -0.0390, -0.0103, -0.0001, 0.0003)

#: Level steady surge the thesis reports at 700 RPM (§4.3.2), used for X_n,eff.
REFERENCE_RPM, REFERENCE_SURGE = 700.0, 2.04


def effective_thrust_coefficient(alpha=BASELINE_ALPHA, rpm: float = REFERENCE_RPM,
                                 surge: float = REFERENCE_SURGE) -> float:
    """X_n that makes ``surge`` the level steady speed at ``rpm`` with the drag α4–α6.

    0 = α4 u³ + α5 u|u| + α6 u + X_n RPM²  ⇒  X_n = −(α4 u³ + α5 u|u| + α6 u) / RPM²
    (eq 2.9 with ṙ = q̇ = θ = v = w = 0). For Table 5.3 this is 4.7461e-4.
    """
    u = float(surge)
    drag = alpha[3] * u ** 3 + alpha[4] * u * abs(u) + alpha[5] * u
    return -drag / float(rpm) ** 2


def gavia_baseline() -> HydroModel:
    """The Gavia baseline of Table 5.3 with the effective thrust coefficient.

    α, β, γ are those of Table 5.3 (RLS, ID manoeuvre 1); X_n is
    :func:`effective_thrust_coefficient` (≈ 4.746e-4, level steady surge 2.04 m/s at
    700 RPM) instead of the published 95e-6, which with these drag terms would give
    0.82 m/s (see :mod:`auvgraph.model.parameters`). velocity_rms is Table 2.4
    (RLS, ID manoeuvre 1): 0.13, 0.03, 0.02 m/s.
    """
    x_n = effective_thrust_coefficient()
    return HydroModel(
        alpha=BASELINE_ALPHA, beta=BASELINE_BETA, gamma=BASELINE_GAMMA,
        thrust_coefficient=x_n, rpm_range=(450.0, 975.0), speed_range=(0.0, 2.8),
        name="gavia-baseline",
        description=("Gavia AUV baseline, thesis Table 5.3 / Table 2.3 (RLS, ID manoeuvre 1, "
                     "Lake Trevallyn). Published thrust coefficient X_n = 95e-6 (Thorgilsson "
                     f"2006) replaced by the effective X_n = {x_n:.4e} so that the level steady "
                     "surge at 700 RPM is 2.04 m/s as reported in the thesis (§4.3.2)."),
        velocity_rms=(0.13, 0.03, 0.02), standard_errors=None,
        provenance={"source": "thesis Table 5.3", "method": "rls", "forgetting": 1.0,
                    "published_thrust_coefficient": PUBLISHED_THRUST_COEFFICIENT,
                    "thrust_coefficient_rule": "level steady surge 2.04 m/s at 700 RPM"},
    )


def ohau_calibrated() -> HydroModel:
    """The Lake Ohau calibrated set of Table 2.5, with the baseline's effective X_n."""
    base = gavia_baseline()
    return base.replace(alpha=OHAU_CALIBRATED_ALPHA, beta=OHAU_CALIBRATED_BETA,
                        gamma=OHAU_CALIBRATED_GAMMA, name="gavia-ohau-calibrated",
                        description="Gavia AUV calibrated for Lake Ohau, thesis Table 2.5 "
                                    "(effective thrust coefficient as the baseline).",
                        velocity_rms=(0.04, 0.01, 0.01),
                        provenance={"source": "thesis Table 2.5", "method": "calibration"})


# --- JSON --------------------------------------------------------------------------------
def model_to_dict(model: HydroModel) -> dict:
    """The JSON object of a model file (see the module docstring)."""
    return {
        "format": MODEL_FORMAT,
        "name": model.name,
        "description": model.description,
        "alpha": list(model.alpha),
        "beta": list(model.beta),
        "gamma": list(model.gamma),
        "thrust_coefficient": model.thrust_coefficient,
        "rpm_range": list(model.rpm_range),
        "speed_range": list(model.speed_range),
        "lateral_limit": float(model.lateral_limit),
        "velocity_rms": None if model.velocity_rms is None else list(model.velocity_rms),
        "standard_errors": (None if model.standard_errors is None
                            else {k: float(v) for k, v in model.standard_errors.items()}),
        "provenance": model.provenance,
    }


def _numbers(path, data: dict, key: str, count: int | None) -> tuple:
    values = data.get(key)
    if not isinstance(values, list) or (count is not None and len(values) != count):
        expected = f"a list of {count} numbers" if count is not None else "a list of numbers"
        raise ModelFileError(path, f"'{key}' must be {expected}, got {values!r:.60}")
    out = []
    for x in values:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ModelFileError(path, f"'{key}' holds a non-finite or non-numeric value {x!r}")
        out.append(float(x))
    return tuple(out)


def _number(path, data: dict, key: str, default=None) -> float:
    x = data.get(key, default)
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ModelFileError(path, f"'{key}' must be a finite number, got {x!r:.60}")
    return float(x)


def model_from_dict(data: dict, path: str | Path = "<model>") -> HydroModel:
    """Validate a model-file object and build the :class:`HydroModel`."""
    if not isinstance(data, dict):
        raise ModelFileError(path, "the file must hold one JSON object")
    if data.get("format") != MODEL_FORMAT:
        raise ModelFileError(path, f"'format' must be \"{MODEL_FORMAT}\", "
                                   f"got {data.get('format')!r:.60}")
    alpha = _numbers(path, data, "alpha", N_ALPHA)
    beta = _numbers(path, data, "beta", N_BETA)
    gamma = _numbers(path, data, "gamma", N_GAMMA)
    thrust = _number(path, data, "thrust_coefficient")
    rpm_range = _numbers(path, data, "rpm_range", 2) if "rpm_range" in data else (450.0, 975.0)
    speed_range = _numbers(path, data, "speed_range", 2) if "speed_range" in data else (0.0, 2.8)
    lateral = _number(path, data, "lateral_limit", 0.5)
    if lateral <= 0:
        raise ModelFileError(path, f"'lateral_limit' must be positive, got {lateral!r}")
    rms = data.get("velocity_rms")
    if rms is not None:
        rms = _numbers(path, data, "velocity_rms", 3)
    ses = data.get("standard_errors")
    if ses is not None:
        if not isinstance(ses, dict):
            raise ModelFileError(path, "'standard_errors' must be an object of name: number")
        ses = {str(k): float(v) if isinstance(v, (int, float)) else float("nan")
               for k, v in ses.items()}
    provenance = data.get("provenance")
    if provenance is not None and not isinstance(provenance, dict):
        raise ModelFileError(path, "'provenance' must be a JSON object or null")
    name = data.get("name", Path(str(path)).stem)
    description = data.get("description", "")
    if not isinstance(name, str) or not isinstance(description, str):
        raise ModelFileError(path, "'name' and 'description' must be strings")
    return HydroModel(alpha=alpha, beta=beta, gamma=gamma, thrust_coefficient=thrust,
                      rpm_range=rpm_range, speed_range=speed_range, name=name,
                      description=description, velocity_rms=rms, standard_errors=ses,
                      lateral_limit=lateral, provenance=provenance)


def load_model(path: str | Path) -> HydroModel:
    """Read a model file; raise :class:`ModelFileError` with one sentence on any problem."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(path, "model file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(path, f"cannot read the model file ({exc.__class__.__name__})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(path, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None
    return model_from_dict(data, path)


def _jsonable(value):
    """Make numpy scalars / arrays / tuples in provenance plain JSON."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return _jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def save_model(model: HydroModel, path: str | Path) -> Path:
    """Write ``model`` to ``path`` atomically, deterministic bytes; return the path."""
    path = Path(path)
    text = json.dumps(_jsonable(model_to_dict(model)), indent=2, sort_keys=True) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
