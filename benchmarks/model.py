"""Model integration speed: one hour of 100 Hz inputs, and the cost per sample against
the fine reference integrator.

``simulate_water_velocity`` (vectorised sway/heave, exponential-Euler surge at 0.02 s)
is timed on one hour of 100 Hz inputs (360 000 samples: RPM steps, pitch and yaw
zig-zags, body rates). The fine reference (``reference_water_velocity``: RK4 at
1e-4 s, the thesis' step) is timed on a 5 s segment of the same inputs; the figure
is the ratio of the per-sample costs, with the largest velocity difference between
the two on that segment. Target (issue "Hydrodynamic model"): the hour in well
under 1 s. Usage: ``python -m benchmarks.model``.
"""

from __future__ import annotations

import time

import numpy as np

from auvgraph.model.hydrodynamics import ModelInputs, reference_water_velocity, simulate_water_velocity
from auvgraph.model.modelfile import gavia_baseline

DURATION_S = 3600.0
RATE_HZ = 100.0
SEGMENT_S = 5.0
TARGET_S = 1.0


def hour_inputs(duration: float = DURATION_S, rate: float = RATE_HZ) -> ModelInputs:
    t = np.arange(0.0, duration, 1.0 / rate)
    return ModelInputs.constant(
        t, rpm=np.where((t // 60) % 2 == 0, 700.0, 825.0), pitch=0.3 * np.sin(t / 20),
        yaw=3.0 * np.sin(t / 50), r=0.1 * np.sin(t / 10), q=0.05 * np.cos(t / 7),
        p=0.02 * np.sin(t / 3), r_dot=0.01 * np.cos(t / 10), q_dot=-0.05 / 7 * np.sin(t / 7),
        p_dot=0.02 / 3 * np.cos(t / 3))


def main() -> dict:
    model = gavia_baseline()
    inputs = hour_inputs()
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        velocity = simulate_water_velocity(model, inputs)
        best = min(best, time.perf_counter() - start)
    segment = inputs.select(inputs.t <= SEGMENT_S)
    start = time.perf_counter()
    reference = reference_water_velocity(model, segment, dt=1e-4, v0=velocity[0])
    reference_s = time.perf_counter() - start
    fast = simulate_water_velocity(model, segment, v0=velocity[0])
    per_sample_fast = best / len(inputs)
    per_sample_ref = reference_s / len(segment)
    result = {
        "hour_100hz_s": round(best, 4),
        "target_s": TARGET_S,
        "samples": len(inputs),
        "reference_rk4_1e-4_segment_s": round(reference_s, 4),
        "per_sample_us": round(per_sample_fast * 1e6, 3),
        "reference_per_sample_us": round(per_sample_ref * 1e6, 1),
        "speedup_per_sample": round(per_sample_ref / per_sample_fast, 1),
        "max_difference_mps": float(np.abs(fast - reference).max()),
        "finite": bool(np.all(np.isfinite(velocity))),
    }
    print(f"one hour of 100 Hz inputs: {best:.3f} s (target < {TARGET_S:g} s); "
          f"{result['per_sample_us']} µs/sample against {result['reference_per_sample_us']} µs/sample "
          f"for RK4 at 1e-4 s ({result['speedup_per_sample']}x); largest difference on the "
          f"{SEGMENT_S:g} s segment {result['max_difference_mps']:.2e} m/s")
    return result


if __name__ == "__main__":
    main()
