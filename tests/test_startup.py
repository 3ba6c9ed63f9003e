"""Start-up: the solving path imports no heavy module it does not use (docs/performance.md).

Each check runs in a fresh interpreter and reads its ``sys.modules``: what a module
imports at load time is deterministic, so these tests cannot be flaky, and they fail
as soon as a module-level ``import scipy.signal`` (or matplotlib, rerun, dask, ...)
comes back on the path of ``auvgraph smooth``. The import *time* is a benchmark
(``python -m benchmarks startup``), not a test.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Heavy modules that smoothing does not need at import time (the solve imports
#: scipy.signal and Numba itself, inside the model and gate functions that use them).
HEAVY = ("matplotlib", "rerun", "dask", "scipy.signal", "scipy.stats", "scipy.optimize", "pandas", "numba")


def _loaded_after(code: str) -> list[str]:
    probe = (code + "\nimport json, sys\n"
             f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_smoother_import_loads_no_heavy_module():
    assert _loaded_after("import auvgraph.graph.smoother") == []


def test_command_line_and_every_method_load_no_heavy_module():
    # what `auvgraph smooth --method NAME` imports before it reads the mission
    code = ("import auvgraph.cli.main, auvgraph.io, auvgraph.evaluate\n"
            "from auvgraph.model.modelfile import gavia_baseline, load_model\n"
            "from auvgraph.methods import METHODS, method_function\n"
            "for name in METHODS:\n    method_function(name)\n"
            "import auvgraph.graph.online, auvgraph.model.hydrodynamics, auvgraph.baselines.kalman")
    assert _loaded_after(code) == []


def test_heavy_modules_are_seen_when_imported():
    # the probe itself must be able to fail
    assert "scipy.signal" in _loaded_after("import scipy.signal")
    assert "scipy.optimize" in _loaded_after("from auvgraph.model import identify")
    assert "numba" in _loaded_after("import auvgraph.model.integrator")


def test_model_package_names_resolve_on_first_use():
    code = ("import sys\nimport auvgraph.model as m\n"
            "before = 'auvgraph.model.identification' in sys.modules\n"
            "from auvgraph.model import HydroModel, identify, calibrate, simulate_water_velocity\n"
            "from auvgraph.model.identification import identify as direct\n"
            "try:\n    m.no_such_name\n    missing = False\nexcept AttributeError:\n    missing = True\n"
            "print(before, identify is direct, 'calibrate' in dir(m), missing)")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "True", "True", "True"]
