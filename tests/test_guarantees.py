"""Guarantees around every run: determinism, untouched inputs, no partial results, no code from input."""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from auvgraph.cli.main import main

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "datasets" / "tamar-m1"


def _tree_digest(path: Path) -> dict[str, tuple[str, int]]:
    return {str(p.relative_to(path)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("method", ["graph", "thesis"])
def test_same_input_gives_byte_identical_outputs(method, tmp_path):
    outs = []
    for run in ("a", "b"):
        out = tmp_path / run
        assert main(["--quiet", "smooth", str(MISSION), "--out", str(out), "--method", method]) == 0
        outs.append(out)
    for name in ("trajectory.csv", "currents.csv"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    # summary.json differs only in the measured run time.
    a, b = (json.loads((o / "summary.json").read_text()) for o in outs)
    for s in (a, b):
        s.pop("runtime_s")
        s.pop("update_latency_ms", None)
    assert a == b


def test_inputs_are_never_modified(tmp_path):
    before = _tree_digest(MISSION)
    for method in ("graph", "thesis", "model-aided", "water-track", "unaided", "dvl"):
        assert main(["--quiet", "smooth", str(MISSION), "--out", str(tmp_path / method), "--method", method]) == 0
    assert _tree_digest(MISSION) == before


_SLOW_RUN = textwrap.dedent("""
    import sys, time
    import auvgraph.methods as methods
    from auvgraph.cli.main import main

    stage = sys.argv[1]
    real = methods.method_function("graph")

    def slow_solve(mission, model, options):
        if stage == "solve":
            print("solving", flush=True)
            while True:            # stands for a long optimisation
                time.sleep(0.01)
        return real(mission, model, options)

    methods.method_function = lambda name: slow_solve
    if stage == "write":
        import auvgraph.viz.recording as recording

        def slow_recording(path, mission, results, labels=None):
            path.write_bytes(b"partial")
            print("writing", flush=True)
            while True:
                time.sleep(0.01)

        recording.write_recording = slow_recording
    sys.exit(main(["--quiet", "smooth", sys.argv[2], "--out", sys.argv[3], "--rrd"]))
""")


@pytest.mark.parametrize("stage,sig", [("solve", signal.SIGINT), ("solve", signal.SIGTERM),
                                       ("write", signal.SIGTERM)])
def test_an_interrupted_run_leaves_no_partial_result(stage, sig, tmp_path):
    out = tmp_path / "result"
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_RUN, stage, str(MISSION), str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 60
    line = proc.stdout.readline()
    assert line.strip() in ("solving", "writing"), proc.stderr.read()
    assert time.time() < deadline
    proc.send_signal(sig)
    try:
        status = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:  # say where the child hangs: faulthandler dumps its stacks on SIGUSR1
        proc.send_signal(signal.SIGUSR1)
        time.sleep(2)
        proc.kill()
        pytest.fail(f"no exit 60 s after {sig.name}; the child's stacks:\n{proc.communicate()[1][-3000:]}")
    assert status == 130, proc.stderr.read()
    assert not out.exists()
    assert os.listdir(tmp_path) == [], "a temporary directory was left behind"


def test_no_code_from_input_is_ever_executed():
    """No pickle, eval, exec or unsafe YAML anywhere in the package: input is only ever parsed."""
    pattern = re.compile(r"\b(pickle|cPickle|marshal|shelve)\b|(?<![\w.])eval\(|(?<![\w.])exec\(|"
                         r"yaml\.load\(|allow_pickle\s*=\s*True")
    offenders = []
    for root in ("auvgraph", "factors"):
        for path in (REPO / root).rglob("*.py"):
            for n, line in enumerate(path.read_text().splitlines(), 1):
                code = line.split("#", 1)[0]
                if pattern.search(code):
                    offenders.append(f"{path.relative_to(REPO)}:{n}: {line.strip()}")
    assert offenders == []
