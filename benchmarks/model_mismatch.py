"""The model calibrated in the graph against the fixed model, on vehicles that changed.

The true Gavia (:func:`auvgraph.sim.scenarios.true_vehicle`) is changed after its
model was identified, as in the field: thrust −10 % (a worn or fouled propeller),
drag +15 % (α4–α6: a payload, a new sensor), a steady heave offset of 5 cm/s (γ6: a
trim change). Each changed vehicle flies the missions below, and once more the
unchanged vehicle (``none``; the baseline is itself not the true vehicle: its level
surge is 1.1 % slow and its heave 3.7 cm/s off, the identification's own error). Each is
smoothed with the Gavia baseline model three ways (:data:`WAYS`): ``fixed`` (``model_calibration=False``),
``free`` (the calibration states A(b) estimated, every parameter kept:
``model_calibration_min_z=None``) and ``tested`` (the default: a parameter whose
estimate is within 2 σ of the identified model is held there and the track re-solved).
One more row per mission, ``right``, is the unchanged vehicle smoothed the same three ways
with its own model (:func:`auvgraph.sim.scenarios.own_model`: the baseline file with the
true vehicle's coefficients), the case where there is nothing to calibrate. Each changed
vehicle's mission is also smoothed once with that vehicle's own model (column ``own``): the
change alters what the vehicle flies (a slower vehicle covers less distance in the same
drift time), so what the model error costs is read against this, on the same mission.

Two kinds of mission, two metrics:

* **Descents** (``tamar-m3``, ``tamar-m5``, ``gavia-deep-tide``, with all their
  streams and without water track and ADCP): the final error in % of the distance
  travelled (the bottom lock ends them; no fix after it).
* **Mid-water surveys** (:mod:`auvgraph.sim.midwater_scenarios`: an L and a
  three-dive lawn-mower at 60 m over a 300 m bed, no bottom lock): their final error
  is pinned by the last surface GPS fix, so the metric is the **worst horizontal
  error between two consecutive fixes, in % of the distance travelled between those
  two fixes** (:func:`auvgraph.evaluate.between_fix_error`; the worst interval of the
  mission). The L without water track and ADCP runs over six seeds, the lawn-mower over
  three (the table gives each and their mean).

Printed: the metric each way, fixed ÷ tested, the estimated calibration (the last
block), its σ and whether the tested solve held it. What the issue asks: ≤ 1.0 % with
the calibration where the fixed model degrades, read on the changed vehicles' missions
that their own model holds within 1 % and where the fixed model's error is above
:data:`DEGRADES` × the own model's; and no result more than 5 % worse where the
model is right (the ``right`` rows). The ``none`` rows get their own summary line: there
the calibration corrects the identification's own error, and whether the track gains
from that is what they show. Usage: ``python -m benchmarks model_mismatch``
(in ``make studies``; about 15 minutes wall); ``python -m benchmarks.model_mismatch
--midwater`` runs the mid-water part only.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from auvgraph.evaluate import between_fix_error, solution_metrics
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.smoother import build_and_gate, solve_problem
from auvgraph.io.mission import Mission
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import changed_vehicle, own_model, simulate_scenario, true_vehicle

MODEL_ONLY = ("water_track", "adcp")
#: (scenario, streams left out): with water track and ADCP the water-relative velocity is
#: measured and the model matters little; without them the model carries the descent
MISSIONS = (("tamar-m3", ()), ("tamar-m5", ()), ("gavia-deep-tide", ()),
            ("tamar-m5", MODEL_ONLY), ("gavia-deep-tide", MODEL_ONLY))
#: (scenario, streams left out, seeds): mid-water surveys between surface fixes (None: the default seed)
MIDWATER = (("midwater-lshape", MODEL_ONLY, (None, 2, 5, 3, 4, 6)), ("midwater-lshape", (), (None,)),
            ("midwater-survey", MODEL_ONLY, (None, 2, 3)))
#: changes to the true vehicle since its model was identified (scenario definitions)
CHANGES = {
    "none": {},
    "thrust-10%": {"thrust_scale": 0.9},
    "drag+15%": {"drag_scale": 1.15},
    "heave+5cm/s": {"heave_offset": 0.05},
}
#: the three ways to smooth: the model as identified, its calibration estimated freely, and the
#: calibration tested (the default: a parameter within 2 σ of the identified model is held there)
WAYS = {"fixed": {"model_calibration": False}, "free": {"model_calibration_min_z": None}, "tested": {}}
#: the row of the unchanged vehicle smoothed with its own model (nothing to calibrate)
RIGHT = "right"
#: the fixed model "degrades" on a changed vehicle when its error exceeds this × the right model's on
#: the same mission (the changed vehicle's own model, ``OWN``)
DEGRADES = 1.05
#: a changed vehicle's mission smoothed with its own model: what the model error alone costs
OWN = "own"


def _cases():
    """(label, change of the true vehicle, the smoother's model of the mission: the baseline, or for
    ``right`` the vehicle's own, :func:`auvgraph.sim.scenarios.own_model`) of every row of a mission."""
    baseline = gavia_baseline()
    return [*((label, change, lambda mission: baseline) for label, change in CHANGES.items()),
            (RIGHT, {}, own_model)]


def _solve_case(name: str, change: dict, model_of, drop: tuple, seed=None) -> tuple:
    """(mission, {way: result}) of one row: the changed vehicle's mission smoothed every way; for a
    changed vehicle also ``OWN``: the same mission smoothed with that vehicle's own model (fixed)."""
    mission = _mission(name, change, drop, seed)
    model = model_of(mission)
    results = {way: _solve(mission, way, model) for way in WAYS}
    if change:
        results[OWN] = _solve(mission, "fixed", own_model(mission))
    return mission, results


def _solve(mission, way: str, model):
    options = SmoothOptions()
    config = dataclasses.replace(GraphConfig.from_mission(mission, options, model), **WAYS[way])
    problem, _ = build_and_gate(mission, model, config)
    return solve_problem(mission, problem, options)


def _calibration(result) -> dict:
    """{parameter: [estimate, σ, held]} of the tested solve."""
    return {k: [v["estimate"], v["sigma"], v["held"]] for k, v in result.summary.get("model_calibration", {}).items()}


def _calibration_text(cal: dict) -> str:
    return ", ".join(f"{k.split('_')[0]} {v:.3f}±{(s if s is not None else float('nan')):.3f}{' held' if h else ''}"
                     for k, (v, s, h) in cal.items())


def _mission(name: str, change: dict, drop: tuple, seed=None):
    mission = simulate_scenario(name, seed=seed, vehicle=changed_vehicle(true_vehicle(), **change))
    if drop:
        mission = Mission(mission.manifest, {k: v for k, v in mission.streams.items() if k not in drop},
                          mission.root)
    return mission


HEADER = (f"{'mission':34s} {'change':12s} {'fixed %':>8s} {'free %':>8s} {'tested %':>8s} {'ratio':>6s} "
          f"{'own %':>6s}  calibration: estimate ± σ (held: the tested solve kept the identified model; "
          "own: the changed vehicle's own model on the same mission)")


def _row(label_m, label, pct: dict, results: dict, extra=None) -> dict:
    """``pct`` and ``results`` per way (:data:`WAYS`, and :data:`OWN` for a changed vehicle); ratio =
    fixed ÷ tested."""
    est = _calibration(results["tested"])
    own = pct.get(OWN)
    print(f"{label_m:34s} {label:12s} {pct['fixed']:8.3f} {pct['free']:8.3f} {pct['tested']:8.3f} "
          f"{pct['fixed'] / pct['tested']:6.2f} {'' if own is None else f'{own:.3f}':>6s}  {_calibration_text(est)}",
          flush=True)
    return {"mission": label_m, "change": label, "fixed_pct": pct["fixed"], "free_pct": pct["free"],
            "calibrated_pct": pct["tested"], "own_model_pct": own,
            **{f"status_{w}": r.summary["status"] for w, r in results.items()},
            "calibration": est, **(extra or {})}


def descents() -> list[dict]:
    rows = []
    for name, drop in MISSIONS:
        label_m = name + (" (model only)" if drop else "")
        for label, change, model_of in _cases():
            mission, results = _solve_case(name, change, model_of, drop)
            rows.append(_row(label_m, label, {w: solution_metrics(mission, r)["final_error_pct_distance"]
                                              for w, r in results.items()}, results))
    return rows


def midwater() -> list[dict]:
    rows = []
    for name, drop, seeds in MIDWATER:
        for seed in seeds:
            label_m = name + (f" s{seed}" if seed is not None else "") + (" (model only)" if drop else "")
            for label, change, model_of in _cases():
                mission, results = _solve_case(name, change, model_of, drop, seed)
                between = {w: between_fix_error(mission, r) for w, r in results.items()}
                rows.append(_row(label_m, label, {w: b["pct"] for w, b in between.items()}, results,
                                 {"scenario": name, "seed": seed, "model_only": bool(drop),
                                  "fixed_worst_m": between["fixed"]["error_m"],
                                  "calibrated_worst_m": between["tested"]["error_m"],
                                  "final_fixed_pct": solution_metrics(mission, results["fixed"])["final_error_pct_distance"],
                                  "final_calibrated_pct": solution_metrics(mission, results["tested"])[
                                      "final_error_pct_distance"]}))
    means = {}
    for r in rows:
        if r["model_only"]:
            means.setdefault((r["scenario"], r["change"]), []).append((r["fixed_pct"], r["free_pct"], r["calibrated_pct"]))
    for (name, label), triples in means.items():
        if len(triples) > 1:
            f, fr, c = np.mean(triples, axis=0)
            print(f"{name + ' mean (model only)':34s} {label:12s} {f:8.3f} {fr:8.3f} {c:8.3f} {f / c:6.2f}  "
                  f"over {len(triples)} seeds", flush=True)
    return rows


def _changes(rows: list[dict]) -> dict:
    """Worst and mean change of the tested (and the free) calibration against the fixed model, in %."""
    return {"worst": max(100 * (r["calibrated_pct"] / r["fixed_pct"] - 1) for r in rows),
            "mean": 100 * (np.mean([r["calibrated_pct"] for r in rows]) / np.mean([r["fixed_pct"] for r in rows]) - 1),
            "worst_free": max(100 * (r["free_pct"] / r["fixed_pct"] - 1) for r in rows)}


def _verdict(rows: list[dict]) -> dict:
    right = _changes([r for r in rows if r["change"] == RIGHT])
    unchanged = _changes([r for r in rows if r["change"] == "none"])
    changed = [r for r in rows if r["change"] not in ("none", RIGHT)]
    # the case: a changed vehicle's mission that its own model holds within 1 %, on which the
    # fixed (identified) model degrades; the reference is the same mission, since the change also
    # changes what the vehicle flies (gavia-deep-tide with drag +15 %: 1.13 % with its own model,
    # against 0.98 % for the unchanged vehicle's mission)
    degrades = [r for r in changed if r["own_model_pct"] <= 1.0 and r["fixed_pct"] > DEGRADES * r["own_model_pct"]]
    return {
        "degraded_rows": len(degrades),
        "degraded_within_1pct": (sum(r["calibrated_pct"] <= 1.0 for r in degrades) / len(degrades)
                                 if degrades else None),
        "degraded_fixed_within_1pct": (sum(r["fixed_pct"] <= 1.0 for r in degrades) / len(degrades)
                                       if degrades else None),
        "worst_change_where_model_right_pct": right["worst"],
        "mean_change_where_model_right_pct": right["mean"],
        "worst_change_where_model_right_free_pct": right["worst_free"],
        "worst_change_unchanged_vehicle_pct": unchanged["worst"],
        "mean_change_unchanged_vehicle_pct": unchanged["mean"],
        "changed_within_1pct": sum(r["calibrated_pct"] <= 1.0 for r in changed) / len(changed),
        "changed_free_within_1pct": sum(r["free_pct"] <= 1.0 for r in changed) / len(changed),
        "changed_fixed_within_1pct": sum(r["fixed_pct"] <= 1.0 for r in changed) / len(changed),
    }


def _print_verdict(what: str, v: dict) -> None:
    print(f"{what}: model right, change with the tested calibration: worst "
          f"{v['worst_change_where_model_right_pct']:+.1f} % (target <= +5 %), over the rows' mean "
          f"{v['mean_change_where_model_right_pct']:+.1f} %; freely estimated: worst "
          f"{v['worst_change_where_model_right_free_pct']:+.1f} %. Unchanged vehicle, baseline model (its "
          f"identification error only): worst {v['worst_change_unchanged_vehicle_pct']:+.1f} %, mean "
          f"{v['mean_change_unchanged_vehicle_pct']:+.1f} %. Changed vehicles <= 1.0 %: tested "
          f"{v['changed_within_1pct']:.0%}, free {v['changed_free_within_1pct']:.0%}, fixed "
          f"{v['changed_fixed_within_1pct']:.0%}")
    if v["degraded_rows"]:
        print(f"  where the vehicle's own model holds <= 1.0 % and the fixed model degrades (> {DEGRADES:g}x the "
              f"own model's error on the same mission; {v['degraded_rows']} rows): tested <= 1.0 % {v['degraded_within_1pct']:.0%}, "
              f"fixed {v['degraded_fixed_within_1pct']:.0%}")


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
