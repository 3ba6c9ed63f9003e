"""Deep, outlier-heavy descents (issue 16): 200–500 m seabeds, IMU spikes on up to 30 %
of the samples, opposed layers, strong shear and a tide that grows while the vehicle dives.

Each scenario is a :class:`DeepDescent` (data): a surface GPS run, a dive at
``pitch_deg`` to ``level_altitude`` above a flat bed, a level run in DVL bottom lock.
The IMU spikes are the sensor's own model (:class:`auvgraph.sim.sensors.ImuConfig`:
on a fraction ``imu_spike_fraction`` of the samples all three accelerometer axes get
an extra N(0, ``imu_spike_sigma``²) m/s²), so the spike draws are part of the
scenario seed. The current is the sum of the components of ``current`` (each a
dict with a ``kind``, see :func:`deep_current`), optionally scaled by a tide that
grows linearly in time (``tide_rate_per_s``: the fractional change per second,
:class:`auvgraph.sim.currents.LinearTide`). The current's direction is drawn from
the scenario seed; each component's own direction is an offset from it.

The vehicle is the simulated Gavia of the thesis (``vehicle="gavia"``:
:func:`auvgraph.sim.scenarios.true_vehicle`, 3-DOF) or a 6-DOF class of
:mod:`auvgraph.sim.sixdof` (``npsauv``, ``delphin2``, whose smoother model comes from
``auvgraph identify`` on its ``-id`` run). For a 6-DOF class ``rpm`` and the
lengths and times scale with the vehicle as in :mod:`auvgraph.sim.sixdof_scenarios`.

``benchmarks/deep_descents.py`` smooths each of them beside the same smoother told
the true current and the thesis pipeline (docs/reliability.md, "Deep descents").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from auvgraph.sim import currents as cur
from auvgraph.sim.sensors import AdcpConfig, DvlConfig, ImuConfig, SensorSuite
from auvgraph.sim.vehicle import InitialState, Leg


@dataclass(frozen=True)
class DeepDescent:
    """One deep descent (lengths in m, times in s, speeds in m/s, angles in degrees)."""

    name: str
    vehicle: str                     # "gavia" or a 6-DOF class of auvgraph.sim.sixdof
    summary: str
    seed: int
    seabed_depth: float
    current: tuple[dict, ...]        # summed components, see deep_current
    tide_rate_per_s: float = 0.0     # the whole field × (1 + rate·t)
    imu_spike_fraction: float = 0.3
    imu_spike_sigma: float = 4.0     # m/s², per axis
    level_altitude: float = 15.0
    pitch_deg: float = 25.0
    rpm: float = 700.0
    descent_rate: float = 0.8        # m/s: a lower bound of the vertical speed, sizes the dive leg
    surface_s: float = 60.0
    level_s: float = 90.0
    dvl_max_range: float = 30.0      # 1200 kHz: lock within 30 m of the bed
    adcp_bin_size: float = 0.5
    adcp_blanking: float = 0.44


DEEP_DESCENTS: tuple[DeepDescent, ...] = (
    DeepDescent("gavia-deep-opposed", "gavia",
                "Gavia, 300 m bed: +-0.4 m/s layers opposed across a sharp interface at 140 m, "
                "IMU spikes on 30 % of samples", 1601, seabed_depth=300.0,
                current=({"kind": "opposed", "speed": 0.4, "interface_depth": 140.0, "thickness": 4.0},)),
    DeepDescent("gavia-deep-shear", "gavia",
                "Gavia, 500 m bed: 1.0 m/s at the surface to 0.05 m/s at the bed veering 120 deg, "
                "IMU spikes on 20 % of samples", 1602, seabed_depth=500.0, imu_spike_fraction=0.2,
                current=({"kind": "shear", "surface_speed": 1.0, "bottom_speed": 0.05, "veer_deg": 120.0},)),
    DeepDescent("gavia-deep-tide", "gavia",
                "Gavia, 400 m bed: 0.3 m/s layers opposed at 180 m over a 0.2 m/s shear, the whole "
                "field growing 0.1 %/s (x1.7 over the mission), IMU spikes on 30 % of samples", 1603,
                seabed_depth=400.0, tide_rate_per_s=1.0e-3,
                current=({"kind": "opposed", "speed": 0.3, "interface_depth": 180.0, "thickness": 6.0},
                         {"kind": "shear", "surface_speed": 0.2, "bottom_speed": 0.0, "veer_deg": 0.0,
                          "direction_deg": 90.0})),
    DeepDescent("npsauv-deep-opposed", "npsauv",
                "NPS AUV II, 300 m bed: +-0.35 m/s layers opposed at 120 m, IMU spikes on 30 % of "
                "samples", 1611, seabed_depth=300.0, level_altitude=10.0, pitch_deg=20.0, rpm=1300.0,
                descent_rate=0.42, level_s=60.0, dvl_max_range=40.0, adcp_bin_size=2.0, adcp_blanking=1.0,
                current=({"kind": "opposed", "speed": 0.35, "interface_depth": 120.0, "thickness": 5.0},)),
    DeepDescent("npsauv-deep-shear", "npsauv",
                "NPS AUV II, 500 m bed: 0.9 m/s at the surface to 0.05 m/s at the bed veering 90 deg, "
                "IMU spikes on 20 % of samples", 1612, seabed_depth=500.0, imu_spike_fraction=0.2,
                level_altitude=10.0, pitch_deg=20.0, rpm=1300.0, descent_rate=0.42, level_s=60.0,
                dvl_max_range=40.0, adcp_bin_size=2.0, adcp_blanking=1.0,
                current=({"kind": "shear", "surface_speed": 0.9, "bottom_speed": 0.05, "veer_deg": 90.0},)),
    DeepDescent("npsauv-deep-tide", "npsauv",
                "NPS AUV II, 200 m bed: 0.25 m/s layers opposed at 90 m, the whole field growing "
                "0.1 %/s (x1.6 over the mission), IMU spikes on 30 % of samples", 1613,
                seabed_depth=200.0, tide_rate_per_s=1.0e-3, level_altitude=10.0, pitch_deg=20.0,
                rpm=1300.0, descent_rate=0.42, level_s=60.0, dvl_max_range=40.0, adcp_bin_size=2.0,
                adcp_blanking=1.0,
                current=({"kind": "opposed", "speed": 0.25, "interface_depth": 90.0, "thickness": 4.0},)),
)


def deep_current(components: tuple[dict, ...], tide_rate_per_s: float, rng: np.random.Generator,
                 seabed_depth: float) -> cur.CurrentField:
    """The current of a :class:`DeepDescent`: the sum of ``components``, × a growing tide.

    Component kinds (speeds m/s, depths m, angles degrees, each along the drawn
    direction plus its optional ``direction_deg``):

    * ``opposed``: ``speed`` above ``interface_depth``, −``speed`` below it, a tanh
      interface of half thickness ``thickness``;
    * ``shear``: ``surface_speed`` at the surface to ``bottom_speed`` at the bed,
      linear in depth, the direction veering by ``veer_deg``;
    * ``uniform``: ``speed`` at every depth.
    """
    base = float(rng.uniform(-math.pi, math.pi))
    parts = []
    for spec in components:
        a = base + math.radians(float(spec.get("direction_deg", 0.0)))
        kind = spec["kind"]
        if kind == "opposed":
            s = float(spec["speed"])
            parts.append(cur.LayeredCurrent(upper=(s * math.cos(a), s * math.sin(a), 0.0),
                                            lower=(-s * math.cos(a), -s * math.sin(a), 0.0),
                                            interface_depth=float(spec["interface_depth"]),
                                            thickness=float(spec["thickness"])))
        elif kind == "shear":
            z = np.linspace(0.0, seabed_depth, 51)
            frac = z / seabed_depth
            speed = spec["surface_speed"] + (spec["bottom_speed"] - spec["surface_speed"]) * frac
            ang = a + math.radians(float(spec["veer_deg"])) * frac
            vel = np.column_stack([speed * np.cos(ang), speed * np.sin(ang), np.zeros_like(z)])
            parts.append(cur.TabulatedCurrent(tuple(z.tolist()), tuple(map(tuple, np.round(vel, 6).tolist()))))
        elif kind == "uniform":
            s = float(spec["speed"])
            parts.append(cur.UniformCurrent((s * math.cos(a), s * math.sin(a), 0.0)))
        else:
            raise ValueError(f"unknown deep-descent current component {kind!r}")
    if not parts:
        raise ValueError("a deep descent needs at least one current component")
    field = parts[0]
    for p in parts[1:]:
        field = field + p
    return cur.LinearTide(field, rate=float(tide_rate_per_s)) if tide_rate_per_s else field


def _suite(spec: DeepDescent, lam: float = 1.0) -> SensorSuite:
    return SensorSuite(imu=ImuConfig(outlier_fraction=spec.imu_spike_fraction, outlier_sigma=spec.imu_spike_sigma),
                       dvl=DvlConfig(max_range=spec.dvl_max_range * lam),
                       adcp=AdcpConfig(bin_size=spec.adcp_bin_size * lam, blanking=spec.adcp_blanking * lam))


def build_deep_descent(spec: DeepDescent):
    """The Scenario.build of a :class:`DeepDescent` (options ``surface_run``, ``level_run`` in s)."""

    def build(rng: np.random.Generator, **opts):
        from auvgraph.sim import scenarios as sc
        from auvgraph.sim import sixdof_scenarios as six

        heading = float(rng.uniform(-math.pi, math.pi))
        if spec.vehicle == "gavia":
            vehicle, lam, rpm_scale, origin, info = sc._vehicle(opts), 1.0, 1.0, sc.BLUEWATER, {}
        else:
            vehicle = six._vehicle(spec, opts)
            lam, rpm_scale = vehicle.scale.length, vehicle.scale.rpm
            origin, info = six.ORIGINS.get(spec.vehicle), six._info(vehicle)
        tscale = math.sqrt(lam)
        bed = spec.seabed_depth * lam
        depth = bed - spec.level_altitude * lam
        rpm = spec.rpm * rpm_scale
        descent_s = depth / (spec.descent_rate * math.sqrt(lam)) + 30.0 * tscale
        plan = [Leg(float(opts.get("surface_run", spec.surface_s)) * tscale, rpm, heading, depth=0.2,
                    name="surface"),
                Leg(descent_s, rpm, heading, depth=depth, pitch_max=math.radians(spec.pitch_deg), name="descent"),
                Leg(float(opts.get("level_run", spec.level_s)) * tscale, rpm, heading, depth=depth, name="level")]
        current = deep_current(spec.current, spec.tide_rate_per_s, rng, bed)
        info = dict(info, deep_descent={"seabed_depth_m": bed, "imu_spike_fraction": spec.imu_spike_fraction,
                                        "imu_spike_sigma_mps2": spec.imu_spike_sigma,
                                        "tide_rate_per_s": spec.tide_rate_per_s,
                                        "current_components": [dict(c) for c in spec.current]})
        return sc.Setup(plan=plan, vehicle=vehicle, current=current, seabed=cur.flat_seabed(bed),
                        sensors=_suite(spec, lam), initial=InitialState(depth=0.2, heading=heading, rpm=rpm),
                        description=f"{spec.summary}; GPS surface run, DVL lock within "
                                    f"{spec.dvl_max_range * lam:g} m of the {bed:g} m bed.",
                        origin=origin, segments=sc._leg_segments(plan, {"surface", "descent", "level"}),
                        info=info, current_truth_dt=30.0)

    return build


def deep_scenarios() -> dict:
    """The Scenario entries, for :data:`auvgraph.sim.scenarios.SCENARIOS`."""
    from auvgraph.sim.scenarios import Scenario

    return {d.name: Scenario(d.name, d.summary, d.seed, build_deep_descent(d), ("surface_run", "level_run"))
            for d in DEEP_DESCENTS}
