"""Scenarios of auvgraph.sim.scenarios: registry, Table 5.2, consistency, determinism, format."""

import filecmp

import numpy as np
import pytest

from auvgraph.errors import AuvgraphError
from auvgraph.io.mission import load_mission, write_mission
from auvgraph.model.parameters import HydroModel
from auvgraph.sim.datasets import DATASETS_DIR, SHIPPED
from auvgraph.sim.scenarios import SCENARIOS, TAMAR_TABLE, simulate_scenario


@pytest.fixture(scope="module")
def tamar_missions():
    return {k: simulate_scenario(f"tamar-m{k}", level_run=10.0) for k in range(1, 7)}


def test_registry():
    expected = {"trevallyn-id", "trevallyn-val", "ohau-lawnmower", "bluewater-500", "bluewater-1h",
                *(f"tamar-m{k}" for k in range(1, 7))}
    assert expected <= set(SCENARIOS)
    seeds = [s.default_seed for s in SCENARIOS.values()]
    assert len(set(seeds)) == len(seeds)
    assert all(s.summary for s in SCENARIOS.values())
    with pytest.raises(AuvgraphError, match="unknown scenario"):
        simulate_scenario("tamar-m9")
    with pytest.raises(TypeError):
        simulate_scenario("tamar-m1", n_runs=3)


def test_tamar_missions_match_table_5_2(tamar_missions):
    for k, m in tamar_missions.items():
        depth, descent_s, flow = TAMAR_TABLE[k]
        ct = m.current_truth
        grid = ct["depth"] <= depth
        measured = float(np.mean(np.hypot(ct["cn"][grid], ct["ce"][grid])))
        assert measured == pytest.approx(flow, rel=0.10), k
        sim = m.manifest.extra["simulation"]
        assert sim["descent_time_s"] == pytest.approx(descent_s, rel=0.10), k
        assert m.truth["down"].max() == pytest.approx(depth, abs=0.5)
        # the current's direction changes with depth (sheared, veering)
        heading = np.unwrap(np.arctan2(ct["ce"], ct["cn"]))
        assert np.degrees(abs(heading[grid][-1] - heading[0])) > 15.0
        assert np.all(m.controls["rpm"] == 700.0)


def test_tamar_structure_gps_then_dvl_only_at_the_bottom(tamar_missions):
    m = tamar_missions[5]
    seg = {s["name"]: s for s in m.manifest.extra["segments"]}
    assert m.gps.t.max() <= seg["descent"]["t0"] + 2.0 and len(m.gps) >= 25
    valid = m.dvl["valid"] == 1
    first_lock = m.dvl.t[valid].min()
    assert first_lock > seg["descent"]["t0"] + 0.8 * TAMAR_TABLE[5][1]
    assert np.all(valid[m.dvl.t > seg["level"]["t0"]])
    assert m.has("adcp") and m.has("water_track")
    assert m.manifest.extra["sensors"]["imu"]["rate_hz"] == 100.0


def test_integrating_truth_velocity_reproduces_truth_position(tamar_missions):
    for m in tamar_missions.values():
        tr = m.truth
        v = tr.as_array("vn", "ve", "vd")
        p = tr.as_array("north", "east", "down")
        dt = np.diff(tr.t)[:, None]
        p_int = p[0] + np.vstack([np.zeros(3), np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)])
        assert np.abs(p_int - p).max() < 0.1


def test_vehicle_record_builds_a_model(tamar_missions):
    rec = tamar_missions[1].manifest.extra["simulation"]["vehicle"]
    model = HydroModel(alpha=rec["alpha"], beta=rec["beta"], gamma=rec["gamma"],
                       thrust_coefficient=rec["thrust_coefficient"])
    assert model.alpha == tuple(rec["alpha"])
    assert tamar_missions[2].manifest.extra["simulation"]["vehicle"] == rec   # one true vehicle


def test_same_seed_gives_byte_identical_files(tmp_path):
    a = write_mission(simulate_scenario("tamar-m1", level_run=5.0), tmp_path / "a")
    b = write_mission(simulate_scenario("tamar-m1", level_run=5.0), tmp_path / "b")
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir()) and "imu.csv" in names
    match, mismatch, errors = filecmp.cmpfiles(a, b, names, shallow=False)
    assert mismatch == [] and errors == []
    c = simulate_scenario("tamar-m1", seed=99, level_run=5.0)
    assert not np.array_equal(c.imu["fx"], load_mission(a).imu["fx"])


@pytest.mark.parametrize("name, overrides", [
    ("trevallyn-id", {"time_scale": 0.1}),
    ("trevallyn-val", {"time_scale": 0.1}),
    ("ohau-lawnmower", {"n_runs": 3, "run_duration": 30.0}),
    ("bluewater-500", {"seabed_depth": 60.0, "level_run": 10.0}),
    ("bluewater-1h", {"seabed_depth": 40.0, "duration": 400.0, "imu": {"rate_hz": 25.0}}),
])
def test_every_scenario_writes_a_valid_mission(tmp_path, name, overrides):
    mission = simulate_scenario(name, **overrides)
    loaded = load_mission(write_mission(mission, tmp_path / name))
    assert loaded.has("truth") and loaded.has("current_truth")
    sim = loaded.manifest.extra["simulation"]
    assert sim["scenario"] == name and sim["seed"] == SCENARIOS[name].default_seed
    assert 450.0 <= loaded.controls["rpm"].min() and loaded.controls["rpm"].max() <= 975.0
    if name == "bluewater-1h":
        assert "t" in loaded.current_truth       # the tide: long form
    if name.startswith("trevallyn"):
        assert np.all(loaded.dvl["valid"] == 1)   # bottom lock throughout
        assert loaded.manifest.extra["sensors"]["dvl"]["rate_hz"] == 5.0
    if name == "ohau-lawnmower":
        segs = loaded.manifest.extra["segments"]
        assert [s["name"] for s in segs] == ["run1", "run2", "run3"]
        alpha = sim["vehicle"]["alpha"]
        assert alpha[9] == pytest.approx(-1.0225, abs=0.01) and alpha[10] == pytest.approx(-1.892, abs=0.01)


def test_ohau_true_vehicle_stays_in_the_fitted_range():
    m = simulate_scenario("ohau-lawnmower", n_runs=2, run_duration=60.0, imu={"rate_hz": 10.0})
    tr = m.truth
    speed = np.hypot(tr["vn"], tr["ve"])
    assert 1.7 < np.median(speed) < 2.4
    alt = m.dvl["altitude"][m.dvl["valid"] == 1]
    assert np.all(np.abs(alt - 8.0) < 3.0)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_datasets_load_and_carry_their_card(name):
    root = DATASETS_DIR / name
    if not root.exists():
        pytest.skip("datasets not generated (make datasets)")
    m = load_mission(root)
    card = (root / "CARD.md").read_text()
    seed = m.manifest.extra["simulation"]["seed"]
    assert f"auvgraph simulate {name} --out datasets/{name} --seed {seed}" in card
    if name.startswith("tamar"):
        k = int(name[-1])
        assert mean_flow_from_truth(m, TAMAR_TABLE[k][0]) == pytest.approx(TAMAR_TABLE[k][2], rel=0.1)


def mean_flow_from_truth(m, depth):
    ct = m.current_truth
    grid = ct["depth"] <= depth
    return float(np.mean(np.hypot(ct["cn"][grid], ct["ce"][grid])))


# --- the 6-DOF vehicle classes (auvgraph.sim.sixdof_scenarios) -------------------

SIXDOF_CLASSES = {"npsauv": (300.0, 1500.0), "delphin2": (100.0, 360.0)}
SIXDOF_KINDS = ("id", "val", "uniform", "shear", "opposed", "growing")


def test_sixdof_scenarios_are_registered():
    for cls in SIXDOF_CLASSES:
        for kind in SIXDOF_KINDS:
            assert f"{cls}-{kind}" in SCENARIOS
    with pytest.raises(TypeError, match="6-DOF class"):
        simulate_scenario("npsauv-uniform", vehicle_seed=3)


@pytest.mark.parametrize("cls", SIXDOF_CLASSES)
def test_sixdof_identification_run_is_locked_and_spans_the_class_rpm_range(tmp_path, cls):
    mission = simulate_scenario(f"{cls}-id", time_scale=0.3)
    loaded = load_mission(write_mission(mission, tmp_path / cls))
    lo, hi = SIXDOF_CLASSES[cls]
    rpm = loaded.controls["rpm"]
    assert rpm.min() == pytest.approx(lo, abs=0.05 * (hi - lo)) and rpm.max() == pytest.approx(hi, abs=1e-6)
    assert np.all(loaded.dvl["valid"] == 1)                      # bottom lock throughout
    assert [s["name"] for s in loaded.manifest.extra["segments"]] == ["yaw-zigzag", "pitch-zigzag", "rpm-steps"]
    sim = loaded.manifest.extra["simulation"]
    assert sim["vehicle"]["class"] == cls and sim["vehicle"]["rpm_range"] == [lo, hi]
    assert "Runge-Kutta 4" in sim["integrator"]["method"]
    yaw = np.degrees(np.ptp(np.unwrap(loaded.attitude["yaw"])))
    assert yaw > 20.0 and np.degrees(np.ptp(loaded.attitude["pitch"])) > 8.0


@pytest.mark.parametrize("name", ["npsauv-opposed", "delphin2-growing"])
def test_sixdof_descent_goes_from_gps_to_bottom_lock(tmp_path, name):
    mission = simulate_scenario(name, surface_run=40.0, level_run=20.0, adcp=None, imu={"rate_hz": 25.0})
    loaded = load_mission(write_mission(mission, tmp_path / name))
    seg = {s["name"]: s for s in loaded.manifest.extra["segments"]}
    assert loaded.gps.t.max() <= seg["descent"]["t0"] + 8.0 and len(loaded.gps) >= 30   # NPS: 4 s to 0.5 m
    valid = loaded.dvl["valid"] == 1
    assert not valid[loaded.dvl.t < seg["descent"]["t0"]].any()
    assert np.all(valid[loaded.dvl.t > seg["level"]["t0"]])
    cls = name.split("-")[0]
    lo, hi = SIXDOF_CLASSES[cls]
    assert lo <= loaded.controls["rpm"].min() and loaded.controls["rpm"].max() <= hi
    ct = loaded.current_truth
    if name.endswith("growing"):
        assert "t" in ct
        first, last = ct["t"] == ct["t"].min(), ct["t"] == ct["t"].max()
        assert np.hypot(ct["cn"][last], ct["ce"][last]).mean() > 3 * np.hypot(ct["cn"][first], ct["ce"][first]).mean()
    else:   # two opposed layers: the current reverses with depth
        top, bottom = ct.as_array("cn", "ce")[0], ct.as_array("cn", "ce")[-1]
        assert top @ bottom < -0.9 * (top @ top)


def test_sixdof_scenario_is_byte_identical_for_a_seed(tmp_path):
    a = write_mission(simulate_scenario("delphin2-val", time_scale=0.1), tmp_path / "a")
    b = write_mission(simulate_scenario("delphin2-val", time_scale=0.1), tmp_path / "b")
    names = sorted(p.name for p in a.iterdir())
    match, mismatch, errors = filecmp.cmpfiles(a, b, names, shallow=False)
    assert mismatch == [] and errors == [] and "imu.csv" in match
