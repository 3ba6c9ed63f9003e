"""The model calibrated in the graph against the fixed model, on vehicles that changed.

The true Gavia (:func:`auvgraph.sim.scenarios.true_vehicle`) is changed after its
model was identified, as in the field: thrust −10 % (a worn or fouled propeller),
drag +15 % (α4–α6: a payload, a new sensor), a steady heave offset of 5 cm/s (γ6: a
trim change). Each changed vehicle flies the missions below, and each is smoothed with
the Gavia baseline model twice, with the calibration states A(b) in the graph (the
default) and without them (``model_calibration=False``), and once more on the
unchanged vehicle (``none``; the baseline is itself not the true vehicle: its level
surge is 1.1 % slow and its heave 3.7 cm/s off).

Two kinds of mission, two metrics:

* **Descents** (``tamar-m3``, ``tamar-m5``, ``gavia-deep-tide``, with all their
  streams and without water track and ADCP): the final error in % of the distance
  travelled (the bottom lock ends them; no fix after it).
* **Mid-water surveys** (:mod:`auvgraph.sim.midwater_scenarios`: an L and a
  three-dive lawn-mower at 60 m over a 300 m bed, no bottom lock): their final error
  is pinned by the last surface GPS fix, so the metric is the **worst horizontal
  error between two consecutive fixes, in % of the distance travelled between those
  two fixes** (:func:`between_fix_error`; the worst interval of the mission). The L
  runs over three seeds (the table gives each and their mean), the lawn-mower over its
  default seed.

Printed: the metric, fixed ÷ calibrated, the estimated calibration (the last block)
and its σ. What the issue asks: ≤ 1.0 % with the calibration where the fixed model
degrades, and no result more than 5 % worse where the model is right (the ``none``
rows). Usage: ``python -m benchmarks model_mismatch`` (in ``make studies``; about
4 minutes wall, 3 CPU minutes); ``python -m benchmarks.model_mismatch --midwater`` runs the
mid-water part only.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from auvgraph.evaluate import solution_metrics
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.smoother import build_and_gate, solve_problem
from auvgraph.io.mission import Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import changed_vehicle, simulate_scenario, true_vehicle

MODEL_ONLY = ("water_track", "adcp")
#: (scenario, streams left out): with water track and ADCP the water-relative velocity is
#: measured and the model matters little; without them the model carries the descent
MISSIONS = (("tamar-m3", ()), ("tamar-m5", ()), ("gavia-deep-tide", ()),
            ("tamar-m5", MODEL_ONLY), ("gavia-deep-tide", MODEL_ONLY))
#: (scenario, streams left out, seeds): mid-water surveys between surface fixes (None: the default seed)
MIDWATER = (("midwater-lshape", MODEL_ONLY, (None, 2, 5)), ("midwater-lshape", (), (None,)),
            ("midwater-survey", MODEL_ONLY, (None,)))
#: changes to the true vehicle since its model was identified (scenario definitions)
CHANGES = {
    "none": {},
    "thrust-10%": {"thrust_scale": 0.9},
    "drag+15%": {"drag_scale": 1.15},
    "heave+5cm/s": {"heave_offset": 0.05},
}
#: a gap between two GPS fixes longer than this (s) is a dive
FIX_GAP_S = 10.0


def between_fix_error(mission, result, gap_s: float = FIX_GAP_S) -> dict:
    """The worst horizontal error between two consecutive GPS fixes, in % of the distance between them.

    For every interval between consecutive fixes longer than ``gap_s`` (a dive): the
    largest |error| of the smoothed track strictly inside it, over the truth's path
    length from the one fix to the next. Returns the worst interval's ``pct``, ``error_m``,
    ``distance_m``, ``t`` (of the worst error) and ``per_interval`` (pct of each)."""
    gps_t = np.asarray(mission.gps.t, dtype=float)
    truth = mission.truth
    tt = np.asarray(truth.t, dtype=float)
    tn, te = np.asarray(truth["north"], dtype=float), np.asarray(truth["east"], dtype=float)
    traj = result.trajectory
    est = traj.as_array("north", "east")
    out = []
    for g in np.flatnonzero(np.diff(gps_t) > gap_s):
        a, b = gps_t[g], gps_t[g + 1]
        inside = (traj.t > a) & (traj.t < b)
        if not inside.any():
            continue
        t = traj.t[inside]
        err = np.hypot(est[inside, 0] - np.interp(t, tt, tn), est[inside, 1] - np.interp(t, tt, te))
        on = (tt >= a) & (tt <= b)
        dist = float(np.sum(np.hypot(np.diff(tn[on]), np.diff(te[on]))))
        i = int(np.argmax(err))
        out.append({"pct": 100.0 * float(err[i]) / dist, "error_m": float(err[i]), "distance_m": dist,
                    "t": float(t[i])})
    if not out:
        raise ValueError("between_fix_error: the mission has no interval between GPS fixes")
    worst = max(out, key=lambda r: r["pct"])
    return dict(worst, per_interval=[r["pct"] for r in out])


def _solve(mission, calibrate: bool):
    model, options = gavia_baseline(), SmoothOptions()
    config = dataclasses.replace(GraphConfig.from_mission(mission, options, model), model_calibration=calibrate)
    problem, _ = build_and_gate(mission, model, config)
    return solve_problem(mission, problem, options)


def _calibration(result) -> dict:
    return {k: [v["value"], v["sigma"]] for k, v in result.summary.get("model_calibration", {}).items()}


def _calibration_text(cal: dict) -> str:
    return ", ".join(f"{k.split('_')[0]} {v:.3f}±{(s if s is not None else float('nan')):.3f}"
                     for k, (v, s) in cal.items())


def _mission(name: str, change: dict, drop: tuple, seed=None):
    mission = simulate_scenario(name, seed=seed, vehicle=changed_vehicle(true_vehicle(), **change))
    if drop:
        mission = Mission(mission.manifest, {k: v for k, v in mission.streams.items() if k not in drop},
                          mission.root)
    return mission


HEADER = f"{'mission':34s} {'change':12s} {'fixed %':>8s} {'calib %':>8s} {'ratio':>6s}  calibration (value ± σ)"


def _row(label_m, label, pct_fixed, pct_cal, fixed, cal, extra=None) -> dict:
    est = _calibration(cal)
    print(f"{label_m:34s} {label:12s} {pct_fixed:8.3f} {pct_cal:8.3f} {pct_fixed / pct_cal:6.2f}  "
          f"{_calibration_text(est)}", flush=True)
    return {"mission": label_m, "change": label, "fixed_pct": pct_fixed, "calibrated_pct": pct_cal,
            "status_fixed": fixed.summary["status"], "status_calibrated": cal.summary["status"],
            "calibration": est, **(extra or {})}


def descents() -> list[dict]:
    rows = []
    for name, drop in MISSIONS:
        label_m = name + (" (model only)" if drop else "")
        for label, change in CHANGES.items():
            mission = _mission(name, change, drop)
            fixed, cal = _solve(mission, False), _solve(mission, True)
            rows.append(_row(label_m, label, solution_metrics(mission, fixed)["final_error_pct_distance"],
                             solution_metrics(mission, cal)["final_error_pct_distance"], fixed, cal))
    return rows


def midwater() -> list[dict]:
    rows = []
    for name, drop, seeds in MIDWATER:
        for seed in seeds:
            label_m = name + (f" s{seed}" if seed is not None else "") + (" (model only)" if drop else "")
            for label, change in CHANGES.items():
                mission = _mission(name, change, drop, seed)
                fixed, cal = _solve(mission, False), _solve(mission, True)
                bf_fixed, bf_cal = between_fix_error(mission, fixed), between_fix_error(mission, cal)
                rows.append(_row(label_m, label, bf_fixed["pct"], bf_cal["pct"], fixed, cal,
                                 {"scenario": name, "seed": seed, "model_only": bool(drop),
                                  "fixed_worst_m": bf_fixed["error_m"], "calibrated_worst_m": bf_cal["error_m"],
                                  "final_fixed_pct": solution_metrics(mission, fixed)["final_error_pct_distance"],
                                  "final_calibrated_pct": solution_metrics(mission, cal)["final_error_pct_distance"]}))
    means = {}
    for r in rows:
        if r["scenario"] == "midwater-lshape" and r["model_only"]:
            means.setdefault(r["change"], []).append((r["fixed_pct"], r["calibrated_pct"]))
    for label, pairs in means.items():
        f, c = np.mean(pairs, axis=0)
        print(f"{'midwater-lshape mean (model only)':34s} {label:12s} {f:8.3f} {c:8.3f} {f / c:6.2f}  "
              f"over {len(pairs)} seeds", flush=True)
    return rows


def _verdict(rows: list[dict]) -> dict:
    right = [r for r in rows if r["change"] == "none"]
    changed = [r for r in rows if r["change"] != "none"]
    return {
        "worst_change_where_model_right_pct": max(100 * (r["calibrated_pct"] / r["fixed_pct"] - 1) for r in right),
        "changed_within_1pct": sum(r["calibrated_pct"] <= 1.0 for r in changed) / len(changed),
        "changed_fixed_within_1pct": sum(r["fixed_pct"] <= 1.0 for r in changed) / len(changed),
    }


def _print_verdict(what: str, v: dict) -> None:
    print(f"{what}: model right, worst change with the calibration {v['worst_change_where_model_right_pct']:+.1f} % "
          f"(target <= +5 %); changed vehicles <= 1.0 %: calibrated {v['changed_within_1pct']:.0%}, "
          f"fixed {v['changed_fixed_within_1pct']:.0%}")


def main(parts=("descents", "midwater")) -> dict:
    out: dict = {}
    print(HEADER)
    if "descents" in parts:
        rows = descents()
        out.update(_verdict(rows), rows=rows)
        _print_verdict("descents (final error)", out)
    if "midwater" in parts:
        rows = midwater()
        out["midwater"] = dict(_verdict(rows), rows=rows)
        _print_verdict("mid-water (worst error between fixes)", out["midwater"])
    return out


if __name__ == "__main__":
    main(("midwater",) if "--midwater" in sys.argv[1:] else ("descents", "midwater"))
