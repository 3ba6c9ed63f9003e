"""Re-localise every mission in a directory tree, in parallel on Dask.

A mission is any directory below the archive root that holds a ``mission.json``.
Each one is loaded (validated), solved and written to the same relative path
below the output directory. A mission that fails validation (or whose solution
fails with an input error) is skipped and reported; the others go on. Every
solution's verdict (summary.json ``status``, :mod:`auvgraph.graph.verdict`) is
kept in its outcome: a "failed" solution is not written (status "rejected", the
verdict's headline as the message), as ``auvgraph smooth`` does without
``--keep-failed``; a "suspect" one is written and says so.

Work is spread over a Dask cluster: a local one of ``workers`` single-threaded
processes by default (the solvers hold the GIL, so processes, not threads), or
an existing scheduler when its address is given.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

from auvgraph.methods import SmoothOptions


@dataclass
class ArchiveOutcome:
    """What happened to one mission of an archive."""

    mission: str            # path relative to the archive root
    status: str             # "ok", "invalid" (input error), "rejected" (verdict "failed") or "failed" (unexpected)
    message: str = ""
    runtime_s: float = 0.0
    final_error_m: float | None = None
    final_error_pct_distance: float | None = None
    verdict: str = ""       # the solution's summary.json status ("ok", "suspect", "failed"), when solved


def find_missions(root: str | Path) -> list[Path]:
    """Mission directories below ``root`` (those holding mission.json), sorted."""
    root = Path(root)
    return sorted(p.parent for p in root.rglob("mission.json") if p.is_file())


def smooth_one(mission_dir: str, out_dir: str, rel: str, method: str, options: SmoothOptions,
               model_path: str | None = None) -> ArchiveOutcome:
    """Load, solve and write one mission; never raises for bad input."""
    from auvgraph.errors import AuvgraphError
    from auvgraph.evaluate import solution_metrics
    from auvgraph.graph.verdict import headline
    from auvgraph.io.mission import load_mission
    from auvgraph.io.results import write_result
    from auvgraph.methods import method_function
    from auvgraph.model.modelfile import gavia_baseline, load_model

    start = time.perf_counter()
    try:
        mission = load_mission(mission_dir)
        model = load_model(model_path) if model_path else gavia_baseline()
        result = method_function(method)(mission, model, options)
        result.summary.setdefault("method", method)
        result.summary["mission"] = mission.name
        result.summary["runtime_s"] = time.perf_counter() - start
        result.summary.update(solution_metrics(mission, result))
        verdict = result.summary.get("status", "ok")
        if verdict != "failed":
            write_result(result, out_dir, overwrite=True)
    except AuvgraphError as exc:
        return ArchiveOutcome(rel, "invalid", str(exc), time.perf_counter() - start)
    except Exception as exc:  # reported, not raised: one broken log must not stop the archive
        return ArchiveOutcome(rel, "failed", f"{type(exc).__name__}: {exc}", time.perf_counter() - start)
    s = result.summary
    return ArchiveOutcome(rel, "rejected" if verdict == "failed" else "ok",
                          "" if verdict == "ok" else headline(s), time.perf_counter() - start,
                          s.get("final_error_m"), s.get("final_error_pct_distance"), verdict)


def smooth_archive(root: str | Path, out: str | Path, *, workers: int = 2, scheduler: str | None = None,
                   method: str = "graph", options: SmoothOptions | None = None,
                   model_path: str | None = None, progress=None) -> list[ArchiveOutcome]:
    """Solve every mission below ``root`` into ``out``; returns one outcome per mission."""
    from dask.distributed import Client, LocalCluster, as_completed

    root, out = Path(root), Path(out)
    options = options or SmoothOptions()
    missions = find_missions(root)
    if not missions:
        return []
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, host="127.0.0.1")
        client = Client(cluster)
    try:
        futures = []
        for m in missions:
            rel = str(m.relative_to(root))
            futures.append(client.submit(smooth_one, str(m), str(out / rel), rel, method, options,
                                         model_path, pure=False, key=f"smooth-{rel}"))
        outcomes = []
        for fut in as_completed(futures):
            outcomes.append(fut.result())
            if progress is not None:
                progress.advance()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return sorted(outcomes, key=lambda o: o.mission)


def outcomes_table(outcomes: list[ArchiveOutcome]) -> str:
    """A Markdown table of the outcomes, one row per mission."""
    lines = ["| mission | status | verdict | runtime (s) | final error (m) | % distance | message |",
             "|---|---|---|---|---|---|---|"]
    for o in outcomes:
        fe = "" if o.final_error_m is None else f"{o.final_error_m:.2f}"
        pct = "" if o.final_error_pct_distance is None else f"{o.final_error_pct_distance:.2f}"
        lines.append(f"| {o.mission} | {o.status} | {o.verdict} | {o.runtime_s:.1f} | {fe} | {pct} | {o.message} |")
    return "\n".join(lines)


def exit_status(outcomes: list[ArchiveOutcome]) -> int:
    """2 when a mission was skipped (bad input or an unexpected error), else 3 when a
    solution failed its verdict, else 0 (suspect solutions are written and listed)."""
    if any(o.status in ("invalid", "failed") for o in outcomes):
        return 2
    return 3 if any(o.status == "rejected" for o in outcomes) else 0


def outcomes_json(outcomes: list[ArchiveOutcome]) -> list[dict]:
    return [asdict(o) for o in outcomes]
