"""Tests of factors.anchors (GPS, depth, DVL, attitude, position priors) and custom Jacobians."""

import gtsam
import numpy as np
import pytest

from factors import custom
from factors.anchors import (
    attitude_factor,
    depth_factor,
    dvl_velocity_factor,
    euler_rate_matrix,
    gps_factor,
    position_prior_factor,
)
from factors.keys import C, V, X

ROLL, PITCH, YAW = 0.03, -0.44, 1.2
ROT = gtsam.Rot3.Ypr(YAW, PITCH, ROLL)
POSITION = np.array([120.0, -40.0, 17.5])
VELOCITY = np.array([1.1, 1.4, 0.85])


def truth_values():
    vals = gtsam.Values()
    vals.insert(X(0), gtsam.Pose3(ROT, POSITION))
    vals.insert(V(0), VELOCITY)
    vals.insert(C(0), np.array([0.4, -0.3, 0.0]))
    return vals


def moved(dp=np.zeros(3), dv=np.zeros(3), rot=None):
    vals = truth_values()
    vals.update(X(0), gtsam.Pose3(ROT if rot is None else rot, POSITION + dp))
    vals.update(V(0), VELOCITY + dv)
    return vals


def test_gps_factor_constrains_north_east_only():
    factor = gps_factor(X(0), POSITION[0], POSITION[1], 2.0)
    assert factor.error(truth_values()) < 1e-9  # free down axis: (17.5/1e6)² ≈ 3e-10
    np.testing.assert_allclose(factor.unwhitenedError(moved(dp=np.array([2.0, 0, 0])))[:2], [2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(factor.error(moved(dp=np.array([0, 2.0, 0]))), 0.5, rtol=1e-6)
    assert factor.error(moved(dp=np.array([0, 0, 100.0]))) < 1e-7


def test_depth_factor_constrains_down_only():
    factor = depth_factor(X(0), POSITION[2], 0.02)
    assert factor.error(truth_values()) < 1e-7  # free north/east: (126/1e6)²/2
    np.testing.assert_allclose(factor.unwhitenedError(moved(dp=np.array([0, 0, 0.02])))[2], 0.02, atol=1e-12)
    np.testing.assert_allclose(factor.error(moved(dp=np.array([0, 0, -0.02]))), 0.5, rtol=1e-4)
    assert factor.error(moved(dp=np.array([500.0, 0, 0]))) < 1e-6


def test_dvl_factor_zero_at_truth_sign_and_body_sigma():
    R = ROT.matrix()
    v_body = R.T @ VELOCITY
    sigma = np.array([0.004, 0.004, 0.006])
    factor = dvl_velocity_factor(V(0), R, v_body, sigma)
    assert factor.error(truth_values()) < 1e-20
    delta = R[:, 2] * sigma[2]  # one sigma along body z
    np.testing.assert_allclose(factor.unwhitenedError(moved(dv=delta)), delta, atol=1e-12)
    np.testing.assert_allclose(factor.error(moved(dv=delta)), 0.5, rtol=1e-9)


def test_pose3_tangent_order_is_rotation_then_translation():
    prior = gtsam.PriorFactorPose3(X(0), gtsam.Pose3(ROT, POSITION), gtsam.noiseModel.Unit.Create(6))
    err = prior.unwhitenedError(moved(dp=ROT.matrix() @ np.array([0.1, 0, 0])))
    np.testing.assert_allclose(err, [0, 0, 0, 0.1, 0, 0], atol=1e-9)


@pytest.mark.parametrize("which", [0, 1, 2])
def test_attitude_factor_one_sigma_euler_error_whitens_to_one(which):
    sigma_rpy = np.deg2rad([0.005, 0.005, 0.010])
    factor = attitude_factor(X(0), ROT, sigma_rpy, position=POSITION)
    assert factor.error(truth_values()) < 1e-20
    rpy = np.array([ROLL, PITCH, YAW])
    rpy[which] += sigma_rpy[which]
    rot = gtsam.Rot3.Ypr(rpy[2], rpy[1], rpy[0])
    np.testing.assert_allclose(factor.error(moved(rot=rot)), 0.5, rtol=1e-3)


def test_attitude_factor_ignores_translation_and_accepts_matrix():
    factor = attitude_factor(X(0), ROT.matrix(), np.deg2rad([0.005, 0.005, 0.01]))
    # 126 m from the prior's translation (0) costs only ½(126/1e6)² ≈ 8e-9.
    assert factor.error(truth_values()) < 1e-8
    np.testing.assert_allclose(np.linalg.inv(euler_rate_matrix(0.0, 0.0)), np.eye(3))


def test_position_prior_vector_and_pose_forms():
    f_pos = position_prior_factor(X(0), POSITION, [1.0, 1.0, 0.1])
    assert f_pos.error(truth_values()) < 1e-20
    np.testing.assert_allclose(f_pos.error(moved(dp=np.array([0, 0, 0.1]))), 0.5, rtol=1e-9)
    f_pose = position_prior_factor(X(0), gtsam.Pose3(ROT, POSITION), [1.0, 2.0, 0.1], sigma_rot=0.01)
    assert f_pose.error(truth_values()) < 1e-20
    # A non-isotropic NED sigma is honoured although the Pose3 error is in body axes.
    np.testing.assert_allclose(f_pose.error(moved(dp=np.array([0, 2.0, 0]))), 0.5, rtol=1e-6)
    np.testing.assert_allclose(f_pose.error(moved(dp=np.array([0, 0, 0.1]))), 0.5, rtol=1e-6)


def test_qr_solves_with_unconstrained_axes():
    # Depth + GPS + attitude anchors, each leaving axes at σ = 1e6, determine the pose
    # together; LM with QR must recover it from a wrong start.
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gps_factor(X(0), POSITION[0], POSITION[1], 1.0))
    graph.add(depth_factor(X(0), POSITION[2], 0.01))
    graph.add(attitude_factor(X(0), ROT, np.deg2rad([0.005, 0.005, 0.01])))
    init = gtsam.Values()
    init.insert(X(0), gtsam.Pose3(gtsam.Rot3.Ypr(YAW + 0.1, PITCH - 0.05, 0.0), POSITION + 30.0))
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_QR")
    est = gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize().atPose3(X(0))
    np.testing.assert_allclose(est.translation(), POSITION, atol=1e-6)
    np.testing.assert_allclose(gtsam.Rot3.Logmap(est.rotation().between(ROT)), 0.0, atol=1e-9)


def numerical_whitened_jacobian(factor, vals, key, h=1e-6):
    """Central differences of the whitened error w.r.t. the tangent of one variable."""
    dim = 6 if key == X(0) else 3
    cols = []
    for i in range(dim):
        step = np.zeros(dim)
        step[i] = h
        plus, minus = gtsam.Values(vals), gtsam.Values(vals)
        if key == X(0):
            plus.update(key, vals.atPose3(key).retract(step))
            minus.update(key, vals.atPose3(key).retract(-step))
        else:
            plus.update(key, vals.atVector(key) + step)
            minus.update(key, vals.atVector(key) - step)
        cols.append((factor.whitenedError(plus) - factor.whitenedError(minus)) / (2 * h))
    return np.stack(cols, axis=1)


def check_jacobians(factor, vals):
    A, _ = factor.linearize(vals).jacobian()
    keys = list(factor.keys())
    dims = [6 if k == X(0) else 3 for k in keys]
    blocks = np.split(A, np.cumsum(dims)[:-1], axis=1)
    for key, block in zip(keys, blocks):
        np.testing.assert_allclose(block, numerical_whitened_jacobian(factor, vals, key), atol=1e-6)


def off_truth_values():
    vals = gtsam.Values()
    vals.insert(X(0), gtsam.Pose3(gtsam.Rot3.Ypr(0.4, -0.3, 0.2), np.array([3.0, -1.0, 12.0])))
    vals.insert(V(0), np.array([1.3, -0.7, 0.4]))
    vals.insert(C(0), np.array([0.2, 0.5, -0.05]))
    return vals


def test_custom_depth_factor_matches_builtin_and_numerical_jacobian():
    vals = off_truth_values()
    cf = custom.depth_factor(X(0), 11.0, 0.05)
    np.testing.assert_allclose(cf.unwhitenedError(vals), [1.0], atol=1e-12)
    np.testing.assert_allclose(cf.error(vals), depth_factor(X(0), 11.0, 0.05).error(vals), rtol=1e-6)
    check_jacobians(cf, vals)


@pytest.mark.parametrize("with_current", [False, True])
def test_custom_body_velocity_factor_jacobians(with_current):
    vals = off_truth_values()
    cf = custom.body_velocity_factor(X(0), V(0), C(0) if with_current else None, [1.5, 0.1, 0.0], [0.05, 0.02, 0.02])
    check_jacobians(cf, vals)
    # At truth the error vanishes: v_body = Rᵀ(V − C).
    R = vals.atPose3(X(0)).rotation().matrix()
    u = vals.atVector(V(0)) - (vals.atVector(C(0)) if with_current else 0.0)
    cf0 = custom.body_velocity_factor(X(0), V(0), C(0) if with_current else None, R.T @ u, 0.05)
    assert np.max(np.abs(cf0.unwhitenedError(vals))) < 1e-12


def test_inverse_euler_rate_matrix():
    from factors.anchors import inverse_euler_rate_matrix
    for roll, pitch in ((0.0, 0.0), (0.3, -0.44), (-1.0, 1.2)):
        np.testing.assert_allclose(inverse_euler_rate_matrix(roll, pitch) @ euler_rate_matrix(roll, pitch),
                                   np.eye(3), atol=1e-12)
