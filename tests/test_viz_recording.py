"""Rerun recordings (auvgraph.viz.recording), read back through Rerun's own RrdReader."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from auvgraph.io.results import Result  # noqa: E402
from auvgraph.io.tables import Manifest, Mission, Origin, Table  # noqa: E402
from auvgraph.viz import recording as rec  # noqa: E402

RERUN = Path(sys.executable).with_name("rerun")
F32 = dict(rtol=2e-6, atol=1e-6)  # Rerun stores positions and sizes as float32


# --- hand-made mission and results --------------------------------------------------------

def make_mission(n: int = 150, name: str = "viz-test") -> Mission:
    t = 0.1 * np.arange(n)
    zeros = np.zeros(n)
    truth = Table.from_arrays("truth", t=t, north=1.5 * t, east=0.3 * t, down=0.5 * t,
                              vn=zeros + 1.5, ve=zeros + 0.3, vd=zeros + 0.5,
                              roll=zeros, pitch=zeros - 0.3, yaw=zeros + 0.2)
    attitude = Table.from_arrays("attitude", t=t, roll=zeros, pitch=zeros - 0.3, yaw=zeros + 0.2)
    ti = 0.01 * np.arange(10 * n)
    imu = Table.from_arrays("imu", t=ti, fx=np.sin(ti), fy=0 * ti, fz=0 * ti - 9.81, wx=0 * ti, wy=0 * ti, wz=0 * ti)
    depth = Table.from_arrays("depth", t=t, depth=0.5 * t)
    k = n // 5
    dvl = Table.from_arrays("dvl", t=t[::5][:k], vx=np.ones(k), vy=np.zeros(k), vz=np.zeros(k),
                            altitude=np.linspace(40, 20, k), valid=(np.arange(k) > k // 2).astype(float))
    cd = np.linspace(0.0, 8.0, 9)
    current_truth = Table.from_arrays("current_truth", depth=cd, cn=0.1 + 0.02 * cd, ce=np.full(9, -0.05), cd=np.zeros(9))
    manifest = Manifest(name=name, streams={}, origin=Origin(-41.2167, 146.9))
    return Mission(manifest, {"truth": truth, "attitude": attitude, "imu": imu, "depth": depth,
                              "dvl": dvl, "current_truth": current_truth})


def make_result(mission: Mission, method: str, seed: int, *, cov: bool = False,
                diagnostics: bool = True, n: int | None = None) -> Result:
    rng = np.random.default_rng(seed)
    tr = mission.truth
    m = len(tr) if n is None else n
    t = 0.1 * np.arange(m)
    sig = np.column_stack([np.linspace(0.5, 3.0, m), np.linspace(0.6, 3.6, m), np.full(m, 0.05)])
    traj = Table.from_arrays(
        "trajectory", t=t, north=1.5 * t + rng.normal(0, 0.5, m), east=0.3 * t + rng.normal(0, 0.5, m),
        down=0.5 * t, vn=np.full(m, 1.51), ve=np.full(m, 0.3), vd=np.full(m, 0.5),
        sigma_north=sig[:, 0], sigma_east=sig[:, 1], sigma_down=sig[:, 2])
    cd = np.arange(0.5, 8.0, 1.0)
    currents = Table.from_arrays("currents", depth=cd, cn=0.11 + 0.02 * cd, ce=np.full(len(cd), -0.04),
                                 sigma_cn=np.full(len(cd), 0.02), sigma_ce=np.full(len(cd), 0.03))
    diag: dict = {}
    if diagnostics:
        diag = {"imu_outliers_t": np.array([1.0, 2.5, 7.0]),
                "residuals": {"imu": (t, np.abs(rng.normal(size=m))), "depth": (t[::3], np.abs(rng.normal(size=len(t[::3]))))}}
    if cov:
        c = np.zeros((m, 3, 3))
        c[:, [0, 1, 2], [0, 1, 2]] = sig ** 2
        c[:, 0, 1] = c[:, 1, 0] = 0.4 * sig[:, 0] * sig[:, 1]
        diag["position_cov"] = c
    return Result(traj, currents, {"method": method, "mission": mission.name}, diagnostics=diag)


# --- reading back ---------------------------------------------------------------------------

def read_entities(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> column name -> values (rows of all chunks, in file order), RowId dropped."""
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        entity = str(chunk.entity_path).lstrip("/")
        cols = out.setdefault(entity, {})
        for name in batch.schema.names:
            if name == "rerun.controls.RowId":
                continue
            column = batch.column(name)
            if name == rec.TIMELINE:
                values = (np.asarray(column.cast("int64")) * 1e-9).tolist()
            else:
                values = column.to_pylist()
            cols.setdefault(name, []).extend(values)
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory, verify_recording):
    mission = make_mission()
    results = [make_result(mission, "graph", 1), make_result(mission, "thesis", 2, cov=True)]
    path = tmp_path_factory.mktemp("rrd") / "recording.rrd"
    contents = rec.write_recording(path, mission, results)
    verify_recording(path)
    return mission, results, path, contents, read_entities(path)


def test_entity_paths_and_ned_coordinates(written):
    _, _, path, contents, ent = written
    assert contents.labels == ["graph", "thesis"]
    expected = {"world", "world/truth/track", "world/truth/currents", "plots/velocity/truth/vn",
                "diagnostics/dvl/valid", "diagnostics/imu/fx"}
    for label in contents.labels:
        expected |= {f"world/{label}/track", f"world/{label}/vehicle", f"world/{label}/vehicle/body",
                     f"world/{label}/uncertainty", f"world/{label}/uncertainty/sigma1",
                     f"world/{label}/uncertainty/sigma2", f"world/{label}/currents",
                     f"plots/velocity/{label}/vn", f"plots/velocity/{label}/ve", f"plots/velocity/{label}/vd",
                     f"plots/position_error/{label}", f"diagnostics/imu_outliers/{label}",
                     f"diagnostics/residuals/{label}/imu", f"currents/{label}/cn"}
    assert expected <= set(ent)
    assert set(contents.entities) == set(ent)  # what it reports is what is in the file
    # RIGHT_HAND_Z_DOWN is stored as the axis directions (Right, Back, Down) = (3, 6, 2):
    # right-handed with z down, as NED.
    assert ent["world"]["ViewCoordinates:xyz"] == [[[3, 6, 2]]]
    reader = RrdReader(path)
    (store,) = reader.recordings()
    assert store.application_id == "auvgraph" and store.recording_id == contents.recording_id
    assert len(reader.blueprints()) == 1  # the default blueprint travels with the file


def test_track_and_vehicle_pose_per_row(written):
    mission, results, _, _, ent = written
    for label, result in zip(("graph", "thesis"), results):
        traj = result.trajectory
        positions = traj.as_array("north", "east", "down")
        (strip,) = ent[f"world/{label}/track"]["LineStrips3D:strips"][0]
        np.testing.assert_allclose(strip, positions, **F32)
        vehicle = ent[f"world/{label}/vehicle"]
        np.testing.assert_allclose(vehicle[rec.TIMELINE], traj.t, atol=1e-9)
        translations = np.array([row[0] for row in vehicle["Transform3D:translation"]])
        np.testing.assert_allclose(translations, positions, **F32)
        # attitude yaw 0.2, pitch -0.3: body x axis in NED from the logged quaternion
        q = np.array(vehicle["Transform3D:quaternion"][5][0])
        forward = Rotation.from_quat(q).apply([1.0, 0.0, 0.0])
        expected = [np.cos(-0.3) * np.cos(0.2), np.cos(-0.3) * np.sin(0.2), -np.sin(-0.3)]
        np.testing.assert_allclose(forward, expected, atol=1e-6)
    np.testing.assert_allclose(ent["plots/velocity/graph/vn"]["Scalars:scalars"], [[1.51]] * len(results[0].trajectory))
    np.testing.assert_allclose(np.ravel(ent["plots/velocity/truth/vn"]["Scalars:scalars"]), mission.truth["vn"])


def test_ellipsoids_are_k_sigma_at_recorded_keyframes(written):
    _, results, _, contents, ent = written
    traj = results[0].trajectory
    rows = contents.keyframes["graph"]
    assert len(rows) == len(traj)  # 150 rows: below the 500 cap, every keyframe drawn
    np.testing.assert_allclose(ent["world/graph/uncertainty"]["keyframe_t"][0], traj.t[rows])
    sigmas = traj.as_array("sigma_north", "sigma_east", "sigma_down")[rows]
    positions = traj.as_array("north", "east", "down")[rows]
    for k in (1, 2):
        ell = ent[f"world/graph/uncertainty/sigma{k}"]
        half_sizes = np.array(ell["Ellipsoids3D:half_sizes"][0])
        assert half_sizes.shape == (len(rows), 3)
        np.testing.assert_allclose(half_sizes, k * sigmas, **F32)
        np.testing.assert_allclose(np.array(ell["Ellipsoids3D:centers"][0]), positions, **F32)
    now = ent["world/graph/uncertainty/now"]  # the moving 2-σ ellipsoid: one row per trajectory row
    np.testing.assert_allclose(now[rec.TIMELINE], traj.t, atol=1e-9)
    moving = np.array([row[0] for row in now["Ellipsoids3D:half_sizes"] if row])
    np.testing.assert_allclose(moving, 2 * traj.as_array("sigma_north", "sigma_east", "sigma_down"), **F32)


def test_ellipsoids_from_full_covariance_reproduce_it(written):
    _, results, _, contents, ent = written
    cov = results[1].diagnostics["position_cov"][contents.keyframes["thesis"]]
    for k in (1, 2):
        ell = ent[f"world/thesis/uncertainty/sigma{k}"]
        h = np.array(ell["Ellipsoids3D:half_sizes"][0])
        R = Rotation.from_quat(np.array(ell["Ellipsoids3D:quaternions"][0])).as_matrix()
        rebuilt = R @ (h[:, :, None] ** 2 * np.eye(3)) @ np.swapaxes(R, 1, 2)
        np.testing.assert_allclose(rebuilt, k ** 2 * cov, rtol=1e-5, atol=1e-6 * k ** 2 * cov.max())


def test_current_arrows_and_diagnostics(written):
    mission, results, _, _, ent = written
    cur = results[0].currents
    arrows = ent["world/graph/currents"]
    vectors = np.array(arrows["Arrows3D:vectors"][0])
    origins = np.array(arrows["Arrows3D:origins"][0])
    np.testing.assert_allclose(vectors[:, :2] / rec.CURRENT_ARROW_SCALE, cur.as_array("cn", "ce"), **F32)
    np.testing.assert_allclose(origins[:, 2], cur["depth"], **F32)  # drawn at their depths
    ct = mission.current_truth
    np.testing.assert_allclose(np.array(ent["world/truth/currents"]["Arrows3D:vectors"][0])[:, 0],
                               rec.CURRENT_ARROW_SCALE * ct["cn"], **F32)
    outliers = ent["diagnostics/imu_outliers/graph"]
    np.testing.assert_allclose(outliers[rec.TIMELINE], [1.0, 2.5, 7.0], atol=1e-9)
    np.testing.assert_allclose(np.ravel(outliers["Scalars:scalars"]), np.sin([1.0, 2.5, 7.0]), atol=1e-9)
    np.testing.assert_allclose(np.ravel(ent["diagnostics/dvl/valid"]["Scalars:scalars"]), mission.dvl["valid"])
    depth_res = results[0].diagnostics["residuals"]["depth"]
    np.testing.assert_allclose(np.ravel(ent["diagnostics/residuals/graph/depth"]["Scalars:scalars"]), depth_res[1])


def test_subsampled_to_at_most_500_ellipsoids_and_nan_rows_skipped(tmp_path):
    mission = make_mission(n=40)
    result = make_result(mission, "graph", 3, n=1300, diagnostics=False)
    result.trajectory.columns["sigma_east"][100:200] = np.nan
    contents = rec.write_recording(tmp_path / "r.rrd", mission, [result])
    rows = contents.keyframes["graph"]
    assert 450 <= len(rows) <= rec.MAX_ELLIPSOIDS
    assert rows[0] == 0 and rows[-1] == 1299
    assert not np.any((rows >= 100) & (rows < 200))
    ent = read_entities(tmp_path / "r.rrd")
    assert len(ent["world/graph/uncertainty/sigma1"]["Ellipsoids3D:half_sizes"][0]) == len(rows)
    assert len(ent["world/graph/vehicle"][rec.TIMELINE]) == 1300  # every row's pose


def test_without_sigmas_currents_or_diagnostics(tmp_path):
    mission = make_mission(n=30)
    result = make_result(mission, "unaided", 4, diagnostics=False)
    for c in ("sigma_north", "sigma_east", "sigma_down"):
        result.trajectory.columns[c][:] = np.nan
    result.currents = Table.from_arrays("currents", depth=[], cn=[], ce=[], sigma_cn=[], sigma_ce=[])
    contents = rec.write_recording(tmp_path / "r.rrd", mission, [result])
    ent = read_entities(tmp_path / "r.rrd")
    assert "world/unaided/track" in ent and "world/unaided/uncertainty/sigma1" not in ent
    assert "world/unaided/currents" not in ent and len(contents.keyframes["unaided"]) == 0


def test_nan_rows_are_left_out_of_track_and_pose(tmp_path):
    mission = make_mission(n=30)
    result = make_result(mission, "dvl", 5, diagnostics=False)
    result.trajectory.columns["north"][[3, 4]] = np.nan
    rec.write_recording(tmp_path / "r.rrd", mission, [result])
    ent = read_entities(tmp_path / "r.rrd")
    (strip,) = ent["world/dvl/track"]["LineStrips3D:strips"][0]
    assert len(strip) == 28 and np.isfinite(strip).all()
    assert len(ent["world/dvl/vehicle"][rec.TIMELINE]) == 28


def test_same_inputs_same_content_and_id(tmp_path):
    mission = make_mission(n=60)
    results = [make_result(mission, "graph", 1, cov=True)]
    a = rec.write_recording(tmp_path / "a.rrd", mission, results)
    b = rec.write_recording(tmp_path / "b.rrd", mission, [make_result(mission, "graph", 1, cov=True)])
    assert a.recording_id == b.recording_id == rec.recording_id_for("viz-test")
    assert rec.recording_id_for("other") != a.recording_id
    assert read_entities(tmp_path / "a.rrd") == read_entities(tmp_path / "b.rrd")
    changed = make_result(mission, "graph", 1, cov=True)
    changed.trajectory.columns["north"][10] += 1.0
    rec.write_recording(tmp_path / "c.rrd", mission, [changed])
    assert read_entities(tmp_path / "a.rrd") != read_entities(tmp_path / "c.rrd")


@pytest.mark.skipif(not RERUN.is_file() and shutil.which("rerun") is None, reason="rerun CLI not installed")
def test_rerun_cli_verifies_and_compares(tmp_path):
    binary = str(RERUN) if RERUN.is_file() else shutil.which("rerun")
    mission = make_mission(n=50)
    for name in ("a", "b"):
        rec.write_recording(tmp_path / f"{name}.rrd", mission, [make_result(mission, "graph", 1)])
    verify = subprocess.run([binary, "rrd", "verify", str(tmp_path / "a.rrd")], capture_output=True, timeout=60)
    assert verify.returncode == 0, verify.stderr.decode()[-500:]
    assert "1 file verified" in verify.stderr.decode()  # a non-recording is skipped with exit 0
    compare = subprocess.run([binary, "rrd", "compare", "--unordered", str(tmp_path / "a.rrd"),
                              str(tmp_path / "b.rrd")], capture_output=True, timeout=60)
    assert compare.returncode == 0, compare.stderr.decode()[-500:]


def test_labels_are_unique_and_safe():
    mission = make_mission(n=10)
    results = [make_result(mission, "graph", 1), make_result(mission, "graph", 2), make_result(mission, "truth", 3)]
    assert rec.result_labels(results) == ["graph", "graph_2", "truth_estimate"]
    assert rec.result_labels(results[:1], ["model aided/v2"]) == ["model_aided_v2"]
    with pytest.raises(ValueError):
        rec.result_labels(results, ["one"])


def test_current_arrows_sit_beside_the_track_at_their_depth():
    positions = np.array([[0.0, 0.0, 0.0], [10.0, 1.0, 5.0], [np.nan, 0.0, 7.0], [20.0, 2.0, 10.0]])
    out = rec.positions_near_depth(positions, np.array([-1.0, 4.0, 6.0, 9.0, 30.0]))
    np.testing.assert_array_equal(out[:, 2], [-1.0, 4.0, 6.0, 9.0, 30.0])
    np.testing.assert_array_equal(out[:, :2], [[0, 0], [10, 1], [10, 1], [20, 2], [20, 2]])


def test_body_to_ned_quaternion_yaw_90_points_east():
    q = rec.body_to_ned_quaternions(np.array([0.0]), np.array([0.0]), np.array([np.pi / 2]))
    np.testing.assert_allclose(Rotation.from_quat(q).apply([1.0, 0.0, 0.0])[0], [0.0, 1.0, 0.0], atol=1e-12)
    q = rec.body_to_ned_quaternions(np.array([0.0]), np.array([0.3]), np.array([0.0]))  # nose up
    assert Rotation.from_quat(q).apply([1.0, 0.0, 0.0])[0][2] < 0  # forward points up (down < 0)


def test_smooth_cli_rrd_reads_back(tiny_mission, tmp_path, verify_recording):
    from auvgraph.cli.main import main

    assert main(["smooth", str(tiny_mission), "--out", str(tmp_path / "res"), "--method", "unaided", "--rrd"]) == 0
    verify_recording(tmp_path / "res" / "recording.rrd")
    ent = read_entities(tmp_path / "res" / "recording.rrd")
    assert {"world", "world/unaided/track", "world/unaided/vehicle", "world/truth/track"} <= set(ent)
