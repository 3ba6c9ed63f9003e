"""The any-vehicle sweep, wider than the test: randomly scaled vehicles of every 6-DOF class.

Each vehicle (:func:`auvgraph.sim.sixdof.scaled_vehicle`: length × 0.5–2, mass about
λ³, propeller range × 0.4–2 of its class) goes through
:func:`auvgraph.experiments.scaled_vehicle_run`: simulate its identification run,
identify with default options, simulate a uniform-current descent, smooth it with
the graph. Prints each vehicle and the share that holds what tests/test_vehicle_sweep.py
asks of every one (≥ 95 % of the samples used, validation passed, ≤ 1 % of distance,
verdict "ok"). ``N_SEEDS`` per class; about 40 s a vehicle on two cores. Usage:
``python -m benchmarks vehicle_sweep`` (in ``make studies``).
"""

from __future__ import annotations

from auvgraph.experiments import scaled_vehicle_run

CLASSES = ("npsauv", "delphin2")
N_SEEDS = 4
FIRST_SEED = 1000


def holds(run: dict) -> bool:
    return (run["used_fraction"] >= 0.95 and run["validation_passed"] and run["final_pct"] <= 1.0
            and run["status"] == "ok")


def main() -> dict:
    runs = []
    for vehicle_class in CLASSES:
        for seed in range(FIRST_SEED, FIRST_SEED + N_SEEDS):
            try:
                run = scaled_vehicle_run(vehicle_class, seed)
            except Exception as exc:  # a refused identification is a result of the sweep, not a crash
                run = {"vehicle_class": vehicle_class, "seed": seed, "error": f"{type(exc).__name__}: {exc}"}
            runs.append(run)
            if "error" in run:
                print(f"{vehicle_class:9s} seed {seed}: {run['error']}", flush=True)
            else:
                print(f"{vehicle_class:9s} seed {seed}: length ×{run['length_scale']:.2f} mass ×{run['mass_scale']:.2f} "
                      f"rpm {run['rpm_range'][0]:.0f}–{run['rpm_range'][1]:.0f}: used {100 * run['used_fraction']:.1f} %, "
                      f"validation {'passed' if run['validation_passed'] else 'FAILED'}, graph {run['final_pct']:.2f} % "
                      f"{run['status']} {run['reasons']}", flush=True)
    ok = [r for r in runs if "error" not in r and holds(r)]
    out = {"vehicles": len(runs), "hold": len(ok), "share_holding": len(ok) / len(runs),
           "worst_final_pct": max((r["final_pct"] for r in runs if "final_pct" in r), default=None)}
    print(f"{len(ok)} of {len(runs)} scaled vehicles hold (target: all)")
    return out


if __name__ == "__main__":
    main()
