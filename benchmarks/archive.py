"""Archive throughput: missions per second with 2 Dask workers against 1, side by side.

Target (issue "Performance"): 2 workers >= 1.7x the throughput of 1 on the 2-core machine.
The archive is four copies of each shipped tamar mission (24 missions); each figure is
the wall time of the whole `smooth_archive` call, cluster start-up included, so the
ratio slightly understates the parallel speed-up of the solving itself. (With two
copies, 12 missions, the fixed start-up weighed more: 1.67–1.80 over three runs.)
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from auvgraph.archive import find_missions, smooth_archive

DATASETS = Path(__file__).resolve().parents[1] / "datasets"


def _make_archive(root: Path, copies: int = 4) -> int:
    n = 0
    for src in sorted(DATASETS.glob("tamar-m*")):
        for c in range(copies):
            shutil.copytree(src, root / f"{src.name}-{c}")
            n += 1
    return n


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        n = _make_archive(tmp / "archive")
        figures = {"missions": n}
        for workers in (1, 2):
            start = time.perf_counter()
            outcomes = smooth_archive(tmp / "archive", tmp / f"out{workers}", workers=workers)
            elapsed = time.perf_counter() - start
            ok = sum(o.status == "ok" for o in outcomes)
            figures[f"workers_{workers}"] = {"wall_s": round(elapsed, 2), "ok": ok,
                                             "missions_per_s": round(n / elapsed, 3)}
            print(f"{workers} worker(s): {n} missions in {elapsed:.1f} s ({ok} ok)")
        ratio = figures["workers_2"]["missions_per_s"] / figures["workers_1"]["missions_per_s"]
        figures["throughput_ratio_2_vs_1"] = round(ratio, 3)
        figures["target_ratio"] = 1.7
        print(f"throughput ratio 2 vs 1 workers: {ratio:.2f} (target >= 1.7)")
        assert len(find_missions(tmp / "archive")) == n
        return figures


if __name__ == "__main__":
    main()
