"""Fault injection of auvgraph.sim.faults: each fault does what it says and records it."""

import math

import numpy as np
import pytest

from auvgraph.errors import MissionFormatError
from auvgraph.io.mission import load_mission, write_mission
from auvgraph.model.parameters import HydroModel
from auvgraph.sim import faults
from auvgraph.sim.scenarios import simulate_scenario
from auvgraph.sim.vehicle import rotation_nb, steady_surge


@pytest.fixture(scope="module")
def mission():
    return simulate_scenario("tamar-m3", level_run=10.0)


def _records(m):
    return m.manifest.extra["simulation"]["faults"]


def test_faults_compose_record_themselves_and_leave_the_input_alone(mission, tmp_path):
    rng = np.random.default_rng(0)
    m = faults.imu_gaps(mission, [(40.0, 3.0)])
    m = faults.gps_outliers(m, count=3, rng=rng)
    m = faults.stuck_depth(m, 45.0, 10.0)
    m = faults.rpm_dropout(m, 50.0, 5.0)
    m = faults.heading_jumps(m, [42.0, 60.0])
    m = faults.dvl_false_lock(m, 35.0, 50.0, rng)
    assert [r["fault"] for r in _records(m)] == ["imu_gaps", "gps_outliers", "stuck_depth",
                                                 "rpm_dropout", "heading_jumps", "dvl_false_lock"]
    assert _records(mission) == [] and len(mission.imu) > len(m.imu)
    loaded = load_mission(write_mission(m, tmp_path / "faulty"))   # still a valid mission
    assert len(_records(loaded)) == 6


def test_imu_gap_and_rpm_dropout_remove_rows(mission):
    m = faults.imu_gaps(mission, [(40.0, 3.0)])
    gap = np.diff(m.imu.t).max()
    assert gap == pytest.approx(3.0 + 0.01, abs=1e-6)
    assert _records(m)[0]["removed"] == 300
    m = faults.rpm_dropout(mission, 50.0, 5.0)
    assert not np.any((m.controls.t >= 50.0) & (m.controls.t < 55.0))


def test_gps_outliers_are_tens_of_metres(mission):
    m = faults.gps_outliers(mission, count=4, rng=np.random.default_rng(1), magnitude=30.0)
    jump = np.hypot(m.gps["north"] - mission.gps["north"], m.gps["east"] - mission.gps["east"])
    moved = jump > 1.0
    assert moved.sum() == 4 and np.all((jump[moved] > 20.0) & (jump[moved] < 40.0))
    np.testing.assert_array_equal(np.sort(m.gps.t[moved]), _records(m)[0]["t"])


def test_duplicated_imu_rows_are_dropped_and_noted_by_the_loader(mission, tmp_path):
    m = faults.duplicate_imu_timestamps(mission, count=2, rng=np.random.default_rng(2))
    assert len(m.imu) == len(mission.imu) + 2 and np.sum(np.diff(m.imu.t) == 0) == 2
    write_mission(m, tmp_path / "dup")
    loaded = load_mission(tmp_path / "dup")
    assert len(loaded.imu) == len(mission.imu)
    assert np.all(np.diff(loaded.imu.t) > 0)
    notes = [n for n in loaded.load_notes if n["stream"] == "imu"]
    assert notes and sum(n.get("rows", 1) for n in notes) == 2


def test_a_repeated_time_with_other_values_is_still_refused(mission, tmp_path):
    m = faults.duplicate_imu_timestamps(mission, count=1, rng=np.random.default_rng(2))
    dup = np.flatnonzero(np.diff(m.imu.t) == 0)[0] + 1
    m.imu["fx"][dup] += 0.5
    write_mission(m, tmp_path / "dup")
    with pytest.raises(MissionFormatError, match="imu.csv"):
        load_mission(tmp_path / "dup")


def test_stuck_depth_and_heading_jumps(mission):
    m = faults.stuck_depth(mission, 45.0, 10.0)
    sel = (m.depth.t >= 45.0) & (m.depth.t < 55.0)
    assert np.ptp(m.depth["depth"][sel]) == 0.0 and np.ptp(mission.depth["depth"][sel]) > 1.0
    m = faults.heading_jumps(mission, [42.0, 60.0])
    d = m.attitude["yaw"] - mission.attitude["yaw"]
    np.testing.assert_allclose(d[(m.attitude.t >= 42.0) & (m.attitude.t < 60.0)], 2 * math.pi)
    np.testing.assert_allclose(d[m.attitude.t >= 60.0], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.unwrap(m.attitude["yaw"]), mission.attitude["yaw"], atol=1e-9)


def test_dvl_false_lock_reports_water_relative_velocity(mission):
    m = faults.dvl_false_lock(mission, 35.0, 50.0, np.random.default_rng(3))
    sel = (m.dvl.t >= 35.0) & (m.dvl.t < 50.0)
    assert np.all(m.dvl["valid"][sel] == 1) and np.all(mission.dvl["valid"][sel] == 0)
    # the false lock sees the water-relative velocity (the true vehicle's surge at 700 RPM,
    # within its pitch and the 4 mm/s DVL noise), not the velocity over ground
    rec = mission.manifest.extra["simulation"]["vehicle"]
    model = HydroModel(alpha=rec["alpha"], beta=rec["beta"], gamma=rec["gamma"],
                       thrust_coefficient=rec["thrust_coefficient"])
    fake = m.dvl.as_array("vx", "vy", "vz")[sel]
    tr = mission.truth
    eul = np.column_stack([np.interp(m.dvl.t[sel], tr.t, tr[c]) for c in ("roll", "pitch", "yaw")])
    v = np.column_stack([np.interp(m.dvl.t[sel], tr.t, tr[c]) for c in ("vn", "ve", "vd")])
    over_ground = np.einsum("kji,kj->ki", rotation_nb(eul), v)
    assert np.abs(fake[:, 0] - over_ground[:, 0]).mean() > 0.1      # 0.3 m/s current
    surge = np.array([steady_surge(model, 700.0, p) for p in eul[:, 1]])
    assert np.abs(fake[:, 0] - surge).max() < 0.02


def test_a_fault_needs_its_stream():
    m = simulate_scenario("trevallyn-id", time_scale=0.05)
    with pytest.raises(ValueError, match="gps"):
        faults.gps_outliers(m, count=1, rng=np.random.default_rng(0))
