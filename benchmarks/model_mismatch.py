"""The model calibrated in the graph against the fixed model, on vehicles that changed.

The true Gavia (:func:`auvgraph.sim.scenarios.true_vehicle`) is changed after its
model was identified, as in the field: thrust −10 % (a worn or fouled propeller),
drag +15 % (α4–α6: a payload, a new sensor), a steady heave offset of 5 cm/s (γ6: a
trim change). Each changed vehicle flies the missions below (with all their streams, and without
water track and ADCP, where the model alone gives the water-relative velocity); each is
smoothed with the
Gavia baseline model twice, with the calibration state A(0) in the graph (the default)
and without it (``model_calibration=False``), and once more on the unchanged vehicle.
Printed: % of distance travelled, fixed ÷ calibrated, the estimated calibration and
its σ. What the issue asks: ≤ 1.0 % with the calibration where the fixed model
degrades, and no result more than 5 % worse where the model is right (the ``none``
rows). Usage: ``python -m benchmarks model_mismatch`` (in ``make studies``; about
5 minutes on two cores).
"""

from __future__ import annotations

import dataclasses

from auvgraph.evaluate import solution_metrics
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.smoother import solve
from auvgraph.io.mission import Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import changed_vehicle, simulate_scenario, true_vehicle

#: (scenario, streams left out): with water track and ADCP the water-relative velocity is
#: measured and the model matters little; without them the model carries the descent
MISSIONS = (("tamar-m3", ()), ("tamar-m5", ()), ("gavia-deep-tide", ()),
            ("tamar-m5", ("water_track", "adcp")), ("gavia-deep-tide", ("water_track", "adcp")))
#: changes to the true vehicle since its model was identified (scenario definitions)
CHANGES = {
    "none": {},
    "thrust-10%": {"thrust_scale": 0.9},
    "drag+15%": {"drag_scale": 1.15},
    "heave+5cm/s": {"heave_offset": 0.05},
}


def _solve(mission, calibrate: bool):
    original = GraphConfig.from_mission.__func__

    def with_setting(cls, *a, **k):
        return dataclasses.replace(original(cls, *a, **k), model_calibration=calibrate)

    GraphConfig.from_mission = classmethod(with_setting)
    try:
        result = solve(mission, gavia_baseline(), SmoothOptions())
    finally:
        GraphConfig.from_mission = classmethod(original)
    return result, solution_metrics(mission, result)["final_error_pct_distance"]


def main() -> dict:
    rows = []
    print(f"{'mission':28s} {'change':12s} {'fixed %':>8s} {'calib %':>8s} {'ratio':>6s}  calibration (value ± σ)")
    for name, drop in MISSIONS:
        label_m = name + (" (model only)" if drop else "")
        for label, change in CHANGES.items():
            mission = simulate_scenario(name, vehicle=changed_vehicle(true_vehicle(), **change))
            if drop:
                mission = Mission(mission.manifest, {k: v for k, v in mission.streams.items() if k not in drop},
                                  mission.root)
            fixed, pct_fixed = _solve(mission, False)
            cal, pct_cal = _solve(mission, True)
            est = cal.summary.get("model_calibration", {})
            text = ", ".join(f"{k.split('_')[0]} {v['value']:.3f}±{(v['sigma'] or float('nan')):.3f}"
                             for k, v in est.items())
            print(f"{label_m:28s} {label:12s} {pct_fixed:8.3f} {pct_cal:8.3f} {pct_fixed / pct_cal:6.2f}  {text}",
                  flush=True)
            rows.append({"mission": label_m, "change": label, "fixed_pct": pct_fixed, "calibrated_pct": pct_cal,
                         "status_fixed": fixed.summary["status"], "status_calibrated": cal.summary["status"],
                         "calibration": {k: [v["value"], v["sigma"]] for k, v in est.items()}})
    right = [r for r in rows if r["change"] == "none"]
    changed = [r for r in rows if r["change"] != "none"]
    out = {
        "worst_change_where_model_right_pct": max(100 * (r["calibrated_pct"] / r["fixed_pct"] - 1) for r in right),
        "changed_within_1pct": sum(r["calibrated_pct"] <= 1.0 for r in changed) / len(changed),
        "changed_fixed_within_1pct": sum(r["fixed_pct"] <= 1.0 for r in changed) / len(changed),
        "rows": rows,
    }
    print(f"model right: worst change with the calibration {out['worst_change_where_model_right_pct']:+.1f} % "
          f"(target <= +5 %); changed vehicles <= 1.0 %: calibrated {out['changed_within_1pct']:.0%}, "
          f"fixed {out['changed_fixed_within_1pct']:.0%}")
    return out
