"""The truth vehicle of auvgraph.sim.vehicle: equations, integrator, autopilot, splines."""

import math

import numpy as np
import pytest

from auvgraph.model.hydrodynamics import accelerations
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim import currents as cur
from auvgraph.sim.scenarios import ohau_vehicle, true_vehicle
from auvgraph.sim.vehicle import (
    InitialState,
    Leg,
    body_rate_derivatives,
    body_rates,
    rotation_nb,
    simulate_vehicle,
    steady_surge,
    water_acceleration,
)


def _plan():
    return [Leg(10.0, 700, 0.3, depth=2.0), Leg(10.0, 900, -0.4, depth=6.0, pitch_max=math.radians(15)),
            Leg(10.0, 550, 0.2, altitude=4.0)]


def test_float_equations_agree_with_model_hydrodynamics():
    rng = np.random.default_rng(0)
    model = ohau_vehicle(true_vehicle())   # every term nonzero
    n = 200
    uvw = np.column_stack([rng.uniform(1, 2.8, n), rng.uniform(-0.9, 0.9, n), rng.uniform(-0.9, 0.9, n)])
    inputs = {"rpm": rng.uniform(450, 975, n), "pitch": rng.uniform(-0.4, 0.4, n),
              "yaw": rng.uniform(-7, 7, n), "roll": np.zeros(n),
              **{k: rng.normal(0, 0.1, n) for k in ("p", "q", "r", "p_dot", "q_dot", "r_dot")}}
    expected = accelerations(model, uvw, inputs)
    f = water_acceleration(model)
    got = np.array([f(*uvw[k], inputs["rpm"][k], inputs["pitch"][k], inputs["yaw"][k],
                      inputs["p"][k], inputs["q"][k], inputs["r"][k], inputs["p_dot"][k],
                      inputs["q_dot"][k], inputs["r_dot"][k]) for k in range(n)])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_baseline_and_true_vehicle_speeds():
    assert steady_surge(gavia_baseline(), 700) == pytest.approx(2.04, abs=1e-6)
    truth = true_vehicle()
    ratio = truth.thrust_coefficient / gavia_baseline().thrust_coefficient
    assert 0.95 <= ratio <= 1.05
    assert 1.95 < steady_surge(truth, 700) < 2.15
    assert true_vehicle(thrust_coefficient=5e-4).thrust_coefficient == 5e-4
    assert true_vehicle().alpha == truth.alpha     # fixed by the vehicle seed
    assert true_vehicle(vehicle_seed=1).alpha != truth.alpha


def test_body_rates_match_the_rotation_derivative():
    # [ω]× = R_nbᵀ Ṙ_nb, checked by central differences of a smooth attitude history
    t = np.linspace(0.0, 5.0, 20001)
    euler = np.column_stack([0.1 * np.sin(t), 0.3 * np.cos(0.7 * t), 2.0 * t])
    rate = np.column_stack([0.1 * np.cos(t), -0.21 * np.sin(0.7 * t), np.full_like(t, 2.0)])
    acc = np.column_stack([-0.1 * np.sin(t), -0.147 * np.cos(0.7 * t), np.zeros_like(t)])
    R = rotation_nb(euler)
    dR = (R[2:] - R[:-2]) / (t[2] - t[0])
    W = np.einsum("kji,kjl->kil", R[1:-1], dR)
    omega = body_rates(euler, rate)[1:-1]
    np.testing.assert_allclose(np.column_stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]]), omega, atol=1e-5)
    dw = (body_rates(euler, rate)[2:] - body_rates(euler, rate)[:-2]) / (t[2] - t[0])
    np.testing.assert_allclose(body_rate_derivatives(euler, rate, acc)[1:-1], dw, atol=1e-5)


def test_integrator_converges_when_the_step_is_halved():
    model = true_vehicle()
    kw = dict(current=cur.PowerLawShear((0.3, 0.2, 0.0), 12.0), seabed=cur.flat_seabed(12.0),
              initial=InitialState(depth=1.0, rpm=700))
    runs = {dt: simulate_vehicle(model, _plan(), dt=dt, rng=np.random.default_rng(5), **kw)
            for dt in (0.04, 0.02, 0.01, 0.005)}
    ref = runs[0.005]

    def err(dt):   # position (m) and attitude (rad, weighted ×100) against the finest run
        k = int(round(dt / 0.005))
        tr = runs[dt]
        return max(np.abs(tr.position - ref.position[::k]).max(),
                   100 * np.abs(tr.euler - ref.euler[::k]).max())

    e04, e02, e01 = err(0.04), err(0.02), err(0.01)
    assert e02 < e04 / 2.5 and e01 < e02 / 2.5      # second order: about 4x per halving
    assert e02 < 2e-3                               # the default step: ~0.1 mm, 1e-5 rad
    # the surge follows its stiff dynamics: RMS error of u well under 1 mm/s at the default step
    u_err = runs[0.02].water_velocity[:, 0] - ref.water_velocity[::4, 0]
    assert np.sqrt(np.mean(u_err ** 2)) < 1e-4


def test_autopilot_holds_depth_heading_and_pitch_limit():
    model = true_vehicle()
    plan = [Leg(40.0, 700, 1.0, depth=8.0, pitch_max=math.radians(15)), Leg(30.0, 700, 1.0, depth=8.0)]
    tr = simulate_vehicle(model, plan, initial=InitialState(depth=0.2, heading=0.0),
                          rng=np.random.default_rng(1))
    assert np.degrees(np.abs(tr.euler[:, 1])).max() < 15.0 + 2.5     # limit plus the wobble
    late = tr.t > 50.0
    assert np.abs(tr.position[late, 2] - 8.0).max() < 0.3
    assert np.degrees(np.abs(tr.euler[late, 2] - 1.0)).max() < 4.0
    assert np.degrees(np.abs(tr.euler[:, 0])).max() < 5.0            # small roll
    assert np.abs(tr.water_velocity[:, 1]).max() < 0.8


def test_truth_splines_are_consistent():
    tr = simulate_vehicle(true_vehicle(), _plan(), current=cur.UniformCurrent((0.5, 0.0, 0.0)),
                          seabed=cur.flat_seabed(12.0), initial=InitialState(depth=1.0),
                          rng=np.random.default_rng(2))
    # the spline position passes through the integrator's nodes
    assert np.abs(tr.position_at(tr.t) - tr.position).max() < 5e-3
    # ground velocity = R [u v w] + current at the nodes
    R = rotation_nb(tr.euler)
    np.testing.assert_allclose(tr.velocity_at(tr.t),
                               np.einsum("kij,kj->ki", R, tr.water_velocity) + [0.5, 0.0, 0.0], atol=1e-9)
    # acceleration is the derivative of velocity, velocity of position
    t = np.linspace(1.0, 29.0, 300)
    h = 1e-4
    np.testing.assert_allclose((tr.position_at(t + h) - tr.position_at(t - h)) / (2 * h), tr.velocity_at(t), atol=1e-6)
    np.testing.assert_allclose((tr.velocity_at(t + h) - tr.velocity_at(t - h)) / (2 * h), tr.acceleration_at(t), atol=1e-5)
    # a level vehicle at rest reads fz = -9.81 (the sign convention of the IMU)
    f = tr.specific_force_at(t)
    assert np.all(f[:, 2] < -9.0)
