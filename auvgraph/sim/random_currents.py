"""Randomised current profiles and short descents through them (the false-lock study).

:func:`random_current` draws one current field of a named kind from a seeded
generator, with speeds given as fractions of the vehicle's cruise speed (so the
same draw suits a 1.3 m/s and a 2 m/s vehicle):

* ``opposed``: two layers joined by a tanh interface, the lower one flowing against
  the upper one (within ±30°), the interface at 30–80 % of the seabed depth and
  1–8 m thick;
* ``shear``: the speed linear in depth from the surface to the bed (either end the
  stronger), the direction veering by up to ±180°;
* ``time-varying``: a uniform or layered field scaled linearly in time, from ×1 at
  the start to ×(−0.5 … 3) at the end of the mission (a tide that builds, slackens
  or turns);
* ``weak``: under 6 % of the cruise speed, uniform plus a small boundary layer.

:func:`random_descent` flies one vehicle (``gavia``: the thesis vehicle of
:func:`auvgraph.sim.scenarios.true_vehicle`; ``npsauv``, ``delphin2``: the 6-DOF
classes of :mod:`auvgraph.sim.sixdof_scenarios`) from a short surface GPS run down
to DVL bottom lock over a flat bed through such a field, and returns the mission
with the description of its draw. Everything is fixed by the seed.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from auvgraph.sim import currents as cur

KINDS = ("opposed", "shear", "time-varying", "weak")


@dataclass(frozen=True)
class DescentClass:
    """How one vehicle descends in the study: cruise speed (m/s, for scaling the
    currents), seabed depths (m), dive pitch (deg), DVL range (m), run lengths (s)."""

    vehicle: str
    cruise_speed: float
    seabed_range: tuple[float, float]
    pitch_deg: float
    dvl_max_range: float
    level_altitude: float
    surface_s: float = 20.0
    level_s: float = 20.0


#: The vehicles of the study. Beds are shallow enough that each mission is a few
#: minutes long, deep enough that the descent passes well above the DVL range.
DESCENT_CLASSES = {
    "gavia": DescentClass("gavia", 2.0, (45.0, 90.0), 25.0, 30.0, 8.0),
    "npsauv": DescentClass("npsauv", 1.6, (55.0, 85.0), 20.0, 30.0, 10.0),
    "delphin2": DescentClass("delphin2", 1.3, (35.0, 50.0), 15.0, 20.0, 5.0),
}


def random_current(kind: str, rng: np.random.Generator, seabed_depth: float, cruise_speed: float,
                   duration_s: float) -> cur.CurrentField:
    """One current field of ``kind`` (see the module docstring)."""
    a = float(rng.uniform(-math.pi, math.pi))
    u = float(cruise_speed)

    def vec(speed: float, angle: float) -> tuple[float, float, float]:
        return (speed * math.cos(angle), speed * math.sin(angle), 0.0)

    if kind == "opposed":
        upper = float(rng.uniform(0.08, 0.3)) * u
        lower = float(rng.uniform(0.08, 0.3)) * u
        return cur.LayeredCurrent(upper=vec(upper, a), lower=vec(lower, a + math.pi + rng.uniform(-0.5, 0.5)),
                                  interface_depth=float(rng.uniform(0.3, 0.8)) * seabed_depth,
                                  thickness=float(rng.uniform(1.0, 8.0)))
    if kind == "shear":
        top, bottom = float(rng.uniform(0.1, 0.35)) * u, float(rng.uniform(0.0, 0.1)) * u
        if rng.random() < 0.5:
            top, bottom = bottom, top
        veer = math.radians(float(rng.uniform(-180.0, 180.0)))
        z = np.linspace(0.0, seabed_depth, 31)
        frac = z / seabed_depth
        speed = top + (bottom - top) * frac
        ang = a + veer * frac
        vel = np.column_stack([speed * np.cos(ang), speed * np.sin(ang), np.zeros_like(z)])
        return cur.TabulatedCurrent(tuple(z.tolist()), tuple(map(tuple, np.round(vel, 6).tolist())))
    if kind == "time-varying":
        end_factor = float(rng.uniform(-0.5, 3.0))
        if rng.random() < 0.5:
            base: cur.CurrentField = cur.UniformCurrent(vec(float(rng.uniform(0.05, 0.25)) * u, a))
        else:
            base = cur.LayeredCurrent(upper=vec(float(rng.uniform(0.05, 0.25)) * u, a),
                                      lower=vec(float(rng.uniform(0.0, 0.15)) * u, a + rng.uniform(-2.0, 2.0)),
                                      interface_depth=float(rng.uniform(0.3, 0.8)) * seabed_depth,
                                      thickness=float(rng.uniform(2.0, 10.0)))
        return cur.LinearTide(base, rate=(end_factor - 1.0) / max(duration_s, 1.0))
    if kind == "weak":
        s = float(rng.uniform(0.005, 0.04)) * u
        return (cur.UniformCurrent(vec(s, a))
                + cur.PowerLawShear(vec(float(rng.uniform(0.0, 0.02)) * u, a + rng.uniform(-1.0, 1.0)),
                                    seabed_depth=seabed_depth))
    raise ValueError(f"unknown random current kind {kind!r}; known: {', '.join(KINDS)}")


def _descent_setup(vehicle: str, rng: np.random.Generator, kind: str, water_track: bool):
    """The :class:`~auvgraph.sim.scenarios.Setup` of one random descent of ``vehicle``."""
    from auvgraph.sim.scenarios import Setup, _leg_segments, true_vehicle
    from auvgraph.sim.sensors import DvlConfig, SensorSuite
    from auvgraph.sim.vehicle import InitialState, Leg

    spec = DESCENT_CLASSES[vehicle]
    heading = float(rng.uniform(-math.pi, math.pi))
    bed = float(np.round(rng.uniform(*spec.seabed_range), 1))
    depth = bed - spec.level_altitude
    pitch = math.radians(spec.pitch_deg)
    descent_s = depth / (spec.cruise_speed * math.sin(pitch)) * 1.3 + 20.0
    duration = spec.surface_s + descent_s + spec.level_s
    current = random_current(kind, rng, bed, spec.cruise_speed, duration)
    if vehicle == "gavia":
        model, rpm, info = true_vehicle(), 700.0, {}
        origin = None
    else:
        from auvgraph.sim import sixdof_scenarios as six
        from auvgraph.sim.sixdof import load_vehicle

        model = load_vehicle(vehicle)
        rpm = {"npsauv": 1300.0, "delphin2": 350.0}[vehicle] * model.scale.rpm
        info = six._info(model)
        origin = six.ORIGINS.get(vehicle)
    plan = [Leg(spec.surface_s, rpm, heading, depth=0.2, name="surface"),
            Leg(descent_s, rpm, heading, depth=depth, pitch_max=pitch, name="descent"),
            Leg(spec.level_s, rpm, heading, depth=depth, name="level")]
    suite = SensorSuite(dvl=DvlConfig(max_range=spec.dvl_max_range))
    if not water_track:
        suite = suite.with_overrides({"water_track": None})
    info = dict(info, current_kind=kind, random_descent={"vehicle": vehicle, "seabed_depth": bed,
                                                          "water_track": water_track})
    setup = Setup(plan=plan, vehicle=model, current=current, seabed=cur.flat_seabed(bed), sensors=suite,
                  initial=InitialState(depth=0.2, heading=heading, rpm=rpm),
                  description=f"random {kind} current descent of the {vehicle} to a {bed:g} m bed",
                  origin=origin, segments=_leg_segments(plan, {"surface", "descent", "level"}), info=info)
    return setup


def random_descent(vehicle: str, kind: str, seed: int, water_track: bool = True):
    """The mission of one random descent (see the module docstring); same seed, same files."""
    from auvgraph.sim.scenarios import mission_from_truth
    from auvgraph.sim.vehicle import simulate_vehicle

    if vehicle not in DESCENT_CLASSES:
        raise ValueError(f"unknown vehicle {vehicle!r}; known: {', '.join(DESCENT_CLASSES)}")
    rng = np.random.default_rng(seed)
    plan_rng, wobble_rng, sensor_rng = rng.spawn(3)
    setup = _descent_setup(vehicle, plan_rng, kind, water_track)
    fly = getattr(setup.vehicle, "simulate", None)
    if fly is None:
        fly = functools.partial(simulate_vehicle, setup.vehicle)
    dt = 0.02
    truth = fly(setup.plan, current=setup.current, seabed=setup.seabed, initial=setup.initial,
                autopilot=setup.autopilot, dt=dt, rng=wobble_rng)
    name = f"random-{vehicle}-{kind}"
    return mission_from_truth(name, seed, dataclasses.replace(setup, current_truth_dt=10.0), setup.sensors,
                              truth, sensor_rng, dt)


def current_at(mission, t: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(N,3) true current (NED) at times ``t`` and depths ``depth`` from current_truth
    (long form with a ``t`` column: linear in time between its rows)."""
    ct = mission.current_truth
    t, depth = np.asarray(t, float), np.asarray(depth, float)
    if "t" not in ct:
        return np.column_stack([np.interp(depth, ct["depth"], ct[k]) for k in ("cn", "ce", "cd")])
    times = np.unique(ct["t"])
    per_time = [np.column_stack([np.interp(depth, ct["depth"][ct["t"] == tt], ct[k][ct["t"] == tt])
                                 for k in ("cn", "ce", "cd")]) for tt in times]
    stack = np.stack(per_time)                    # (T, N, 3)
    w = np.clip(np.interp(t, times, np.arange(times.size)), 0, times.size - 1)
    lo = np.floor(w).astype(int)
    hi = np.minimum(lo + 1, times.size - 1)
    f = (w - lo)[:, None]
    idx = np.arange(t.size)
    return (1 - f) * stack[lo, idx] + f * stack[hi, idx]


def inject_false_lock(mission, t0: float, t1: float, rng: np.random.Generator, layer_altitude: float):
    """:func:`auvgraph.sim.faults.dvl_false_lock` with the current taken at each ping's
    own time (the random fields change in time): valid = 1, velocity R_nbᵀ (v − c(d, t))
    plus DVL noise, altitude ``layer_altitude`` ± 0.3 m, between ``t0`` and ``t1``."""
    from auvgraph.sim import faults

    return faults.dvl_false_lock(mission, t0, t1, rng, layer_altitude,
                                 current=lambda t, depth: current_at(mission, t, depth))
