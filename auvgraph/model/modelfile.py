"""Model files (format ``auvgraph-model/1``) and the shipped Gavia baseline.

The Gavia baseline (Table 5.3 with the effective thrust coefficient) and the Lake
Ohau calibrated set (Table 2.5) are model files in ``auvgraph/model/data/``; no
vehicle constant is written in code (the names ``BASELINE_ALPHA`` etc. are read
from those files).

A model file is one JSON object::

    {"format": "auvgraph-model/1",
     "name": "gavia-baseline",
     "description": "...",
     "alpha": [α1, ..., α11],          (11 numbers, thesis order)
     "beta":  [β1, ..., β10],          (10 numbers)
     "gamma": [γ1, ..., γ6],           (6 numbers)
     "thrust_coefficient": X_n,        (m/s² per RPM²; thrust X_n RPM|RPM|)
     "rpm_range": [min, max],          (optional; RPM range of the fit)
     "speed_range": [min, max],        (optional; surge range of the fit, m/s)
     "lateral_limit": 0.5,             (optional; |v|, |w| saturation of v|v|, w|w|)
     "velocity_rms": [u, v, w] | null, (fit RMS, m/s)
     "standard_errors": {"alpha1": se, ...} | null,
     "provenance": {...} | null,       (how the set was identified)
     "validation": {...}}              (optional; the identification's validation)

``rpm_range`` and ``speed_range`` are written when known and omitted otherwise (a
file without them loads with None: no range known). ``validation`` (written by
``auvgraph identify``) holds::

    {"thresholds": {...},              (the ValidationConfig used, and the m/s limits)
     "speed_scale": m/s,               (median surge speed of the run)
     "in_sample_rms": [u, v, w],       (open loop over every segment of the run, m/s)
     "held_out_rms": [u, v, w],        (cross-validation: each time fold simulated
                                        with the model fitted on the other folds)
     "segment_rms": [{"t0", "t1", "rms": [u, v, w]}, ...],
     "bounded": true | false,          (steady states over the RPM × pitch envelope)
     "envelope": {"rpm": [lo, hi], "pitch": [lo, hi], ...},
     "samples": {"total", "used", "left_out": {reason: count}, "spikes_replaced"},
     "passed": true | false, "reasons": [...], "accepted_poor_fit": bool}

Unknown keys are ignored by the loader, so files with ``validation`` load with
older versions of the loader too.

Parameters are stored as arrays by thesis name (``alpha[0]`` is α1). Files are
written atomically (temp file beside, then rename) with sorted keys and ``repr``
floats, so the same model gives the same bytes.
"""

from __future__ import annotations

import copy
import functools
import importlib.resources
import json
import math
import os
import tempfile
from pathlib import Path

from auvgraph.errors import ModelFileError
from auvgraph.model.parameters import N_ALPHA, N_BETA, N_GAMMA, HydroModel

MODEL_FORMAT = "auvgraph-model/1"

# --- JSON --------------------------------------------------------------------------------
def model_to_dict(model: HydroModel) -> dict:
    """The JSON object of a model file (see the module docstring)."""
    out = {
        "format": MODEL_FORMAT,
        "name": model.name,
        "description": model.description,
        "alpha": list(model.alpha),
        "beta": list(model.beta),
        "gamma": list(model.gamma),
        "thrust_coefficient": model.thrust_coefficient,
        "lateral_limit": float(model.lateral_limit),
        "velocity_rms": None if model.velocity_rms is None else list(model.velocity_rms),
        "standard_errors": (None if model.standard_errors is None
                            else {k: float(v) for k, v in model.standard_errors.items()}),
        "provenance": model.provenance,
    }
    for key in ("rpm_range", "speed_range"):
        if getattr(model, key) is not None:
            out[key] = list(getattr(model, key))
    if model.validation is not None:
        out["validation"] = model.validation
    return out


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
    rpm_range = _numbers(path, data, "rpm_range", 2) if data.get("rpm_range") is not None else None
    speed_range = (_numbers(path, data, "speed_range", 2) if data.get("speed_range") is not None
                   else None)
    for key, rng in (("rpm_range", rpm_range), ("speed_range", speed_range)):
        if rng is not None and rng[0] > rng[1]:
            raise ModelFileError(path, f"'{key}' must be [min, max], got {list(rng)!r}")
    validation = data.get("validation")
    if validation is not None and not isinstance(validation, dict):
        raise ModelFileError(path, "'validation' must be a JSON object or absent")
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
                      lateral_limit=lateral, provenance=provenance, validation=validation)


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


# --- the shipped models -----------------------------------------------------------------
#: The shipped model files (format ``auvgraph-model/1``) in ``auvgraph/model/data/``.
DATA_PACKAGE = "auvgraph.model"
BASELINE_FILE = "data/gavia-baseline.json"
OHAU_CALIBRATED_FILE = "data/gavia-ohau-calibrated.json"


def shipped_model(relative: str) -> HydroModel:
    """A model file shipped in the package (``auvgraph/model/data/...``), read with
    :mod:`importlib.resources`."""
    resource = importlib.resources.files(DATA_PACKAGE).joinpath(relative)
    try:
        text = resource.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(relative, f"shipped model file missing or unreadable "
                                       f"({exc.__class__.__name__})") from None
    return model_from_dict(json.loads(text), relative)


@functools.lru_cache(maxsize=None)
def _shipped(relative: str) -> HydroModel:
    return shipped_model(relative)


# The names below are read from the shipped files (kept for the modules that import them).
_BASE = _shipped(BASELINE_FILE)
_OHAU = _shipped(OHAU_CALIBRATED_FILE)

#: Published thrust coefficient of the Gavia (Thorgilsson 2006; thesis eq 5.1).
PUBLISHED_THRUST_COEFFICIENT = float(_BASE.provenance["published_thrust_coefficient"])

#: Table 5.3 / Table 2.3 (RLS, ID manoeuvre 1). α9–α11 and β8–β10 are zero in the baseline.
BASELINE_ALPHA = _BASE.alpha
BASELINE_BETA = _BASE.beta
BASELINE_GAMMA = _BASE.gamma

#: Table 2.5, the Lake Ohau calibrated set (for reference and tests).
OHAU_CALIBRATED_ALPHA = _OHAU.alpha
OHAU_CALIBRATED_BETA = _OHAU.beta
OHAU_CALIBRATED_GAMMA = _OHAU.gamma

#: Level steady surge the thesis reports at 700 RPM (§4.3.2), used for X_n,eff.
REFERENCE_RPM = float(_BASE.provenance["reference_rpm"])
REFERENCE_SURGE = float(_BASE.provenance["reference_surge"])


def effective_thrust_coefficient(alpha=BASELINE_ALPHA, rpm: float = REFERENCE_RPM,
                                 surge: float = REFERENCE_SURGE) -> float:
    """X_n that makes ``surge`` the level steady speed at ``rpm`` with the drag α4–α6.

    0 = α4 u³ + α5 u|u| + α6 u + X_n RPM²  ⇒  X_n = −(α4 u³ + α5 u|u| + α6 u) / RPM²
    (eq 2.9 with ṙ = q̇ = θ = v = w = 0). For Table 5.3 this is 4.7461e-4, the value
    the baseline file stores.
    """
    u = float(surge)
    drag = alpha[3] * u ** 3 + alpha[4] * u * abs(u) + alpha[5] * u
    return -drag / float(rpm) ** 2


def gavia_baseline() -> HydroModel:
    """The Gavia baseline of Table 5.3 with the effective thrust coefficient
    (``auvgraph/model/data/gavia-baseline.json``).

    α, β, γ are those of Table 5.3 (RLS, ID manoeuvre 1); X_n is
    :func:`effective_thrust_coefficient` (≈ 4.746e-4, level steady surge 2.04 m/s at
    700 RPM) instead of the published 95e-6, which with these drag terms would give
    0.82 m/s (see :mod:`auvgraph.model.parameters`). velocity_rms is Table 2.4
    (RLS, ID manoeuvre 1): 0.13, 0.03, 0.02 m/s; rpm_range 450–975 and speed_range
    0–2.8 m/s are the thesis' operating range. Only an optional starting point for
    identification (``auvgraph identify --start``).
    """
    return _copy(_shipped(BASELINE_FILE))


def ohau_calibrated() -> HydroModel:
    """The Lake Ohau calibrated set of Table 2.5, with the baseline's effective X_n
    (``auvgraph/model/data/gavia-ohau-calibrated.json``)."""
    return _copy(_shipped(OHAU_CALIBRATED_FILE))


def _copy(model: HydroModel) -> HydroModel:
    """A copy whose dicts the caller may change without touching the cached file."""
    return model.replace(provenance=copy.deepcopy(model.provenance),
                         validation=copy.deepcopy(model.validation))
