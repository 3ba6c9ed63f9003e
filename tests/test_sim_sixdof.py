"""The 6-DOF truth vehicle of auvgraph.sim.sixdof: parameter files, physics, integrator, scaling."""

import math

import numpy as np
import pytest

from auvgraph.sim import currents as cur
from auvgraph.sim.sensors import SensorSuite, simulate_sensors
from auvgraph.sim.sixdof import (
    Scale,
    _parse_velocity_term,
    available_vehicles,
    coriolis_force,
    euler_accelerations,
    load_spec,
    load_vehicle,
    scaled_vehicle,
    term_exponent,
    vehicle_from_spec,
)
from auvgraph.sim.vehicle import InitialState, Leg, body_rate_derivatives, rotation_nb

CLASSES = ("npsauv", "delphin2")


@pytest.fixture(scope="module", params=CLASSES)
def vehicle(request):
    return load_vehicle(request.param)


def test_the_classes_ship_with_their_sources():
    assert set(CLASSES) <= set(available_vehicles())
    for name in CLASSES:
        spec = load_spec(name)
        assert spec["name"] == name and len(spec["sources"]) >= 1 and len(spec["notes"]) >= 3
    with pytest.raises(ValueError, match="unknown vehicle class"):
        load_vehicle("gavia-xl")


def test_mass_matrices_are_symmetric_and_positive_definite(vehicle):
    MA = vehicle.added_mass
    np.testing.assert_allclose(MA, MA.T, rtol=0, atol=1e-9 * np.abs(MA).max())
    assert np.linalg.eigvalsh(MA).min() > -1e-9 * np.abs(MA).max()
    M = vehicle.mass_matrix()
    np.testing.assert_allclose(M, M.T, atol=1e-9 * np.abs(M).max())
    assert np.linalg.eigvalsh(M).min() > 0
    # the Coriolis force does no work: νᵀ(−C(M, ν) ν) = 0 for any ν (skew-symmetric C)
    rng = np.random.default_rng(0)
    for _ in range(20):
        nu = rng.normal(0, 1, 6)
        for Mm in (M, MA, vehicle.rigid_body_mass()):
            assert abs(nu @ coriolis_force(Mm, nu)) < 1e-9 * np.abs(Mm).max() * (nu @ nu) ** 1.5


def test_lumped_added_mass_terms_restore_the_published_npsauv_forces():
    spec = load_spec("npsauv")
    veh = load_vehicle("npsauv")
    rho, L = spec["fluid_density"], spec["length"]
    rng = np.random.default_rng(1)
    for _ in range(10):
        nu = rng.normal(0, 1, 6) * [1.5, 0.2, 0.2, 0.05, 0.05, 0.05]
        published = np.zeros(6)
        for key, c in spec["hydrodynamics"]["products"].items():
            k, (i, j) = _parse_velocity_term(key)
            published[k] += c * 0.5 * rho * L ** term_exponent(key[0], list(key[2:])) * nu[i] * nu[j]
        ours = coriolis_force(veh.added_mass, nu)
        for (k, i, j), c in veh.products.items():
            ours[k] += c * nu[i] * nu[j]
        np.testing.assert_allclose(ours, published, rtol=1e-9, atol=1e-9 * np.abs(published).max())


def test_steady_surge_rises_with_rpm_in_the_class_band():
    expected = {"npsauv": ((300, 1500), 1.885, (1.5, 1.75)),     # Healey: u = 0.012 n (rad/s)
                "delphin2": ((100, 360), 1.35, (1.15, 1.40))}
    for name, (rpm_range, top_speed, cruise_band) in expected.items():
        veh = load_vehicle(name)
        assert veh.rpm_range == rpm_range
        rpm = np.linspace(*veh.rpm_range, 25)
        u = np.array([veh.steady_surge(n) for n in rpm])
        assert np.all(np.diff(u) > 0)
        assert u[-1] == pytest.approx(top_speed, rel=0.02)
        assert 0.3 < u[0] < 0.5
        cruise = veh.steady_surge(rpm_range[0] + 0.85 * (rpm_range[1] - rpm_range[0]))
        assert cruise_band[0] < cruise < cruise_band[1]
    # the Healey propeller law: the steady surge is linear in the shaft speed
    nps = load_vehicle("npsauv")
    assert nps.steady_surge(1000) == pytest.approx(0.012 * 1000 * 2 * math.pi / 60, rel=1e-9)


def test_closed_loop_level_flight_settles_at_the_steady_surge(vehicle):
    lo, hi = vehicle.rpm_range
    rpm = lo + 0.6 * (hi - lo)
    plan = [Leg(200.0, rpm, 0.0, depth=10.0)]
    tr = vehicle.simulate(plan, initial=InitialState(depth=10.0, rpm=hi), seabed=cur.flat_seabed(40.0))
    assert tr.water_velocity[-1, 0] == pytest.approx(vehicle.steady_surge(rpm), abs=5e-3)
    assert abs(tr.position[-1, 2] - 10.0) < 0.1
    assert np.degrees(np.abs(tr.euler[:, 0])).max() < 0.5


def test_rpm_outside_the_class_range_is_refused(vehicle):
    with pytest.raises(ValueError, match="outside the class range"):
        vehicle.simulate([Leg(10.0, 2 * vehicle.rpm_range[1], 0.0, depth=5.0)])


def test_a_turn_and_a_dive_behave(vehicle):
    lo, hi = vehicle.rpm_range
    rpm = lo + 0.9 * (hi - lo)
    plan = [Leg(90.0, rpm, math.radians(60.0), depth=5.0),
            Leg(150.0, rpm, math.radians(60.0), depth=25.0, pitch_max=math.radians(15.0))]
    tr = vehicle.simulate(plan, initial=InitialState(depth=5.0, rpm=rpm), seabed=cur.flat_seabed(60.0))
    turn, dive = tr.t < 90.0, tr.t >= 90.0
    yaw = np.degrees(tr.euler[:, 2])
    assert abs(yaw[turn][-1] - 60.0) < 2.0 and yaw[turn].max() < 66.0       # reached, small overshoot
    r = np.degrees(tr.euler_rate[turn, 2])
    assert 1.0 < r.max() <= load_spec(vehicle.spec["name"])["autopilot"]["yaw_rate_max_deg"] + 0.5
    assert tr.water_velocity[turn, 0].min() < tr.water_velocity[0, 0] - 0.01    # a turn costs speed
    pitch = np.degrees(tr.euler[dive, 1])
    assert pitch.min() < -10.0 and pitch.min() > -15.0 - 4.0                 # nose down, near the limit
    assert abs(tr.position[-1, 2] - 25.0) < 0.5
    assert np.degrees(np.abs(tr.euler[:, 0])).max() < 8.0                     # roll stays small


def test_kinetic_energy_decays_without_excess_thrust(vehicle):
    lo = vehicle.rpm_range[0]
    u0 = 2.0 * vehicle.steady_surge(lo)
    tr = vehicle.simulate([Leg(20.0, lo, 0.0, depth=10.0)], initial=InitialState(depth=10.0, rpm=lo, surge=u0),
                          seabed=cur.flat_seabed(40.0), dt=0.05)
    M = vehicle.mass_matrix()
    nu = np.column_stack([tr.water_velocity, _body_rates(tr)])
    energy = 0.5 * np.einsum("ki,ij,kj->k", nu, M, nu)
    assert np.all(np.diff(energy) < 0)
    assert tr.water_velocity[-1, 0] < u0


def _body_rates(tr):
    from auvgraph.sim.vehicle import body_rates
    return body_rates(tr.euler, tr.euler_rate)


def test_integrator_converges_when_the_step_is_halved(vehicle):
    spec = dict(vehicle.spec, max_step_s=1.0)        # no sub-steps: the output step is the step
    veh = vehicle_from_spec(spec)
    lo, hi = veh.rpm_range
    plan = [Leg(10.0, 0.8 * hi, 0.0, depth=5.0), Leg(20.0, 0.8 * hi, 0.6, depth=9.0, pitch_max=0.2),
            Leg(10.0, 0.5 * hi, 0.6, depth=9.0)]
    kw = dict(current=cur.PowerLawShear((0.3, 0.2, 0.0), 30.0), seabed=cur.flat_seabed(30.0),
              initial=InitialState(depth=5.0, rpm=0.8 * hi))
    runs = {dt: veh.simulate(plan, dt=dt, rng=np.random.default_rng(5), **kw) for dt in (0.08, 0.04, 0.02, 0.005)}
    ref = runs[0.005]

    def err(dt):
        k = int(round(dt / 0.005))
        return (np.abs(runs[dt].position - ref.position[::k]).max(),
                np.abs(runs[dt].euler - ref.euler[::k]).max())

    (p8, _), (p4, a4), (p2, a2) = err(0.08), err(0.04), err(0.02)
    assert p4 < p8 / 4                # RK4: 12-22x per halving, down to the floor set by the
    assert a4 < 1e-5 and a2 < 1e-6    # autopilot's saturation kinks (~1e-7 rad)
    assert p2 < 1e-5                  # the default step: ~1 µm over 40 s


def test_euler_accelerations_invert_the_body_rate_derivatives():
    rng = np.random.default_rng(3)
    euler = rng.uniform(-0.5, 0.5, (50, 3))
    rate = rng.normal(0, 0.2, (50, 3))
    acc = rng.normal(0, 0.1, (50, 3))
    np.testing.assert_allclose(euler_accelerations(euler, rate, body_rate_derivatives(euler, rate, acc)),
                               acc, atol=1e-12)


def test_the_truth_feeds_the_sensor_simulation(vehicle):
    lo, hi = vehicle.rpm_range
    current = cur.LayeredCurrent((0.2, 0.0, 0.0), (0.0, -0.2, 0.0), interface_depth=6.0, thickness=1.0)
    tr = vehicle.simulate([Leg(30.0, hi, 0.5, depth=10.0, pitch_max=0.25)], current=current,
                          seabed=cur.flat_seabed(20.0), initial=InitialState(depth=2.0, rpm=hi),
                          rng=np.random.default_rng(4))
    R = rotation_nb(tr.euler)
    c = current.velocity(tr.position[:, 2], tr.t)
    np.testing.assert_allclose(tr.velocity_at(tr.t), np.einsum("kij,kj->ki", R, tr.water_velocity) + c, atol=1e-9)
    # the integrated position follows the ground velocity (spline through the nodes)
    assert np.abs(tr.position_at(tr.t) - tr.position).max() < 1e-3
    streams = simulate_sensors(tr, SensorSuite(), np.random.default_rng(0))
    assert {"imu", "attitude", "controls", "depth", "dvl", "water_track", "adcp", "truth"} <= set(streams)
    assert streams["controls"]["rpm"].max() <= hi + 1e-6


def test_scaled_vehicles_are_deterministic_and_froude_similar():
    a, b = scaled_vehicle("delphin2", seed=7), scaled_vehicle("delphin2", seed=7)
    assert a.scale == b.scale and a.products == b.products
    c = scaled_vehicle("delphin2", seed=8)
    assert c.scale != a.scale
    for name in CLASSES:
        base = load_vehicle(name)
        lam, s = 1.7, 2.5
        sc = load_vehicle(name, Scale(length=lam, mass=lam ** 3, rpm=s))
        assert sc.rpm_range == pytest.approx((base.rpm_range[0] * s, base.rpm_range[1] * s))
        assert sc.length == pytest.approx(base.length * lam)
        n = 0.7 * base.rpm_range[1]
        assert sc.steady_surge(s * n) == pytest.approx(math.sqrt(lam) * base.steady_surge(n), rel=1e-9)
        # exact similarity of a whole manoeuvre: p'(√λ t) = λ p(t) at the same step count
        plan = [Leg(20.0, n, 0.8, depth=6.0, pitch_max=0.2)]
        plan_s = [Leg(20.0 * math.sqrt(lam), s * n, 0.8, depth=6.0 * lam, pitch_max=0.2)]
        tr = base.simulate(plan, initial=InitialState(depth=3.0, rpm=n), dt=0.02)
        tr_s = sc.simulate(plan_s, initial=InitialState(depth=3.0 * lam, rpm=s * n), dt=0.02 * math.sqrt(lam))
        np.testing.assert_allclose(tr_s.position, lam * tr.position, atol=1e-7 * lam * np.abs(tr.position).max())
        np.testing.assert_allclose(tr_s.euler, tr.euler, atol=1e-9)
