"""The methods × missions table: every solution method on every mission, one Markdown/JSON table.

    python -m auvgraph.experiments --missions datasets/tamar-m1 datasets/tamar-m5 --out results/table

runs each method of :data:`auvgraph.methods.METHODS` (the factor graph included)
on each mission with the Gavia baseline model (or ``--model``), evaluates it
against the mission's truth (:func:`auvgraph.evaluate.solution_metrics`) and
writes ``table.md`` (one section per mission plus a summary of the final error in
% of distance travelled, methods × missions) and ``table.json`` (all rows) into
``--out``. A method that raises is recorded in its row (``error``) and the run
goes on. A ``--missions`` entry that is not a directory but a scenario name of
:mod:`auvgraph.sim.scenarios` is simulated in memory with its shipped seed.
``--save-results`` also writes each result directory under ``OUT/results``.

``--vehicle-class NAME`` (e.g. ``npsauv``, ``delphin2``: the 6-DOF classes of
:mod:`auvgraph.sim.sixdof_scenarios`) does what a user with a new vehicle does, with
default options only: it simulates ``NAME-id`` and identifies the model from it
(:func:`auvgraph.model.identification.identify`), measures the model's open-loop RMS
on the separate run ``NAME-val``, and runs the methods on the class's descents
(``--missions`` defaults to ``NAME-uniform NAME-shear NAME-opposed NAME-growing``)
with that model; ``--readme`` then replaces the README block of that class.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

from auvgraph.evaluate import GAUSSIAN_2SIGMA_2D, markdown_table, pooled_coverage, solution_metrics
from auvgraph.methods import METHODS, SmoothOptions, method_function


def load_or_simulate(spec: str):
    """A mission from a directory, or simulated from a scenario name."""
    path = Path(spec)
    if path.is_dir():
        from auvgraph.io.mission import load_mission

        return load_mission(path)
    from auvgraph.sim.scenarios import SCENARIOS, simulate_scenario

    if spec in SCENARIOS:
        return simulate_scenario(spec)
    from auvgraph.errors import MissionFormatError

    raise MissionFormatError(spec, "is neither a mission directory nor a scenario name")


def run_method(mission, model, method: str, options: SmoothOptions, save_to: Path | None = None) -> dict:
    """One row: the method's metrics and runtime, or its error."""
    row = {"mission": mission.name, "method": method, "label": method}
    try:
        start = time.perf_counter()
        result = method_function(method)(mission, model, options)
        runtime = time.perf_counter() - start
        result.summary.setdefault("method", method)
        result.summary["mission"] = mission.name
        result.summary["runtime_s"] = runtime
        metrics = solution_metrics(mission, result)
        result.summary.update(metrics)
        row.update(metrics)
        row["runtime_s"] = runtime
        for key in ("flow_profile", "imu_rejected_fraction", "status"):
            if key in result.summary:
                row[key] = result.summary[key]
        if save_to is not None:
            from auvgraph.io.results import write_result

            write_result(result, save_to / mission.name / method, overwrite=True)
    except Exception as exc:  # recorded, not fatal: one failing method must not hide the others
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=4)
    return row


def summary_table(rows: list[dict], methods: list[str], missions: list[str],
                  key: str = "final_error_pct_distance") -> str:
    """Methods (rows) × missions (columns) of one metric, Markdown; 'error' where a method failed."""
    lines = ["| method | " + " | ".join(missions) + " |",
             "|---|" + "---:|" * len(missions)]
    by = {(r["mission"], r["method"]): r for r in rows}
    for method in methods:
        cells = []
        for mission in missions:
            r = by.get((mission, method), {})
            v = r.get(key)
            cells.append("error" if "error" in r else ("–" if v is None else f"{v:.2f}"))
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def coverage_table(rows: list[dict], methods: list[str], missions: list[str]) -> str:
    """The 2-σ coverage per mission, then two pooled columns over the table's missions.

    "pooled" is the fraction of all evaluated rows of all missions of the method
    inside the 2-σ ellipse (:func:`auvgraph.evaluate.pooled_coverage`); "final in
    2σ" is k/n, the missions whose final error lies inside it. Along one mission
    the error is nearly one offset, so the per-mission figure is close to 0 or 1
    and the pooled ones are those to compare with a calibrated Gaussian's 0.865.
    """
    lines = ["| method | " + " | ".join(missions) + " | pooled | final in 2σ |",
             "|---|" + "---:|" * (len(missions) + 2)]
    by = {(r["mission"], r["method"]): r for r in rows}
    for method in methods:
        cells = []
        for mission in missions:
            r = by.get((mission, method), {})
            v = r.get("coverage_2sigma")
            cells.append("error" if "error" in r else ("–" if v is None else f"{v:.2f}"))
        pooled = pooled_coverage([by[(m, method)] for m in missions if (m, method) in by])
        cells.append("–" if pooled["coverage"] is None else f"{pooled['coverage']:.2f}")
        cells.append("–" if pooled["final_inside"] is None
                     else f"{pooled['final_inside']}/{pooled['final_missions']}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


COVERAGE_NOTE = (f"(\"pooled\": all evaluated rows of the missions; \"final in 2σ\": missions whose final "
                 f"error lies inside the 2-σ ellipse; a calibrated Gaussian gives {GAUSSIAN_2SIGMA_2D:.3f} for both)")


def write_tables(rows: list[dict], methods: list[str], missions: list[str], out: Path) -> None:
    """table.md and table.json into ``out``."""
    from auvgraph.io.results import _jsonable

    out.mkdir(parents=True, exist_ok=True)
    parts = ["# Methods × missions\n",
             "Final position error in % of distance travelled (the truth's 3-D path from the "
             "descent start to the end of the mission: one denominator for every method):\n\n",
             summary_table(rows, methods, missions),
             "\nFinal position error in metres:\n\n",
             summary_table(rows, methods, missions, key="final_error_m"),
             "\nHorizontal velocity RMS against truth (m/s):\n\n",
             summary_table(rows, methods, missions, key="velocity_rms_mps"),
             "\nCurrent-profile RMS against the true current (m/s; – where a method has none):\n\n",
             summary_table(rows, methods, missions, key="current_rms_mps"),
             "\n2-σ coverage of the reported position uncertainty (– where a method reports none) "
             + COVERAGE_NOTE + ":\n\n",
             coverage_table(rows, methods, missions)]
    for mission in missions:
        mine = [r for r in rows if r["mission"] == mission]
        parts.append(f"\n## {mission}\n")
        parts.append(markdown_table([r for r in mine if "error" not in r]))
        for r in mine:
            if "error" in r:
                parts.append(f"\n- {r['method']}: failed: {r['error']}\n")
    (out / "table.md").write_text("".join(parts))
    (out / "table.json").write_text(json.dumps(_jsonable(rows), indent=2) + "\n")


README_BLOCK = "methods-x-missions"
README_START = f"<!-- {README_BLOCK}:start -->"
README_END = f"<!-- {README_BLOCK}:end -->"


def replace_block(readme: Path, name: str, body: str) -> None:
    """Replace the text between ``<!-- NAME:start -->`` and ``<!-- NAME:end -->`` of ``readme``."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    text = readme.read_text()
    if start not in text or end not in text:
        raise SystemExit(f"{readme}: no {start} ... {end} block to replace")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f"{head}{start}\n{body}{end}{tail}")


def update_readme(readme: Path, rows: list[dict], methods: list[str], missions: list[str], spec: str) -> None:
    """Replace the README block between the table markers with the final-error table."""
    replace_block(readme, README_BLOCK,
                  "Final position error, % of the distance travelled from the descent start (`make table`):\n\n"
                  + summary_table(rows, methods, missions)
                  + "\nCurrent-profile RMS (m/s):\n\n"
                  + summary_table(rows, methods, missions, key="current_rms_mps")
                  + "\n2-σ coverage of the reported uncertainty " + COVERAGE_NOTE + ":\n\n"
                  + coverage_table(rows, methods, missions))


VEHICLE_DESCENTS = ("uniform", "shear", "opposed", "growing")


def identified_class_model(vehicle_class: str):
    """(model, validation RMS (u, v, w) on ``CLASS-val``, report) identified from ``CLASS-id``."""
    from auvgraph.model.identification import fit_rms, identification_data, identify
    from auvgraph.sim.scenarios import simulate_scenario

    report = identify(simulate_scenario(f"{vehicle_class}-id"))
    rms = fit_rms(report.model, identification_data(simulate_scenario(f"{vehicle_class}-val")))
    return report.model, tuple(float(x) for x in rms), report


def vehicle_block(vehicle_class: str, rms: tuple, rows: list[dict], methods: list[str],
                  missions: list[str]) -> str:
    """The README block of one vehicle class: identification, errors, verdicts, thesis ÷ graph."""
    by = {(r["mission"], r["method"]): r for r in rows}

    def cells(fn):
        return " | ".join(fn(by.get((m, "graph"), {}), by.get((m, "thesis"), {})) for m in missions)

    def ratio(g, t):
        a, b = g.get("final_error_pct_distance"), t.get("final_error_pct_distance")
        return "–" if a is None or b is None or a <= 0 else f"{b / a:.1f}"

    verdicts = "| graph verdict | " + cells(lambda g, t: g.get("status", "error" if "error" in g else "–")) + " |\n"
    ratios = "| thesis ÷ graph | " + cells(ratio) + " |\n"
    return (f"Model identified from `{vehicle_class}-id` with default options; open-loop RMS on the separate "
            f"run `{vehicle_class}-val`: u / v / w = {rms[0]:.3f} / {rms[1]:.3f} / {rms[2]:.3f} m/s. "
            "Final position error, % of the distance travelled from the descent start "
            f"(`python -m auvgraph.experiments --vehicle-class {vehicle_class}`):\n\n"
            + summary_table(rows, methods, missions) + verdicts + ratios)


def scaled_vehicle_run(vehicle_class: str, seed: int, id_time_scale: float = 0.6,
                       level_run_s: float = 60.0, descent: str = "uniform") -> dict:
    """The user's path for one randomly scaled vehicle of ``vehicle_class``
    (:func:`auvgraph.sim.sixdof.scaled_vehicle`), default options only: simulate its
    identification run (legs × ``id_time_scale``), identify, simulate one descent of the
    same vehicle (level run ``level_run_s``) and smooth it with the graph. Returns the
    figures the any-vehicle sweep checks (tests/test_vehicle_sweep.py,
    benchmarks/vehicle_sweep.py)."""
    from auvgraph.evaluate import solution_metrics
    from auvgraph.model.identification import identify
    from auvgraph.sim.scenarios import simulate_scenario
    from auvgraph.sim.sixdof import scaled_vehicle

    vehicle = scaled_vehicle(vehicle_class, seed)
    report = identify(simulate_scenario(f"{vehicle_class}-id", vehicle=vehicle, time_scale=id_time_scale))
    mission = simulate_scenario(f"{vehicle_class}-{descent}", vehicle=vehicle, level_run=level_run_s)
    result = method_function("graph")(mission, report.model, SmoothOptions())
    metrics = solution_metrics(mission, result)
    return {"vehicle_class": vehicle_class, "seed": seed, "length_scale": vehicle.scale.length,
            "mass_scale": vehicle.scale.mass, "rpm_scale": vehicle.scale.rpm,
            "rpm_range": tuple(float(x) for x in report.model.rpm_range),
            "used_fraction": report.usage.used / report.usage.total,
            "validation_passed": report.validation is not None and report.validation.passed,
            "final_pct": metrics["final_error_pct_distance"], "status": result.summary["status"],
            "reasons": [r["code"] for r in result.summary["reasons"]]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m auvgraph.experiments", description=__doc__.split("\n\n")[0])
    parser.add_argument("--missions", nargs="+", default=None,
                        help="mission directories or scenario names (required without --vehicle-class)")
    parser.add_argument("--vehicle-class", default=None, metavar="NAME",
                        help="identify NAME-id, validate on NAME-val, run the methods on NAME's descents")
    parser.add_argument("--out", type=Path, required=True, help="directory for table.md and table.json")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS),
                        help="methods to run (default: all)")
    parser.add_argument("--model", type=Path, default=None, help="model JSON (default: the Gavia baseline)")
    parser.add_argument("--save-results", action="store_true", help="also write every result directory")
    parser.add_argument("--extra-model", default=None, metavar="LABEL=MODEL.json",
                        help="also run graph and thesis with this model; rows are named 'METHOD (LABEL)'")
    parser.add_argument("--readme", type=Path, default=None,
                        help="also replace the block between the table markers of this README")
    args = parser.parse_args(argv)

    from auvgraph.errors import AuvgraphError
    from auvgraph.model.modelfile import gavia_baseline, load_model

    if args.missions is None and args.vehicle_class is None:
        parser.error("--missions is required without --vehicle-class")
    vehicle_rms = None
    try:
        if args.vehicle_class:
            args.missions = args.missions or [f"{args.vehicle_class}-{d}" for d in VEHICLE_DESCENTS]
            model, vehicle_rms, _ = identified_class_model(args.vehicle_class)
            print(f"{args.vehicle_class}: identified; open-loop RMS on {args.vehicle_class}-val u/v/w "
                  + " / ".join(f"{x:.3f}" for x in vehicle_rms) + " m/s", flush=True)
        else:
            model = load_model(args.model) if args.model else gavia_baseline()
        missions = [load_or_simulate(m) for m in args.missions]
    except AuvgraphError as exc:
        print(f"experiments: error: {exc}", file=sys.stderr)
        return 2
    rows = []
    for mission in missions:
        for method in args.methods:
            row = run_method(mission, model, method, SmoothOptions(),
                             args.out / "results" if args.save_results else None)
            pct = row.get("final_error_pct_distance")
            status = row.get("error") or (f"{'–' if pct is None else f'{pct:.2f}'} % of distance "
                                          f"in {row['runtime_s']:.2f} s")
            print(f"{mission.name:16s} {method:12s} {status}", flush=True)
            rows.append(row)
    methods = list(args.methods)
    if args.extra_model:
        label, _, path = args.extra_model.partition("=")
        try:
            extra_model = load_model(Path(path))
        except AuvgraphError as exc:
            print(f"experiments: error: {exc}", file=sys.stderr)
            return 2
        for method in ("graph", "thesis"):
            name = f"{method} ({label})"
            methods.append(name)
            for mission in missions:
                row = run_method(mission, extra_model, method, SmoothOptions())
                row["method"] = row["label"] = name
                print(f"{mission.name:16s} {name:12s} {row.get('error') or 'done'}", flush=True)
                rows.append(row)
    write_tables(rows, methods, [m.name for m in missions], args.out)
    if args.readme is not None and args.vehicle_class:
        replace_block(args.readme, f"vehicle-{args.vehicle_class}",
                      vehicle_block(args.vehicle_class, vehicle_rms, rows, methods, [m.name for m in missions]))
    elif args.readme is not None:
        update_readme(args.readme, rows, methods, [m.name for m in missions], " ".join(args.missions))
    print(f"wrote {args.out / 'table.md'} and {args.out / 'table.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
