"""One hour of data through the vectorised pieces that run on every sample.

The thesis OR gate on 100 Hz specific force (1 h, 25 % of samples spiked), the
Kalman fusion of the comparison filters at 25 Hz (1 h), and the unaided INS of
``auvgraph.baselines.comparison`` over an hour-long 100 Hz mission; each best of
three. These are the budgets the tests once asserted (0.5 s, 3 s, 10 s); as timings
they belong here, where a loaded machine makes a slow figure, not a failed suite.
Usage: ``python -m benchmarks vectorised`` (in ``make bench``).
"""

from __future__ import annotations

import time

import numpy as np

BUDGET_S = {"or_gate_1h_100hz": 0.5, "kalman_fuse_1h_25hz": 3.0, "unaided_1h_100hz": 10.0}


def _best(fn, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _hour_mission():
    from auvgraph.io.mission import Manifest, Mission
    from auvgraph.io.tables import Table

    t = np.arange(0.0, 3600.0, 0.01)
    z = np.zeros_like(t)
    streams = {
        "imu": Table.from_arrays("imu", t=t, fx=z, fy=z, fz=z - 9.81, wx=z, wy=z, wz=z),
        "attitude": Table.from_arrays("attitude", t=t[::4], roll=z[::4], pitch=z[::4], yaw=z[::4]),
        "depth": Table.from_arrays("depth", t=t[::100], depth=np.minimum(t[::100] - 30.0, 200.0).clip(0)),
        "gps": Table.from_arrays("gps", t=t[:3000:100], north=t[:3000:100], east=z[:3000:100],
                                 sigma=z[:3000:100] + 2.0),
    }
    return Mission(Manifest("hour", {k: f"{k}.csv" for k in streams}), streams)


def main() -> dict:
    from auvgraph.baselines import comparison
    from auvgraph.baselines.kalman import fuse
    from auvgraph.methods import SmoothOptions
    from factors.imu import or_gate

    rng = np.random.default_rng(3)
    f = rng.normal(0.0, 0.02, (360_000, 3)) + np.array([0.0, 0.0, -9.81])
    spiked = rng.random(len(f)) < 0.25
    f[spiked] += rng.normal(0.0, 4.0, (int(spiked.sum()), 3))
    n = 90_000
    acc, vel = rng.normal(0.0, 0.05, (n, 2)), rng.normal(0.0, 0.13, (n, 2))
    mission = _hour_mission()
    out = {
        "or_gate_1h_100hz": _best(lambda: or_gate(f)),
        "kalman_fuse_1h_25hz": _best(lambda: fuse(acc, vel, 0.13, 0.04, 0.025, np.zeros(4), np.full(4, 0.01))),
        "unaided_1h_100hz": _best(lambda: comparison.solve_unaided(mission, None, SmoothOptions()), repeats=1),
    }
    for name, seconds in out.items():
        print(f"{name}: {seconds:.3f} s (budget {BUDGET_S[name]:g} s)")
    return {k: round(v, 4) for k, v in out.items()} | {"budget_s": BUDGET_S}


if __name__ == "__main__":
    main()
