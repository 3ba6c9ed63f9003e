"""auvgraph.model: the 3-DOF hydrodynamic model (thesis §2.3), identification (§2.4–2.5)
and calibration (§2.5.2, §2.6).

``HydroModel`` (parameters), ``gavia_baseline()``/``load_model``/``save_model`` (model
files), ``simulate_water_velocity``/``model_velocity`` (the water-relative body velocity
of a mission), ``identify`` and ``calibrate`` (see their modules).
"""

from auvgraph.model.calibration import CalibrationReport, RealTimeCalibration, calibrate
from auvgraph.model.hydrodynamics import (
    ModelInputs,
    accelerations,
    inputs_from_mission,
    model_velocity,
    regressors,
    simulate_water_velocity,
    steady_surge,
    step_water_velocity,
)
from auvgraph.model.identification import IdentificationReport, RecursiveLeastSquares, identify
from auvgraph.model.modelfile import gavia_baseline, load_model, save_model
from auvgraph.model.parameters import HydroModel

__all__ = [
    "CalibrationReport", "HydroModel", "IdentificationReport", "ModelInputs", "RealTimeCalibration",
    "RecursiveLeastSquares", "calibrate", "identify", "accelerations", "gavia_baseline", "inputs_from_mission",
    "load_model", "model_velocity", "regressors", "save_model", "simulate_water_velocity",
    "steady_surge", "step_water_velocity",
]
