"""Deep, outlier-heavy descents (issue 16): the graph beside the same smoother told the true current.

For every scenario of :mod:`auvgraph.sim.deep_scenarios` (200–500 m beds, IMU spikes
on 20–30 % of the samples, opposed layers, strong shear, a tide that grows in time;
the simulated Gavia and NPS AUV II) this benchmark runs, on the same simulated mission:

* ``graph``: ``--method graph`` with default options;
* ``oracle``: the same smoother, the same graph (the DVL false-lock pre-pass
  included), with one more factor per current-layer state: a prior at the *true*
  current, σ ``ORACLE_SIGMA`` per horizontal axis. The true current is
  current_truth.csv interpolated at the state's layer centre and, for a current
  that changes in time, at the mean time of the keyframes whose factors use the
  state (a state spans at most ``layer_epoch_max_s`` = 120 s). What remains in the
  oracle's error is what the current cannot explain: the model, the IMU, the
  anchors, and the discretisation of the current into 1 m × 120 s states;
* ``thesis``: the thesis pipeline (``--method thesis``).

Models: the Gavia missions are smoothed with the shipped Gavia baseline (as the tamar
and bluewater descents are); a 6-DOF class with the model ``auvgraph identify``
gives on its ``<class>-id`` run (:func:`auvgraph.experiments.identified_class_model`).

It prints one row per scenario: the final position error in % of the distance
travelled for each run, graph ÷ oracle, the graph's verdict, and whether the issue's
targets hold (graph ≤ 1.0 %, graph ≤ 3 × oracle). Beside them, what the data allow: the
graph's own final horizontal 1-σ radius √(σ_N² + σ_E²) in % of the distance, and, for
errors distributed as that covariance says (taken circular), the chance of a final error
above 1 % and of one within 3 × the oracle's, ``exp(−R²/(σ_N² + σ_E²))`` and its
complement. A smoother whose errors match its σ (final NEES about 2) cannot do better
than that on these data; the oracle is told the current, so its σ is not bound by it. ``ABLATIONS`` (``python -m
benchmarks.deep_descents --ablations [NAME ...]``) re-run the graph and the oracle with
one cause changed at a time (the IMU gate, no spikes at all, the DVL gate off, the
model sigma, the layer smoothness, the IMU bias walk, the surface run, the DVL range,
the layer prior) to show where the error comes from; docs/reliability.md, "Deep
descents", has the figures.

Usage: ``python -m benchmarks deep_descents`` (in ``make studies``), or
``python -m benchmarks.deep_descents [--ablations] [NAME ...]``.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from auvgraph.evaluate import current_truth_at, solution_metrics
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.sim.deep_scenarios import DEEP_DESCENTS

ORACLE_SIGMA = 1.0e-3      # m/s: the oracle's prior on each layer state at the true current
TARGET_PCT = 1.0           # issue 16: ≤ 1.0 % of the distance travelled
TARGET_RATIO = 3.0         # and within 3× of the oracle

#: name -> (GraphConfig field overrides, FaultChecks overrides, simulate_scenario overrides)
ABLATIONS: dict[str, tuple[dict, dict, dict]] = {
    "no spikes": ({}, {}, {"imu": {"outlier_fraction": 0.0}}),
    "gate MAD, median fill": ({"imu_gate_scale_quantile": 0.5, "imu_gate_fill": "median"}, {}, {}),
    "gate thesis": ({"imu_gate": "thesis"}, {}, {}),
    "gate none": ({"imu_gate": "none"}, {}, {}),
    "dvl gate off": ({}, {"dvl_gate_chi2": None}, {}),
    "model sigma x0.5": ({"__model_rms_scale": 0.5}, {}, {}),
    "model sigma x2": ({"__model_rms_scale": 2.0}, {}, {}),
    "smoothness x4": ({"current_smoothness_per_sqrt_m": 0.2}, {}, {}),
    "bias rw x0.1 (config only)": ({"accel_bias_rw": 1.0e-5}, {}, {}),
    "no ADCP": ({}, {}, {"adcp": None}),
    "IMU bias rw x0.1": ({}, {}, {"imu": {"accel_bias_rw": 1.0e-5}}),
    "surface run 240 s": ({}, {}, {"surface_run": 240.0}),
    "DVL range 200 m": ({}, {}, {"dvl": {"max_range": 200.0}}),
    "current prior sigma 20": ({"current_prior_sigma": 20.0}, {}, {}),
}


def models() -> dict:
    """The smoother's model per vehicle of the deep descents (6-DOF classes identified once)."""
    from auvgraph.experiments import identified_class_model
    from auvgraph.model.modelfile import gavia_baseline

    out = {}
    for spec in DEEP_DESCENTS:
        if spec.vehicle in out:
            continue
        out[spec.vehicle] = gavia_baseline() if spec.vehicle == "gavia" else identified_class_model(spec.vehicle)[0]
    return out


def _config(mission, model, options, overrides: dict):
    from auvgraph.graph.config import GraphConfig

    config = GraphConfig.from_mission(mission, options, model)
    overrides = dict(overrides)
    scale = overrides.pop("__model_rms_scale", None)
    if scale is not None:
        overrides["model_velocity_rms"] = tuple(scale * x for x in config.model_velocity_rms)
    return dataclasses.replace(config, **overrides)


def build_problem(mission, model, options=None, config_overrides: dict | None = None,
                  check_overrides: dict | None = None):
    """The graph ``--method graph`` solves (false-lock pre-pass included), with overrides."""
    from auvgraph.graph.assembly import FaultChecks
    from auvgraph.graph.smoother import build_and_gate

    options = options or SmoothOptions()
    config = _config(mission, model, options, config_overrides or {})
    checks = dataclasses.replace(FaultChecks(), **(check_overrides or {}))
    return build_and_gate(mission, model, config, checks)[0]   # the one graph, as solve builds it


def true_layer_currents(mission, problem) -> np.ndarray:
    """(S, 2) true NED current (north, east) of each layer state of ``problem`` (see the module docstring)."""
    states = problem.layer_states
    t_of = np.empty(len(states))
    for i, s in enumerate(states):
        used = problem.layer_state_of_keyframe == s
        if used.any():
            t_of[i] = float(np.mean(problem.t_kf[used]))
        else:   # a state only the ADCP (or the depth span) reaches: the time it appears
            t_of[i] = float(problem.t_kf[problem.key_step.get(_ckey(s), 0)])
    ct = mission.current_truth
    return current_truth_at(ct, problem.layer_depths, t_of if "t" in ct else None)


def _ckey(s: int) -> int:
    from factors.keys import C

    return C(int(s))


def add_oracle_priors(mission, problem, sigma: float = ORACLE_SIGMA) -> None:
    """Tie every layer state of ``problem`` to the true current (σ ``sigma`` m/s per horizontal axis)."""
    from factors import current_layers

    truth = true_layer_currents(mission, problem)
    for s, c in zip(problem.layer_states, truth):
        problem.graph.add(current_layers.current_prior_factor(
            _ckey(s), np.array([c[0], c[1], 0.0]), np.array([sigma, sigma, problem.config.current_vertical_sigma])))
        problem.factor_type.append("oracle_current")
    problem.factor_time = np.r_[problem.factor_time, np.full(len(truth), problem.t_kf[-1])]
    problem.factor_step = np.r_[problem.factor_step, np.full(len(truth), len(problem.t_kf) - 1)].astype(np.int64)


def run_graph(mission, model, oracle: bool = False, config_overrides=None, check_overrides=None) -> dict:
    """Smooth ``mission`` (optionally as the oracle); final error, verdict, runtime."""
    from auvgraph.graph.smoother import solve_problem

    start = time.perf_counter()
    problem = build_problem(mission, model, None, config_overrides, check_overrides)
    if oracle:
        add_oracle_priors(mission, problem)
    result = solve_problem(mission, problem, SmoothOptions())
    metrics = solution_metrics(mission, result)
    traj = result.trajectory
    radius = float(np.hypot(traj["sigma_north"][-1], traj["sigma_east"][-1]))
    return {"pct": metrics["final_error_pct_distance"], "final_m": metrics["final_error_m"],
            "sigma_pct": 100.0 * radius / metrics["distance_travelled_m"],
            "current_rms": metrics["current_rms_mps"], "status": result.summary["status"],
            "nees": metrics.get("final_nees"), "runtime_s": time.perf_counter() - start}


def run_thesis(mission, model) -> float:
    result = method_function("thesis")(mission, model, SmoothOptions())
    return solution_metrics(mission, result)["final_error_pct_distance"]


def scenario_row(name: str, model) -> dict:
    from auvgraph.sim.scenarios import simulate_scenario

    mission = simulate_scenario(name)
    graph = run_graph(mission, model)
    oracle = run_graph(mission, model, oracle=True)
    row = {"scenario": name, "graph_pct": graph["pct"], "oracle_pct": oracle["pct"], "thesis_pct": run_thesis(mission, model),
           "ratio": graph["pct"] / oracle["pct"] if oracle["pct"] > 0 else float("inf"),
           "status": graph["status"], "graph_nees": graph["nees"], "graph_current_rms": graph["current_rms"],
           "graph_runtime_s": graph["runtime_s"], "graph_sigma_pct": graph["sigma_pct"]}
    row["holds"] = bool(row["graph_pct"] <= TARGET_PCT and row["ratio"] <= TARGET_RATIO)
    row["p_above_target"] = chance_beyond(TARGET_PCT, graph["sigma_pct"])
    row["p_within_ratio"] = 1.0 - chance_beyond(TARGET_RATIO * oracle["pct"], graph["sigma_pct"])
    return row


def chance_beyond(radius_pct: float, sigma_pct: float) -> float:
    """P(|e| > ``radius_pct``) for a circular 2-D Gaussian error of 1-σ radius ``sigma_pct``
    (√(σ_N² + σ_E²)): exp(−R² / (σ_N² + σ_E²))."""
    return float(np.exp(-radius_pct ** 2 / sigma_pct ** 2)) if sigma_pct > 0 else float(radius_pct < 0)


def print_table(rows: list[dict]) -> None:
    print("| scenario | graph % | oracle % | graph ÷ oracle | thesis % | verdict | ≤ 1 % and ≤ 3× "
          "| graph 1σ % | P(> 1 %) | P(≤ 3× oracle) |")
    print("|---|---:|---:|---:|---:|---|---|---:|---:|---:|")
    for r in rows:
        print(f"| {r['scenario']} | {r['graph_pct']:.2f} | {r['oracle_pct']:.2f} | {r['ratio']:.1f} | "
              f"{r['thesis_pct']:.2f} | {r['status']} | {'yes' if r['holds'] else 'NO'} | "
              f"{r['graph_sigma_pct']:.2f} | {r['p_above_target']:.2f} | {r['p_within_ratio']:.2f} |", flush=True)


def ablation_rows(name: str, model) -> list[dict]:
    from auvgraph.sim.scenarios import simulate_scenario

    base = simulate_scenario(name)
    rows = []
    for label, (cfg, chk, sim) in {"default": ({}, {}, {}), **ABLATIONS}.items():
        mission = simulate_scenario(name, **sim) if sim else base
        r = run_graph(mission, model, config_overrides=cfg, check_overrides=chk)
        o = run_graph(mission, model, oracle=True, config_overrides=cfg, check_overrides=chk)
        rows.append({"scenario": name, "ablation": label, "graph_pct": r["pct"], "oracle_pct": o["pct"],
                     "status": r["status"], "nees": r["nees"], "current_rms": r["current_rms"]})
        print(f"{name:22s} {label:18s} graph {r['pct']:6.2f} %  oracle {o['pct']:6.2f} %  {r['status']:8s} "
              f"NEES {r['nees'] if r['nees'] is None else round(r['nees'], 1)}  current RMS "
              f"{r['current_rms']:.3f} m/s", flush=True)
    return rows


def main(argv: list[str] | None = None) -> dict:
    argv = list(argv or [])
    ablate = "--ablations" in argv
    names = [a for a in argv if not a.startswith("--")] or [d.name for d in DEEP_DESCENTS]
    vehicle_of = {d.name: d.vehicle for d in DEEP_DESCENTS}
    model_of = models()
    rows = []
    for name in names:
        row = scenario_row(name, model_of[vehicle_of[name]])
        rows.append(row)
        print(f"{name:22s} graph {row['graph_pct']:.2f} %  oracle {row['oracle_pct']:.2f} %  "
              f"thesis {row['thesis_pct']:.2f} %  {row['status']}", flush=True)
    print()
    print_table(rows)
    out = {"scenarios": len(rows), "holding": sum(r["holds"] for r in rows),
           "worst_graph_pct": max(r["graph_pct"] for r in rows),
           "worst_ratio": max(r["ratio"] for r in rows),
           "rows": {r["scenario"]: {k: r[k] for k in ("graph_pct", "oracle_pct", "ratio", "thesis_pct", "status",
                                                     "graph_sigma_pct", "p_above_target", "p_within_ratio")}
                    for r in rows}}
    print(f"{out['holding']} of {out['scenarios']} deep descents hold (graph ≤ {TARGET_PCT:g} % and "
          f"≤ {TARGET_RATIO:g}× the oracle)")
    if ablate:
        out["ablations"] = [a for name in names for a in ablation_rows(name, model_of[vehicle_of[name]])]
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
