"""Each field fault of auvgraph.sim.faults, end to end through ``auvgraph smooth``.

On a short tamar-m5 descent (the strongest Tamar current, 0.71 m/s: a fault that
confuses ground and water velocity costs most there) every fault is injected
into the simulated mission, the mission is written to disk and smoothed through
the command line. For each fault the run must complete, summary.json must report
the fault (stream and time range in ``rejected``), and the final horizontal error
must stay within 2x of the same mission without the fault. docs/reliability.md
lists what auvgraph does for each fault and which test below checks it.

Fault windows (tamar-m5 with a 10 s level run: GPS 0-31 s, descent 31-73 s, DVL
bottom lock from 73 s to the end at 95 s) lie in the descent, where they hurt.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from auvgraph.cli.main import EXIT_BAD_INPUT, main
from auvgraph.errors import InsufficientDataError
from auvgraph.io.mission import read_csv_table, write_mission
from auvgraph.io.tables import Mission
from auvgraph.methods import SmoothOptions, method_function
from auvgraph.model.modelfile import gavia_baseline
from auvgraph.sim import faults
from auvgraph.sim.scenarios import simulate_scenario

SCENARIO = "tamar-m5"
#: The error budget of the issue: a fault may cost at most this factor on the final error.
ERROR_FACTOR = 2.0
_RUNS = itertools.count()   # a fresh result directory per run


def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


#: fault -> (inject(mission), stream that must be reported, (t0, t1) it must overlap,
#: fragment of the reason)
FAULTS = {
    "dvl_false_lock": (lambda m: faults.dvl_false_lock(m, 50.0, 70.0, rng(3)), "dvl", (50.0, 70.0), "false lock"),
    "gps_outliers": (lambda m: faults.gps_outliers(m, count=3, rng=rng(1), magnitude=30.0), "gps", None, ""),
    "imu_gap": (lambda m: faults.imu_gaps(m, [(50.0, 3.0)]), "imu", (50.0, 53.0), "gap"),
    "duplicate_imu_timestamps": (lambda m: faults.duplicate_imu_timestamps(m, count=3, rng=rng(2)),
                                 "imu", None, "duplicated timestamp"),
    "stuck_depth": (lambda m: faults.stuck_depth(m, 45.0, 10.0), "depth", (45.0, 55.0), "stuck"),
    "rpm_dropout": (lambda m: faults.rpm_dropout(m, 50.0, 5.0), "controls", (50.0, 55.0), "stale"),
    "heading_jumps": (lambda m: faults.heading_jumps(m, [42.0, 60.0]), None, None, ""),
}


# --------------------------------------------------------------------------- fixtures and helpers

@pytest.fixture(scope="module")
def clean() -> Mission:
    return simulate_scenario(SCENARIO, level_run=10.0)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("faults")


def smooth(mission: Mission, workdir: Path, label: str, *options: str) -> tuple[dict, dict]:
    """Write ``mission``, run ``auvgraph smooth`` on it; (summary.json, trajectory columns).

    Runs are deterministic, so a (label, options) pair is smoothed once per module."""
    key = (str(workdir), label, options)
    if key not in _DONE:
        _DONE[key] = _smooth_once(mission, workdir, label, *options)
    return _DONE[key]


_DONE: dict = {}


def _smooth_once(mission: Mission, workdir: Path, label: str, *options: str) -> tuple[dict, dict]:
    root = workdir / f"{label}-mission"
    if not root.exists():
        write_mission(mission, root)
    out = workdir / f"{label}{''.join(options).replace('-', '_')}-result-{next(_RUNS)}"
    status = main(["--quiet", "smooth", str(root), "--out", str(out), *options])
    assert status == 0, f"smooth {label} {options} exited {status}"
    summary = json.loads((out / "summary.json").read_text())
    trajectory = read_csv_table(out / "trajectory.csv", "trajectory").columns
    return summary, trajectory


@pytest.fixture(scope="module")
def clean_batch(clean, workdir):
    return smooth(clean, workdir, "clean")


@pytest.fixture(scope="module")
def clean_online(clean, workdir):
    return smooth(clean, workdir, "clean", "--online")


def overlapping(rejected: list[dict], stream: str, window: tuple[float, float] | None) -> list[dict]:
    hits = [r for r in rejected if r["stream"] == stream]
    if window is None:
        return hits
    t0, t1 = window
    return [r for r in hits if r["t0"] <= t1 + 1.0 and r["t1"] >= t0 - 1.0]


def check_fault_run(name: str, summary: dict, clean_summary: dict) -> None:
    _, stream, window, fragment = FAULTS[name]
    if stream is not None:
        hits = overlapping(summary["rejected"], stream, window)
        assert hits, f"{name}: no {stream} entry over {window} in {summary['rejected']}"
        assert any(fragment in r["reason"] for r in hits), f"{name}: reasons {[r['reason'] for r in hits]}"
    limit = ERROR_FACTOR * clean_summary["final_error_m"]
    print(f"{name} [{summary['method']}]: final error {summary['final_error_m']:.3f} m "
          f"({summary['final_error_pct_distance']:.2f} %), clean {clean_summary['final_error_m']:.3f} m")
    assert summary["final_error_m"] <= limit, (
        f"{name}: final error {summary['final_error_m']:.2f} m > {ERROR_FACTOR} x clean "
        f"{clean_summary['final_error_m']:.2f} m")


# --------------------------------------------------------------------------- the clean reference

def test_the_clean_mission_is_a_fair_reference(clean_batch):
    summary, _ = clean_batch
    # well under the thesis' 5.5 % for M5, so that "within 2x" is a real bound
    assert summary["final_error_pct_distance"] < 2.0
    assert not [r for r in summary["rejected"] if r["stream"] in ("dvl", "depth", "controls", "gps")]


# --------------------------------------------------------------------------- one test per fault (batch)

@pytest.mark.parametrize("name", list(FAULTS))
def test_batch_smoother_survives_and_reports_the_fault(name, clean, workdir, clean_batch):
    inject = FAULTS[name][0]
    summary, _ = smooth(inject(clean), workdir, name)
    check_fault_run(name, summary, clean_batch[0])


def test_dvl_false_lock_is_rejected_and_the_true_lock_kept(clean, workdir, clean_batch):
    summary, _ = smooth(FAULTS["dvl_false_lock"][0](clean), workdir, "dvl_false_lock")
    dvl = [r for r in summary["rejected"] if r["stream"] == "dvl"]
    assert dvl and all(49.0 <= r["t0"] and r["t1"] <= 71.0 for r in dvl), dvl   # nothing of the real lock (73 s on)
    assert summary["final_error_m"] <= 1.5 * clean_batch[0]["final_error_m"]


@pytest.mark.parametrize("scenario, t0, t1, run", [
    ("tamar-m3", 50.0, 70.0, (50.0, 69.0)),   # 0.30 m/s: some false pings below d² 30.7, the water test takes them
    ("tamar-m1", 40.0, 50.0, (40.0, 49.0)),   # 0.08 m/s: no single ping decides, the run test does
])
def test_false_lock_gate_in_weaker_currents_keeps_every_true_ping(scenario, t0, t1, run):
    """Every false ping goes, every true one stays (the true lock starts at 59 s on
    tamar-m3, inside the fault window there, and at 56 s on tamar-m1)."""
    from auvgraph.graph.config import GraphConfig
    from auvgraph.graph.smoother import dvl_false_lock_gate

    mission = faults.dvl_false_lock(simulate_scenario(scenario, level_run=10.0), t0, t1, rng(3))
    config = GraphConfig.from_mission(mission, SmoothOptions(), gavia_baseline())
    exclude, reports = dvl_false_lock_gate(mission, gavia_baseline(), config)
    d = mission.dvl
    false = (d.t >= t0) & (d.t < t1)
    np.testing.assert_array_equal(exclude, false & (d["valid"] > 0.5))
    assert [(r["t0"], r["t1"]) for r in reports] == [run]


def test_gps_outliers_each_reported(clean, workdir):
    mission = FAULTS["gps_outliers"][0](clean)
    jumped = mission.manifest.extra["simulation"]["faults"][-1]["t"]
    summary, _ = smooth(mission, workdir, "gps_outliers")
    gps = [r for r in summary["rejected"] if r["stream"] == "gps"]
    for t in jumped:
        assert any(r["t0"] - 1e-6 <= t <= r["t1"] + 1e-6 for r in gps), (t, gps)


def test_duplicated_rows_change_nothing_but_are_reported(clean, workdir, clean_batch):
    summary, trajectory = smooth(FAULTS["duplicate_imu_timestamps"][0](clean), workdir, "duplicate_imu_timestamps")
    (note,) = [r for r in summary["rejected"] if "duplicated timestamp" in r["reason"]]
    assert note["stream"] == "imu" and note["rows"] == 3 and len(note["lines"]) == 3
    for column, values in clean_batch[1].items():
        np.testing.assert_array_equal(trajectory[column], values, err_msg=column)


def test_heading_jumps_of_two_pi_change_nothing(clean, workdir, clean_batch):
    summary, trajectory = smooth(FAULTS["heading_jumps"][0](clean), workdir, "heading_jumps")
    for column in ("north", "east", "down", "vn", "ve", "vd"):
        np.testing.assert_allclose(trajectory[column], clean_batch[1][column], atol=1e-6, err_msg=column)
    assert summary["rejected"] == clean_batch[0]["rejected"]


def test_imu_gap_is_bridged_not_fatal(clean, workdir, clean_batch):
    summary, trajectory = smooth(FAULTS["imu_gap"][0](clean), workdir, "imu_gap")
    (gap,) = [r for r in summary["rejected"] if r["stream"] == "imu" and "gap" in r["reason"]]
    assert gap["t0"] == pytest.approx(50.0, abs=0.05) and gap["t1"] == pytest.approx(53.0, abs=0.05)
    # the trajectory runs through the gap without a jump: steps stay near speed x spacing
    step = np.hypot(np.diff(trajectory["north"]), np.diff(trajectory["east"]))
    assert step.max() < 3.0 * 2.5 / 2.0   # < 3x (2.5 m/s ground speed / 2 Hz keyframes)


# --------------------------------------------------------------------------- online

@pytest.mark.parametrize("name", ["dvl_false_lock", "gps_outliers", "imu_gap", "stuck_depth", "rpm_dropout"])
def test_online_smoother_survives_and_reports_the_fault(name, clean, workdir, clean_online):
    summary, _ = smooth(FAULTS[name][0](clean), workdir, name, "--online")
    check_fault_run(name, summary, clean_online[0])


@pytest.mark.parametrize("smoother_class, lag", [("ISAM2", None), ("ISAM2", 20.0)])
def test_online_smoother_survives_a_failing_update(clean, monkeypatch, smoother_class, lag):
    """One update that throws (as an indeterminate system does) does not end the run: the
    smoother is rebuilt without it, that keyframe's measurements are left out and
    reported, and the run ends where the clean run ends. (The fixed-lag smoother's
    default engine is an iSAM2 handed over every 120 s, so ISAM2 is patched for both.)"""
    import gtsam

    from auvgraph.graph import online as online_module

    real = getattr(gtsam, smoother_class)

    class Flaky:
        calls = 0

        def __init__(self, *args):
            self._inner = real(*args)

        def update(self, *args):
            Flaky.calls += 1
            if Flaky.calls == 20:
                raise RuntimeError("Indeterminant linear system detected while working near variable x19")
            return self._inner.update(*args)

        def __getattr__(self, name):
            return getattr(self._inner, name)

    solve = method_function("graph")
    options = SmoothOptions(online=True, fixed_lag_s=lag)
    reference = solve(clean, gavia_baseline(), options)
    monkeypatch.setattr(online_module.gtsam, smoother_class, Flaky)
    result = solve(clean, gavia_baseline(), options)
    assert Flaky.calls > 20
    failed = [r for r in result.summary["rejected"] if "online update failed" in r["reason"]]
    assert failed and "Indeterminant" in failed[0]["reason"]
    # only the measurements of the one failed keyframe (2 Hz keyframes) are left out
    assert max(r["t1"] for r in failed) - min(r["t0"] for r in failed) <= 0.5 + 1e-6
    for c in ("north", "east"):
        assert result.trajectory[c][-1] == pytest.approx(reference.trajectory[c][-1], abs=0.05)


# --------------------------------------------------------------------------- data that cannot support a solution

def _without(mission: Mission, *streams: str) -> Mission:
    return Mission(mission.manifest, {k: v for k, v in mission.streams.items() if k not in streams}, mission.root)


def test_no_anchor_at_all_is_one_clear_sentence(clean, workdir, capsys):
    root = write_mission(_without(clean, "gps", "dvl"), workdir / "no-anchor")
    out = workdir / "no-anchor-result"
    status = main(["--quiet", "smooth", str(root), "--out", str(out)])
    err = capsys.readouterr().err
    assert status == EXIT_BAD_INPUT and not out.exists()
    assert len(err.splitlines()) == 1 and "anchors the horizontal position" in err
    assert "Indeterminant" not in err and "Traceback" not in err


def test_no_depth_in_the_span_is_one_clear_sentence(clean, workdir, capsys):
    mission = _without(clean)
    depth = mission.depth
    late = type(depth)(depth.name, {**depth.columns, "t": depth.t + 1000.0}, depth.source)
    mission.streams["depth"] = late
    root = write_mission(mission, workdir / "no-depth")
    out = workdir / "no-depth-result"
    status = main(["--quiet", "smooth", str(root), "--out", str(out)])
    err = capsys.readouterr().err
    assert status == EXIT_BAD_INPUT and not out.exists()
    assert len(err.splitlines()) == 1 and "no depth samples" in err


def test_no_depth_stream_in_memory_raises_insufficient_data(clean):
    with pytest.raises(InsufficientDataError, match="depth"):
        method_function("graph")(_without(clean, "depth"), gavia_baseline(), SmoothOptions())


def test_only_gps_fixes_after_the_dive_is_one_clear_sentence(clean):
    """GPS present but every fix taken underwater (rejected): no anchor is left."""
    gps = clean.gps
    deep = type(gps)(gps.name, {**gps.columns, "t": gps.t + 60.0}, gps.source)   # stamped into the descent
    mission = Mission(clean.manifest, {**_without(clean, "dvl").streams, "gps": deep}, clean.root)
    with pytest.raises(InsufficientDataError) as info:
        method_function("graph")(mission, gavia_baseline(), SmoothOptions())
    assert "\n" not in str(info.value) and "GPS" in str(info.value)


# --------------------------------------------------------------------------- the comparison methods

@pytest.mark.parametrize("method", ["thesis", "model-aided", "water-track", "unaided", "dvl"])
def test_comparison_methods_complete_on_every_fault_at_once(method, clean):
    """The baselines need not be robust, but every fault at once must not crash them."""
    mission = clean
    for name, (inject, *_rest) in FAULTS.items():
        if name != "duplicate_imu_timestamps":   # the loader's business (exercised above)
            mission = inject(mission)
    result = method_function(method)(mission, gavia_baseline(), SmoothOptions())
    for column in ("north", "east", "down"):
        assert np.all(np.isfinite(result.trajectory[column])), (method, column)
