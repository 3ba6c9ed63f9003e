"""Time to simulate ``bluewater-1h`` (one hour, every sensor, 100 Hz IMU) and to write it.

Target: simulate in < 30 s on this machine. ``python -m benchmarks simulate`` or
``python benchmarks/simulate.py``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from auvgraph.io.mission import write_mission
from auvgraph.sim import scenarios
from auvgraph.sim.sensors import simulate_sensors
from auvgraph.sim.vehicle import simulate_vehicle

TARGET_S = 30.0


def main() -> dict:
    name = "bluewater-1h"
    scenario = scenarios.SCENARIOS[name]
    # the vehicle loop alone (the part that runs on Python floats)
    rng = np.random.default_rng(scenario.default_seed)
    plan_rng, wobble_rng, sensor_rng = rng.spawn(3)
    setup = scenario.build(plan_rng)
    start = time.perf_counter()
    truth = simulate_vehicle(setup.vehicle, setup.plan, current=setup.current, seabed=setup.seabed,
                             initial=setup.initial, autopilot=setup.autopilot, rng=wobble_rng)
    loop_s = time.perf_counter() - start
    start = time.perf_counter()
    streams = simulate_sensors(truth, setup.sensors, sensor_rng)
    sensors_s = time.perf_counter() - start
    # the whole thing, as `auvgraph simulate` runs it
    start = time.perf_counter()
    mission = scenarios.simulate_scenario(name)
    simulate_s = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        out = write_mission(mission, Path(tmp) / name)
        write_s = time.perf_counter() - start
        size_mb = sum(p.stat().st_size for p in out.iterdir()) / 1e6
    rows = {k: len(v) for k, v in mission.streams.items()}
    result = {
        "mission_s": float(truth.t[-1] - truth.t[0]),
        "vehicle_loop_s": round(loop_s, 3),
        "loop_us_per_step": round(1e6 * loop_s / (len(truth.t) - 1), 2),
        "sensors_s": round(sensors_s, 3),
        "simulate_s": round(simulate_s, 3),
        "simulate_target_s": TARGET_S,
        "simulate_within_target": simulate_s < TARGET_S,
        "write_s": round(write_s, 3),
        "size_mb": round(size_mb, 2),
        "imu_rows": rows["imu"], "adcp_rows": rows.get("adcp", 0),
        "sensor_rows_per_s": round(sum(len(v) for v in streams.values()) / max(sensors_s, 1e-9)),
    }
    print(f"{name}: simulate {simulate_s:.1f} s (target < {TARGET_S:g} s; vehicle loop {loop_s:.1f} s, "
          f"sensors {sensors_s:.1f} s), write {write_s:.1f} s, {size_mb:.1f} MB, "
          f"{rows['imu']} IMU rows")
    return result


if __name__ == "__main__":
    main()
