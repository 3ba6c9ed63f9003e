"""The solution methods of ``auvgraph smooth --method NAME`` and their options.

Every method is a function ``solve(mission, model, options) -> Result`` living
in the module that implements it; this registry only names them, so that the
command line, ``evaluate`` and the archive runner find each method in one place.
"""

from __future__ import annotations

import functools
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
    """The ``solve`` function of method ``name`` (ValueError naming the choices).

    Every returned function leaves a verdict in the result's summary (``status``
    and ``reasons``, :mod:`auvgraph.graph.verdict`): the graph computes its own;
    for the other methods :func:`with_verdict` adds the checks that apply to them.
    """
    try:
        target = METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}") from None
    module, func = target.split(":")
    solve = getattr(importlib.import_module(module), func)

    @functools.wraps(solve)
    def solve_with_verdict(mission, model, options, *args, **kwargs):
        return with_verdict(mission, model, solve(mission, model, options, *args, **kwargs))

    return solve_with_verdict


def with_verdict(mission, model, result):
    """Add ``status`` / ``reasons`` to a result that has none (the baselines).

    Their checks: finite states, plausible speeds and currents against the
    mission's envelope (the model's fitted speeds included), the trajectory against
    the surface GPS fixes and the DVL bottom track (:func:`auvgraph.graph.verdict.anchor_checks`),
    and, for the methods that run the model, the model's open-loop divergence.
    """
    from auvgraph.graph import verdict

    summary = result.summary
    if "status" in summary:
        return result
    envelope = verdict.speed_envelope(mission, model)
    reasons = verdict.trajectory_checks(mission, result, envelope, expects_sigmas=False)
    reasons += verdict.anchor_checks(mission, result)
    verdict.apply(summary, reasons)
    return result
