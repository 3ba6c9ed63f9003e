"""Archive throughput: missions per second with 2 Dask workers against 1, side by side.

Target (issue "Performance"): 2 workers >= 1.7x the throughput of 1 on the 2-core machine.
The archive is four copies of each shipped tamar mission (24 missions). Two figures
per worker count:

* ``warm``: throughput of `smooth_archive` on an already running local cluster whose
  workers have imported auvgraph (the steady state of a long archive run), the best
  of ``REPEATS`` runs alternating 1 and 2 workers (this shared machine's noise is
  ±15 %); the ratio of these is the target figure;
* ``cold``: the whole `smooth_archive` call as the command line makes it, cluster
  start-up and the workers' imports included (about 2 s, fixed, so its ratio
  understates the parallel speed-up: 1.65–2.12 over five runs with 12 or 24 missions).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from auvgraph.archive import find_missions, smooth_archive

DATASETS = Path(__file__).resolve().parents[1] / "datasets"
REPEATS = 2


def _make_archive(root: Path, copies: int = 4) -> int:
    n = 0
    for src in sorted(DATASETS.glob("tamar-m*")):
        for c in range(copies):
            shutil.copytree(src, root / f"{src.name}-{c}")
            n += 1
    return n


def _warm_up() -> bool:
    import auvgraph.graph.smoother  # noqa: F401  (what smooth_one imports first)

    return True


def _warm(archive: Path, out: Path, workers: int) -> float:
    """Wall time of smooth_archive on a running cluster whose workers have imported auvgraph."""
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1") as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        client.run(_warm_up)
        start = time.perf_counter()
        outcomes = smooth_archive(archive, out, scheduler=cluster.scheduler_address)
        elapsed = time.perf_counter() - start
    if sum(o.status == "ok" for o in outcomes) != len(outcomes):
        raise RuntimeError("a mission of the benchmark archive failed")
    return elapsed


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        n = _make_archive(tmp / "archive")
        figures = {"missions": n}
        warm_runs: dict[int, list[float]] = {1: [], 2: []}
        for rep in range(REPEATS):
            for workers in (1, 2):
                warm_runs[workers].append(_warm(tmp / "archive", tmp / f"warm{workers}-{rep}", workers))
        for workers in (1, 2):
            start = time.perf_counter()
            outcomes = smooth_archive(tmp / "archive", tmp / f"cold{workers}", workers=workers)
            cold = time.perf_counter() - start
            ok = sum(o.status == "ok" for o in outcomes)
            warm = min(warm_runs[workers])
            figures[f"workers_{workers}"] = {"cold_wall_s": round(cold, 2), "ok": ok,
                                             "warm_runs_s": [round(w, 2) for w in warm_runs[workers]],
                                             "cold_missions_per_s": round(n / cold, 3),
                                             "warm_wall_s": round(warm, 2), "warm_missions_per_s": round(n / warm, 3)}
            print(f"{workers} worker(s): {n} missions in {warm:.1f} s on a running cluster, "
                  f"{cold:.1f} s with its start-up ({ok} ok)")
        w1, w2 = figures["workers_1"], figures["workers_2"]
        figures["throughput_ratio_2_vs_1"] = round(w2["warm_missions_per_s"] / w1["warm_missions_per_s"], 3)
        figures["throughput_ratio_2_vs_1_cold"] = round(w2["cold_missions_per_s"] / w1["cold_missions_per_s"], 3)
        figures["target_ratio"] = 1.7
        print(f"throughput ratio 2 vs 1 workers: {figures['throughput_ratio_2_vs_1']:.2f} on a running cluster "
              f"(target >= 1.7); {figures['throughput_ratio_2_vs_1_cold']:.2f} with the start-up")
        assert len(find_missions(tmp / "archive")) == n
        return figures


if __name__ == "__main__":
    main()
