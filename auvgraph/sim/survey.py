"""A working day of survey dives: the ``survey-8h`` scenario.

The shape of a real day at sea: the vehicle takes surface GPS fixes, descends
through a layered current to the survey altitude, flies a lawn-mower (parallel
lanes joined by short cross legs) with the DVL in bottom lock, ascends and takes
fixes again before the next dive. Its pieces are those of ``bluewater-1h``
(:func:`auvgraph.sim.scenarios.build_bluewater_1h`): the same true vehicle, the
same layered blue-water current, the same 25° transit pitch and 15 m survey
altitude, the same sensor suite.

Options (``simulate_scenario("survey-8h", duration=..., ...)``):

* ``duration`` (s, default 28 800): the whole day, the 1, 2, 4 and 8 h variants of
  the growth benchmark (``benchmarks/survey.py``) differ only in it.
* ``dive_duration`` (s, default 7 200): the target length of one dive (surface
  interval included); the day holds ``max(1, round(duration / dive_duration))``
  dives of equal length.
* ``seabed_depth`` (m, default 300), ``surface_s`` (s, default 120: the surface
  interval before each dive, GPS fixes at 1 Hz), ``lane_s`` (s, default 600: one
  lawn-mower lane), ``cross_s`` (s, default 40: the leg between two lanes).

The current is the blue-water layered field scaled linearly in time, from 0.8× at
the start of the day to 1.2× at its end (a tide building over the day), so the
variants span the same range of current whatever their length.
"""

from __future__ import annotations

import math

import numpy as np

#: Seconds of descent (or ascent) per metre of depth change at 25° pitch, 700 RPM,
#: plus a margin to settle (the bluewater-1h transit rule).
_TRANSIT_RATE_MPS = 0.8
_TRANSIT_MARGIN_S = 10.0
SURVEY_ALTITUDE_M = 15.0
TIDE_SPAN = 0.4   # the current's scale goes from 1 − span/2 to 1 + span/2 over the day


def survey_plan(heading: float, bed: float, duration: float, dive_duration: float, surface_s: float,
                lane_s: float, cross_s: float) -> tuple[list, list[dict]]:
    """The legs of the day and its segments (one ``dive<k>`` per dive, ``surface<k>`` per interval)."""
    from auvgraph.sim.vehicle import Leg

    depth = bed - SURVEY_ALTITUDE_M
    transit = depth / _TRANSIT_RATE_MPS + _TRANSIT_MARGIN_S
    n_dives = max(1, int(round(duration / dive_duration)))
    end_surface = surface_s
    dive_s = (duration - end_surface) / n_dives
    survey = dive_s - surface_s - 2.0 * transit
    if survey < lane_s:
        raise ValueError(f"survey-8h: a dive of {dive_s:g} s leaves {survey:.0f} s of survey over a "
                         f"{bed:g} m seabed, less than one {lane_s:g} s lane; lengthen duration or dive_duration")
    n_lanes = max(1, int(round((survey + cross_s) / (lane_s + cross_s))))
    lane = (survey - (n_lanes - 1) * cross_s) / n_lanes
    pitch = math.radians(25.0)
    plan, segments, t = [], [], 0.0

    def add(leg):
        nonlocal t
        plan.append(leg)
        t += leg.duration

    for k in range(n_dives):
        base = heading + k * math.pi / 2          # each dive surveys a new block, turned 90°
        t0 = t
        add(Leg(surface_s, 700, base, depth=0.2, name=f"surface{k + 1}"))
        segments.append({"name": f"surface{k + 1}", "t0": round(t0, 4), "t1": round(t, 4)})
        t_dive = t
        add(Leg(transit, 700, base, depth=depth, pitch_max=pitch, name="descent"))
        for lane_k in range(n_lanes):
            if lane_k:
                add(Leg(cross_s, 700, base + math.pi / 2, altitude=SURVEY_ALTITUDE_M, name="cross"))
            add(Leg(lane, 700, base + (math.pi if lane_k % 2 else 0.0), altitude=SURVEY_ALTITUDE_M,
                    name=f"lane{lane_k + 1}"))
        add(Leg(transit, 700, base + math.pi, depth=0.2, pitch_max=pitch, name="ascent"))
        segments.append({"name": f"dive{k + 1}", "t0": round(t_dive, 4), "t1": round(t, 4)})
    t0 = t
    add(Leg(end_surface, 700, heading, depth=0.2, name="surface-end"))
    segments.append({"name": "surface-end", "t0": round(t0, 4), "t1": round(t, 4)})
    return plan, segments


def build_survey(rng: np.random.Generator, **opts):
    """The :class:`auvgraph.sim.scenarios.Setup` of a survey day (see the module docstring)."""
    from auvgraph.sim import currents as cur
    from auvgraph.sim import scenarios as sc
    from auvgraph.sim.sensors import SensorSuite
    from auvgraph.sim.vehicle import InitialState

    heading = float(rng.uniform(-math.pi, math.pi))
    bed = float(opts.get("seabed_depth", 300.0))
    duration = float(opts.get("duration", 28800.0))
    dive_duration = float(opts.get("dive_duration", 7200.0))
    plan, segments = survey_plan(heading, bed, duration, dive_duration,
                                 surface_s=float(opts.get("surface_s", 120.0)),
                                 lane_s=float(opts.get("lane_s", 600.0)),
                                 cross_s=float(opts.get("cross_s", 40.0)))
    current = cur.LinearTide(sc._bluewater_current(rng, bed), rate=TIDE_SPAN / duration, t0=0.5 * duration)
    n_dives = sum(s["name"].startswith("dive") for s in segments)
    return sc.Setup(plan=plan, vehicle=sc._vehicle(opts), current=current, seabed=cur.flat_seabed(bed),
                    sensors=SensorSuite(), initial=InitialState(depth=0.2, heading=heading),
                    description=f"Survey day of {duration / 3600:g} h: {n_dives} dive(s) to "
                                f"{SURVEY_ALTITUDE_M:g} m above a {bed:g} m bed, lawn-mower lanes in "
                                "bottom lock, ascents and surface GPS fixes between dives.",
                    origin=sc.BLUEWATER, segments=segments, current_truth_dt=60.0,
                    info={"dives": n_dives})


def survey_scenarios() -> dict:
    """``{"survey-8h": Scenario}`` for :data:`auvgraph.sim.scenarios.SCENARIOS`."""
    from auvgraph.sim.scenarios import Scenario

    return {"survey-8h": Scenario(
        "survey-8h", "a working day: several descents, lawn-mower legs in bottom lock, ascents and "
        "surface fixes (duration option: 1, 2, 4, 8 h variants)", 900, build_survey,
        ("duration", "dive_duration", "seabed_depth", "surface_s", "lane_s", "cross_s"))}
