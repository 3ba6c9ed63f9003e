"""Smoothing benchmark: bluewater-1h end to end, against bare GTSAM and the thesis
pipeline, and the online smoothers over the whole hour.

Figures (``main() -> dict``), each with its target:

Timed figures of the batch (end to end, bare solves) are the best of ``REPEATS``
runs each, taken side by side; beside the wall-clock seconds the process's CPU
seconds (``*_cpu_s``, ``phases.cpu``), which a loaded shared host disturbs far
less (the same work, whatever the other processes do), and the ratio of those
(``end_to_end_over_bare_cpu``).

* ``end_to_end_s``: load the mission directory, ``--method graph`` exactly as the
  command line runs it (graph, DVL false-lock pre-pass on its sub-graph, solve,
  sigmas), write the result directory (target ≤ 10 s, issue 18; it was 20 s).
  ``phases``: the same path split into load / build (the one graph) / false-lock
  pre-pass (with the rebuild where it rejects pings) / solve (Gauss–Newton) / the
  calibration test (and the re-solve where it holds parameters) / marginal sigmas (one pass over the Bayes tree) / residual report / verdict /
  write, and what the split leaves unaccounted against the end-to-end run.
* ``command_line_s``: the same as a user runs it, ``python -m auvgraph smooth MISSION
  --out DIR`` in a fresh interpreter of the tree under test (its imports, Numba's cached
  loops and the model's first use included, which the in-process best run no longer
  pays), best of ``REPEATS`` (``command_line_runs_s``).
* ``bare_gtsam``: the already-built graph and initial values solved by bare GTSAM
  with the pipeline's own solver (auvgraph.graph.batch): Gauss–Newton, each
  iteration linearise → COLAMD ordering → multifrontal Cholesky, and at the point
  where Cholesky's steps stop one multifrontal QR elimination (the check, whose
  tree gives the marginals), the same number of eliminations of each kind as the
  pipeline (``gauss_newton_s``: ``gtsam.GaussNewtonOptimizer`` with
  MULTIFRONTAL_CHOLESKY, COLAMD, its tolerances at zero and ``maxIterations`` =
  the pipeline's Cholesky count, then the QR eliminations with bare calls;
  ``gauss_newton_loop_s``: the same iteration written with bare GTSAM calls and
  the pipeline's stopping rule, max |δ| ≤ 2 cm or a relative decrease ≤ 1e-7).
  ``end_to_end_over_bare`` is the end-to-end time over ``gauss_newton_s`` (target
  ≤ 1.3, issue 18): everything above 1 is our overhead (pre-pass, build, sigmas,
  checks, I/O). ``gauss_newton_qr_s`` is the earlier solver, QR at every
  iteration (``GaussNewtonOptimizer`` with MULTIFRONTAL_QR for the iterations the
  pipeline takes with ``cholesky=False``, ``phases.solve_qr_only_s``), and LM
  (relative tolerance 1e-7, the earlier reference) is kept as ``lm_s``.
* ``thesis``: the thesis pipeline (``--method thesis``) on the same mission, its
  time and final error beside ours.
* ``isam2`` / ``fixed_lag``: the streaming navigator over the whole hour, as
  ``python -m benchmarks.online`` measures it (:func:`benchmarks.online.run`: every
  row pushed in arrival order; per keyframe its whole commit, assembly and checks
  included, in wall and thread-CPU ms, median / p99 / max, target p99 ≤ 10 ms; CPU at
  real time; resident memory at 10 % and at the end, fixed lag growth within 10 %),
  each in its own interpreter.

Run: ``python -m benchmarks smoothing`` or ``python -m benchmarks.smoothing``
(``--batch-only``: the batch figures alone, without the thesis and online runs).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import gtsam
import numpy as np

from auvgraph.graph import batch as batch_solver
from auvgraph.graph.assembly import build_graph
from auvgraph.graph.config import GraphConfig
from auvgraph.graph.smoother import reported_layer_states, residual_report
from auvgraph.io.mission import load_mission, write_mission
from auvgraph.io.results import write_result
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.model.modelfile import gavia_baseline

SCENARIO = "bluewater-1h"
#: solve_batch's arguments for the earlier solver, QR at every iteration (none before Cholesky steps existed)
_QR_ONLY = {"cholesky": False} if "cholesky" in batch_solver.solve_batch.__code__.co_varnames else {}
REPEATS = 2  # end to end and bare solves: the best of this many, side by side
TARGETS = {"end_to_end_s": 10.0, "end_to_end_over_bare": 1.3, "online_p99_ms": 10.0,
           "fixed_lag_rss_growth_pct": 10.0}


def _final_error_pct(mission, result):
    if not mission.has("truth"):
        return None
    from auvgraph.evaluate import solution_metrics

    return solution_metrics(mission, result).get("final_error_pct_distance")


def _end_to_end(mission_dir: Path, out_dir: Path, model, options) -> dict:
    """Load, ``--method graph`` through the methods registry, write: the user's path."""
    t0, c0 = time.perf_counter(), time.process_time()
    mission = load_mission(mission_dir)
    result = method_function("graph")(mission, model, options)
    write_result(result, out_dir)
    wall = time.perf_counter() - t0
    return {"end_to_end_s": wall, "end_to_end_cpu_s": time.process_time() - c0,
            "target_end_to_end_s": TARGETS["end_to_end_s"],
            "iterations": result.summary.get("iterations"),
            "final_error_pct_distance": _final_error_pct(mission, result)}


def _command_line(mission_dir: Path, out_dir: Path) -> float:
    """Wall seconds of ``python -m auvgraph smooth MISSION --out DIR`` in a fresh interpreter of the
    package this benchmark imports (its directory first on the path); the run must succeed."""
    import subprocess

    root = Path(batch_solver.__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root), "RERUN_ANALYTICS": "0"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "auvgraph", "smooth", str(mission_dir), "--out", str(out_dir)],
                   cwd=root, env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def _phases(mission_dir: Path, out_dir: Path, model, options) -> tuple[dict, object, object, int]:
    """The batch pipeline of ``solve`` phase by phase (internal functions of auvgraph.graph)."""
    from auvgraph.graph import smoother
    from auvgraph.io.results import Result
    from factors.keys import C, X

    t, c = [time.perf_counter()], [time.process_time()]

    def mark():
        t.append(time.perf_counter())
        c.append(time.process_time())

    mission = load_mission(mission_dir)
    mark()
    config = GraphConfig.from_mission(mission, options, model)
    problem = build_graph(mission, model, config)   # the one graph: every usable DVL ping
    mark()
    gate = smoother.false_lock_prepass(mission, problem)   # its sub-graph without the DVL factors
    if gate.exclude is not None and gate.exclude.any():   # as smoother.build_and_gate: rebuilt without them
        problem = build_graph(mission, model, config, dvl_exclude=gate.exclude, dvl_exclude_reports=gate.reports)
    mark()
    sol = batch_solver.solve_batch(problem.graph, problem.initial)
    mark()
    tree = sol.tree if sol.tree is not None else batch_solver.bayes_tree(problem.graph, sol.values)
    # the calibration test and, where it holds parameters, the re-solve (the pipeline's own step)
    # (``sol`` stays the free solve: its iterations are what the bare GTSAM solve repeats)
    values = smoother.hold_unsupported_calibration(mission, problem, sol, tree)[0].values
    mark()
    # the earlier solver (QR at every iteration), timed beside it and left out of the total
    q0, qc0 = time.perf_counter(), time.process_time()
    qr_only = batch_solver.solve_batch(problem.graph, problem.initial, **_QR_ONLY)
    qr_only_s, qr_only_cpu_s = time.perf_counter() - q0, time.process_time() - qc0
    pos_cov = batch_solver.position_covariances(tree, values, problem.n_keyframes)
    reported = reported_layer_states(problem)
    # the currents the pipeline reports (C + T with the depth-uniform current), as smoother._solve_batch
    cur_cov = batch_solver.vector_covariances(tree, smoother.reported_current_keys(problem, reported))
    mark()
    residuals, _ = residual_report(problem, values)
    mark()
    position, velocity = smoother._states(values, problem.n_keyframes)
    currents = smoother.current_table(problem, {int(s): values.atVector(C(int(s))) for s in problem.layer_states},
                                      reported, cur_cov)
    result = Result(trajectory=smoother.trajectory_table(problem.t_kf, position, velocity, pos_cov),
                    currents=currents, summary=smoother._summary(problem, "graph", []),
                    diagnostics={"position_cov": pos_cov})
    smoother._with_verdict(mission, problem, result, residuals, sol.initial_error, sol.final_error, [])
    mark()
    write_result(result, out_dir)
    mark()
    names = ("load_s", "build_s", "false_lock_prepass_s", "solve_s", "calibration_test_s", "sigmas_s",
             "residuals_s", "verdict_s", "write_s")
    phases = {n: t[i + 1] - t[i] for i, n in enumerate(names)}
    phases["cpu"] = {n: c[i + 1] - c[i] for i, n in enumerate(names)}
    # the QR-only solve ran between the solve's and the sigmas' marks: not part of the path
    phases["sigmas_s"] -= qr_only_s
    phases["cpu"]["sigmas_s"] -= qr_only_cpu_s
    phases["total_s"] = t[-1] - t[0] - qr_only_s
    phases["cpu"]["total_s"] = c[-1] - c[0] - qr_only_cpu_s
    phases["cpu"]["solve_qr_only_s"] = qr_only_cpu_s
    position = np.array([values.atPose3(X(k)).translation() for k in range(problem.n_keyframes)])
    position_qr = np.array([qr_only.values.atPose3(X(k)).translation() for k in range(problem.n_keyframes)])
    phases.update({"solve_qr_only_s": qr_only_s, "iterations_qr_only": qr_only.iterations,
                   "max_position_difference_qr_only_m": float(np.max(np.abs(position - position_qr))),
                   "cholesky_iterations": getattr(sol, "cholesky_iterations", 0)})
    phases.update({"iterations": sol.iterations, "solver": sol.method, "keyframes": problem.n_keyframes,
                   "factors": int(problem.graph.size()), "layer_states": int(len(problem.layer_states))})
    n_cholesky = int(getattr(sol, "cholesky_iterations", 0))
    return phases, mission, problem, (n_cholesky, int(sol.iterations) - n_cholesky, int(qr_only.iterations))


def _gn_params(solver: str, iterations: int) -> gtsam.GaussNewtonParams:
    gn = gtsam.GaussNewtonParams()
    gn.setLinearSolverType(solver)
    gn.setOrderingType("COLAMD")
    gn.setMaxIterations(int(iterations))
    gn.setRelativeErrorTol(0.0)
    gn.setAbsoluteErrorTol(0.0)
    gn.setErrorTol(0.0)
    return gn


def _bare(problem, iterations: tuple[int, int, int]) -> dict:
    """The same graph solved by bare GTSAM with the pipeline's solver (see the module docstring)."""
    n_cholesky, n_qr, n_qr_only = iterations
    out = {"cholesky_iterations": n_cholesky, "qr_iterations": n_qr}
    t0, c0 = time.perf_counter(), time.process_time()
    values = problem.initial
    if n_cholesky:
        optimizer = gtsam.GaussNewtonOptimizer(problem.graph, values, _gn_params("MULTIFRONTAL_CHOLESKY", n_cholesky))
        values = optimizer.optimize()
        out["gauss_newton_cholesky_iterations"] = int(optimizer.iterations())
    for _ in range(n_qr):   # the QR check (and any QR steps after it)
        delta = problem.graph.linearize(values).eliminateMultifrontal(
            gtsam.Ordering.OrderingType.COLAMD, gtsam.EliminateQR).optimize()
        values = values.retract(delta)
    out["gauss_newton_s"] = time.perf_counter() - t0
    out["gauss_newton_cpu_s"] = time.process_time() - c0

    t0 = time.perf_counter()
    values, error, done, qr = problem.initial, problem.graph.error(problem.initial), 0, False
    while done < 100:
        done += 1
        linear = problem.graph.linearize(values)
        if qr:
            tree = linear.eliminateMultifrontal(gtsam.Ordering.OrderingType.COLAMD, gtsam.EliminateQR)
        else:
            tree = linear.eliminateMultifrontal(gtsam.Ordering.OrderingType.COLAMD)
        delta = tree.optimize()
        step = float(np.max(np.abs(delta.vector())))
        if qr and step <= 0.02:
            break
        values = values.retract(delta)
        new_error = problem.graph.error(values)
        stop = step <= 0.02 or error - new_error <= 1e-7 * new_error
        error = new_error
        if stop:
            if qr:
                break
            qr = True
    out["gauss_newton_loop_s"] = time.perf_counter() - t0
    out["gauss_newton_loop_iterations"] = done

    t0, c0 = time.perf_counter(), time.process_time()
    gtsam.GaussNewtonOptimizer(problem.graph, problem.initial, _gn_params("MULTIFRONTAL_QR", n_qr_only)).optimize()
    out["gauss_newton_qr_s"] = time.perf_counter() - t0
    out["gauss_newton_qr_cpu_s"] = time.process_time() - c0
    out["gauss_newton_qr_iterations"] = n_qr_only

    lm = gtsam.LevenbergMarquardtParams()
    lm.setLinearSolverType("MULTIFRONTAL_QR")
    lm.setRelativeErrorTol(1e-7)
    t0 = time.perf_counter()
    gtsam.LevenbergMarquardtOptimizer(problem.graph, problem.initial, lm).optimize()
    out["lm_s"] = time.perf_counter() - t0
    return out


def _online(mission_dir: Path, lag_s: float | None) -> dict:
    """The streaming navigator over the hour, per keyframe everything included
    (:func:`benchmarks.online.run`, in its own interpreter)."""
    from benchmarks import online

    out = online.run(online.ROOT, mission_dir, lag_s)
    out["target_p99_ms"] = TARGETS["online_p99_ms"]
    return out


def main(fixed_lag_s: float = 30.0, batch_only: bool = False) -> dict:
    from auvgraph.sim.scenarios import simulate_scenario

    out: dict = {"scenario": SCENARIO, "load_average_start": list(os.getloadavg())}
    model = gavia_baseline()
    options = SmoothOptions()
    with tempfile.TemporaryDirectory(prefix="auvgraph-bench-") as tmp:
        mission_dir = Path(tmp) / SCENARIO
        write_mission(simulate_scenario(SCENARIO), mission_dir)

        # best of REPEATS on both sides of the ratio (single runs varied 1.50–2.10 on this machine)
        runs = [_end_to_end(mission_dir, Path(tmp) / f"result{i}", model, options) for i in range(REPEATS)]
        out.update(min(runs, key=lambda r: r["end_to_end_s"]))
        out["end_to_end_runs_s"] = [round(r["end_to_end_s"], 2) for r in runs]
        cli = [_command_line(mission_dir, Path(tmp) / f"cli{i}") for i in range(REPEATS)]
        out["command_line_s"], out["command_line_runs_s"] = min(cli), [round(x, 2) for x in cli]
        phases, mission, problem, iterations = _phases(mission_dir, Path(tmp) / "phases", model, options)
        phases["unaccounted_s"] = out["end_to_end_s"] - phases["total_s"]
        out["phases"] = phases

        bare_runs = [_bare(problem, iterations) for _ in range(REPEATS)]
        bare = {name: min(b[name] for b in bare_runs) for name in bare_runs[0]}
        bare["runs"] = bare_runs
        out["bare_gtsam"] = bare
        out["end_to_end_over_bare"] = out["end_to_end_s"] / bare["gauss_newton_s"]
        out["end_to_end_over_bare_loop"] = out["end_to_end_s"] / bare["gauss_newton_loop_s"]
        out["end_to_end_over_bare_lm"] = out["end_to_end_s"] / bare["lm_s"]
        out["end_to_end_over_bare_qr"] = out["end_to_end_s"] / bare["gauss_newton_qr_s"]
        # CPU seconds: steadier than wall time on a loaded shared host (same work, same ratio)
        out["end_to_end_cpu_s"] = min(r["end_to_end_cpu_s"] for r in runs)
        out["end_to_end_over_bare_cpu"] = out["end_to_end_cpu_s"] / bare["gauss_newton_cpu_s"]
        out["solve_over_bare"] = phases["solve_s"] / bare["gauss_newton_s"]
        out["target_ratio"] = TARGETS["end_to_end_over_bare"]

        if not batch_only:
            t0 = time.perf_counter()
            thesis = method_function("thesis")(mission, model, options)
            out["thesis"] = {"wall_s": time.perf_counter() - t0,
                             "final_error_pct_distance": _final_error_pct(mission, thesis)}

            out["isam2"] = _online(mission_dir, None)
            out["fixed_lag"] = _online(mission_dir, fixed_lag_s)
            out["fixed_lag"]["target_rss_growth_pct"] = TARGETS["fixed_lag_rss_growth_pct"]
    out["load_average_end"] = list(os.getloadavg())
    for key, value in out.items():
        print(f"{key}: {value}")
    return out


if __name__ == "__main__":
    main(batch_only="--batch-only" in sys.argv[1:])
