"""Factor cost: graph construction and linearisation vs the number of keyframes.

For N = 1 000, 10 000 and 100 000 keyframes at 10 Hz of a straight descent
(0.1 m of depth per keyframe, one current layer per metre, so N/10 layers) each
keyframe carries an ImuFactor, a bias random walk, a model-velocity Between, a
depth GPSFactor and an attitude prior (plus a layer-smoothness factor per layer
and priors at the start). Times are for building the graph and its initial
Values with the ``factors`` constructors, and for one ``graph.linearize(values)``
from Python (the faster of two). The growth exponent is the log-log slope of
total process CPU time against N (target ≤ 1.1: every factor's cost independent
of the graph's size); the wall-clock slope is printed beside it.

The ImuFactor's preintegration is done once for a 0.1 s segment (10 samples at
100 Hz) and the same ``PreintegratedImuMeasurements`` reused for every keyframe:
preintegration is priced separately (``preintegrate_us_per_sample``), and at
~11 µs per sample it would dominate a 100 000-keyframe build (1 M samples ≈ 11 s)
without telling anything about the factors.

The CustomFactor comparison replaces the per-keyframe model-velocity and depth
factors by the Python ``factors.custom`` versions (same relations) and times, at
1 000 keyframes (and 10 000 if the 1 000 case predicts < 60 s), the same build and
linearisation from Python, plus one Gauss-Newton iteration inside GTSAM's
optimizer, where every callback deep-copies the whole Values into Python
(GTSAM-NOTES.md) and the real price shows.

Usage: ``python -m benchmarks.factors``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np

from factors import custom
from factors.anchors import attitude_factor, depth_factor, gps_factor
from factors.current_layers import current_prior_factor, layer_of_depth, layer_smoothness_factor
from factors.imu import (
    ImuNoise,
    bias_prior_factor,
    bias_random_walk_factor,
    imu_factor,
    preintegrate,
    preintegration_params,
)
from factors.keys import B, C, V, X
from factors.model_velocity import model_velocity_factor

SIZES = (1_000, 10_000, 100_000)
TARGET_EXPONENT = 1.1
CUSTOM_BUDGET_S = 60.0


@dataclass(frozen=True)
class Descent:
    """The synthetic descent: constant velocity and attitude, 10 Hz keyframes."""

    keyframe_dt: float = 0.1
    imu_rate_hz: float = 100.0
    velocity_ned: tuple = (1.7, 0.4, 1.0)   # m/s over ground; 0.1 m of depth per keyframe
    current_ned: tuple = (0.5, -0.2, 0.0)
    yaw: float = 0.23
    pitch: float = -0.5
    layer_thickness: float = 1.0


def _segment_pim(descent: Descent, noise: ImuNoise, timing_samples: int = 20_000):
    """Preintegrate one keyframe interval of the constant-velocity descent (reused for all).

    Also returns the cost per IMU sample, timed on ``timing_samples`` samples.
    """
    R = gtsam.Rot3.Ypr(descent.yaw, descent.pitch, 0.0).matrix()
    f_body = R.T @ np.array([0.0, 0.0, -9.81])
    params, bias = preintegration_params(noise), gtsam.imuBias.ConstantBias()
    start = time.perf_counter()
    preintegrate(params, bias, np.tile(f_body, (timing_samples, 1)), np.zeros((timing_samples, 3)),
                 np.full(timing_samples, 1.0 / descent.imu_rate_hz))
    us_per_sample = (time.perf_counter() - start) / timing_samples * 1e6
    n = int(round(descent.keyframe_dt * descent.imu_rate_hz))
    pim = preintegrate(params, bias, np.tile(f_body, (n, 1)), np.zeros((n, 3)), np.full(n, 1.0 / descent.imu_rate_hz))
    return pim, us_per_sample


def build(n: int, descent: Descent, pim, noise: ImuNoise, use_custom: bool = False):
    """The graph and its (true) initial Values for ``n`` keyframes."""
    R = gtsam.Rot3.Ypr(descent.yaw, descent.pitch, 0.0)
    Rm = R.matrix()
    v = np.asarray(descent.velocity_ned)
    t = np.arange(n) * descent.keyframe_dt
    p = t[:, None] * v
    layers = layer_of_depth(p[:, 2], descent.layer_thickness)
    v_model = Rm.T @ (v - np.asarray(descent.current_ned))
    sigma_model = np.array([0.13, 0.03, 0.02])
    sigma_rpy = np.deg2rad([0.005, 0.005, 0.01])

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    graph.add(bias_prior_factor(0, noise))
    graph.add(gps_factor(X(0), 0.0, 0.0, 2.0))
    zero_bias = gtsam.imuBias.ConstantBias()
    for k in range(n):
        values.insert(X(k), gtsam.Pose3(R, p[k]))
        values.insert(V(k), v)
        values.insert(B(k), zero_bias)
        graph.add(attitude_factor(X(k), R, sigma_rpy, position=p[k]))
        if use_custom:
            graph.add(custom.depth_factor(X(k), p[k, 2], 0.02))
            graph.add(custom.model_velocity_factor(V(k), C(int(layers[k])), Rm, v_model, sigma_model))
        else:
            graph.add(depth_factor(X(k), p[k, 2], 0.02, north_east=p[k, :2]))
            graph.add(model_velocity_factor(V(k), C(int(layers[k])), Rm, v_model, sigma_model))
        if k:
            graph.add(imu_factor(k - 1, k, pim))
            graph.add(bias_random_walk_factor(k - 1, k, descent.keyframe_dt, noise))
    n_layers = int(layers[-1]) + 1
    for j in range(n_layers):
        values.insert(C(j), np.asarray(descent.current_ned, dtype=float))
        if j:
            graph.add(layer_smoothness_factor(C(j - 1), C(j), 0.05, descent.layer_thickness, vertical_sigma=0.01))
    graph.add(current_prior_factor(C(0), np.asarray(descent.current_ned, dtype=float), [2.0, 2.0, 0.01]))
    return graph, values, n_layers


def time_case(n: int, descent: Descent, pim, noise: ImuNoise, use_custom: bool = False,
              optimizer_iteration: bool = False) -> dict:
    # Wall-clock and process CPU time: on a shared machine the CPU time is the steadier
    # figure, and the growth exponent is computed from it.
    start, cpu = time.perf_counter(), time.process_time()
    graph, values, n_layers = build(n, descent, pim, noise, use_custom)
    build_s, build_cpu = time.perf_counter() - start, time.process_time() - cpu
    lin = []
    for _ in range(2):  # the faster of two
        start, cpu = time.perf_counter(), time.process_time()
        linear = graph.linearize(values)
        lin.append((time.perf_counter() - start, time.process_time() - cpu))
        del linear
    lin_s, lin_cpu = min(lin)
    out = {"keyframes": n, "layers": n_layers, "factors": graph.size(),
           "build_s": build_s, "linearize_s": lin_s, "total_s": build_s + lin_s,
           "build_cpu_s": build_cpu, "linearize_cpu_s": lin_cpu, "total_cpu_s": build_cpu + lin_cpu,
           "error_at_truth": graph.error(values)}
    out["us_per_keyframe"] = out["total_s"] / n * 1e6
    out["cpu_us_per_keyframe"] = out["total_cpu_s"] / n * 1e6
    if optimizer_iteration:
        params = gtsam.GaussNewtonParams()
        params.setLinearSolverType("MULTIFRONTAL_QR")
        optimizer = gtsam.GaussNewtonOptimizer(graph, values, params)
        start = time.perf_counter()
        optimizer.iterate()
        out["gn_iteration_s"] = time.perf_counter() - start
    return out


def growth_exponent(sizes, totals) -> float:
    """Least-squares slope of log(total time) against log(N)."""
    return float(np.polyfit(np.log(np.asarray(sizes, float)), np.log(np.asarray(totals, float)), 1)[0])


def main(sizes=SIZES) -> dict:
    descent, noise = Descent(), ImuNoise()
    pim, us_per_sample = _segment_pim(descent, noise)
    print(f"preintegration: {us_per_sample:.1f} µs per IMU sample (one segment, reused)")
    build(200, descent, pim, noise)  # warm-up: imports, allocator, caches
    build(200, descent, pim, noise, use_custom=True)
    builtin = {}
    for n in sizes:
        case = time_case(n, descent, pim, noise, optimizer_iteration=(n == sizes[0]))
        builtin[n] = case
        print(f"built-in  N={n:>7}: build {case['build_s']:.2f} s, linearize {case['linearize_s']:.2f} s, "
              f"{case['us_per_keyframe']:.0f} µs/keyframe wall, {case['cpu_us_per_keyframe']:.0f} µs CPU, "
              f"{case['factors']} factors, error at truth {case['error_at_truth']:.2e}")
    exponent = growth_exponent(sizes, [builtin[n]["total_cpu_s"] for n in sizes])
    exponent_wall = growth_exponent(sizes, [builtin[n]["total_s"] for n in sizes])
    print(f"growth exponent (log-log slope of total CPU time): {exponent:.3f}, wall {exponent_wall:.3f} "
          f"(target ≤ {TARGET_EXPONENT})")

    customs = {}
    n0 = sizes[0]
    customs[n0] = time_case(n0, descent, pim, noise, use_custom=True, optimizer_iteration=True)
    for n in sizes[1:2]:
        predicted = customs[n0]["total_s"] * n / n0
        if predicted >= CUSTOM_BUDGET_S:
            break
        customs[n] = time_case(n, descent, pim, noise, use_custom=True)
    ratios = {}
    for n, case in customs.items():
        ratio = case["total_s"] / builtin[n]["total_s"]
        ratios[n] = {"build_and_linearize": ratio}
        line = (f"CustomFactor N={n:>7}: build+linearize {case['total_s']:.2f} s "
                f"({ratio:.2f}x built-in, linearize alone "
                f"{case['linearize_s'] / builtin[n]['linearize_s']:.2f}x)")
        if "gn_iteration_s" in case:
            ratios[n]["gauss_newton_iteration"] = case["gn_iteration_s"] / builtin[n]["gn_iteration_s"]
            line += (f"; one Gauss-Newton iteration {case['gn_iteration_s']:.2f} s vs "
                     f"{builtin[n]['gn_iteration_s']:.3f} s ({ratios[n]['gauss_newton_iteration']:.0f}x)")
        print(line)
    return {
        "preintegrate_us_per_sample": us_per_sample,
        "builtin": {str(n): c for n, c in builtin.items()},
        "growth_exponent": exponent,
        "growth_exponent_wall": exponent_wall,
        "growth_target": TARGET_EXPONENT,
        "custom": {str(n): c for n, c in customs.items()},
        "custom_over_builtin": {str(n): r for n, r in ratios.items()},
    }


if __name__ == "__main__":
    main()
