"""Scenarios of the 6-DOF vehicle classes (:mod:`auvgraph.sim.sixdof`).

Each class gets a calm-water identification run (``<class>-id``: yaw zig-zag, pitch
zig-zag and RPM steps over the class's own range, DVL bottom lock throughout), a
separate validation run (``<class>-val``: other manoeuvres in another order) and four
descents from a surface GPS run to DVL bottom lock (``-uniform``, ``-shear``,
``-opposed``, ``-growing``: the current fields of :mod:`auvgraph.sim.currents`). The
definitions below are data (:class:`ManoeuvreRun`, :class:`Descent`); the builders
turn them into :class:`~auvgraph.sim.scenarios.Setup` objects. Headings and current
directions are drawn from the scenario seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from auvgraph.io.tables import Origin
from auvgraph.sim import currents as cur
from auvgraph.sim.sensors import AdcpConfig, ControlsConfig, DvlConfig, ImuConfig, SensorSuite
from auvgraph.sim.sixdof import SixDofVehicle, load_vehicle
from auvgraph.sim.vehicle import InitialState, Leg


@dataclass(frozen=True)
class ManoeuvreRun:
    """A calm-water run at constant depth over a flat bed, in blocks of legs."""

    vehicle: str
    summary: str
    seed: int
    seabed_depth: float              # m
    dvl_max_range: float             # m
    depth: float                     # m: yaw zig-zag and RPM-step depth
    cruise_rpm: float                # yaw and pitch zig-zags
    yaw_amplitude_deg: float
    yaw_leg_s: float
    yaw_legs: int
    pitch_depths: tuple[float, float]   # the pitch zig-zag alternates between them
    pitch_max_deg: float
    pitch_leg_s: float
    pitch_legs: int
    rpm_steps: tuple[float, ...]
    rpm_step_s: float
    order: tuple[str, ...] = ("yaw-zigzag", "pitch-zigzag", "rpm-steps")
    dvl_rate_hz: float = 5.0


@dataclass(frozen=True)
class Descent:
    """A surface GPS run, a dive at ``pitch_deg`` to ``level_altitude`` above the bed
    and a level run in DVL bottom lock, through the current ``current`` (a dict: ``kind``
    uniform | shear | opposed | growing and its speeds, see :func:`descent_current`)."""

    vehicle: str
    summary: str
    seed: int
    seabed_depth: float
    level_altitude: float
    pitch_deg: float
    rpm: float
    surface_s: float
    descent_s: float
    level_s: float
    dvl_max_range: float
    current: dict
    adcp_bin_size: float = 0.5
    adcp_blanking: float = 0.44


ORIGINS = {"npsauv": Origin(36.6000, -121.9000), "delphin2": Origin(50.9366, -1.5077)}


def _descents(vehicle: str, base_seed: int, common: dict, currents: dict[str, dict]) -> list[Descent]:
    return [Descent(vehicle=vehicle, summary=f"{vehicle} descent to DVL lock, {kind} current: "
                    + currents[kind]["text"], seed=base_seed + k, current=currents[kind], **common)
            for k, kind in enumerate(("uniform", "shear", "opposed", "growing"))]


#: NPS AUV II (5.3 m, 5.4 t, 300-1500 rpm, about 1.6 m/s at 1300 rpm).
NPSAUV_RUNS = (
    ManoeuvreRun("npsauv", "NPS AUV II calm-water identification: yaw zig-zag +-25 deg, pitch "
                 "zig-zag 15-27 m, RPM steps 300-1500 (~15 min, DVL locked)", 1401,
                 seabed_depth=60.0, dvl_max_range=60.0, depth=20.0, cruise_rpm=1100.0,
                 yaw_amplitude_deg=25.0, yaw_leg_s=30.0, yaw_legs=8,
                 pitch_depths=(27.0, 15.0), pitch_max_deg=12.0, pitch_leg_s=40.0, pitch_legs=6,
                 rpm_steps=(1500.0, 1300.0, 1100.0, 900.0, 700.0, 500.0, 300.0),
                 rpm_step_s=60.0),   # 60 s steps: the surge time constant is 40-140 s
    ManoeuvreRun("npsauv", "NPS AUV II validation run: pitch zig-zag, yaw zig-zag +-15 deg, RPM "
                 "steps 1450-350 (~10 min, DVL locked)", 1402,
                 seabed_depth=60.0, dvl_max_range=60.0, depth=22.0, cruise_rpm=1250.0,
                 yaw_amplitude_deg=15.0, yaw_leg_s=25.0, yaw_legs=8,
                 pitch_depths=(28.0, 18.0), pitch_max_deg=10.0, pitch_leg_s=35.0, pitch_legs=6,
                 rpm_steps=(1450.0, 1150.0, 850.0, 550.0, 350.0, 700.0, 1000.0), rpm_step_s=30.0,
                 order=("pitch-zigzag", "yaw-zigzag", "rpm-steps")),
)
NPSAUV_DESCENTS = _descents(
    "npsauv", 1411,
    dict(seabed_depth=160.0, level_altitude=10.0, pitch_deg=20.0, rpm=1300.0, surface_s=60.0,
         descent_s=360.0, level_s=60.0, dvl_max_range=40.0, adcp_bin_size=2.0, adcp_blanking=1.0),
    {"uniform": {"kind": "uniform", "speed": 0.3, "text": "0.3 m/s"},
     "shear": {"kind": "shear", "surface_speed": 0.8, "bottom_speed": 0.05, "veer_deg": 90.0,
               "text": "0.8 m/s at the surface to 0.05 m/s at the bed, veering 90 deg"},
     "opposed": {"kind": "opposed", "speed": 0.35, "interface_depth": 70.0, "thickness": 8.0,
                 "text": "+-0.35 m/s above and below 70 m"},
     "growing": {"kind": "growing", "speed": 0.1, "rate_per_s": 0.006,
                 "text": "0.1 m/s growing 0.6 %/s (x3.9 over the mission)"}})

#: Delphin2 (1.96 m, 79 kg, 100-360 rpm, about 1.3 m/s at 350 rpm; it dives slowly on
#: its stern planes: the 6 cm metacentric height resists pitch).
DELPHIN2_RUNS = (
    ManoeuvreRun("delphin2", "Delphin2 calm-water identification: yaw zig-zag +-30 deg, pitch "
                 "zig-zag 4-8 m, RPM steps 100-360 (~15 min, DVL locked)", 1501,
                 seabed_depth=20.0, dvl_max_range=30.0, depth=6.0, cruise_rpm=320.0,
                 yaw_amplitude_deg=30.0, yaw_leg_s=25.0, yaw_legs=12,
                 pitch_depths=(8.0, 4.0), pitch_max_deg=15.0, pitch_leg_s=40.0, pitch_legs=8,
                 rpm_steps=(100.0, 140.0, 180.0, 220.0, 260.0, 300.0, 330.0, 360.0), rpm_step_s=35.0),
    ManoeuvreRun("delphin2", "Delphin2 validation run: pitch zig-zag, yaw zig-zag +-20 deg, RPM "
                 "steps 350-120 (~10 min, DVL locked)", 1502,
                 seabed_depth=20.0, dvl_max_range=30.0, depth=7.0, cruise_rpm=340.0,
                 yaw_amplitude_deg=20.0, yaw_leg_s=20.0, yaw_legs=8,
                 pitch_depths=(9.0, 5.0), pitch_max_deg=12.0, pitch_leg_s=40.0, pitch_legs=6,
                 rpm_steps=(350.0, 280.0, 210.0, 140.0, 120.0, 240.0), rpm_step_s=30.0,
                 order=("pitch-zigzag", "yaw-zigzag", "rpm-steps")),
)
DELPHIN2_DESCENTS = _descents(
    "delphin2", 1511,
    dict(seabed_depth=50.0, level_altitude=5.0, pitch_deg=15.0, rpm=350.0, surface_s=60.0,
         descent_s=220.0, level_s=60.0, dvl_max_range=20.0),
    {"uniform": {"kind": "uniform", "speed": 0.2, "text": "0.2 m/s"},
     "shear": {"kind": "shear", "surface_speed": 0.5, "bottom_speed": 0.03, "veer_deg": 60.0,
               "text": "0.5 m/s at the surface to 0.03 m/s at the bed, veering 60 deg"},
     "opposed": {"kind": "opposed", "speed": 0.25, "interface_depth": 22.0, "thickness": 3.0,
                 "text": "+-0.25 m/s above and below 22 m"},
     "growing": {"kind": "growing", "speed": 0.05, "rate_per_s": 0.01,
                 "text": "0.05 m/s growing 1 %/s (x4.4 over the mission)"}})


def descent_current(spec: dict, rng: np.random.Generator, seabed_depth: float) -> cur.CurrentField:
    """The current field of a :class:`Descent` (direction drawn from ``rng``)."""
    a = float(rng.uniform(-math.pi, math.pi))
    kind = spec["kind"]
    if kind == "uniform":
        s = spec["speed"]
        return cur.UniformCurrent((s * math.cos(a), s * math.sin(a), 0.0))
    if kind == "shear":   # speed linear in depth from surface to bed, direction veering
        z = np.linspace(0.0, seabed_depth, 41)
        frac = z / seabed_depth
        speed = spec["surface_speed"] + (spec["bottom_speed"] - spec["surface_speed"]) * frac
        ang = a + math.radians(spec["veer_deg"]) * frac
        vel = np.column_stack([speed * np.cos(ang), speed * np.sin(ang), np.zeros_like(z)])
        return cur.TabulatedCurrent(tuple(z.tolist()), tuple(map(tuple, np.round(vel, 6).tolist())))
    if kind == "opposed":
        s = spec["speed"]
        return cur.LayeredCurrent(upper=(s * math.cos(a), s * math.sin(a), 0.0),
                                  lower=(-s * math.cos(a), -s * math.sin(a), 0.0),
                                  interface_depth=spec["interface_depth"], thickness=spec["thickness"])
    if kind == "growing":
        s = spec["speed"]
        return cur.LinearTide(cur.UniformCurrent((s * math.cos(a), s * math.sin(a), 0.0)),
                              rate=spec["rate_per_s"])
    raise ValueError(f"unknown descent current kind {kind!r}")


def _vehicle(run, opts: dict) -> SixDofVehicle:
    unsupported = {"vehicle_seed", "thrust_coefficient"} & set(opts)
    if unsupported:
        raise TypeError(f"{run.vehicle} scenarios take no {sorted(unsupported)} (a 6-DOF class: "
                        "pass vehicle=auvgraph.sim.sixdof.load_vehicle(...) or scaled_vehicle(...))")
    vehicle = opts.get("vehicle") or load_vehicle(run.vehicle)
    if not isinstance(vehicle, SixDofVehicle):
        raise TypeError(f"{run.vehicle} scenarios fly a SixDofVehicle, not {type(vehicle).__name__}")
    return vehicle


def _rpm_scale(vehicle: SixDofVehicle) -> float:
    return vehicle.scale.rpm


def _info(vehicle: SixDofVehicle) -> dict:
    return {"integrator": {"method": "classical Runge-Kutta 4, 6-DOF rigid body (auvgraph.sim.sixdof)",
                           "max_substep_s": vehicle.max_step},
            "autopilot": dict(vehicle.autopilot)}


def _manoeuvre_plan(run: ManoeuvreRun, heading: float, rpm_scale: float, time_scale: float) -> list[Leg]:
    blocks = {}
    amp = math.radians(run.yaw_amplitude_deg)
    blocks["yaw-zigzag"] = [Leg(run.yaw_leg_s * time_scale, run.cruise_rpm * rpm_scale,
                                heading + (amp if k % 2 == 0 else -amp), depth=run.depth, name="yaw-zigzag")
                            for k in range(run.yaw_legs)]
    blocks["pitch-zigzag"] = [Leg(run.pitch_leg_s * time_scale, run.cruise_rpm * rpm_scale, heading,
                                  depth=run.pitch_depths[k % 2], pitch_max=math.radians(run.pitch_max_deg),
                                  name="pitch-zigzag") for k in range(run.pitch_legs)]
    blocks["rpm-steps"] = [Leg(run.rpm_step_s * time_scale, rpm * rpm_scale, heading, depth=run.depth,
                               name="rpm-steps") for rpm in run.rpm_steps]
    return [leg for name in run.order for leg in blocks[name]]


def build_manoeuvre_run(run: ManoeuvreRun):
    """The Scenario.build of a :class:`ManoeuvreRun` (option ``time_scale`` shortens every leg)."""
    from auvgraph.sim.scenarios import Setup, _leg_segments_grouped

    def build(rng: np.random.Generator, **opts) -> Setup:
        vehicle = _vehicle(run, opts)
        lam = vehicle.scale.length
        heading = float(rng.uniform(-math.pi, math.pi))
        plan = _manoeuvre_plan(run, heading, _rpm_scale(vehicle), float(opts.get("time_scale", 1.0)) * math.sqrt(lam))
        plan = [Leg(leg.duration, leg.rpm, leg.heading, depth=leg.depth * lam, pitch_max=leg.pitch_max,
                    name=leg.name) for leg in plan]
        first = plan[0]
        suite = SensorSuite(imu=ImuConfig(rate_hz=25.0), controls=ControlsConfig(rate_hz=10.0), gps=None,
                            adcp=None, truth_rate_hz=5.0,
                            dvl=DvlConfig(rate_hz=run.dvl_rate_hz, max_range=run.dvl_max_range * lam))
        return Setup(plan=plan, vehicle=vehicle, current=cur.UniformCurrent((0.002, 0.002, 0.0)),
                     seabed=cur.flat_seabed(run.seabed_depth * lam), sensors=suite,
                     initial=InitialState(depth=first.depth, heading=heading, rpm=first.rpm),
                     description=f"{vehicle.title}: {run.summary}.", origin=ORIGINS.get(run.vehicle),
                     segments=_leg_segments_grouped(plan), info=_info(vehicle))

    return build


def build_descent(spec: Descent):
    """The Scenario.build of a :class:`Descent` (options ``surface_run``, ``level_run`` in s)."""
    from auvgraph.sim.scenarios import Setup, _leg_segments

    def build(rng: np.random.Generator, **opts) -> Setup:
        vehicle = _vehicle(spec, opts)
        lam = vehicle.scale.length
        tscale = math.sqrt(lam)
        heading = float(rng.uniform(-math.pi, math.pi))
        bed = spec.seabed_depth * lam
        depth = bed - spec.level_altitude * lam
        rpm = spec.rpm * _rpm_scale(vehicle)
        pitch = math.radians(spec.pitch_deg)
        plan = [Leg(float(opts.get("surface_run", spec.surface_s)) * tscale, rpm, heading, depth=0.2,
                    name="surface"),
                Leg(spec.descent_s * tscale, rpm, heading, depth=depth, pitch_max=pitch, name="descent"),
                Leg(float(opts.get("level_run", spec.level_s)) * tscale, rpm, heading, depth=depth, name="level")]
        current = descent_current(spec.current, rng, bed)
        suite = SensorSuite(dvl=DvlConfig(max_range=spec.dvl_max_range * lam),
                            adcp=AdcpConfig(bin_size=spec.adcp_bin_size * lam, blanking=spec.adcp_blanking * lam))
        info = _info(vehicle)
        info["current_kind"] = spec.current["kind"]
        return Setup(plan=plan, vehicle=vehicle, current=current, seabed=cur.flat_seabed(bed), sensors=suite,
                     initial=InitialState(depth=0.2, heading=heading, rpm=rpm),
                     description=f"{vehicle.title}: {spec.summary}; GPS surface run, DVL lock within "
                                 f"{spec.dvl_max_range * lam:g} m of the {bed:g} m bed.",
                     origin=ORIGINS.get(spec.vehicle), segments=_leg_segments(plan, {"surface", "descent", "level"}),
                     info=info)

    return build


def sixdof_scenarios() -> dict:
    """The Scenario entries of every class, for :data:`auvgraph.sim.scenarios.SCENARIOS`."""
    from auvgraph.sim.scenarios import Scenario

    out = {}
    for runs, descents in ((NPSAUV_RUNS, NPSAUV_DESCENTS), (DELPHIN2_RUNS, DELPHIN2_DESCENTS)):
        for run, suffix in zip(runs, ("id", "val")):
            name = f"{run.vehicle}-{suffix}"
            out[name] = Scenario(name, run.summary, run.seed, build_manoeuvre_run(run), ("time_scale",))
        for d in descents:
            name = f"{d.vehicle}-{d.current['kind']}"
            out[name] = Scenario(name, d.summary, d.seed, build_descent(d), ("surface_run", "level_run"))
    return out
