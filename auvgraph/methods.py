"""The solution methods of ``auvgraph smooth --method NAME`` and their options.

Every method is a function ``solve(mission, model, options) -> Result`` living
in the module that implements it; this registry only names them, so that the
command line, ``evaluate`` and the archive runner find each method in one place.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

#: method name -> "module:function"
METHODS: dict[str, str] = {
    "graph": "auvgraph.graph.smoother:solve",
    "thesis": "auvgraph.baselines.thesis:solve",
    "model-aided": "auvgraph.baselines.comparison:solve_model_aided",
    "water-track": "auvgraph.baselines.comparison:solve_water_track",
    "unaided": "auvgraph.baselines.comparison:solve_unaided",
    "dvl": "auvgraph.baselines.comparison:solve_dvl",
}


@dataclass
class SmoothOptions:
    """Options shared by all methods; a method ignores the ones it has no use for."""

    online: bool = False              # graph: incremental iSAM2 instead of batch LM
    fixed_lag_s: float | None = None  # graph --online: bounded-memory fixed-lag window
    keyframe_rate_hz: float = 2.0     # graph: keyframes per second
    layer_thickness_m: float = 1.0    # graph: current-layer thickness
    robust: str = "huber"             # graph: robust kernel on measurement factors
    imu_gate: str = "robust"          # "robust" (graph default), "thesis" (OR gate), "none"
    seed: int = 0                     # for any randomised step (none at present)


def method_function(name: str) -> Callable:
    """The ``solve`` function of method ``name`` (ValueError naming the choices)."""
    try:
        target = METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}") from None
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)
