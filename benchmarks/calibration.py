"""Calibration benchmark: is the graph's reported position uncertainty honest?

Each Tamar descent (tamar-m1 … m6) is simulated with ``SEEDS_PER_SCENARIO``
seeds of its own (:func:`seeds_of`; not the shipped ones) and re-localised by
``--method graph`` with the shipped Gavia baseline model. The figures pool the missions (along one descent the error is
nearly one offset, so one mission's coverage is close to 0 or 1):

* ``pooled_coverage``: the fraction of all evaluated trajectory rows of all
  missions inside the reported 2-σ ellipse (``auvgraph.evaluate.solution_metrics``,
  diagonal sigmas, d² ≤ 4); expected 1 − e⁻² = 0.865. Its ±1.96·se interval takes
  the mission as the unit (rows of one mission are not independent).
* ``final_inside``: k of n missions whose final error lies inside 2 σ;
  expected Binomial(n, 0.865), whose central 95 % range is printed, with the exact
  (Clopper–Pearson) 95 % interval of k/n.
* ``mean_final_nees``: the mean of d² of the final errors; expected 2 (χ², 2 dof),
  the 95 % range of the mean of n calibrated values being χ²_{2n} quantiles / n.

The same for what the vehicle knew at the time (:func:`causal_study`): the online
smoother (``--online``, full iSAM2) on ``CAUSAL_SEEDS`` seeds of tamar-m3 and m5,
its causal estimate at every keyframe against the causal sigmas (``causal.csv``):
``causal.pooled_coverage`` and ``causal.lock_inside`` (k of n missions whose causal
error just before bottom lock lies inside 2 σ), ``causal.mean_lock_nees``.

Run: ``python -m benchmarks calibration`` or ``python -m benchmarks.calibration``
(60 + 16 missions in about 150 s wall on this shared 2-core machine, simulation
included).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from auvgraph.evaluate import (
    GAUSSIAN_2SIGMA_2D,
    binomial_acceptance,
    binomial_interval,
    nees_interval,
    pooled_coverage,
    solution_metrics,
)
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim.scenarios import simulate_scenario

SCENARIOS = tuple(f"tamar-m{k}" for k in range(1, 7))
SEEDS_PER_SCENARIO = 10   # x 6 descents = 60 missions
FIRST_SEED = 10_000
CAUSAL_SCENARIOS = ("tamar-m3", "tamar-m5")
CAUSAL_SEEDS = 8
CAUSAL_FIRST_SEED = 40_000


def seeds_of(index: int, n_seeds: int = SEEDS_PER_SCENARIO, first_seed: int = FIRST_SEED) -> range:
    """The seeds of the ``index``-th scenario: a block of its own.

    Two scenarios simulated with the same seed draw the same sensor noise (the GPS
    fixes' errors agree to the centimetre on tamar-m1 … m6, seed 0), so their
    errors, set mostly by the mean of the fixes, would not be independent samples.
    """
    return range(first_seed + index * n_seeds, first_seed + (index + 1) * n_seeds)


def study(scenarios=SCENARIOS, n_seeds: int = SEEDS_PER_SCENARIO, first_seed: int = FIRST_SEED,
          options: SmoothOptions | None = None, method: str = "graph", **overrides) -> list[dict]:
    """One :func:`solution_metrics` row per (scenario, seed), with ``seed`` and ``scenario``.

    Each scenario gets its own seeds (:func:`seeds_of`); ``overrides`` go to
    :func:`simulate_scenario` (e.g. ``level_run=5.0`` for a short test)."""
    model = gavia_baseline()
    solve = method_function(method)
    options = options or SmoothOptions()
    rows = []
    for index, name in enumerate(scenarios):
        for seed in seeds_of(index, n_seeds, first_seed):
            mission = simulate_scenario(name, seed=seed, **overrides)
            row = {"scenario": name, "seed": int(seed), "mission": f"{name}#{seed}", "method": method}
            row.update(solution_metrics(mission, solve(mission, model, options)))
            rows.append(row)
    return rows


def figures(rows: list[dict], level: float = 0.95) -> dict:
    """The pooled figures of :mod:`benchmarks.calibration` from :func:`study` rows."""
    pooled = pooled_coverage(rows)
    n = pooled["final_missions"] or 0
    k = pooled["final_inside"] or 0
    out = {
        "missions": pooled["missions"],
        "rows": pooled["rows"],
        "pooled_coverage": pooled["coverage"],
        "pooled_coverage_interval": None if pooled["coverage_se"] is None else
        [pooled["coverage"] - 1.96 * pooled["coverage_se"], pooled["coverage"] + 1.96 * pooled["coverage_se"]],
        "final_inside": k,
        "final_missions": n,
        "final_rate": pooled["final_rate"],
        "final_rate_interval": list(binomial_interval(k, n, level)),
        "final_inside_expected_range": list(binomial_acceptance(n, GAUSSIAN_2SIGMA_2D, level)),
        "mean_final_nees": pooled["mean_final_nees"],
        "mean_final_nees_expected_range": list(nees_interval(n, 2, level)),
        "expected_coverage": GAUSSIAN_2SIGMA_2D,
        "expected_nees": 2.0,
    }
    lo, hi = out["final_inside_expected_range"]
    out["final_inside_consistent"] = bool(lo <= k <= hi)
    nlo, nhi = out["mean_final_nees_expected_range"]
    out["mean_final_nees_consistent"] = bool(nlo <= (out["mean_final_nees"] or 0.0) <= nhi)
    by = {}
    for name in dict.fromkeys(r["scenario"] for r in rows):
        p = pooled_coverage([r for r in rows if r["scenario"] == name])
        by[name] = {"final_inside": f"{p['final_inside']}/{p['final_missions']}",
                    "mean_final_nees": p["mean_final_nees"], "pooled_coverage": p["coverage"]}
    out["by_scenario"] = by
    return out


def report(f: dict) -> None:
    """Print each figure beside its expected value."""
    e = f["expected_coverage"]
    ci = f["pooled_coverage_interval"]
    print(f"missions: {f['missions']}, evaluated rows: {f['rows']}")
    print(f"pooled 2-σ coverage of all rows: {f['pooled_coverage']:.3f} "
          + (f"(95 % interval {ci[0]:.3f}–{ci[1]:.3f}, mission as the unit) " if ci else "")
          + f"expected {e:.3f}")
    lo, hi = f["final_inside_expected_range"]
    clo, chi = f["final_rate_interval"]
    print(f"final error inside 2 σ: {f['final_inside']}/{f['final_missions']} = {f['final_rate']:.3f} "
          f"(exact 95 % interval {clo:.3f}–{chi:.3f}); expected {e:.3f}, "
          f"95 % of calibrated runs give {lo}–{hi} of {f['final_missions']}")
    nlo, nhi = f["mean_final_nees_expected_range"]
    print(f"mean NEES of the final error: {f['mean_final_nees']:.2f}; expected 2 (χ², 2 dof), "
          f"95 % range of the mean of {f['final_missions']} calibrated values {nlo:.2f}–{nhi:.2f}")
    for name, b in f["by_scenario"].items():
        print(f"  {name}: final inside {b['final_inside']}, mean final NEES {b['mean_final_nees']:.2f}, "
              f"pooled coverage {b['pooled_coverage']:.2f}")


def causal_study(scenarios=CAUSAL_SCENARIOS, n_seeds: int = CAUSAL_SEEDS, first_seed: int = CAUSAL_FIRST_SEED,
                 level: float = 0.95, **overrides) -> dict:
    """Calibration of the online smoother's causal estimate (what the vehicle knew then).

    Per mission: :func:`solution_metrics` of the causal table as if it were the
    trajectory (the same evaluated span and 2-σ test as the smoothed figures),
    pooled with :func:`pooled_coverage`; and d² of the causal error at the last
    keyframe before bottom lock."""
    model = gavia_baseline()
    solve = method_function("graph")
    rows, lock_d2 = [], []
    for index, name in enumerate(scenarios):
        for seed in seeds_of(index, n_seeds, first_seed):
            mission = simulate_scenario(name, seed=seed, **overrides)
            result = solve(mission, model, SmoothOptions(online=True))
            causal = result.extra_tables["causal.csv"]
            rows.append(solution_metrics(mission, dataclasses.replace(result, trajectory=causal)))
            t_lock = result.summary.get("bottom_lock_t")
            k = int(np.searchsorted(causal.t, t_lock - 1e-9)) - 1 if t_lock is not None else -1
            if k >= 0:
                truth = mission.truth
                e = [causal[c][k] - np.interp(causal.t[k], truth.t, truth[c]) for c in ("north", "east")]
                d2 = float((e[0] / causal["sigma_north"][k]) ** 2 + (e[1] / causal["sigma_east"][k]) ** 2)
                if np.isfinite(d2):
                    lock_d2.append(d2)
    pooled = pooled_coverage(rows)
    se = pooled["coverage_se"]
    n, k = len(lock_d2), int(np.sum(np.asarray(lock_d2) <= 4.0))
    return {"missions": pooled["missions"], "pooled_coverage": pooled["coverage"],
            "pooled_coverage_interval": None if se is None else [pooled["coverage"] - 1.96 * se,
                                                                 pooled["coverage"] + 1.96 * se],
            "lock_inside": k, "lock_missions": n,
            "lock_inside_expected_range": list(binomial_acceptance(n, GAUSSIAN_2SIGMA_2D, level)),
            "mean_lock_nees": float(np.mean(lock_d2)) if n else None,
            "mean_lock_nees_expected_range": list(nees_interval(n, 2, level)) if n else None}


def main() -> dict:
    start = time.perf_counter()
    rows = study()
    wall = time.perf_counter() - start
    f = figures(rows)
    f["wall_s"] = round(wall, 1)
    f["seeds_per_scenario"] = SEEDS_PER_SCENARIO
    report(f)
    print(f"{len(rows)} missions in {wall:.1f} s")
    start = time.perf_counter()
    c = causal_study()
    c["wall_s"] = round(time.perf_counter() - start, 1)
    f["causal"] = c
    lo, hi = c["lock_inside_expected_range"]
    nlo, nhi = c["mean_lock_nees_expected_range"]
    print(f"causal (online, {c['missions']} missions): keyframe coverage {c['pooled_coverage']:.3f} "
          f"(expected {GAUSSIAN_2SIGMA_2D:.3f}); causal error before bottom lock inside 2 σ: "
          f"{c['lock_inside']}/{c['lock_missions']} (calibrated: {lo}–{hi}); mean NEES there "
          f"{c['mean_lock_nees']:.2f} (expected 2, range {nlo:.2f}–{nhi:.2f}); {c['wall_s']:.1f} s")
    return f


if __name__ == "__main__":
    main()
