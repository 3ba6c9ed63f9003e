"""Mid-water surveys (issue 16, the model calibrated in the graph): the model carries the vehicle.

A mid-water survey flies far above the seabed (no DVL bottom lock) between surface
GPS fixes, with turns, so between fixes the position rests on the model's
water-relative velocity and the current (and on the water track and ADCP where the
mission has them). Each scenario is a :class:`MidwaterSurvey` (data): ``dives`` is a
tuple of dives, each a tuple of level legs ``(duration s, heading offset deg)`` at
``survey_depth``; every dive starts with ``surface_s`` of GPS fixes at the surface
(the first leg's heading), descends at ``pitch_deg`` on the first leg's heading and
ascends on the last leg's; the mission ends with ``surface_s`` more at the surface. The
base heading and the current's direction are drawn from the scenario seed. The
current is :func:`auvgraph.sim.deep_scenarios.deep_current` of ``current`` (the same
component kinds), optionally scaled by a growing tide.

What makes a model error visible here (and what hides it): a wrong surge scale along
equal and opposite legs cancels in the next fix, and on a straight leg it looks like a
current along the heading; only where the heading changes between two fixes (an L, a
lawn-mower with unequal legs, headings that differ from one dive to the next) does it
leave a residual at the fix that a current constant in time cannot explain. A heave
offset shows in the depth rate at every level leg (the vehicle holds depth at a trim
pitch the model does not know).

``benchmarks/model_mismatch.py`` flies these with vehicles changed since their
identification and smooths them with and without the calibration states; its metric
is the worst horizontal error between two fixes, in % of the distance travelled
between them (docs/model.md, "The model calibrated on the mission").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from auvgraph.sim.sensors import DvlConfig, SensorSuite
from auvgraph.sim.vehicle import InitialState, Leg


@dataclass(frozen=True)
class MidwaterSurvey:
    """One mid-water survey (lengths in m, times in s, angles in degrees)."""

    name: str
    summary: str
    seed: int
    dives: tuple[tuple[tuple[float, float], ...], ...]   # per dive: level legs (duration, heading offset)
    current: tuple[dict, ...]        # summed components, see auvgraph.sim.deep_scenarios.deep_current
    seabed_depth: float = 300.0
    survey_depth: float = 60.0
    surface_s: float = 60.0
    pitch_deg: float = 25.0
    rpm: float = 700.0
    descent_rate: float = 0.8        # m/s: a lower bound of the vertical speed, sizes the dive and ascent legs
    tide_rate_per_s: float = 0.0
    surface_turn_deg: float = 0.0    # the vehicle turns by this halfway through each surface interval


#: A lawn-mower of unequal lanes: out 240 s, across 60 s, back 160 s, across 60 s, out 240 s
_LANES = ((240.0, 0.0), (60.0, 90.0), (160.0, 180.0), (60.0, 90.0), (240.0, 0.0))

MIDWATER_SURVEYS: tuple[MidwaterSurvey, ...] = (
    MidwaterSurvey("midwater-lshape",
                   "Gavia mid-water L: 420 s out and 300 s across at 60 m over a 300 m bed (no bottom lock), "
                   "surface GPS before and after, 0.3 -> 0.05 m/s shear veering 90 deg", 1701,
                   dives=(((420.0, 0.0), (300.0, 90.0)),),
                   current=({"kind": "shear", "surface_speed": 0.3, "bottom_speed": 0.05, "veer_deg": 90.0},)),
    MidwaterSurvey("midwater-survey",
                   "Gavia mid-water survey: three dives to 60 m over a 300 m bed (no bottom lock), each a "
                   "lawn-mower of unequal lanes turned 90 deg from the last, 60 s of surface GPS between "
                   "dives, 0.3 -> 0.05 m/s shear veering 90 deg", 1702,
                   dives=tuple(tuple((d, h + 90.0 * k) for d, h in _LANES) for k in range(3)),
                   current=({"kind": "shear", "surface_speed": 0.3, "bottom_speed": 0.05, "veer_deg": 90.0},)),
)


def midwater_plan(spec: MidwaterSurvey, heading: float, surface_s: float | None = None,
                  leg_scale: float = 1.0, surface_turn_deg: float | None = None) -> tuple[list[Leg], list[dict]]:
    """The legs of ``spec`` from base heading ``heading`` (rad) and its segments (``surface<k>``,
    ``dive<k>``, ``surface-end``); ``leg_scale`` multiplies every level leg's duration."""
    surface = float(spec.surface_s if surface_s is None else surface_s)
    turn = math.radians(spec.surface_turn_deg if surface_turn_deg is None else float(surface_turn_deg))
    depth = float(spec.survey_depth)
    transit = depth / spec.descent_rate + 15.0
    pitch = math.radians(spec.pitch_deg)
    plan: list[Leg] = []
    segments: list[dict] = []
    t = 0.0

    def add(leg: Leg) -> None:
        nonlocal t
        plan.append(leg)
        t += leg.duration

    for k, legs in enumerate(spec.dives):
        if not legs:
            raise ValueError(f"{spec.name}: dive {k + 1} has no legs")
        first = heading + math.radians(legs[0][1])
        last = heading + math.radians(legs[-1][1])
        t0 = t
        if turn:     # half the interval on the turned heading, then back onto the dive's
            add(Leg(0.5 * surface, spec.rpm, first + turn, depth=0.2, name=f"surface{k + 1}"))
            add(Leg(0.5 * surface, spec.rpm, first, depth=0.2, name=f"surface{k + 1}"))
        else:
            add(Leg(surface, spec.rpm, first, depth=0.2, name=f"surface{k + 1}"))
        segments.append({"name": f"surface{k + 1}", "t0": round(t0, 4), "t1": round(t, 4)})
        t0 = t
        add(Leg(transit, spec.rpm, first, depth=depth, pitch_max=pitch, name="descent"))
        for j, (duration, offset) in enumerate(legs):
            add(Leg(float(duration) * leg_scale, spec.rpm, heading + math.radians(offset), depth=depth,
                    name=f"leg{j + 1}"))
        add(Leg(transit, spec.rpm, last, depth=0.2, pitch_max=pitch, name="ascent"))
        segments.append({"name": f"dive{k + 1}", "t0": round(t0, 4), "t1": round(t, 4)})
    t0 = t
    end = heading + math.radians(spec.dives[-1][-1][1])
    add(Leg(surface if not turn else 0.5 * surface, spec.rpm, end, depth=0.2, name="surface-end"))
    if turn:
        add(Leg(0.5 * surface, spec.rpm, end + turn, depth=0.2, name="surface-end"))
    segments.append({"name": "surface-end", "t0": round(t0, 4), "t1": round(t, 4)})
    return plan, segments


def build_midwater(spec: MidwaterSurvey):
    """The Scenario.build of a :class:`MidwaterSurvey` (options ``surface_s``, ``leg_scale``,
    ``surface_turn_deg``)."""

    def build(rng: np.random.Generator, **opts):
        from auvgraph.sim import currents as cur
        from auvgraph.sim import scenarios as sc
        from auvgraph.sim.deep_scenarios import deep_current

        heading = float(rng.uniform(-math.pi, math.pi))
        plan, segments = midwater_plan(spec, heading, opts.get("surface_s"), float(opts.get("leg_scale", 1.0)),
                                       opts.get("surface_turn_deg"))
        bed = float(spec.seabed_depth)
        current = deep_current(spec.current, spec.tide_rate_per_s, rng, bed)
        altitude = bed - spec.survey_depth
        return sc.Setup(plan=plan, vehicle=sc._vehicle(opts), current=current, seabed=cur.flat_seabed(bed),
                        sensors=SensorSuite(dvl=DvlConfig(max_range=30.0)),
                        initial=InitialState(depth=0.2, heading=plan[0].heading, rpm=spec.rpm),
                        description=f"{spec.summary}; the DVL (lock within 30 m) never sees the bed "
                                    f"{altitude:g} m below the survey depth.",
                        origin=sc.BLUEWATER, segments=segments, current_truth_dt=60.0,
                        info={"midwater": {"seabed_depth_m": bed, "survey_depth_m": spec.survey_depth,
                                           "dives": len(spec.dives),
                                           "current_components": [dict(c) for c in spec.current]}})

    return build


def midwater_scenarios() -> dict:
    """The Scenario entries, for :data:`auvgraph.sim.scenarios.SCENARIOS`."""
    from auvgraph.sim.scenarios import Scenario

    return {s.name: Scenario(s.name, s.summary, s.seed, build_midwater(s),
                             ("surface_s", "leg_scale", "surface_turn_deg"))
            for s in MIDWATER_SURVEYS}
