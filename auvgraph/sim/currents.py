"""Water current fields and seabeds for the simulator.

A current field gives the water velocity over ground in NED (m/s) as a function of
depth (m, positive down) and time (s)::

    field.velocity(depth, t) -> (N, 3)      # columns cn, ce, cd

Fields add with ``+`` (the velocities sum). The thesis treats the current as a
function of depth only during a descent (§5.3, Algorithm 1: one current per depth
step); the fields here follow that, with an optional linear change in time for a
tide that builds while the vehicle dives.

A seabed gives the water depth (m, positive down) under a NED position::

    seabed.depth_at(north, east) -> (N,)

used for the altitude above the bed (DVL bottom-track validity, ADCP bins that hit
the bed, terrain following).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _as_depth_time(depth, t) -> tuple[np.ndarray, np.ndarray]:
    depth = np.atleast_1d(np.asarray(depth, dtype=float))
    t = np.broadcast_to(np.asarray(0.0 if t is None else t, dtype=float), depth.shape)
    return depth, t


class CurrentField:
    """Base of the current fields: ``velocity(depth, t) -> (N, 3)`` NED m/s."""

    #: True when the field changes in time (current_truth.csv then has a ``t`` column).
    time_varying: bool = False

    def velocity(self, depth, t=None) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __add__(self, other: "CurrentField") -> "SumCurrent":
        return SumCurrent((self, other))

    def describe(self) -> dict:
        """The field's parameters as plain JSON (recorded in the manifest)."""
        out = {"type": type(self).__name__}
        for k, v in vars(self).items():
            if isinstance(v, CurrentField):
                out[k] = v.describe()
            elif isinstance(v, tuple) and v and isinstance(v[0], CurrentField):
                out[k] = [p.describe() for p in v]
            else:
                out[k] = np.asarray(v).tolist()
        return out


@dataclass
class UniformCurrent(CurrentField):
    """The same velocity (NED, m/s) at every depth and time."""

    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def velocity(self, depth, t=None) -> np.ndarray:
        depth, _ = _as_depth_time(depth, t)
        return np.tile(np.asarray(self.velocity_ned, dtype=float), (depth.size, 1))


@dataclass
class PowerLawShear(CurrentField):
    """A boundary-layer profile that falls to zero at the seabed.

        c(z) = c_surface · ((H − z) / H)^(1/exponent),   0 ≤ z ≤ H

    with H the seabed depth (m) and the classical 1/7 law for ``exponent = 7``;
    c = c_surface above the surface and 0 below the bed.
    """

    surface_velocity: tuple[float, float, float] = (0.5, 0.0, 0.0)
    seabed_depth: float = 30.0
    exponent: float = 7.0

    def velocity(self, depth, t=None) -> np.ndarray:
        depth, _ = _as_depth_time(depth, t)
        height = np.clip((self.seabed_depth - depth) / self.seabed_depth, 0.0, 1.0)
        profile = height ** (1.0 / self.exponent)
        return profile[:, None] * np.asarray(self.surface_velocity, dtype=float)


@dataclass
class LayeredCurrent(CurrentField):
    """Two layers joined by a smooth interface.

        c(z) = c_lower + (c_upper − c_lower) · ½ (1 − tanh((z − z_i) / δ))

    with z_i the interface depth and δ its half thickness (m).
    """

    upper: tuple[float, float, float] = (0.2, 0.0, 0.0)
    lower: tuple[float, float, float] = (0.0, 0.2, 0.0)
    interface_depth: float = 20.0
    thickness: float = 2.0

    def velocity(self, depth, t=None) -> np.ndarray:
        depth, _ = _as_depth_time(depth, t)
        upper_weight = 0.5 * (1.0 - np.tanh((depth - self.interface_depth) / self.thickness))
        upper = np.asarray(self.upper, dtype=float)
        lower = np.asarray(self.lower, dtype=float)
        return lower + upper_weight[:, None] * (upper - lower)


@dataclass
class TabulatedCurrent(CurrentField):
    """A measured profile: linear interpolation between tabulated depths, held
    constant above the first and below the last."""

    depths: tuple[float, ...] = (0.0, 10.0)
    velocities: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        d = np.asarray(self.depths, dtype=float)
        v = np.asarray(self.velocities, dtype=float).reshape(-1, 3)
        if d.ndim != 1 or len(d) != len(v) or len(d) < 1 or np.any(np.diff(d) <= 0):
            raise ValueError("TabulatedCurrent needs strictly increasing depths, one (3,) velocity each")

    def velocity(self, depth, t=None) -> np.ndarray:
        depth, _ = _as_depth_time(depth, t)
        d = np.asarray(self.depths, dtype=float)
        v = np.asarray(self.velocities, dtype=float).reshape(-1, 3)
        return np.column_stack([np.interp(depth, d, v[:, k]) for k in range(3)])


@dataclass
class LinearTide(CurrentField):
    """A field scaled linearly in time: c(z, t) = (1 + rate · (t − t0)) · c_base(z).

    ``rate`` is the fractional change per second (e.g. 1e-4: +36 % per hour), a tide
    that builds or slackens while the vehicle is down.
    """

    base: CurrentField = field(default_factory=UniformCurrent)
    rate: float = 0.0
    t0: float = 0.0
    time_varying = True

    def velocity(self, depth, t=None) -> np.ndarray:
        depth, t = _as_depth_time(depth, t)
        return (1.0 + self.rate * (t - self.t0))[:, None] * self.base.velocity(depth, t)


@dataclass
class SumCurrent(CurrentField):
    """The sum of several fields (built by ``a + b``)."""

    parts: tuple[CurrentField, ...] = ()

    @property
    def time_varying(self) -> bool:  # type: ignore[override]
        return any(p.time_varying for p in self.parts)

    def velocity(self, depth, t=None) -> np.ndarray:
        depth, t = _as_depth_time(depth, t)
        total = np.zeros((depth.size, 3))
        for part in self.parts:
            total += part.velocity(depth, t)
        return total

    def __add__(self, other: CurrentField) -> "SumCurrent":
        return SumCurrent(self.parts + (other,))


def current_truth_table(current: CurrentField, max_depth: float, times=None,
                        spacing: float = 1.0) -> dict[str, np.ndarray]:
    """The true current on a ``spacing`` m depth grid from 0 to ``max_depth``
    (current_truth.csv columns). For a time-varying field pass ``times``: the table is
    then in long form, sorted by t and then depth, with a ``t`` column first."""
    depths = np.arange(0.0, max_depth + 0.5 * spacing, spacing)
    if times is None or not current.time_varying:
        c = current.velocity(depths, 0.0 if times is None else float(np.min(times)))
        return {"depth": depths, "cn": c[:, 0], "ce": c[:, 1], "cd": c[:, 2]}
    times = np.asarray(times, dtype=float)
    tt = np.repeat(times, depths.size)
    dd = np.tile(depths, times.size)
    c = current.velocity(dd, tt)
    return {"t": tt, "depth": dd, "cn": c[:, 0], "ce": c[:, 1], "cd": c[:, 2]}


# --- seabeds ---------------------------------------------------------------------

@dataclass
class Seabed:
    """A seabed plane: depth(n, e) = depth0 + slope_north · n + slope_east · e (m)."""

    depth0: float = 30.0
    slope_north: float = 0.0
    slope_east: float = 0.0

    def depth_at(self, north, east) -> np.ndarray:
        north = np.asarray(north, dtype=float)
        return self.depth0 + self.slope_north * north + self.slope_east * np.asarray(east, dtype=float)

    def depth_at_float(self, north: float, east: float) -> float:
        return self.depth0 + self.slope_north * north + self.slope_east * east

    def describe(self) -> dict:
        return {"type": type(self).__name__, **{k: float(v) for k, v in vars(self).items()}}


def flat_seabed(depth: float) -> Seabed:
    return Seabed(depth0=depth)


@dataclass
class RoughSeabed(Seabed):
    """A plane plus a sum of plane waves (bathymetric roughness):

        depth(n, e) = plane(n, e) + Σ_k a_k sin(k_n,k n + k_e,k e + φ_k)
    """

    amplitudes: tuple[float, ...] = ()
    wavenumbers: tuple[tuple[float, float], ...] = ()
    phases: tuple[float, ...] = ()

    def depth_at(self, north, east) -> np.ndarray:
        north = np.asarray(north, dtype=float)
        east = np.asarray(east, dtype=float)
        out = super().depth_at(north, east)
        for a, (kn, ke), ph in zip(self.amplitudes, self.wavenumbers, self.phases):
            out = out + a * np.sin(kn * north + ke * east + ph)
        return out

    def depth_at_float(self, north: float, east: float) -> float:
        out = super().depth_at_float(north, east)
        for a, (kn, ke), ph in zip(self.amplitudes, self.wavenumbers, self.phases):
            out += a * math.sin(kn * north + ke * east + ph)
        return out

    def describe(self) -> dict:
        return {"type": "RoughSeabed", "depth0": self.depth0, "slope_north": self.slope_north,
                "slope_east": self.slope_east, "amplitudes": list(map(float, self.amplitudes)),
                "wavenumbers": [list(map(float, k)) for k in self.wavenumbers],
                "phases": list(map(float, self.phases))}


def random_rough_seabed(rng: np.random.Generator, depth0: float, rms: float,
                        wavelengths=(40.0, 90.0, 200.0), slope_north: float = 0.0,
                        slope_east: float = 0.0) -> RoughSeabed:
    """A rough seabed with seeded random directions and phases; ``rms`` (m) is the
    standard deviation of the roughness (equal share per wave)."""
    n = len(wavelengths)
    amp = rms * math.sqrt(2.0 / n)
    directions = rng.uniform(0.0, 2.0 * math.pi, n)
    phases = rng.uniform(0.0, 2.0 * math.pi, n)
    waves = tuple((2 * math.pi / L * math.cos(a), 2 * math.pi / L * math.sin(a))
                  for L, a in zip(wavelengths, directions))
    return RoughSeabed(depth0=depth0, slope_north=slope_north, slope_east=slope_east,
                       amplitudes=(amp,) * n, wavenumbers=waves, phases=tuple(phases))
