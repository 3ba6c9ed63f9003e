"""Tests of factors.robust: kernel wrapping, NED Gaussian noise, outlier down-weighting."""

import gtsam
import numpy as np
import pytest

from factors.anchors import gps_factor
from factors.keys import X
from factors.robust import KERNELS, gaussian_ned, robust

BASE = gtsam.noiseModel.Isotropic.Sigma(3, 0.5)


@pytest.mark.parametrize("kernel", KERNELS)
def test_every_kernel_wraps_and_down_weights_a_far_residual(kernel):
    model = robust(BASE, kernel)
    assert isinstance(model, gtsam.noiseModel.Robust)
    far = np.array([10.0, 0.0, 0.0])  # 20 σ
    near = np.array([0.05, 0.0, 0.0])  # 0.1 σ
    # Robust loss grows less than the quadratic ½(e/σ)² far out (at 20 σ: under half of it),
    # and agrees with it to 10 % near zero (Cauchy's default k = 0.1 σ is itself "near").
    assert model.loss(model.squaredMahalanobisDistance(far)) < 0.5 * 0.5 * 400.0
    if kernel != "cauchy":
        assert abs(model.loss(model.squaredMahalanobisDistance(near)) / 0.005 - 1.0) < 0.1


def test_none_returns_the_model_and_unknown_raises():
    assert robust(BASE, None) is BASE
    with pytest.raises(ValueError, match="unknown robust kernel"):
        robust(BASE, "l1")


def test_huber_threshold_is_respected():
    model = robust(BASE, "huber", k=2.0)
    e = np.array([0.5 * 5.0, 0, 0])  # 5 σ: loss k(|e| − k/2) = 2·(5 − 1)
    np.testing.assert_allclose(model.loss(model.squaredMahalanobisDistance(e)), 8.0, rtol=1e-9)


def test_gaussian_ned_equals_rotated_covariance():
    R = gtsam.Rot3.Ypr(0.8, -0.4, 0.1).matrix()
    sigma = np.array([0.13, 0.03, 0.02])
    mine = gaussian_ned(R, sigma)
    reference = gtsam.noiseModel.Gaussian.Covariance(R @ np.diag(sigma ** 2) @ R.T)
    rng = np.random.default_rng(5)
    for e in rng.standard_normal((5, 3)):
        np.testing.assert_allclose(mine.squaredMahalanobisDistance(e), reference.squaredMahalanobisDistance(e), rtol=1e-8)
    np.testing.assert_allclose(mine.covariance(), R @ np.diag(sigma ** 2) @ R.T, atol=1e-14)


def solve_gps_cluster(kernel):
    """Ten exact GPS fixes at the origin and one 20 σ outlier; returns the north estimate (m)."""
    sigma = 1.0
    graph = gtsam.NonlinearFactorGraph()
    for _ in range(10):
        graph.add(gps_factor(X(0), 0.0, 0.0, sigma, robust_kernel=kernel))
    graph.add(gps_factor(X(0), 20.0 * sigma, 0.0, sigma, robust_kernel=kernel))
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(
        np.array([1e-3, 1e-3, 1e-3, 1e6, 1e6, 1.0]))))
    init = gtsam.Values()
    init.insert(X(0), gtsam.Pose3(gtsam.Rot3(), np.array([1.0, -1.0, 0.0])))
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_QR")
    return gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize().atPose3(X(0)).translation()[0]


def test_robust_kernels_keep_estimate_near_truth_with_a_20_sigma_outlier():
    plain = solve_gps_cluster(None)
    np.testing.assert_allclose(plain, 20.0 / 11.0, rtol=1e-6)  # least squares: the mean
    huber = solve_gps_cluster("huber")
    cauchy = solve_gps_cluster("cauchy")
    # Huber bounds the outlier's pull to k·σ shared by 10 inliers: k = 2.2155 on the 3-vector's
    # norm (1.345 mapped to χ₃), ≈ 0.22 σ.
    assert abs(huber) < 0.25
    assert abs(cauchy) < 0.05
    assert abs(plain) > 5 * abs(huber)


@pytest.mark.parametrize("sigma", [[0.004, 0.004, 0.006], [1e-3, 1.0, 1e6]])
@pytest.mark.parametrize("R", [np.eye(3), gtsam.Rot3.Yaw(np.pi).matrix(), gtsam.Rot3.Ypr(-2.0, 0.3, 1.0).matrix()])
def test_gaussian_ned_both_paths_and_signed_diagonals(sigma, R):
    # σ ratio 1.5 takes the information (Cholesky) path, 1e9 the QR path.
    sigma = np.asarray(sigma)
    model = gaussian_ned(R, sigma)
    e_body = np.array([1.0, -2.0, 0.5]) * sigma  # whitened body error (1, −2, 0.5)
    np.testing.assert_allclose(model.squaredMahalanobisDistance(R @ e_body), 5.25, rtol=1e-8)
    np.testing.assert_allclose(model.whiten(R @ e_body) @ model.whiten(R @ e_body), 5.25, rtol=1e-8)


def test_the_default_threshold_of_a_vector_error_passes_inliers_as_often_as_a_scalar_ones():
    """GTSAM weighs the norm of the whole whitened error: the scalar constant mapped to χ_d
    keeps the share of Gaussian inliers that are down-weighted at P(|z| > k) (17.9 % for Huber's
    1.345), checked on the distribution and on samples through GTSAM's own weight; the scalar
    constant on a 3-vector would down-weight 61 %."""
    from scipy import stats

    from factors.robust import vector_threshold

    tail = 2.0 * stats.norm.sf(1.345)
    for d in (1, 2, 3, 6):
        k = vector_threshold(1.345, d)
        assert stats.chi2.sf(k * k, d) == pytest.approx(tail, rel=1e-9)
    assert vector_threshold(1.345, 3) == pytest.approx(2.2155, abs=1e-4)
    rng = np.random.default_rng(0)
    e = rng.standard_normal((20000, 3)) * 0.5                      # inliers of BASE (σ 0.5)
    for model, share in ((robust(BASE, "huber"), tail), (robust(BASE, "huber", k=1.345), stats.chi2.sf(1.345 ** 2, 3))):
        weights = np.array([model.robust().weight(float(np.linalg.norm(x / 0.5))) for x in e])
        assert np.mean(weights < 1.0) == pytest.approx(share, abs=0.01)
    assert stats.chi2.sf(1.345 ** 2, 3) > 0.6
