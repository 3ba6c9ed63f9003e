"""Run every benchmark, print one table of figures with their targets, write results.json.

Each benchmark module has ``main() -> dict``; a figure is a ratio measured side by
side in the same run, or a per-keyframe / per-sample cost, so that it means
something on a noisy shared machine. Usage: ``python -m benchmarks [NAME ...]``;
without names the performance benchmarks (:data:`BENCHMARKS`, ``make bench``). The
statistical studies (:data:`STUDIES`: the calibration of the graph's sigmas over
seeded missions, the thesis pipeline's ordering over seeds, the deep descents beside
their oracle, the DVL false-lock gate over randomised descents, the model calibrated in
the graph on vehicles that changed) take a few minutes more
and run by name (``make studies``); so does :data:`LONG` (``survey``: 1, 2, 4 h
survey days smoothed in batch, about 6 minutes; ``online``: the streaming navigator
on bluewater-1h, this tree and the baseline revision side by side, about 8 minutes).
``startup`` (import time) is in the default set.
"""

from __future__ import annotations

import importlib
import json
import platform
import sys
import time
import traceback
from pathlib import Path

BENCHMARKS = ("startup", "loading", "model", "vectorised", "simulate", "factors", "smoothing", "scaling", "archive")
STUDIES = ("calibration", "thesis_ordering", "vehicle_sweep", "deep_descents", "false_lock", "model_mismatch")
#: Long benchmarks run by name only (minutes): the multi-hour survey growth (benchmarks/survey.py),
#: the onboard navigator row by row before and after (benchmarks/online.py).
LONG = ("survey", "online")


def _flatten(prefix: str, obj, out: dict) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out[prefix] = obj


def main(argv: list[str]) -> int:
    names = argv or list(BENCHMARKS)
    results: dict[str, object] = {
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "cores": __import__("os").cpu_count()},
    }
    failed = []
    for name in names:
        print(f"== {name}", flush=True)
        start = time.perf_counter()
        try:
            module = importlib.import_module(f"benchmarks.{name}")
            results[name] = module.main()
        except Exception:  # a broken benchmark must not hide the others' figures
            traceback.print_exc()
            results[name] = {"error": traceback.format_exc(limit=3)}
            failed.append(name)
        results.setdefault("wall_s", {})[name] = round(time.perf_counter() - start, 2)
    flat: dict[str, object] = {}
    _flatten("", {k: v for k, v in results.items() if k not in ("machine",)}, flat)
    print("\n| figure | value |\n|---|---|")
    for key, value in flat.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        print(f"| {key} | {value} |")
    out = Path(__file__).with_name("results.json")
    out.write_text(json.dumps(results, indent=2, default=str) + "\n")
    print(f"\nwrote {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
