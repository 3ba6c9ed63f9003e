"""The installed environment is the committed lock, and the package installs as a wheel.

- ``requirements.lock`` pins every package (with hashes) that ``make`` installs; the
  ranges in ``pyproject.toml`` must admit those pins, and the environment the tests run
  in must hold exactly them (a drifted environment tests something else than CI does).
- ``python -m build`` makes a wheel that, installed into a fresh virtual environment
  from the lock, runs ``auvgraph simulate``, ``smooth`` and ``evaluate`` from outside the
  source tree: everything the installed command needs is inside the wheel.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from importlib import metadata
from pathlib import Path

import pytest
from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;\\]+)\s*(?:;\s*([^\\]+?))?\s*\\?$")


def locked_pins(text: str) -> dict[str, str]:
    """Canonical name -> pinned version of every lock line whose marker holds here."""
    pins: dict[str, str] = {}
    for line in text.splitlines():
        match = PIN.match(line)
        if match is None:
            continue
        name, version, marker = match.groups()
        if marker and not Marker(marker).evaluate():
            continue
        pins[canonicalize_name(name)] = version
    return pins


def direct_requirements() -> list[Requirement]:
    """The dependencies of pyproject.toml, extras included, whose markers hold here."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in project.get("optional-dependencies", {}).values():
        reqs += [Requirement(r) for r in extra]
    return [r for r in reqs if r.marker is None or r.marker.evaluate()]


def test_lock_parser_reads_pins_and_markers():
    text = ("# header\nnumpy==2.4.6 \\\n    --hash=sha256:ab\nappnope==1.0.0 ; sys_platform == 'nowhere' \\\n"
            "zipp==4.1.2 ; python_full_version >= '3.0' \\\n")
    assert locked_pins(text) == {"numpy": "2.4.6", "zipp": "4.1.2"}


def test_every_lock_pin_has_a_hash():
    lines = LOCK.read_text().splitlines()
    for i, line in enumerate(lines):
        if PIN.match(line):
            assert i + 1 < len(lines) and "--hash=sha256:" in lines[i + 1], f"{line.split()[0]} has no hash"


def test_pyproject_ranges_admit_the_lock():
    """A range edited in pyproject.toml without `make lock` is caught here."""
    pins = locked_pins(LOCK.read_text())
    problems = []
    for req in direct_requirements():
        name = canonicalize_name(req.name)
        if name not in pins:
            problems.append(f"{req.name} is required by pyproject.toml but not in the lock")
        elif not req.specifier.contains(pins[name], prereleases=True):
            problems.append(f"{req.name}: the lock pins {pins[name]}, pyproject.toml asks {req.specifier}")
    assert not problems, "; ".join(problems) + " -- run `make lock`, then `make test`"


def environment_differences(pins: dict[str, str]) -> list[str]:
    """What the installed distributions differ in from ``pins`` (name -> version)."""
    differ = []
    for name, version in sorted(pins.items()):
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            differ.append(f"{name} {version} is locked but not installed")
            continue
        if installed != version:
            differ.append(f"{name}: installed {installed}, locked {version}")
    return differ


def test_drift_is_named():
    assert environment_differences({"pytest": "0.0.1", "no-such-package-here": "1.0"}) == [
        "no-such-package-here 1.0 is locked but not installed",
        f"pytest: installed {metadata.version('pytest')}, locked 0.0.1"]


def test_installed_environment_is_the_lock():
    """The versions installed here are the lock's, for every locked package."""
    differ = environment_differences(locked_pins(LOCK.read_text()))
    assert not differ, ("the environment is not the lock: " + "; ".join(differ)
                        + " -- recreate it with `make clean && make test`")


# --- the wheel ------------------------------------------------------------------------------

def _source_copy(destination: Path) -> Path:
    """The files git would ship (tracked, or new and not ignored), copied out of the tree,
    so the build sees a clean clone's view and writes nothing into the source tree."""
    listing = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                             cwd=ROOT, capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, listing):
        src = ROOT / rel
        if src.is_file():
            (destination / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, destination / rel)
    return destination


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout to know which files a clean clone has")
    src = _source_copy(tmp_path_factory.mktemp("src"))
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist), str(src)],
                   capture_output=True, check=True, timeout=300)
    (built,) = dist.glob("auvgraph-*.whl")
    return built


def test_wheel_carries_the_package_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "factors/__init__.py" in names and "auvgraph/cli/main.py" in names
    for folder, pattern in (("auvgraph/model/data", "*.json"), ("auvgraph/sim/vehicles", "*.json"),
                            ("auvgraph/io/maps", "*.toml")):
        shipped = sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / folder).glob(pattern))
        missing = [p for p in shipped if p not in names]
        assert not missing, f"the wheel lacks {missing}"
    assert not any(n.startswith(("tests/", "datasets/", "benchmarks/")) for n in names)


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_runs_simulate_smooth_evaluate(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    subprocess.run([*pip, "--require-hashes", "-r", str(LOCK)], check=True, capture_output=True, timeout=1200)
    subprocess.run([*pip, "--no-deps", str(wheel)], check=True, capture_output=True, timeout=300)

    work = tmp_path / "work"  # outside the source tree: nothing can be imported from it
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["RERUN_ANALYTICS"] = "0"
    env["MPLBACKEND"] = "Agg"

    def run(*args: str) -> subprocess.CompletedProcess:
        done = subprocess.run(list(args), cwd=work, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"{' '.join(args)}: {done.stderr[-800:]}"
        return done

    where = run(str(venv / "bin" / "python"), "-c", "import auvgraph, factors; print(auvgraph.__file__, factors.__file__)")
    assert all(Path(p).is_relative_to(venv) for p in where.stdout.split()), where.stdout
    auvgraph = str(venv / "bin" / "auvgraph")
    run(auvgraph, "--quiet", "simulate", "tamar-m1", "--out", "m1", "--seed", "11")
    run(auvgraph, "--quiet", "smooth", "m1", "--out", "r1", "--rrd")
    summary = json.loads((work / "r1" / "summary.json").read_text())
    assert summary["method"] == "graph" and summary["final_error_pct_distance"] < 2.0
    assert (work / "r1" / "recording.rrd").stat().st_size > 0
    report = run(auvgraph, "evaluate", "m1", "r1")
    assert "mission tamar-m1" in report.stdout and "| r1 |" in report.stdout
