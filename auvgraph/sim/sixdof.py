"""A 6-DOF rigid-body and hydrodynamic truth vehicle (Fossen form), with an autopilot.

The Gavia of :mod:`auvgraph.sim.vehicle` flies the thesis' own regression model; the
vehicle classes here fly a full rigid-body model instead, so that identification
meets the structural mismatch of a real vehicle. Every number of a class lives in its
parameter file (``auvgraph/sim/vehicles/<class>.json``, loaded with
:func:`load_vehicle`); nothing vehicle-specific is in this module.

Equations (body axes FRD, NED nav frame, Z-Y-X Euler angles Θ = (φ, θ, ψ); ν = (u, v,
w, p, q, r) over ground, ν_c = (R_nbᵀ c(d, t), 0) the current in body axes, ν_r = ν − ν_c
the water-relative velocity)::

    M_RB ν̇ + C_RB(ν) ν + M_A ν̇_r + C_A(ν_r) ν_r + D(ν_r) ν_r + g(η) = τ_fins + τ_prop

* M_RB from the mass, the inertia tensor about the body origin and the centre of
  gravity r_g; M_A the (symmetric) added-mass matrix; C_RB and C_A the Coriolis and
  centripetal matrices of each, in the velocity-independent parametrisation
  C(M, ν) = [[0, −S(M₁₁ν₁ + M₁₂ν₂)], [−S(M₁₁ν₁ + M₁₂ν₂), −S(M₂₁ν₁ + M₂₂ν₂)]].
* D(ν_r) ν_r: the class's hydrodynamic derivatives, products ν_i ν_j (the body and fin
  lift of a torpedo hull, e.g. Y_uv u v, M_uq u q), moduli |ν_i| ν_j (quadratic drag,
  X_uu |u| u) and linear terms, plus strip-theory cross-flow drag where the class
  gives drag coefficients: at station x the cross flow (v + x r, w − x q) meets
  −½ ρ C_d h |U_cf| (v + x r) (and likewise in heave), summed over equal strips.
  A published set in the SNAME (Gertler–Hagen) form lumps the added-mass Coriolis
  and Munk terms into its velocity-product derivatives; for such a class
  (``added_mass_coriolis_lumped``) the C_A(ν_r) ν_r products are subtracted from the
  published ones at load, so that the total force is the published one.
* g(η): weight W at r_g and buoyancy B at r_b (Fossen 2021, eq 4.6).
* Fins: rudder δ_r and stern plane δ_s, force and moment ∝ u_r² δ (lift) and u_r² δ²
  (drag), each deflection a first-order lag to its saturated command.
* Propeller: thrust from the shaft speed n (rpm) and the advance speed, either
  ``quadratic`` (T = k_n n|n|) or ``kt_j`` (T = (1 − t) ρ D⁴ K_T(J) n_s|n_s|, n_s in
  rev/s, J = (1 − w_f) u_r / (n_s D), K_T = K_T0 (1 − (J / a)^b)); n follows its command
  with a first-order lag.
* Kinematics: ṗ = R_nb ν_r + c(d, t), Θ̇ = T(Θ) ω. The current's body-axis derivative
  is ν̇_c = −ω × ν_c + R_nbᵀ (∂c/∂d ḋ + ∂c/∂t); the Froude–Krylov force of a current
  that changes in time is neglected (the fields here change by < 1e-3 m/s²).

Autopilot (per class gains in the parameter file, section ``autopilot``): heading
by the rudder, r_d = sat(k_ψ wrap(ψ_c − ψ), r_max), desired yaw moment
M₆₆ ω_r (r_d − r); pitch by the stern plane, q_d = sat(k_θ (θ_c − θ), q_max), desired
moment M₅₅ (ω_q (q_d − q) + k_i ∫(θ_c − θ) dt) (k_i in 1/s³; the integral, clamped, holds the trim
against restoring and Munk moments); each desired moment is divided by the fin's
moment per u_r² δ to give the deflection command. Depth and altitude legs command
θ_c = sat(k_z (d − d_c) + k_ż ḋ, ±θ_max). Heading and pitch commands carry a seeded
wobble (three sinusoids of periods 10–60 s), as the Gavia's do.

Integration: classical Runge–Kutta 4 at a fixed step, the output step ``dt``
split into equal sub-steps no longer than the class's ``max_step_s`` (every time
constant of the classes is ≥ 5 sub-steps). The loop runs on Python floats;
everything after it is vectorised. ``tests/test_sim_sixdof.py`` checks the fourth-order
convergence under step halving.
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
from scipy.optimize import brentq

from auvgraph.sim.currents import CurrentField, Seabed, UniformCurrent
from auvgraph.sim.vehicle import InitialState, Leg, VehicleTruth, pitch_command, wobble, wobble_parameters, wrap_pi

EQUATIONS = "XYZKMN"
VELOCITIES = "uvwpqr"
#: Froude scale exponent of each factor (linear velocity √λ, rate λ^-½, δ 1) and of
#: each equation (force λ³, moment λ⁴): a coefficient scales with λ^(eq − Σ factors),
#: which is also the power of L in its ½ρL^k prime-system dimensionalisation.
_FACTOR_EXPONENT = {"u": 0.5, "v": 0.5, "w": 0.5, "p": -0.5, "q": -0.5, "r": -0.5,
                    "udot": 0.0, "vdot": 0.0, "wdot": 0.0, "pdot": -1.0, "qdot": -1.0, "rdot": -1.0,
                    "d": 0.0}
_EQUATION_EXPONENT = {"X": 3, "Y": 3, "Z": 3, "K": 4, "M": 4, "N": 4}


def term_exponent(equation: str, factors: list[str]) -> float:
    """Power of L (prime system) and of the length scale λ (Froude) of a coefficient."""
    return _EQUATION_EXPONENT[equation] - sum(_FACTOR_EXPONENT[f] for f in factors)


def _parse_velocity_term(name: str) -> tuple[int, tuple[int, ...]]:
    """'Y_uv' -> (1, (0, 1)); 'K_p' -> (3, (3,))."""
    eq, _, rest = name.partition("_")
    if eq not in EQUATIONS or not rest or any(ch not in VELOCITIES for ch in rest):
        raise ValueError(f"bad hydrodynamic term name {name!r}")
    return EQUATIONS.index(eq), tuple(VELOCITIES.index(ch) for ch in rest)


def _parse_added_mass(name: str) -> tuple[int, int]:
    """'Y_rdot' -> (1, 5)."""
    eq, _, rest = name.partition("_")
    if eq not in EQUATIONS or len(rest) != 4 or not rest.endswith("dot") or rest[0] not in VELOCITIES:
        raise ValueError(f"bad added-mass name {name!r}")
    return EQUATIONS.index(eq), VELOCITIES.index(rest[0])


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def coriolis_force(mass_matrix: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """−C(M, ν) ν for the velocity-independent parametrisation of C (module docstring)."""
    a = mass_matrix[:3, :3] @ nu[:3] + mass_matrix[:3, 3:] @ nu[3:]
    b = mass_matrix[3:, :3] @ nu[:3] + mass_matrix[3:, 3:] @ nu[3:]
    return np.concatenate([np.cross(a, nu[3:]), np.cross(a, nu[:3]) + np.cross(b, nu[3:])])


def _quadratic_terms(fn) -> dict[tuple[int, int, int], float]:
    """The products ν_i ν_j (i ≤ j) of a quadratic form fn(ν) -> (6,), by polarisation."""
    out = {}
    basis = np.eye(6)
    for i in range(6):
        fi = fn(basis[i])
        for j in range(i, 6):
            f = fi if i == j else fn(basis[i] + basis[j]) - fi - fn(basis[j])
            for k in range(6):
                if abs(f[k]) > 1e-12 * (1.0 + abs(f).max()):
                    out[(k, i, j)] = float(f[k])
    return out


# --- the vehicle class ----------------------------------------------------------

@dataclass(frozen=True)
class Scale:
    """A similarity transform of a class (see :func:`scaled_vehicle`)."""

    length: float = 1.0
    mass: float = 1.0
    rpm: float = 1.0


@dataclass
class SixDofVehicle:
    """One vehicle class in SI units (built by :func:`load_vehicle` from its file)."""

    name: str
    title: str
    spec: dict                       # the parameter file as loaded (sources, notes)
    rho: float
    gravity: float
    length: float
    mass: float
    weight: float
    buoyancy: float
    inertia: np.ndarray              # (3, 3) about the body origin
    r_g: np.ndarray
    r_b: np.ndarray
    added_mass: np.ndarray           # (6, 6) M_A (positive definite)
    products: dict                   # (k, i, j) -> coefficient of ν_i ν_j in τ_k
    abs_products: dict               # (k, i, j) -> coefficient of |ν_i| ν_j
    linear: dict                     # (k, i) -> coefficient of ν_i
    cross_flow: dict | None
    fins: dict                       # rudder / stern_plane: {eq index: coefficient}, drag, limits
    propeller: dict
    rpm_range: tuple[float, float]
    shaft_time_constant: float
    autopilot: dict
    max_step: float
    scale: Scale = Scale()
    _cache: dict = field(default_factory=dict, repr=False)

    # -- matrices
    def rigid_body_mass(self) -> np.ndarray:
        m, S = self.mass, _skew(self.r_g)
        return np.block([[m * np.eye(3), -m * S], [m * S, self.inertia]])

    def mass_matrix(self) -> np.ndarray:
        return self.rigid_body_mass() + self.added_mass

    # -- forces on floats' numpy twins (used by tests and steady_surge)
    def thrust(self, rpm, surge):
        """Propeller thrust (N) at shaft speed ``rpm`` and water-relative surge (m/s)."""
        rpm = np.asarray(rpm, dtype=float)
        surge = np.asarray(surge, dtype=float)
        prop = self.propeller
        if prop["model"] == "quadratic":
            return prop["thrust_per_rpm2"] * rpm * np.abs(rpm)
        n = rpm / 60.0
        with np.errstate(divide="ignore", invalid="ignore"):
            J = np.where(np.abs(n) > 1e-9,
                         np.maximum(surge, 0.0) * (1.0 - prop["wake_fraction"]) / (np.abs(n) * prop["diameter"]), 0.0)
        kt = prop["kt0"] * (1.0 - (J / prop["kt_a"]) ** prop["kt_b"])
        return (1.0 - prop["thrust_deduction"]) * self.rho * prop["diameter"] ** 4 * kt * n * np.abs(n)

    def axial_force(self, surge: float, rpm: float) -> float:
        """Surge force (N) in level straight flight at ``surge`` with fins neutral."""
        u = float(surge)
        x = float(self.thrust(rpm, u))
        x += self.products.get((0, 0, 0), 0.0) * u * u + self.abs_products.get((0, 0, 0), 0.0) * abs(u) * u
        x += self.linear.get((0, 0), 0.0) * u
        return x

    def steady_surge(self, rpm: float) -> float:
        """The level steady water-relative surge (m/s) at ``rpm`` (root of axial_force)."""
        if rpm <= 0:
            return 0.0
        return float(brentq(self.axial_force, 1e-4, 20.0, args=(rpm,), xtol=1e-12))

    def record(self) -> dict:
        """The ``extra["simulation"]["vehicle"]`` record (plain JSON)."""
        return {"name": self.name, "class": self.spec["name"], "title": self.title,
                "truth_model": "6-DOF rigid body + hydrodynamics (auvgraph.sim.sixdof)",
                "parameter_file": f"auvgraph/sim/vehicles/{self.spec['name']}.json",
                "scale": {"length": self.scale.length, "mass": self.scale.mass, "rpm": self.scale.rpm},
                "length_m": self.length, "mass_kg": self.mass, "weight_N": self.weight,
                "buoyancy_N": self.buoyancy, "rpm_range": list(self.rpm_range),
                "propeller": dict(self.propeller), "shaft_time_constant_s": self.shaft_time_constant}

    def simulate(self, plan: list[Leg], *, current: CurrentField | None = None,
                 seabed: Seabed | None = None, initial: InitialState = InitialState(),
                 autopilot=None, dt: float = 0.02, rng: np.random.Generator | None = None,
                 t0: float = 0.0) -> VehicleTruth:
        """Fly ``plan``: the same call as :func:`auvgraph.sim.vehicle.simulate_vehicle`
        (``autopilot`` is ignored: the class's own gains fly it)."""
        return simulate_sixdof(self, plan, current=current, seabed=seabed, initial=initial,
                               dt=dt, rng=rng, t0=t0)


def _vehicles_dir():
    return resources.files("auvgraph.sim").joinpath("vehicles")


def available_vehicles() -> list[str]:
    """Names of the shipped vehicle classes."""
    return sorted(p.name[:-5] for p in _vehicles_dir().iterdir() if p.name.endswith(".json"))


def load_spec(name: str) -> dict:
    """The parameter file of class ``name`` as a dict."""
    path = _vehicles_dir().joinpath(f"{name}.json")
    if not path.is_file():
        raise ValueError(f"unknown vehicle class {name!r}; known: {', '.join(available_vehicles())}")
    return json.loads(path.read_text(encoding="utf-8"))


def load_vehicle(name: str, scale: Scale = Scale()) -> SixDofVehicle:
    """Class ``name`` (a file in auvgraph/sim/vehicles), optionally scaled."""
    return vehicle_from_spec(load_spec(name), scale)


def vehicle_from_spec(spec: dict, scale: Scale = Scale()) -> SixDofVehicle:
    """Build a vehicle from a parameter dict (the file format of auvgraph/sim/vehicles,
    described in docs/vehicles.md), with the similarity transform ``scale``."""
    lam, mu, s = float(scale.length), float(scale.mass), float(scale.rpm)
    if min(lam, mu, s) <= 0:
        raise ValueError("scale factors must be positive")
    rho = float(spec["fluid_density"])
    g = float(spec.get("gravity", 9.81))
    L0 = float(spec["length"])
    body = spec["rigid_body"]
    hydro = spec["hydrodynamics"]
    prime = hydro.get("system", "dimensional") == "prime"

    def dim(eq: str, factors: list[str]) -> float:   # prime -> SI, then the Froude scale
        k = term_exponent(eq, factors)
        return (0.5 * rho * L0 ** k if prime else 1.0) * lam ** k

    MA = np.zeros((6, 6))
    for key, value in hydro.get("added_mass", {}).items():
        k, i = _parse_added_mass(key)
        MA[k, i] = -float(value) * dim(key[0], [key[2:]])
    if not np.allclose(MA, MA.T, rtol=1e-9, atol=1e-9):
        raise ValueError(f"{spec['name']}: the added-mass matrix must be symmetric")
    products: dict = {}
    for key, value in hydro.get("products", {}).items():
        k, (i, j) = _parse_velocity_term(key)
        i, j = min(i, j), max(i, j)
        products[(k, i, j)] = products.get((k, i, j), 0.0) + float(value) * dim(key[0], list(key[2:]))
    abs_products = {}
    for key, value in hydro.get("abs_products", {}).items():
        k, (i, j) = _parse_velocity_term(key)
        abs_products[(k, i, j)] = float(value) * dim(key[0], list(key[2:]))
    linear = {}
    for key, value in hydro.get("linear", {}).items():
        if prime:
            raise ValueError("linear terms must be given dimensional")
        k, (i,) = _parse_velocity_term(key)
        # a linear coefficient F / ν_i scales like the force over the velocity
        linear[(k, i)] = float(value) * lam ** (_EQUATION_EXPONENT[key[0]] - _FACTOR_EXPONENT[key[2]])
    if hydro.get("added_mass_coriolis_lumped", False):
        lumped = _quadratic_terms(lambda nu: coriolis_force(MA, nu))
        for key, value in lumped.items():
            products[key] = products.get(key, 0.0) - value

    fins_spec = spec["fins"]
    fprime = fins_spec.get("system", "dimensional") == "prime"
    fins = {"max_deflection": math.radians(float(fins_spec["max_deflection_deg"])),
            "time_constant": float(fins_spec["time_constant_s"]) * math.sqrt(lam)}
    for surface in ("rudder", "stern_plane"):
        coeffs = {}
        for eq, value in fins_spec[surface].items():
            if eq == "X_dd":
                k_exp, idx = term_exponent("X", ["u", "u"]), "drag"
            else:
                k_exp, idx = term_exponent(eq, ["u", "u", "d"]), EQUATIONS.index(eq)
            coeffs[idx] = float(value) * (0.5 * rho * L0 ** k_exp if fprime else 1.0) * lam ** k_exp
        fins[surface] = coeffs

    cross = spec.get("cross_flow")
    if cross:
        cross = {"cd_y": float(cross["cd_y"]), "cd_z": float(cross["cd_z"]),
                 "height": float(cross["height"]) * lam, "width": float(cross["width"]) * lam,
                 "strips": int(cross["strips"])}

    prop = dict(spec["propeller"])
    if prop["model"] == "quadratic":
        prop = {"model": "quadratic", "thrust_per_rpm2": float(prop["thrust_per_rpm2"]) * lam ** 3 / s ** 2}
    elif prop["model"] == "kt_j":
        # T'(n, u) = λ³ T(n / s, u / √λ): J kept with D' = D √λ / s, K_T0' = K_T0 λ s²
        prop = {"model": "kt_j", "diameter": float(prop["diameter"]) * math.sqrt(lam) / s,
                "kt0": float(prop["kt0"]) * lam * s ** 2, "kt_a": float(prop["kt_a"]),
                "kt_b": float(prop["kt_b"]), "wake_fraction": float(prop["wake_fraction"]),
                "thrust_deduction": float(prop["thrust_deduction"])}
    else:
        raise ValueError(f"unknown propeller model {prop['model']!r}")

    ap = dict(spec["autopilot"])
    rate = 1.0 / math.sqrt(lam)
    for key in ("yaw_gain", "pitch_gain", "yaw_rate_bandwidth", "pitch_rate_bandwidth",
                "yaw_rate_max_deg", "pitch_rate_max_deg", "depth_rate_gain"):
        ap[key] = float(ap[key]) * rate
    ap["pitch_integral_gain"] = float(ap["pitch_integral_gain"]) * rate ** 3   # 1/s³ on ∫(θ_c − θ) dt
    ap["pitch_integral_limit"] = float(ap["pitch_integral_limit"]) * math.sqrt(lam)
    ap["depth_gain"] = float(ap["depth_gain"]) / lam
    ap["min_control_speed"] = float(ap["min_control_speed"]) * math.sqrt(lam)

    mass = float(body["mass"]) * mu
    tag = spec["name"] if scale == Scale() else f"{spec['name']}-x{lam:.3g}-m{mu:.3g}-n{s:.3g}"
    return SixDofVehicle(
        name=tag, title=spec["title"], spec=spec, rho=rho, gravity=g, length=L0 * lam, mass=mass,
        weight=float(body["weight"]) * mu, buoyancy=float(body["buoyancy"]) * mu,
        inertia=np.asarray(body["inertia"], dtype=float) * mu * lam ** 2,
        r_g=np.asarray(body["centre_of_gravity"], dtype=float) * lam,
        r_b=np.asarray(body["centre_of_buoyancy"], dtype=float) * lam,
        added_mass=MA, products=products, abs_products=abs_products, linear=linear,
        cross_flow=cross, fins=fins, propeller=prop,
        rpm_range=(float(spec["rpm_range"][0]) * s, float(spec["rpm_range"][1]) * s),
        shaft_time_constant=float(spec["shaft_time_constant_s"]) * math.sqrt(lam),
        autopilot=ap, max_step=float(spec["max_step_s"]) * math.sqrt(lam), scale=scale)


def scaled_vehicle(name: str, seed: int, length_range=(0.5, 2.0), mass_spread: float = 0.15,
                   rpm_range=(0.4, 2.0)) -> SixDofVehicle:
    """A randomly scaled member of class ``name``, deterministic from ``seed``.

    Similarity rule (Froude, same fluid): lengths × λ, speeds × √λ, times × √λ,
    hydrodynamic coefficients × λ^k (k the prime-system power of L of each term),
    added mass × λ³. Mass, weight and buoyancy × μ with μ = λ³ · e^(N(0, mass_spread)),
    clipped to ±2 spreads (the trim ratio B/W kept; a μ ≠ λ³ is a denser or lighter
    build of the same hull), inertia × μ λ². The propeller range × s (log-uniform in
    ``rpm_range``) with the thrust curve remapped so that the scaled vehicle at s·n
    makes the force λ³ T(n, u/√λ): its steady speed at s·n is √λ times the class's
    at n when μ = λ³. λ is log-uniform in ``length_range``.
    """
    rng = np.random.default_rng(seed)
    lam = float(np.exp(rng.uniform(*np.log(length_range))))
    mu = lam ** 3 * float(np.exp(np.clip(rng.normal(0.0, mass_spread), -2 * mass_spread, 2 * mass_spread)))
    s = float(np.exp(rng.uniform(*np.log(rpm_range))))
    return load_vehicle(name, Scale(length=lam, mass=mu, rpm=s))


# --- the closed loop -------------------------------------------------------------

def _current_table(current: CurrentField, t0: float, duration: float, depth_max: float,
                   dz: float = 0.1, dt_table: float = 10.0):
    """A float sampler (d, t) -> (c, ∂c/∂d, ∂c/∂t) of the field, bilinear on a table."""
    depths = np.arange(-5.0, depth_max + 10.0, dz)
    times = (np.arange(t0 - dt_table, t0 + duration + 2 * dt_table, dt_table) if current.time_varying
             else np.array([t0]))
    table = [current.velocity(depths, np.full(depths.size, tt)).tolist() for tt in times]
    z0, nz, nt, tf = float(depths[0]), len(depths), len(times), float(times[0])

    def cell(tab, i, fz):
        a, b = tab[i], tab[i + 1]
        return ([a[k] + fz * (b[k] - a[k]) for k in range(3)], [(b[k] - a[k]) / dz for k in range(3)])

    def sample(d: float, t: float):
        x = (d - z0) / dz
        i = min(max(int(x), 0), nz - 2)
        fz = min(max(x - i, 0.0), 1.0)
        if nt == 1:
            c, cz = cell(table[0], i, fz)
            return c, cz, (0.0, 0.0, 0.0)
        y = (t - tf) / dt_table
        j = min(max(int(y), 0), nt - 2)
        ft = min(max(y - j, 0.0), 1.0)
        lo, lo_z = cell(table[j], i, fz)
        hi, hi_z = cell(table[j + 1], i, fz)
        c = [lo[k] + ft * (hi[k] - lo[k]) for k in range(3)]
        cz = [lo_z[k] + ft * (hi_z[k] - lo_z[k]) for k in range(3)]
        ct = [(hi[k] - lo[k]) / dt_table for k in range(3)]
        return c, cz, ct

    return sample


def _rhs_factory(veh: SixDofVehicle, sample_current, seabed_depth, wobbles):
    """The state derivative f(t, y, leg) on floats (state layout: see simulate_sixdof)."""
    M_RB = veh.rigid_body_mass()
    MA = veh.added_mass
    Minv = np.linalg.inv(veh.mass_matrix()).tolist()
    # sparse rows of the two mass matrices (most entries are zero)
    mrb_rows = [[(j, float(M_RB[k, j])) for j in range(6) if M_RB[k, j] != 0.0] for k in range(6)]
    ma_rows = [[(j, float(MA[k, j])) for j in range(6) if MA[k, j] != 0.0] for k in range(6)]
    mrb_lin = [(k, tuple(float(x) for x in M_RB[k, :3])) for k in range(6) if np.any(M_RB[k, :3] != 0.0)]
    prods = [(k, i, j, c) for (k, i, j), c in veh.products.items()]
    absp = [(k, i, j, c) for (k, i, j), c in veh.abs_products.items()]
    lin = [(k, i, c) for (k, i), c in veh.linear.items()]
    rho = veh.rho
    W, B = veh.weight, veh.buoyancy
    xg, yg, zg = (float(x) for x in veh.r_g)
    xb, yb, zb = (float(x) for x in veh.r_b)
    cross = veh.cross_flow
    if cross:
        n_strip = cross["strips"]
        L = veh.length
        stations = [(-L / 2 + (k + 0.5) * L / n_strip) for k in range(n_strip)]
        dx = L / n_strip
        ky = -0.5 * rho * cross["cd_y"] * cross["height"] * dx
        kz = -0.5 * rho * cross["cd_z"] * cross["width"] * dx
    fins = veh.fins
    rud, stern = fins["rudder"], fins["stern_plane"]
    rud_items = [(k, c) for k, c in rud.items() if k != "drag"]
    stern_items = [(k, c) for k, c in stern.items() if k != "drag"]
    rud_drag, stern_drag = rud.get("drag", 0.0), stern.get("drag", 0.0)
    n_rud, m_stern = rud.get(5, 0.0), stern.get(4, 0.0)
    dmax, tfin = fins["max_deflection"], fins["time_constant"]
    ap = veh.autopilot
    k_psi, r_max = ap["yaw_gain"], math.radians(ap["yaw_rate_max_deg"])
    w_r, w_q = ap["yaw_rate_bandwidth"], ap["pitch_rate_bandwidth"]
    k_th, q_max = ap["pitch_gain"], math.radians(ap["pitch_rate_max_deg"])
    k_i, i_lim = ap["pitch_integral_gain"], ap["pitch_integral_limit"]
    k_z, k_zd = ap["depth_gain"], ap["depth_rate_gain"]
    th_max_default = math.radians(ap["pitch_max_deg"])
    u_min = ap["min_control_speed"]
    M_full = veh.mass_matrix()
    m55, m66 = float(M_full[4, 4]), float(M_full[5, 5])
    tau_n = veh.shaft_time_constant
    prop = veh.propeller
    quadratic = prop["model"] == "quadratic"
    if quadratic:
        k_n = prop["thrust_per_rpm2"]
    else:
        D, kt0, kta, ktb = prop["diameter"], prop["kt0"], prop["kt_a"], prop["kt_b"]
        wf, tded = prop["wake_fraction"], prop["thrust_deduction"]
        tcoef = (1.0 - tded) * rho * D ** 4
    wob_p, wob_y = wobbles

    def rhs(t, y, leg: Leg):
        n_, e_, d, ph, th, ps, ur, vr, wr, p, q, r, dr, ds, rpm, ith = y
        sph, cph, sth, cth = math.sin(ph), math.cos(ph), math.sin(th), math.cos(th)
        sps, cps = math.sin(ps), math.cos(ps)
        # R_nb rows
        r00, r01, r02 = cps * cth, cps * sth * sph - sps * cph, cps * sth * cph + sps * sph
        r10, r11, r12 = sps * cth, sps * sth * sph + cps * cph, sps * sth * cph - cps * sph
        r20, r21, r22 = -sth, cth * sph, cth * cph
        c, cz, ct = sample_current(d, t)
        vn = r00 * ur + r01 * vr + r02 * wr + c[0]
        ve = r10 * ur + r11 * vr + r12 * wr + c[1]
        vd = r20 * ur + r21 * vr + r22 * wr + c[2]
        # the current in body axes and its derivative
        ucb = r00 * c[0] + r10 * c[1] + r20 * c[2]
        vcb = r01 * c[0] + r11 * c[1] + r21 * c[2]
        wcb = r02 * c[0] + r12 * c[1] + r22 * c[2]
        cdn = cz[0] * vd + ct[0]
        cde = cz[1] * vd + ct[1]
        cdd = cz[2] * vd + ct[2]
        ucd = r00 * cdn + r10 * cde + r20 * cdd - (q * wcb - r * vcb)
        vcd = r01 * cdn + r11 * cde + r21 * cdd - (r * ucb - p * wcb)
        wcd = r02 * cdn + r12 * cde + r22 * cdd - (p * vcb - q * ucb)
        nu_r = (ur, vr, wr, p, q, r)
        nu = (ur + ucb, vr + vcb, wr + wcb, p, q, r)
        tau = [0.0] * 6
        # -C(M, ν) ν for the rigid body (ground ν) and the added mass (relative ν_r)
        for rows, x in ((mrb_rows, nu), (ma_rows, nu_r)):
            a0, a1, a2, b0, b1, b2 = [sum([c_ * x[j] for j, c_ in row]) for row in rows]
            x0, x1, x2, x3, x4, x5 = x
            tau[0] += a1 * x5 - a2 * x4
            tau[1] += a2 * x3 - a0 * x5
            tau[2] += a0 * x4 - a1 * x3
            tau[3] += a1 * x2 - a2 * x1 + b1 * x5 - b2 * x4
            tau[4] += a2 * x0 - a0 * x2 + b2 * x3 - b0 * x5
            tau[5] += a0 * x1 - a1 * x0 + b0 * x4 - b1 * x3
        # the rigid body accelerates with the current's change: −M_RB ν̇_c
        for k, (m0, m1, m2) in mrb_lin:
            tau[k] -= m0 * ucd + m1 * vcd + m2 * wcd
        for k, i, j, cf in prods:
            tau[k] += cf * nu_r[i] * nu_r[j]
        for k, i, j, cf in absp:
            tau[k] += cf * abs(nu_r[i]) * nu_r[j]
        for k, i, cf in lin:
            tau[k] += cf * nu_r[i]
        if cross:
            fy = fz = mq = nr = 0.0
            for x in stations:
                vx = vr + x * r
                wx = wr - x * q
                ucf = math.sqrt(vx * vx + wx * wx)
                dy = ky * ucf * vx
                dz_ = kz * ucf * wx
                fy += dy
                fz += dz_
                nr += x * dy
                mq -= x * dz_
            tau[1] += fy
            tau[2] += fz
            tau[4] += mq
            tau[5] += nr
        # fins
        uu = ur * ur
        for k, cf in rud_items:
            tau[k] += cf * uu * dr
        for k, cf in stern_items:
            tau[k] += cf * uu * ds
        tau[0] += (rud_drag * dr * dr + stern_drag * ds * ds) * uu
        # propeller
        if quadratic:
            tau[0] += k_n * rpm * abs(rpm)
        else:
            ns = rpm / 60.0
            if abs(ns) > 1e-9:
                J = max(ur, 0.0) * (1.0 - wf) / (abs(ns) * D)
                tau[0] += tcoef * kt0 * (1.0 - (J / kta) ** ktb) * ns * abs(ns)
        # restoring forces: −g(η)
        wb = W - B
        tau[0] -= wb * sth
        tau[1] += wb * cth * sph
        tau[2] += wb * cth * cph
        tau[3] += (yg * W - yb * B) * cth * cph - (zg * W - zb * B) * cth * sph
        tau[4] -= (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cph
        tau[5] += (xg * W - xb * B) * cth * sph + (yg * W - yb * B) * sth
        t0_, t1_, t2_, t3_, t4_, t5_ = tau
        acc = [m0 * t0_ + m1 * t1_ + m2 * t2_ + m3 * t3_ + m4 * t4_ + m5 * t5_
               for m0, m1, m2, m3, m4, m5 in Minv]
        # kinematics
        tth = sth / cth
        dph = p + (q * sph + r * cph) * tth
        dth = q * cph - r * sph
        dps = (q * sph + r * cph) / cth
        # autopilot
        th_c = pitch_command(leg, d, vd, n_, e_, seabed_depth, k_z, k_zd, th_max_default) + wobble(wob_p, t)
        e_th = th_c - th
        ctrl = max(uu, u_min * u_min)
        q_d = min(max(k_th * e_th, -q_max), q_max)
        ds_c = min(max(m55 * (w_q * (q_d - q) + k_i * ith) / (m_stern * ctrl), -dmax), dmax)
        dith = e_th if abs(ith + 1e-9 * e_th) < i_lim or ith * e_th < 0 else 0.0
        ps_c = leg.heading + wobble(wob_y, t)
        r_d = min(max(k_psi * wrap_pi(ps_c - ps), -r_max), r_max)
        dr_c = min(max(m66 * w_r * (r_d - r) / (n_rud * ctrl), -dmax), dmax)
        return (vn, ve, vd, dph, dth, dps, acc[0], acc[1], acc[2], acc[3], acc[4], acc[5],
                (dr_c - dr) / tfin, (ds_c - ds) / tfin, (leg.rpm - rpm) / tau_n, dith)

    return rhs


N_STATES = 16


def simulate_sixdof(vehicle: SixDofVehicle, plan: list[Leg], *, current: CurrentField | None = None,
                    seabed: Seabed | None = None, initial: InitialState = InitialState(),
                    dt: float = 0.02, rng: np.random.Generator | None = None,
                    t0: float = 0.0) -> VehicleTruth:
    """Fly ``plan`` with ``vehicle`` and return the truth on a ``dt`` grid.

    State: n, e, d (NED m), φ, θ, ψ (rad, ψ continuous), u_r, v_r, w_r, p, q, r (body),
    δ_r, δ_s (rad), n (rpm), ∫(θ_c − θ) dt. The vehicle starts level at the steady
    surge of ``initial.rpm`` (or ``initial.surge``). ``rng`` draws the command wobbles
    (None: none). Raises ValueError for a leg whose RPM lies outside the class range.
    """
    lo, hi = vehicle.rpm_range
    for leg in plan:
        if not lo - 1e-9 <= leg.rpm <= hi + 1e-9:
            raise ValueError(f"{vehicle.name}: leg {leg.name or '?'} commands {leg.rpm:g} rpm, "
                             f"outside the class range {lo:g}-{hi:g} rpm")
    current = current or UniformCurrent()
    ap = vehicle.autopilot
    if rng is not None:
        wob = (wobble_parameters(rng, math.radians(ap["pitch_wobble_deg"])),
               wobble_parameters(rng, math.radians(ap["yaw_wobble_deg"])))
    else:
        wob = ((), ())
    ends = np.cumsum([leg.duration for leg in plan]).tolist()
    total = ends[-1]
    n_steps = int(round(total / dt))
    depth_max = max([leg.depth or 0.0 for leg in plan]
                    + ([seabed.depth0 + 50.0] if seabed is not None else [100.0]))
    sample = _current_table(current, t0, total, depth_max)
    seabed_depth = seabed.depth_at_float if seabed is not None else None
    rhs = _rhs_factory(vehicle, sample, seabed_depth, wob)

    sub = max(1, int(math.ceil(dt / vehicle.max_step - 1e-9)))
    h = dt / sub
    rpm0 = initial.rpm
    u0 = initial.surge if initial.surge is not None else vehicle.steady_surge(rpm0)
    y = [initial.north, initial.east, initial.depth, 0.0, 0.0, initial.heading, u0, 0.0, 0.0,
         0.0, 0.0, 0.0, 0.0, 0.0, rpm0, 0.0]
    states = np.empty((n_steps + 1, N_STATES))
    derivs = np.empty((n_steps + 1, N_STATES))
    idx = range(N_STATES)
    for k in range(n_steps):
        leg = plan[min(bisect.bisect_right(ends, k * dt + 1e-9), len(plan) - 1)]
        states[k] = y
        for m in range(sub):
            t = t0 + k * dt + m * h
            k1 = rhs(t, y, leg)
            if m == 0:
                derivs[k] = k1
            k2 = rhs(t + 0.5 * h, [y[i] + 0.5 * h * k1[i] for i in idx], leg)
            k3 = rhs(t + 0.5 * h, [y[i] + 0.5 * h * k2[i] for i in idx], leg)
            k4 = rhs(t + h, [y[i] + h * k3[i] for i in idx], leg)
            y = [y[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in idx]
    states[n_steps] = y
    derivs[n_steps] = rhs(t0 + n_steps * dt, y, plan[-1])
    if not np.all(np.isfinite(states)):
        raise ValueError(f"{vehicle.name}: the simulation diverged (non-finite state)")
    t = t0 + dt * np.arange(n_steps + 1)
    euler = states[:, 3:6]
    euler_rate = derivs[:, 3:6]
    euler_acc = euler_accelerations(euler, euler_rate, derivs[:, 9:12])
    return VehicleTruth(t=t, position=states[:, 0:3], water_velocity=states[:, 6:9],
                        water_acceleration=derivs[:, 6:9], euler=euler, euler_rate=euler_rate,
                        euler_acc=euler_acc, rpm=states[:, 14], rpm_rate=derivs[:, 14],
                        current=current, seabed=seabed)


def euler_accelerations(euler: np.ndarray, euler_rate: np.ndarray, body_rate_dot: np.ndarray) -> np.ndarray:
    """Θ̈ from ω̇ = E(Θ) Θ̈ + Ė Θ̇ (the inverse of vehicle.body_rate_derivatives), (N, 3)."""
    from auvgraph.sim.vehicle import body_rate_derivatives

    bias = body_rate_derivatives(euler, euler_rate, np.zeros_like(euler))
    roll, pitch = euler[:, 0], euler[:, 1]
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    z, o = np.zeros_like(roll), np.ones_like(roll)
    E = np.stack([np.stack([o, z, -sp], -1), np.stack([z, cr, sr * cp], -1),
                  np.stack([z, -sr, cr * cp], -1)], axis=1)
    return np.linalg.solve(E, (body_rate_dot - bias)[:, :, None])[:, :, 0]
