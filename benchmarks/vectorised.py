"""One hour of data through the vectorised pieces that run on every sample.

The thesis OR gate on 100 Hz specific force (1 h, 25 % of samples spiked), the
Kalman fusion of the comparison filters at 25 Hz (1 h), and the unaided INS of
``auvgraph.baselines.comparison`` over an hour-long 100 Hz mission; each best of
three. These are the budgets the tests once asserted (0.5 s, 3 s, 10 s); as timings
they belong here, where a loaded machine makes a slow figure, not a failed suite.
Usage: ``python -m benchmarks vectorised`` (in ``make bench``).
"""

from __future__ import annotations

import numpy as np

from benchmarks.loading import _best_of

BUDGET_S = {"or_gate_1h_100hz": 0.5, "kalman_fuse_1h_25hz": 3.0, "unaided_1h_100hz": 10.0}


def main() -> dict:
    from auvgraph.baselines import comparison
    from auvgraph.baselines.kalman import fuse
    from auvgraph.graph.testing import resting_hour
    from auvgraph.methods import SmoothOptions
    from factors.imu import or_gate

    rng = np.random.default_rng(3)
    f = rng.normal(0.0, 0.02, (360_000, 3)) + np.array([0.0, 0.0, -9.81])
    spiked = rng.random(len(f)) < 0.25
    f[spiked] += rng.normal(0.0, 4.0, (int(spiked.sum()), 3))
    n = 90_000
    acc, vel = rng.normal(0.0, 0.05, (n, 2)), rng.normal(0.0, 0.13, (n, 2))
    mission = resting_hour()
    out = {
        "or_gate_1h_100hz": _best_of(lambda: or_gate(f), 3),
        "kalman_fuse_1h_25hz": _best_of(lambda: fuse(acc, vel, 0.13, 0.04, 0.025, np.zeros(4), np.full(4, 0.01)), 3),
        "unaided_1h_100hz": _best_of(lambda: comparison.solve_unaided(mission, None, SmoothOptions()), 1),
    }
    for name, seconds in out.items():
        print(f"{name}: {seconds:.3f} s (budget {BUDGET_S[name]:g} s)")
    return {k: round(v, 4) for k, v in out.items()} | {"budget_s": BUDGET_S}


if __name__ == "__main__":
    main()
