"""A tiny hand-built graph: two keyframes, two layers, GPS, DVL, model priors, IMU.

With noise-free measurements the smoother must recover the two layer currents
exactly (to ~1e-6 m/s).
"""

import gtsam
import numpy as np

from factors.anchors import attitude_factor, depth_factor, dvl_velocity_factor, gps_factor
from factors.current_layers import current_prior_factor, layer_of_depth, layer_smoothness_factor
from factors.imu import ImuNoise, bias_prior_factor, imu_factor, preintegrate, preintegration_params
from factors.keys import B, C, V, X
from factors.model_velocity import model_velocity_factor

G_NED = np.array([0.0, 0.0, 9.81])


def test_two_keyframe_graph_recovers_layer_currents():
    T, rate = 1.0, 100
    R = gtsam.Rot3.Ypr(0.6, np.deg2rad(-25.0), 0.0)
    Rm = R.matrix()
    accel = np.array([0.3, -0.1, 0.2])                 # NED, constant
    p0, v0 = np.array([5.0, 2.0, 0.4]), np.array([1.6, 0.9, 0.8])
    p1, v1 = p0 + v0 * T + 0.5 * accel * T ** 2, v0 + accel * T
    currents = {0: np.array([0.45, -0.30, 0.0]), 1: np.array([0.62, -0.18, 0.0])}
    layers = layer_of_depth(np.array([p0[2], p1[2]]), thickness=1.0)
    assert layers.tolist() == [0, 1]

    noise = ImuNoise()
    n = int(T * rate)
    pim = preintegrate(preintegration_params(noise), gtsam.imuBias.ConstantBias(),
                       np.tile(Rm.T @ (accel - G_NED), (n, 1)), np.zeros((n, 3)), np.full(n, 1.0 / rate))

    sigma_rpy = np.deg2rad([0.005, 0.005, 0.01])
    sigma_model = np.array([0.13, 0.03, 0.02])
    graph = gtsam.NonlinearFactorGraph()
    graph.add(imu_factor(0, 1, pim))
    graph.add(bias_prior_factor(0, noise))
    graph.add(gps_factor(X(0), p0[0], p0[1], 1.0))
    for k, p, v in ((0, p0, v0), (1, p1, v1)):
        graph.add(depth_factor(X(k), p[2], 0.01))
        graph.add(attitude_factor(X(k), R, sigma_rpy))
        j = int(layers[k])
        graph.add(model_velocity_factor(V(k), C(j), Rm, Rm.T @ (v - currents[j]), sigma_model))
    graph.add(dvl_velocity_factor(V(1), Rm, Rm.T @ v1, [0.004, 0.004, 0.004]))
    # Weak priors: a smoothness in depth and "no vertical current"; with σ this loose
    # their pull on the answer is ~(σ_model/σ_smooth)²·ΔC ≈ 1e-9 m/s.
    graph.add(layer_smoothness_factor(C(0), C(1), 1e3, 1.0))
    for j in (0, 1):
        graph.add(current_prior_factor(C(j), np.zeros(3), [1e3, 1e3, 1e3]))

    init = gtsam.Values()
    for k, p, v in ((0, p0, v0), (1, p1, v1)):
        init.insert(X(k), gtsam.Pose3(R.compose(gtsam.Rot3.Expmap(np.array([0.01, -0.02, 0.03]))), p + 3.0))
        init.insert(V(k), v + 0.5)
    init.insert(B(0), gtsam.imuBias.ConstantBias(np.full(3, 0.01), np.zeros(3)))
    for j in (0, 1):
        init.insert(C(j), np.zeros(3))

    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_QR")
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-16)
    est = gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize()

    for j in (0, 1):
        np.testing.assert_allclose(est.atVector(C(j)), currents[j], atol=1e-6)
    np.testing.assert_allclose(est.atVector(V(0)), v0, atol=1e-6)
    np.testing.assert_allclose(est.atPose3(X(1)).translation(), p1, atol=1e-5)
