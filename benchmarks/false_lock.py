"""The false-lock study: does the DVL gate keep true bottom locks and catch false ones?

Over ``N_MISSIONS`` randomised descents (:mod:`auvgraph.sim.random_currents`: opposed
layers, strong shear, currents that change in time, weak currents; the thesis'
Gavia and the 6-DOF classes npsauv and delphin2, a third of the missions without
water track) one false lock is injected per mission
(:func:`auvgraph.sim.random_currents.inject_false_lock`: 6–20 s of valid pings that
read the water-relative velocity at a 3–25 m "altitude"; in a quarter of the
missions it runs straight into the true lock, overwriting its first pings) and the
gate (:func:`auvgraph.graph.smoother.dvl_false_lock_gate`) is run on it. Printed:

* the share of missions in which no true ping was rejected (target ≥ 95 %);
* the share of all true pings rejected (target ≤ 1 %), and of the tested ones (the
  onset of each lock run);
* the share of injected false locks detected, i.e. every one of its pings rejected
  (target ≥ 95 %), and the share of false pings rejected.

The Gavia missions use the shipped baseline model; each 6-DOF class uses the model
identified from its own ``CLASS-id`` run (once per study). Usage:
``python -m benchmarks false_lock`` (in ``make studies``); a few minutes on two cores.
"""

from __future__ import annotations

import time

import numpy as np

from auvgraph.sim.random_currents import KINDS, inject_false_lock, random_descent

N_MISSIONS = 60
FIRST_SEED = 7000
VEHICLES = ("gavia", "npsauv", "delphin2")


def cases(n: int = N_MISSIONS, first_seed: int = FIRST_SEED) -> list[dict]:
    """The study's missions: vehicle, current kind, seed, water track (deterministic)."""
    out = []
    for i in range(n):
        out.append({"vehicle": VEHICLES[i % len(VEHICLES)], "kind": KINDS[(i // len(VEHICLES)) % len(KINDS)],
                    "seed": first_seed + i, "water_track": (i // (len(VEHICLES) * len(KINDS))) % 3 != 2})
    return out


def models() -> dict:
    """The model each vehicle is smoothed with (Gavia baseline; identified 6-DOF classes)."""
    from auvgraph.experiments import identified_class_model
    from auvgraph.model.modelfile import gavia_baseline

    out = {"gavia": gavia_baseline()}
    for vehicle in VEHICLES:
        if vehicle != "gavia":
            out[vehicle] = identified_class_model(vehicle)[0]
    return out


def faulty_mission(case: dict):
    """(mission with one false lock, bool per dvl row: false ping, bool per dvl row: true ping)."""
    mission = random_descent(case["vehicle"], case["kind"], case["seed"], water_track=case["water_track"])
    rng = np.random.default_rng(case["seed"] + 1)
    d = mission.dvl
    valid = d["valid"] > 0.5
    t_lock = float(d.t[valid][0])
    t_dive = float(mission.manifest.extra["segments"][1]["t0"])
    duration = float(rng.uniform(6.0, 20.0))
    if rng.random() < 0.25:      # straight into the true lock
        t1 = t_lock + float(rng.uniform(2.0, 6.0))
        t0 = t1 - duration
    else:
        t0 = float(rng.uniform(t_dive + 10.0, max(t_dive + 11.0, t_lock - duration - 3.0)))
        t1 = t0 + duration
    altitude = float(rng.uniform(3.0, 25.0))
    mission = inject_false_lock(mission, t0, t1, rng, altitude)
    d = mission.dvl
    false = (d.t >= t0) & (d.t < t1)
    true = (d["valid"] > 0.5) & ~false
    case.update(t0=round(t0, 1), t1=round(t1, 1), layer_altitude=round(altitude, 1), t_lock=t_lock)
    return mission, false, true


def run_case(case: dict, model) -> dict:
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import dvl_false_lock_gate
    from auvgraph.methods import SmoothOptions

    mission, false, true = faulty_mission(case)
    config = GraphConfig.from_mission(mission, SmoothOptions(), model)
    start = time.perf_counter()
    exclude, reports = dvl_false_lock_gate(mission, model, config)
    exclude = np.zeros(len(mission.dvl), bool) if exclude is None else np.asarray(exclude, bool)
    tested = _tested(mission)
    return dict(case, gate_s=round(time.perf_counter() - start, 2), true_pings=int(true.sum()),
                true_rejected=int((exclude & true).sum()), true_tested=int((tested & true).sum()),
                false_pings=int(false.sum()), false_rejected=int((exclude & false).sum()),
                reasons=[r["reason"] for r in reports])


def _tested(mission) -> np.ndarray:
    """The pings the gate looks at: the onset of each lock run (``FaultChecks.dvl_gate_window_s``)."""
    from auvgraph.graph.assembly import FaultChecks
    from auvgraph.graph.streams import dvl as dvl_stream

    d = mission.dvl
    rows = np.flatnonzero(dvl_stream.usable(d["valid"], d.as_array("vx", "vy", "vz")))
    out = np.zeros(len(d), bool)
    out[rows[dvl_stream.lock_run_onsets(d.t[rows], FaultChecks().dvl_gate_window_s)]] = True
    return out


def summarise(runs: list[dict]) -> dict:
    true = sum(r["true_pings"] for r in runs)
    tested = sum(r["true_tested"] for r in runs)
    true_rej = sum(r["true_rejected"] for r in runs)
    false = sum(r["false_pings"] for r in runs)
    return {
        "missions": len(runs),
        "missions_without_true_rejection": sum(r["true_rejected"] == 0 for r in runs) / len(runs),
        "true_pings_rejected": true_rej / max(true, 1),
        "tested_true_pings_rejected": true_rej / max(tested, 1),
        "false_locks_detected": sum(r["false_rejected"] == r["false_pings"] for r in runs) / len(runs),
        "false_pings_rejected": sum(r["false_rejected"] for r in runs) / max(false, 1),
        "gate_s_median": float(np.median([r["gate_s"] for r in runs])),
    }


def main(n: int = N_MISSIONS) -> dict:
    by_vehicle = models()
    runs = []
    for case in cases(n):
        run = run_case(case, by_vehicle[case["vehicle"]])
        runs.append(run)
        flag = "" if run["true_rejected"] == 0 and run["false_rejected"] == run["false_pings"] else "  <--"
        print(f"{run['vehicle']:8s} {run['kind']:12s} seed {run['seed']} wt {int(run['water_track'])} "
              f"false {run['t0']:.0f}-{run['t1']:.0f} s at {run['layer_altitude']:.0f} m (lock {run['t_lock']:.0f} s): "
              f"false {run['false_rejected']}/{run['false_pings']} rejected, true {run['true_rejected']}/"
              f"{run['true_pings']} rejected ({run['gate_s']:.1f} s){flag}", flush=True)
    out = summarise(runs)
    print(f"missions with no true ping rejected: {100 * out['missions_without_true_rejection']:.1f} % (target >= 95 %)")
    print(f"true pings rejected: {100 * out['true_pings_rejected']:.2f} % of all, "
          f"{100 * out['tested_true_pings_rejected']:.2f} % of those tested (target <= 1 %)")
    print(f"false locks detected (every ping rejected): {100 * out['false_locks_detected']:.1f} % "
          f"(target >= 95 %); false pings rejected {100 * out['false_pings_rejected']:.1f} %")
    return out


if __name__ == "__main__":
    main()
