"""Named mission scenarios: plans, environments, true vehicles and sensor suites.

``SCENARIOS[name]`` is a :class:`Scenario` (``.summary``, ``.default_seed``);
``simulate_scenario(name, seed=None, **overrides) -> Mission`` flies it and samples
every sensor, with truth.csv and current_truth.csv. The same (name, seed, overrides)
gives byte-identical files.

The true vehicle
----------------
The simulated vehicle is *not* the shipped baseline (:func:`gavia_baseline`, Table
5.3 with the effective thrust coefficient 4.746e-4, see
:mod:`auvgraph.model.parameters`). :func:`true_vehicle` mixes Table 2.3's RLS
columns (0.8 × ID manoeuvre 1 + 0.2 × ID manoeuvre 2 — the spread between the
thesis' own identifications), perturbs each parameter by a seeded 2 % (clipped to
±5 %) and scales the thrust coefficient by a seeded factor in [0.96, 1.04] of the
baseline's (override with ``thrust_coefficient=``). It is fixed by ``vehicle_seed``
(not the mission seed), so every Trevallyn and Tamar mission flies the same vehicle.
Its level steady surge at 700 RPM stays near 2 m/s, RPM stays in 450–975 and |v|
well under 0.8 m/s. Its parameters are recorded in
``manifest.extra["simulation"]["vehicle"]`` (alpha, beta, gamma, thrust_coefficient).

The Lake Ohau environment (:func:`ohau_vehicle`) adds to it the Table 2.5
calibrated-minus-baseline changes of α4–α8, β3–β7 and γ2–γ6, and the environmental
terms α9–α11 of Table 2.5 (0.0001, −1.0225, −1.8920). The sway terms β8–β10 of Table
2.5 (0, −0.6001, 1.0064) cannot be used as printed: with the fitted sway damping
(β4 ≈ −0.06 s⁻¹) they hold v at −(β9 ψ + β10)/β4 ≈ 10 m/s, far outside the fitted
range. They are scaled down (β8 = 0.0002, β9 = −0.002, β10 = 0.006) so that the
heading-dependent sway is ≈ 0.07–0.14 m/s on the two lawn-mower headings — the size
of the sway error the thesis reported in Ohau (§2.5.3).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from auvgraph.errors import AuvgraphError
from auvgraph.io.tables import Manifest, Mission, Origin, Table
from auvgraph.model.modelfile import (
    BASELINE_ALPHA,
    BASELINE_BETA,
    BASELINE_GAMMA,
    OHAU_CALIBRATED_ALPHA,
    OHAU_CALIBRATED_BETA,
    OHAU_CALIBRATED_GAMMA,
    gavia_baseline,
)
from auvgraph.model.parameters import HydroModel
from auvgraph.sim import currents as cur
from auvgraph.sim.deep_scenarios import deep_scenarios
from auvgraph.sim.midwater_scenarios import midwater_scenarios
from auvgraph.sim.sensors import ControlsConfig, DvlConfig, ImuConfig, SensorSuite, simulate_sensors
from auvgraph.sim.sixdof_scenarios import sixdof_scenarios
from auvgraph.sim.survey import survey_scenarios
from auvgraph.sim.vehicle import AutopilotConfig, InitialState, Leg, VehicleTruth, simulate_vehicle

# Table 2.3, RLS on ID manoeuvre 2 (α1–α8, β1–β7, γ1–γ6).
RLS_ID2_ALPHA = (0.3502, 0.0550, -2.8987, -7.4594, -18.2884, -29.7355, -16.1337, -12.7996)
RLS_ID2_BETA = (0.0135, 0.0031, 0.0173, -0.0722, 0.0004, 0.0003, 0.0016)
RLS_ID2_GAMMA = (-0.0062, -0.0186, -0.9837, 0.0044, -0.0032, 0.0020)

DEFAULT_VEHICLE_SEED = 2017
ID2_WEIGHT = 0.2
PERTURBATION = 0.02


def true_vehicle(vehicle_seed: int = DEFAULT_VEHICLE_SEED, thrust_coefficient: float | None = None,
                 name: str = "simulated-gavia") -> HydroModel:
    """The simulated "true" Gavia in calm water (see the module docstring)."""
    rng = np.random.default_rng(vehicle_seed)
    mix = lambda a, b: (1 - ID2_WEIGHT) * np.asarray(a) + ID2_WEIGHT * np.asarray(b)  # noqa: E731
    alpha = mix(BASELINE_ALPHA[:8], RLS_ID2_ALPHA)
    beta = mix(BASELINE_BETA[:7], RLS_ID2_BETA)
    gamma = mix(BASELINE_GAMMA, RLS_ID2_GAMMA)
    jitter = lambda x: x * (1 + np.clip(PERTURBATION * rng.standard_normal(x.size), -0.05, 0.05))  # noqa: E731
    alpha, beta, gamma = jitter(alpha), jitter(beta), jitter(gamma)
    scale = rng.uniform(0.96, 1.04)
    x_n = gavia_baseline().thrust_coefficient * scale if thrust_coefficient is None else thrust_coefficient
    return HydroModel(alpha=tuple(np.round(np.r_[alpha, 0.0, 0.0, 0.0], 6)),
                      beta=tuple(np.round(np.r_[beta, 0.0, 0.0, 0.0], 6)),
                      gamma=tuple(np.round(gamma, 6)), thrust_coefficient=float(np.round(x_n, 10)),
                      name=name, description="simulated true vehicle (auvgraph.sim.scenarios.true_vehicle)")


def changed_vehicle(base: HydroModel, thrust_scale: float = 1.0, drag_scale: float = 1.0,
                    heave_offset: float = 0.0) -> HydroModel:
    """``base`` after a change since its identification, as in the field: thrust × ``thrust_scale``
    (a worn or fouled propeller), the surge drag α4–α6 × ``drag_scale`` (a payload, a new
    sensor), a steady heave velocity offset of ``heave_offset`` m/s (a trim change:
    γ6 += −γ3 · offset, since the steady w is −γ6/γ3)."""
    alpha, gamma = np.array(base.alpha), np.array(base.gamma)
    alpha[3:6] *= drag_scale
    gamma[5] += -gamma[2] * heave_offset
    return base.replace(alpha=tuple(alpha), gamma=tuple(gamma),
                        thrust_coefficient=base.thrust_coefficient * thrust_scale)


OHAU_SWAY_TERMS = (0.0002, -0.002, 0.006)   # β8, β9, β10 (scaled, see the module docstring)


def ohau_vehicle(base: HydroModel) -> HydroModel:
    """``base`` in the Lake Ohau environment (Table 2.5 changes, see the module docstring)."""
    d_alpha = np.subtract(OHAU_CALIBRATED_ALPHA, BASELINE_ALPHA)
    d_beta = np.subtract(OHAU_CALIBRATED_BETA, BASELINE_BETA)
    d_gamma = np.subtract(OHAU_CALIBRATED_GAMMA, BASELINE_GAMMA)
    d_beta[7:] = 0.0
    alpha = np.asarray(base.alpha) + d_alpha
    beta = np.asarray(base.beta) + d_beta
    beta[7:] = OHAU_SWAY_TERMS
    gamma = np.asarray(base.gamma) + d_gamma
    return base.replace(alpha=tuple(np.round(alpha, 6)), beta=tuple(np.round(beta, 6)),
                        gamma=tuple(np.round(gamma, 6)), name=base.name + "-ohau")


def vehicle_record(model: HydroModel) -> dict:
    """The ``extra["simulation"]["vehicle"]`` dict of a true vehicle."""
    if hasattr(model, "record"):     # a 6-DOF class (auvgraph.sim.sixdof) records itself
        return model.record()
    return {"name": model.name, "alpha": list(model.alpha), "beta": list(model.beta),
            "gamma": list(model.gamma), "thrust_coefficient": model.thrust_coefficient,
            "lateral_limit": model.lateral_limit}


def own_model(mission) -> HydroModel:
    """The right model for a mission a (3-DOF) true vehicle flew: the Gavia baseline file with that
    vehicle's coefficients, from the record :func:`vehicle_record` left in its manifest (the
    baseline's ranges and stated σ kept)."""
    veh = mission.manifest.extra["simulation"]["vehicle"]
    return gavia_baseline().replace(alpha=tuple(veh["alpha"]), beta=tuple(veh["beta"]), gamma=tuple(veh["gamma"]),
                                    thrust_coefficient=veh["thrust_coefficient"])


# --- scenario setup --------------------------------------------------------------

@dataclass
class Setup:
    """Everything :func:`simulate_scenario` needs to fly and sample one mission."""

    plan: list[Leg]
    vehicle: HydroModel
    current: cur.CurrentField
    seabed: cur.Seabed
    sensors: SensorSuite
    initial: InitialState
    description: str
    origin: Origin | None = None
    segments: list[dict] = field(default_factory=list)
    info: dict = field(default_factory=dict)
    autopilot: AutopilotConfig = AutopilotConfig()
    current_truth_dt: float = 60.0


@dataclass(frozen=True)
class Scenario:
    name: str
    summary: str
    default_seed: int
    build: Callable[..., Setup]
    options: tuple[str, ...] = ()   # scenario-specific overrides build() accepts


def _leg_segments(plan: list[Leg], names: set[str]) -> list[dict]:
    out, t = [], 0.0
    for leg in plan:
        if leg.name in names:
            out.append({"name": leg.name, "t0": round(t, 4), "t1": round(t + leg.duration, 4)})
        t += leg.duration
    return out


def _vehicle(opts: dict) -> HydroModel:
    if "vehicle" in opts:
        return opts["vehicle"]
    return true_vehicle(opts.get("vehicle_seed", DEFAULT_VEHICLE_SEED), opts.get("thrust_coefficient"))


TREVALLYN = Origin(-41.4330, 147.0970)
OHAU = Origin(-44.2330, 169.8500)
TAMAR = Origin(-41.2167, 146.9000)
BLUEWATER = Origin(-43.5000, 148.5000)

#: The long shipped ID and lawn-mower missions: IMU and attitude at 25 Hz (the thesis'
#: INS logged at 25 Hz), RPM at 10 Hz, truth at 5 Hz, no ADCP (not used for
#: identification; it would double the size), to keep the repository small.
_LONG_SUITE = SensorSuite(imu=ImuConfig(rate_hz=25.0), controls=ControlsConfig(rate_hz=10.0),
                          gps=None, adcp=None, truth_rate_hz=5.0)


def build_trevallyn_id(rng: np.random.Generator, **opts) -> Setup:
    """ID manoeuvre 1 (§2.2.2, Figure 2.3): yaw zig-zag 0–260 s (±35° every 20 s),
    pitch zig-zag 260–660 s (depth 2.5 ↔ 7.5 m every 25 s at up to 15° pitch), RPM
    steps 450 → 975 in 75 RPM steps of 30 s from 660 to 900 s; at 2.5–7.5 m over a
    flat 14 m bed (altitude 6.5–11.5 m, DVL locked throughout, 5 Hz)."""
    scale = float(opts.get("time_scale", 1.0))
    base = float(rng.uniform(-math.pi, math.pi))
    plan: list[Leg] = []
    for k in range(13):
        plan.append(Leg(20 * scale, 700 + float(rng.integers(-4, 5)) * 10, base + (1 if k % 2 == 0 else -1) * math.radians(35), depth=4.0, name="yaw-zigzag"))
    for k in range(16):
        plan.append(Leg(25 * scale, 700, base, depth=7.5 if k % 2 == 0 else 2.5,
                        pitch_max=math.radians(15), name="pitch-zigzag"))
    for rpm in range(450, 976, 75):
        plan.append(Leg(30 * scale, float(rpm), base, depth=5.0, name="rpm-steps"))
    return _trevallyn_setup(rng, plan, base, opts,
                            "Lake Trevallyn identification manoeuvre (calm water): yaw zig-zag, "
                            "pitch zig-zag, RPM steps 450-975, DVL bottom lock throughout.")


def build_trevallyn_val(rng: np.random.Generator, **opts) -> Setup:
    """A validation run with the same vehicle: pitch zig-zag first (depth 3 ↔ 6.5 m
    every 20 s, up to 12°), then a yaw zig-zag (±25° every 15 s), then RPM steps down
    from 975 to 450 (22.5 s each); 600 s."""
    scale = float(opts.get("time_scale", 1.0))
    base = float(rng.uniform(-math.pi, math.pi))
    plan: list[Leg] = []
    for k in range(12):
        plan.append(Leg(20 * scale, 700, base, depth=6.5 if k % 2 == 0 else 3.0,
                        pitch_max=math.radians(12), name="pitch-zigzag"))
    for k in range(12):
        plan.append(Leg(15 * scale, 700 + float(rng.integers(-3, 4)) * 10,
                        base + (1 if k % 2 == 0 else -1) * math.radians(25), depth=4.5, name="yaw-zigzag"))
    for rpm in range(975, 449, -75):
        plan.append(Leg(22.5 * scale, float(rpm), base, depth=4.5, name="rpm-steps"))
    return _trevallyn_setup(rng, plan, base, opts,
                            "Lake Trevallyn validation run (calm water): pitch zig-zag, yaw zig-zag, "
                            "RPM steps 975-450, DVL bottom lock throughout.")


def _trevallyn_setup(rng, plan, base, opts, description) -> Setup:
    current = cur.UniformCurrent((0.002, 0.002, 0.0))   # §2.2.2: ADCP means ~0.002 m/s
    suite = _LONG_SUITE.with_overrides({"dvl": {"rate_hz": 5.0}})
    return Setup(plan=plan, vehicle=_vehicle(opts), current=current, seabed=cur.flat_seabed(14.0),
                 sensors=suite, initial=InitialState(depth=plan[0].depth or 4.0, heading=base,
                                                     rpm=plan[0].rpm),
                 description=description, origin=TREVALLYN,
                 segments=_leg_segments_grouped(plan))


def _leg_segments_grouped(plan: list[Leg]) -> list[dict]:
    """One segment per run of consecutive legs with the same name."""
    out: list[dict] = []
    t = 0.0
    for leg in plan:
        if out and out[-1]["name"] == leg.name and abs(out[-1]["t1"] - round(t, 4)) < 1e-9:
            out[-1]["t1"] = round(t + leg.duration, 4)
        else:
            out.append({"name": leg.name, "t0": round(t, 4), "t1": round(t + leg.duration, 4)})
        t += leg.duration
    return out


def build_ohau(rng: np.random.Generator, **opts) -> Setup:
    """Lake Ohau lawn-mower (§2.2.2): eight 120 s transects at 8 m altitude over a
    rough bed (water depth ≈ 50–60 m), headings 30° and −150° (away from ±180°, where
    the wrapped ψ of α9–α11, β8–β10 would jump), 25 s turns between; a 0.15 m/s
    current towards ≈ 100° with a weak shear. Runs 1–4 calibrate, 5–8 test."""
    run_s = float(opts.get("run_duration", 120.0))
    n_runs = int(opts.get("n_runs", 8))
    headings = (math.radians(30.0), math.radians(-150.0))
    plan: list[Leg] = []
    for k in range(n_runs):
        if k:
            plan.append(Leg(25.0, 700, headings[k % 2], altitude=8.0, name="turn"))
        plan.append(Leg(run_s, 700, headings[k % 2], altitude=8.0, name=f"run{k + 1}"))
    seabed = cur.random_rough_seabed(rng, depth0=55.0, rms=1.5, wavelengths=(60.0, 120.0, 250.0),
                                     slope_north=0.004)
    direction = math.radians(100.0 + rng.uniform(-10, 10))
    current = (cur.UniformCurrent((0.11 * math.cos(direction), 0.11 * math.sin(direction), 0.0))
               + cur.PowerLawShear((0.045 * math.cos(direction), 0.045 * math.sin(direction), 0.0),
                                   seabed_depth=60.0))
    start_depth = seabed.depth_at_float(0.0, 0.0) - 8.0
    return Setup(plan=plan, vehicle=ohau_vehicle(_vehicle(opts)), current=current, seabed=seabed,
                 sensors=_LONG_SUITE, initial=InitialState(depth=start_depth, heading=headings[0]),
                 description="Lake Ohau lawn-mower: eight transects at 8 m altitude over rough "
                             "bathymetry in a 0.15 m/s current; runs 1-4 calibrate, runs 5-8 test.",
                 origin=OHAU, segments=_leg_segments(plan, {f"run{k + 1}" for k in range(n_runs)}))


#: METHOD.md Table 5.2 (thesis Table 5.2): depth (m), descent time (s), mean flow (m/s).
TAMAR_TABLE = {1: (20.0, 28.0, 0.08), 2: (28.0, 51.0, 0.10), 3: (22.0, 31.0, 0.30),
               4: (22.0, 30.0, 0.51), 5: (27.0, 45.0, 0.71), 6: (31.0, 61.0, 0.86)}
TAMAR_ALTITUDE = 3.0      # m: seabed this far below the descent depth
TAMAR_DVL_RANGE = 5.0     # m: bottom lock only in the last metres of the descent


def tamar_current(rng: np.random.Generator, depth: float, seabed: float, mean_flow: float,
                  spacing: float = 0.5) -> cur.TabulatedCurrent:
    """A sheared tidal profile: speed ∝ ((H − z)/H)^(1/7) (H the seabed depth), the
    direction veering by a seeded 25–50° from surface to bed; scaled so that the mean
    horizontal speed over the 1 m grid 0…``depth`` (the column the vehicle dives
    through, what the ADCP averaged in Table 5.2) equals ``mean_flow``."""
    direction = rng.uniform(-math.pi, math.pi)
    veer = math.radians(rng.uniform(25.0, 50.0)) * (1 if rng.random() < 0.5 else -1)
    z = np.arange(0.0, seabed + 0.5 * spacing, spacing)
    shape = np.clip((seabed - z) / seabed, 0.0, 1.0) ** (1.0 / 7.0)
    grid = np.arange(0.0, depth + 0.5, 1.0)
    mean_shape = np.mean(np.clip((seabed - grid) / seabed, 0.0, 1.0) ** (1.0 / 7.0))
    speed = mean_flow / mean_shape * shape
    angle = direction + veer * z / seabed
    vel = np.column_stack([speed * np.cos(angle), speed * np.sin(angle), np.zeros_like(z)])
    return cur.TabulatedCurrent(tuple(z.tolist()), tuple(map(tuple, np.round(vel, 6).tolist())))


def mean_flow(current: cur.CurrentField, depth: float, t: float = 0.0) -> float:
    """Mean horizontal current speed over the 1 m grid 0…depth (m/s)."""
    grid = np.arange(0.0, depth + 0.5, 1.0)
    c = current.velocity(grid, np.full(grid.size, t))
    return float(np.mean(np.hypot(c[:, 0], c[:, 1])))


def _descent_time(truth: VehicleTruth, depth: float) -> float:
    d = truth.position[:, 2]
    start = truth.t[np.argmax(d > 0.5)]
    end = truth.t[np.argmax(d >= depth - 0.5)]
    return float(end - start)


def dive_plan(surface_s: float, depth: float, pitch: float, heading: float, dive_s: float,
              level_s: float, rpm: float = 700.0) -> list[Leg]:
    return [Leg(surface_s, rpm, heading, depth=0.2, name="surface"),
            Leg(dive_s, rpm, heading, depth=depth, pitch_max=pitch, name="descent"),
            Leg(level_s, rpm, heading, depth=depth, name="level")]


def fit_dive_pitch(model: HydroModel, depth: float, descent_s: float, heading: float,
                   current: cur.CurrentField) -> float:
    """The dive pitch limit (rad) whose descent — from depth 0.5 m to ``depth`` − 0.5 m,
    without attitude wobble — takes ``descent_s``; bisection on 5°–40°."""
    lo, hi = math.radians(5.0), math.radians(40.0)
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        plan = dive_plan(5.0, depth, mid, heading, descent_s * 2.5 + 20.0, 1.0)
        truth = simulate_vehicle(model, plan, current=current, initial=InitialState(depth=0.2, heading=heading),
                                 dt=0.04)
        if _descent_time(truth, depth) > descent_s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def build_tamar(mission: int):
    def build(rng: np.random.Generator, **opts) -> Setup:
        depth, descent_s, flow = TAMAR_TABLE[mission]
        seabed_depth = depth + TAMAR_ALTITUDE
        heading = float(rng.uniform(-math.pi, math.pi))
        current = tamar_current(rng, depth, seabed_depth, flow)
        vehicle = _vehicle(opts)
        pitch = fit_dive_pitch(vehicle, depth, descent_s, heading, current)
        surface_s = float(opts.get("surface_run", 30.0))
        level_s = float(opts.get("level_run", 25.0))
        plan = dive_plan(surface_s, depth, pitch, heading, descent_s + 10.0, level_s)
        suite = SensorSuite(dvl=DvlConfig(max_range=TAMAR_DVL_RANGE))
        return Setup(plan=plan, vehicle=vehicle, current=current, seabed=cur.flat_seabed(seabed_depth),
                     sensors=suite, initial=InitialState(depth=0.2, heading=heading),
                     description=(f"Tamar estuary mission {mission} (thesis Table 5.2): descent to {depth:g} m "
                                  f"in ~{descent_s:g} s at 700 RPM through a sheared current of mean "
                                  f"{flow:g} m/s; GPS surface run, DVL lock only at the bottom."),
                     origin=TAMAR, segments=_leg_segments(plan, {"surface", "descent", "level"}),
                     info={"table_5_2": {"depth_m": depth, "descent_s": descent_s, "mean_flow_mps": flow},
                           "dive_pitch_deg": math.degrees(pitch)})
    return build


def build_bluewater_500(rng: np.random.Generator, **opts) -> Setup:
    """A 500 m descent at 25° pitch through a sheared, layered current (upper layer
    ≈ 0.35 m/s above a tanh interface at 120 m, a slower veered lower layer, a
    power-law bottom boundary layer), 1200 kHz DVL locking within 30 m of the bed,
    then a 120 s level run at 15 m altitude."""
    heading = float(rng.uniform(-math.pi, math.pi))
    bed = float(opts.get("seabed_depth", 500.0))
    depth = bed - 15.0
    plan = dive_plan(float(opts.get("surface_run", 60.0)), depth, math.radians(25), heading,
                     depth / 0.8 + 30.0, float(opts.get("level_run", 120.0)))
    current = _bluewater_current(rng, bed)
    return Setup(plan=plan, vehicle=_vehicle(opts), current=current, seabed=cur.flat_seabed(bed),
                 sensors=SensorSuite(), initial=InitialState(depth=0.2, heading=heading),
                 description=f"Blue-water descent to {depth:g} m through a sheared, layered current; "
                             "1200 kHz DVL locks within 30 m of the seabed.",
                 origin=BLUEWATER, segments=_leg_segments(plan, {"surface", "descent", "level"}))


def _bluewater_current(rng, bed: float) -> cur.CurrentField:
    a = rng.uniform(-math.pi, math.pi)
    b = a + rng.uniform(0.6, 1.4)
    return (cur.LayeredCurrent(upper=(0.35 * math.cos(a), 0.35 * math.sin(a), 0.0),
                               lower=(0.08 * math.cos(b), 0.08 * math.sin(b), 0.0),
                               interface_depth=120.0, thickness=25.0)
            + cur.PowerLawShear((0.08 * math.cos(b), 0.08 * math.sin(b), 0.0), seabed_depth=bed))


def build_bluewater_1h(rng: np.random.Generator, **opts) -> Setup:
    """One hour: 60 s surface run, descent at 25° to 15 m above a 300 m bed, four
    survey legs at 15 m altitude with 25 s turns, ascent at 25°, 60 s at the surface;
    the layered current strengthens by 20 % over the hour (linear tide)."""
    heading = float(rng.uniform(-math.pi, math.pi))
    bed = float(opts.get("seabed_depth", 300.0))
    depth = bed - 15.0
    total = float(opts.get("duration", 3600.0))
    transit = depth / 0.8 + 10.0
    survey = total - 120.0 - 2 * transit - 3 * 25.0
    if survey < 40.0:
        raise ValueError(f"bluewater-1h: duration {total:g} s is too short for a {bed:g} m seabed")
    plan = [Leg(60.0, 700, heading, depth=0.2, name="surface"),
            Leg(transit, 700, heading, depth=depth, pitch_max=math.radians(25), name="descent")]
    for k in range(4):
        if k:
            plan.append(Leg(25.0, 700, heading + k * math.pi / 2, altitude=15.0, name="turn"))
        plan.append(Leg(survey / 4, 700, heading + k * math.pi / 2, altitude=15.0, name=f"leg{k + 1}"))
    plan += [Leg(transit, 700, heading + math.pi, depth=0.2, pitch_max=math.radians(25), name="ascent"),
             Leg(60.0, 700, heading + math.pi, depth=0.2, name="surface-end")]
    current = cur.LinearTide(_bluewater_current(rng, bed), rate=0.2 / 3600.0)
    return Setup(plan=plan, vehicle=_vehicle(opts), current=current, seabed=cur.flat_seabed(bed),
                 sensors=SensorSuite(), initial=InitialState(depth=0.2, heading=heading),
                 description="One-hour blue-water mission: descent, four survey legs, ascent "
                             "(performance scenario).", origin=BLUEWATER,
                 segments=_leg_segments(plan, {"surface", "descent", "ascent", "surface-end"}
                                        | {f"leg{k + 1}" for k in range(4)}),
                 current_truth_dt=60.0)


SCENARIOS: dict[str, Scenario] = {
    "trevallyn-id": Scenario("trevallyn-id", "calm-water identification: yaw and pitch zig-zags, "
                             "RPM steps 450-975 (900 s, DVL locked)", 101, build_trevallyn_id,
                             ("time_scale",)),
    "trevallyn-val": Scenario("trevallyn-val", "calm-water validation run, same vehicle, other "
                              "manoeuvres (600 s)", 202, build_trevallyn_val, ("time_scale",)),
    "ohau-lawnmower": Scenario("ohau-lawnmower", "eight transects at 8 m altitude in a 0.15 m/s "
                               "current; runs 1-4 calibrate, 5-8 test", 303, build_ohau,
                               ("run_duration", "n_runs")),
    **{f"tamar-m{k}": Scenario(f"tamar-m{k}", f"Tamar descent {k} of Table 5.2: "
                               f"{TAMAR_TABLE[k][0]:g} m in ~{TAMAR_TABLE[k][1]:g} s, mean flow "
                               f"{TAMAR_TABLE[k][2]:g} m/s", 500 + k, build_tamar(k),
                               ("surface_run", "level_run"))
       for k in range(1, 7)},
    "bluewater-500": Scenario("bluewater-500", "500 m descent through a sheared, layered current "
                              "(1200 kHz DVL, lock <= 30 m altitude)", 700, build_bluewater_500,
                              ("seabed_depth", "surface_run", "level_run")),
    "bluewater-1h": Scenario("bluewater-1h", "one hour: descent, survey legs, ascent "
                             "(performance)", 800, build_bluewater_1h, ("duration", "seabed_depth")),
}

# the 6-DOF vehicle classes (NPS AUV II, Delphin2): auvgraph.sim.sixdof_scenarios
SCENARIOS.update(sixdof_scenarios())
# multi-hour survey days (performance): auvgraph.sim.survey
SCENARIOS.update(survey_scenarios())
# deep, outlier-heavy descents (200-500 m beds, IMU spikes): auvgraph.sim.deep_scenarios
SCENARIOS.update(deep_scenarios())
# mid-water surveys between surface fixes, no bottom lock (the model calibration): auvgraph.sim.midwater_scenarios
SCENARIOS.update(midwater_scenarios())

_COMMON_OPTIONS = ("vehicle", "vehicle_seed", "thrust_coefficient", "dt", "sensors")
_SENSOR_NAMES = ("imu", "attitude", "controls", "depth", "gps", "dvl", "water_track", "adcp",
                 "truth_rate_hz")


def simulate_scenario(name: str, seed: int | None = None, **overrides) -> Mission:
    """Fly scenario ``name`` with ``seed`` (default: its ``default_seed``).

    Overrides: ``dt`` (integrator step, s), ``vehicle`` (a HydroModel),
    ``vehicle_seed``, ``thrust_coefficient`` (true vehicle), ``sensors`` (a dict for
    :meth:`SensorSuite.with_overrides`) or the sensor names directly
    (``imu={"rate_hz": 25}``, ``adcp=None``, ``truth_rate_hz=...``), and the
    scenario's own options (``Scenario.options``, e.g. ``level_run`` for tamar).
    """
    if name not in SCENARIOS:
        raise AuvgraphError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    scenario = SCENARIOS[name]
    unknown = set(overrides) - set(_COMMON_OPTIONS) - set(_SENSOR_NAMES) - set(scenario.options)
    if unknown:
        raise TypeError(f"scenario {name!r} does not take {sorted(unknown)}; it takes "
                        f"{sorted(set(_COMMON_OPTIONS) | set(_SENSOR_NAMES) | set(scenario.options))}")
    seed = scenario.default_seed if seed is None else int(seed)
    rng = np.random.default_rng(seed)
    plan_rng, wobble_rng, sensor_rng = rng.spawn(3)
    build_opts = {k: v for k, v in overrides.items() if k in scenario.options or k in
                  ("vehicle", "vehicle_seed", "thrust_coefficient")}
    setup = scenario.build(plan_rng, **build_opts)
    sensor_overrides = dict(overrides.get("sensors", {}))
    sensor_overrides.update({k: v for k, v in overrides.items() if k in _SENSOR_NAMES})
    suite = setup.sensors.with_overrides(sensor_overrides)
    dt = float(overrides.get("dt", 0.02))
    fly = getattr(setup.vehicle, "simulate", None)   # a 6-DOF class flies itself
    if fly is None:
        fly = functools.partial(simulate_vehicle, setup.vehicle)
    truth = fly(setup.plan, current=setup.current, seabed=setup.seabed, initial=setup.initial,
                autopilot=setup.autopilot, dt=dt, rng=wobble_rng)
    return mission_from_truth(name, seed, setup, suite, truth, sensor_rng, dt)


def mission_from_truth(name: str, seed: int, setup: Setup, suite: SensorSuite, truth: VehicleTruth,
                       rng: np.random.Generator, dt: float) -> Mission:
    """Sample the sensors and assemble the Mission (manifest extras included)."""
    streams = simulate_sensors(truth, suite, rng)
    t0, t1 = float(truth.t[0]), float(truth.t[-1])
    max_depth = float(np.ceil(max(setup.seabed.depth_at(truth.position[:, 0], truth.position[:, 1]).max(),
                                  truth.position[:, 2].max())))
    times = np.arange(t0, t1 + 1e-9, setup.current_truth_dt) if setup.current.time_varying else None
    table = cur.current_truth_table(setup.current, max_depth, times)
    for key in ("cn", "ce", "cd"):      # 1e-6 m/s, like the other truth columns' resolution
        table[key] = np.round(table[key], 6) + 0.0
    streams["current_truth"] = Table("current_truth", table)
    info = dict(setup.info)
    if "table_5_2" in info:
        info["descent_time_s"] = round(_descent_time(truth, info["table_5_2"]["depth_m"]), 3)
        info["mean_flow_mps"] = round(mean_flow(setup.current, info["table_5_2"]["depth_m"]), 6)
    simulation = {
        "scenario": name, "seed": seed, "vehicle": vehicle_record(setup.vehicle),
        "current": setup.current.describe(), "seabed": setup.seabed.describe(),
        "autopilot": dataclasses.asdict(setup.autopilot),
        "integrator": {"method": "IMEX Runge-Kutta ARS(2,2,2), surge drag and thrust implicit", "dt_s": dt},
        "regenerate": f"auvgraph simulate {name} --out DIR --seed {seed}",
        "faults": [], **info,
    }
    extra = {"sensors": suite.describe(), "simulation": simulation}
    if setup.segments:
        extra["segments"] = setup.segments
    manifest = Manifest(name=name, streams={}, description=setup.description, origin=setup.origin,
                        extra=extra)
    return Mission(manifest, streams, None)
