"""auvgraph.model: the 3-DOF hydrodynamic model (thesis §2.3), identification (§2.4–2.5)
and calibration (§2.5.2, §2.6).

``HydroModel`` (parameters), ``gavia_baseline()``/``load_model``/``save_model`` (model
files), ``simulate_water_velocity``/``model_velocity`` (the water-relative body velocity
of a mission), ``identify`` and ``calibrate`` (see their modules).
"""

import importlib

# The names are resolved on first use (PEP 562), so that ``from auvgraph.model.modelfile
# import gavia_baseline`` on the smoothing path does not import identification (and
# scipy.optimize) with the package; docs/performance.md.
_SOURCES = {
    "calibration": ("CalibrationReport", "RealTimeCalibration", "calibrate"),
    "hydrodynamics": ("ModelInputs", "accelerations", "inputs_from_mission", "model_velocity", "regressors",
                      "simulate_water_velocity", "steady_surge", "step_water_velocity"),
    "identification": ("IdentificationReport", "RecursiveLeastSquares", "identify"),
    "modelfile": ("gavia_baseline", "load_model", "save_model"),
    "parameters": ("HydroModel",),
}
_MODULE_OF = {name: module for module, names in _SOURCES.items() for name in names}


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'auvgraph.model' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"auvgraph.model.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = [
    "CalibrationReport", "HydroModel", "IdentificationReport", "ModelInputs", "RealTimeCalibration",
    "RecursiveLeastSquares", "calibrate", "identify", "accelerations", "gavia_baseline", "inputs_from_mission",
    "load_model", "model_velocity", "regressors", "save_model", "simulate_water_velocity",
    "steady_surge", "step_water_velocity",
]
