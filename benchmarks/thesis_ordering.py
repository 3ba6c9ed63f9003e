"""How often the thesis' ordering holds on the strong-current Tamar descents, over seeds.

The thesis (§5.4.2, Figure 5.8) ranks the descent methods by final position error in
% of the distance travelled: its proposed technique < conventional model-aided and
DVL water-track aided INS < unaided INS. One shipped draw per mission says little
about a rate, so this benchmark simulates tamar-m3..m6 (mean flow 0.30–0.86 m/s,
Table 5.2) with ``N_SEEDS`` seeds each and runs ``thesis``, ``model-aided``,
``water-track`` and ``unaided`` with the Gavia baseline model on every draw.

Per scenario and pooled it reports the share of draws where

* ``thesis_best``: thesis < model-aided and thesis < water-track,
* ``aided_beat_unaided``: model-aided < unaided and water-track < unaided,
* ``ordering``: both (the thesis' full ordering),

plus the share of draws where Algorithm 1 fell back to block 3, the median
triggered fraction of the flow-profile smoother (thesis: 1.5–11.5 % of the steps,
§5.4.1.5) and the median error of each method.

It does so for two settings of the filters' σ_INS (``CONFIGS``): the default,
σ_INS from the mission's accelerometer noise (:func:`auvgraph.baselines.common.
config_for_mission`, 0.0051 m/s² here), and the §5.3.3 step fluctuation 0.025
m/s² (``sigma_ins_from_sensors=False``, the fallback without a sensors block), on
the same draws. Measured (15 seeds each, 60 draws): the full ordering on 45/60 draws
with the default and 40/60 with 0.025 m/s², Algorithm 1 falling back on 0/60 and 9/60,
median thesis error 4.8 % and 7.8 % of the distance. (The earlier 19/24 against 12/24
came from 6 seeds shared by the four scenarios, i.e. 6 independent noise draws.)
Takes ~70 s (the simulation dominates). Usage: ``python -m benchmarks.thesis_ordering``
(also prints every draw) or ``python -m benchmarks thesis_ordering``.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from auvgraph.baselines import comparison, thesis
from auvgraph.baselines.common import BaselineConfig
from auvgraph.evaluate import solution_metrics
from auvgraph.methods import SmoothOptions
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import simulate_scenario
from benchmarks.calibration import seeds_of

SCENARIOS = ("tamar-m3", "tamar-m4", "tamar-m5", "tamar-m6")
N_SEEDS = 15
FIRST_SEED = 20_000  # each scenario its own block of seeds (seeds_of), none of the shipped datasets'.
METHODS = {
    "thesis": thesis.solve,
    "model-aided": comparison.solve_model_aided,
    "water-track": comparison.solve_water_track,
    "unaided": comparison.solve_unaided,
}


CONFIGS = {
    "default": None,  # σ_INS from the sensors block
    "sigma_ins_0.025": BaselineConfig(sigma_ins_from_sensors=False),
}


def draw(mission, config: BaselineConfig | None = None) -> dict:
    """One simulated descent: every method's final error (% of distance) and the thesis' flags."""
    model = gavia_baseline()
    sim = mission.manifest.extra.get("simulation", {})
    row: dict[str, object] = {"scenario": mission.name, "seed": sim.get("seed")}
    for method, solve in METHODS.items():
        result = solve(mission, model, SmoothOptions(), config)
        row[method] = float(solution_metrics(mission, result)["final_error_pct_distance"])
        if method == "thesis":
            row["flow_profile"] = result.summary["flow_profile"]
            row["triggered_fraction"] = float(result.summary["flow_profile_triggered_fraction"])
    row["thesis_best"] = bool(row["thesis"] < min(row["model-aided"], row["water-track"]))
    row["aided_beat_unaided"] = bool(max(row["model-aided"], row["water-track"]) < row["unaided"])
    row["ordering"] = bool(row["thesis_best"] and row["aided_beat_unaided"])
    return row


def summarise(rows: list[dict]) -> dict:
    """Rates and medians of a list of :func:`draw` rows."""
    out: dict[str, object] = {"draws": len(rows)}
    for key in ("ordering", "thesis_best", "aided_beat_unaided"):
        out[f"{key}_rate"] = float(np.mean([r[key] for r in rows]))
    out["fallback_rate"] = float(np.mean([r["flow_profile"] == "fallback-block3" for r in rows]))
    out["triggered_fraction_median"] = float(np.median([r["triggered_fraction"] for r in rows]))
    for method in METHODS:
        out[f"{method}_pct_median"] = float(np.median([r[method] for r in rows]))
    return out


def study(configs=CONFIGS, scenarios=SCENARIOS, n_seeds: int = N_SEEDS, first_seed: int = FIRST_SEED) -> dict:
    """Every (scenario, seed) draw under each config, summarised per scenario and pooled.

    Each scenario draws from its own block of seeds: with one seed the simulated
    sensor noise is the same on every scenario (:func:`benchmarks.calibration.seeds_of`),
    and the draws would not be independent."""
    rows: dict[str, list[dict]] = {label: [] for label in configs}
    seeds_used: dict[str, list[int]] = {}
    for index, name in enumerate(scenarios):
        seeds_used[name] = list(seeds_of(index, n_seeds, first_seed))
        for seed in seeds_used[name]:
            mission = simulate_scenario(name, seed=seed)
            for label, config in configs.items():
                row = draw(mission, config)
                row["scenario"], row["seed"] = name, seed
                rows[label].append(row)
    result: dict[str, object] = {"seeds": seeds_used}
    for label, got in rows.items():
        entry: dict[str, object] = {"pooled": summarise(got)}
        for name in scenarios:
            entry[name] = summarise([r for r in got if r["scenario"] == name])
        entry["draws"] = got
        result[label] = entry
    return result


def main() -> dict:
    result = study()
    # the per-draw rows stay out of the printed table
    return {label: ({k: v for k, v in entry.items() if k != "draws"} if isinstance(entry, dict) else entry)
            for label, entry in result.items()}


if __name__ == "__main__":
    full = study()
    for label in CONFIGS:
        for r in full[label].pop("draws"):
            print(label, json.dumps(r))
    print(json.dumps(full, indent=2))
    sys.exit(0)
