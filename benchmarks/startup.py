"""Start-up: the wall time of ``python -c "import auvgraph.graph.smoother"``, best of 5.

Every ``auvgraph smooth`` and every worker of the archive runner pays it before its
first sample. Each figure is one fresh interpreter (subprocess), timed from the
outside; the best of ``REPEATS`` is the figure (a shared machine only ever adds
time). Beside it, the floors measured the same way: the bare interpreter, GTSAM
alone (its import is a floor we cannot lower), and GTSAM with numpy and the SciPy
modules the graph code imports at module level today, so that what is left above
them is ours. ``heaviest`` lists the packages that cost most in one
``-X importtime`` run of the smoother's import (cumulative microseconds, top level).

Target: ``import auvgraph.graph.smoother`` ≤ 0.5 s. Run: ``python -m benchmarks startup``.
"""

from __future__ import annotations

import subprocess
import sys
import time

REPEATS = 5
TARGET_S = 0.5
IMPORTS = {
    "interpreter": "pass",
    "gtsam": "import gtsam",
    "gtsam_numpy_scipy_linalg_spatial": "import gtsam, numpy, scipy.linalg, scipy.spatial.transform",
    "smoother": "import auvgraph.graph.smoother",
    "cli": "import auvgraph.cli.main",
}


def import_time(code: str, repeats: int = REPEATS) -> float:
    """Best wall time (s) of ``python -c code`` in a fresh interpreter over ``repeats`` runs."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], check=True)
        best = min(best, time.perf_counter() - t0)
    return best


WATCHED = ("gtsam", "numpy", "scipy", "scipy.linalg", "scipy.spatial.transform", "scipy.signal",
           "scipy.stats", "matplotlib", "rerun", "dask")


def heaviest(module: str = "auvgraph.graph.smoother") -> dict[str, float]:
    """Cumulative import time (ms) of the watched third-party modules, and of ``module``
    itself, in one ``-X importtime`` run (a module is charged to whoever imports it first)."""
    done = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {module}"],
                          capture_output=True, text=True, check=True)
    out: dict[str, float] = {}
    for line in done.stderr.splitlines():
        parts = line.split("|")
        if len(parts) != 3 or not parts[1].strip().isdigit():
            continue
        name = parts[2].strip()
        if name in WATCHED or name == module:
            out[name] = round(int(parts[1]) / 1e3, 1)
    return out


def main() -> dict:
    out: dict = {name: round(import_time(code), 3) for name, code in IMPORTS.items()}
    out["target_smoother_s"] = TARGET_S
    out["smoother_within_target"] = out["smoother"] <= TARGET_S
    out["smoother_above_gtsam_s"] = round(out["smoother"] - out["gtsam"], 3)
    out["heaviest_ms"] = heaviest()
    try:
        with open("/proc/loadavg") as f:
            out["load_average"] = f.read().split()[:3]
    except OSError:
        pass
    for key, value in out.items():
        print(f"{key}: {value}")
    return out


if __name__ == "__main__":
    main()
