"""The compiled loops still work where Numba cannot cache them (a read-only installation).

Numba's ``njit(cache=True)`` raises at import when neither the source's ``__pycache__``
nor the user's cache directory can be written; auvgraph.compiled (and factors.hampel's
own copy of the rule) then compile in memory and warn once, naming NUMBA_CACHE_DIR.
Each check runs in a fresh interpreter whose module lives where no cache can be made:
its ``__pycache__`` is a file, and so are HOME and XDG_CACHE_HOME.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run_uncacheable(tmp_path: Path, module: str, code: str) -> subprocess.CompletedProcess:
    (tmp_path / "__pycache__").write_text("not a directory")
    home = tmp_path / "home"
    home.write_text("not a directory")
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(HOME=str(home), XDG_CACHE_HOME=str(home), PYTHONPATH=f"{tmp_path}{os.pathsep}{ROOT}",
               PYTHONDONTWRITEBYTECODE="1")
    return subprocess.run([sys.executable, "-W", "default", "-c", f"import {module}\n{code}"], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=300)


def test_a_loop_without_a_cache_place_is_compiled_in_memory_with_one_warning(tmp_path):
    (tmp_path / "uncached.py").write_text(
        "from auvgraph.compiled import compiled\n\n@compiled\ndef twice(x):\n    return 2.0 * x\n\n"
        "@compiled\ndef thrice(x):\n    return 3.0 * x\n")
    done = _run_uncacheable(tmp_path, "uncached", "print(uncached.twice(2.0) + uncached.thrice(1.0))")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "7.0"
    assert done.stderr.count("NUMBA_CACHE_DIR") == 1, done.stderr


def test_the_imu_gates_loop_without_a_cache_place(tmp_path):
    shutil.copy(ROOT / "factors" / "hampel.py", tmp_path / "hampel_copy.py")
    code = ("import numpy as np\nx = np.zeros(9); x[4] = 5.0\nmed, flags = np.empty(9), np.empty(9, dtype=bool)\n"
            "hampel_copy.running_median_flags(x, 5, 2, 1.4826, 3.0, 0.01, 0.03, med, flags)\n"
            "print(flags.nonzero()[0].tolist(), med.tolist())")
    done = _run_uncacheable(tmp_path, "hampel_copy", code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[4] [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"
    assert done.stderr.count("NUMBA_CACHE_DIR") == 1, done.stderr


def test_batch_and_navigator_call_each_loop_with_the_signature_it_was_compiled_for():
    """Numba compiles one machine-code version per argument type, and a read-only or strided array
    is another type: a caller that passed one would compile again mid-run (5 s in the navigator's
    first keyframe, seen once). After a batch and an online smooth of tamar-m1 (its files read by
    the compiled CSV reader, the size limit at zero), each loop the callers use holds the one
    signature that `load()` (and so `make venv`) compiles."""
    code = (
        "from auvgraph.io import mission as mission_io\n"
        "from auvgraph.methods import SmoothOptions, method_function\n"
        "from auvgraph.model.modelfile import gavia_baseline\n"
        "from auvgraph.model import integrator\nfrom auvgraph.graph import slerp\nfrom factors import hampel\n"
        "from auvgraph.io import plain_numbers\n"
        "for m in (integrator, slerp, hampel, plain_numbers):\n    m.load()\n"
        "mission_io.COMPILED_PARSE_MIN_BYTES = 0\n"
        "mission = mission_io.load_mission('datasets/tamar-m1')\n"
        "for options in (SmoothOptions(), SmoothOptions(online=True)):\n"
        "    method_function('graph')(mission, gavia_baseline(), options)\n"
        "print([len(f.signatures) for f in (integrator.water_velocity, slerp.rotations, hampel.running_median_flags,\n"
        "                                   plain_numbers._scan)])")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "[1, 1, 1, 1]"
