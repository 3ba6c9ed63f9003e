"""A result (FORMAT.md "Results of a solution") as a ROS 2 MCAP bag, for RViz and Foxglove.

Topics (docs/import.md, "Results as a bag"):

- ``/auvgraph/odometry`` — ``nav_msgs/msg/Odometry`` per trajectory row. REP-103 /
  REP-105: ``header.frame_id = "map"`` (ENU about the mission origin: x east, y north,
  z up), ``child_frame_id = "base_link"`` (FLU). Position (east, north, −down); the
  pose covariance holds σ_east², σ_north², σ_down² (−1 where the method gives no
  sigma). With the mission, orientation is its attitude and the twist is the velocity
  in base_link axes; without it, orientation is the identity with variance
  :data:`UNKNOWN_VARIANCE` (not known) and the twist is the ENU velocity, which is
  the same thing for that nominal orientation. The twist covariance is −1 on its
  diagonal: results carry no velocity sigma.
- ``/auvgraph/current_profile`` — ``std_msgs/msg/Float64MultiArray``, the currents.csv
  rows exactly: dimensions ``layer`` × ``column`` with the column label
  ``"depth,cn,ce,sigma_cn,sigma_ce"`` (NED, m/s), stamped at the end of the trajectory.
- ``/auvgraph/currents`` — ``visualization_msgs/msg/MarkerArray``, one ARROW per layer
  in ``map`` from (0, 0, −depth) pointing along the current, :data:`ARROW_M_PER_MPS`
  metres per m/s, for viewing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from auvgraph.errors import MissionFormatError
from auvgraph.io.rosframes import BODY_TO_FRD, WORLD_TO_NED, ros_quaternion

UNKNOWN_VARIANCE = 1e9
ARROW_M_PER_MPS = 20.0
MAP_FRAME, BODY_FRAME = "map", "base_link"


def default_message(store, typename: str, **fields):
    """A message of ``typename`` with every field zero / empty, then ``fields`` set."""
    _, defs = store.fielddefs[typename]
    values = {}
    for name, (kind, spec) in defs:
        if name in fields:
            continue
        values[name] = _default_value(store, kind, spec)
    values.update(fields)
    return store.types[typename](**values)


def _default_value(store, kind, spec):
    kind = int(kind)  # rosbags' Nodetype: 1 base, 2 message, 3 array, 4 sequence
    if kind == 1:
        base = spec[0]
        return "" if base == "string" else (False if base == "bool" else 0)
    if kind == 2:
        return default_message(store, spec)
    if kind == 3:
        (sub_kind, sub_spec), length = spec
        if int(sub_kind) == 1 and sub_spec[0] not in ("string", "bool"):
            return np.zeros(length, dtype=_NUMPY.get(sub_spec[0], float))
        return [_default_value(store, sub_kind, sub_spec) for _ in range(length)]
    if kind == 4:
        (sub_kind, sub_spec), _ = spec
        if int(sub_kind) == 1 and sub_spec[0] not in ("string", "bool"):
            return np.zeros(0, dtype=_NUMPY.get(sub_spec[0], float))
        return []
    raise ValueError(f"unknown field kind {kind}")


_NUMPY = {"float64": np.float64, "float32": np.float32, "int8": np.int8, "uint8": np.uint8,
          "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
          "int64": np.int64, "uint64": np.uint64}


def export_result_bag(result_dir: str | Path, out: str | Path, mission=None, *,
                      epoch_ns: int = 0, overwrite: bool = False) -> Path:
    """Write the result directory ``result_dir`` as the MCAP file ``out`` (module docstring).

    ``mission`` (a loaded Mission) adds the orientation; ``epoch_ns`` is added to
    every time (the mission's ``import.time_zero_ns`` gives back the log's clock).
    Written beside ``out`` and renamed into place, so a failure leaves nothing.
    """
    import os
    import shutil
    import tempfile

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from auvgraph.frames import interpolate_euler, rotation_nb_from_euler
    from auvgraph.io.results import load_result

    out = Path(out)
    if out.suffix != ".mcap":
        raise MissionFormatError(out, "the output of export bag is an .mcap file")
    if os.path.lexists(out) and not overwrite:
        raise FileExistsError(f"{out} exists; choose another --out or pass --force")
    result = load_result(result_dir)
    traj = result.trajectory
    if len(traj) == 0:
        raise MissionFormatError(Path(result_dir) / "trajectory.csv", "has no rows to export")
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    t = traj.t
    ns = epoch_ns + np.round(t * 1e9).astype(np.int64)
    C_n = WORLD_TO_NED["ENU"]  # NED <-> ENU (its own inverse)
    C_b = BODY_TO_FRD["FLU"]
    pos = traj.as_array("north", "east", "down") @ C_n.T
    v_ned = traj.as_array("vn", "ve", "vd")
    var_pos = np.square(traj.as_array("sigma_east", "sigma_north", "sigma_down"))
    var_pos = np.where(np.isfinite(var_pos), var_pos, -1.0)
    if mission is not None:
        att = mission.streams["attitude"]
        R_nb = rotation_nb_from_euler(interpolate_euler(att.t, att["roll"], att["pitch"], att["yaw"], t))
        q = ros_quaternion(R_nb, "ENU", "FLU")
        v_twist = np.einsum("nkj,nk->nj", R_nb, v_ned) @ C_b.T  # C_FLU · R_bn · v_ned
        var_rot = np.full(3, 1e-4)
    else:
        q = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
        v_twist = v_ned @ C_n.T
        var_rot = np.full(3, UNKNOWN_VARIANCE)
    Point, Quat, V3 = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]

    def header(n):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(n // 10**9), nanosec=int(n % 10**9)),
                                        frame_id=MAP_FRAME)

    twist_cov = np.zeros(36)
    twist_cov[[0, 7, 14, 21, 28, 35]] = -1.0
    out.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        bagdir = tmpdir / "bag"
        with Writer(bagdir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            c_odom = writer.add_connection("/auvgraph/odometry", "nav_msgs/msg/Odometry", typestore=store)
            c_prof = writer.add_connection("/auvgraph/current_profile", "std_msgs/msg/Float64MultiArray", typestore=store)
            c_mark = writer.add_connection("/auvgraph/currents", "visualization_msgs/msg/MarkerArray", typestore=store)
            for k in range(len(t)):
                pose_cov = np.zeros(36)
                pose_cov[[0, 7, 14]] = var_pos[k]
                pose_cov[[21, 28, 35]] = var_rot
                p, qq, v = pos[k], q[k], v_twist[k]
                odom = T["nav_msgs/msg/Odometry"](
                    header=header(int(ns[k])), child_frame_id=BODY_FRAME,
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](position=Point(x=p[0], y=p[1], z=p[2]),
                                                         orientation=Quat(x=qq[0], y=qq[1], z=qq[2], w=qq[3])),
                        covariance=pose_cov),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](linear=V3(x=v[0], y=v[1], z=v[2]),
                                                           angular=V3(x=0.0, y=0.0, z=0.0)),
                        covariance=twist_cov))
                writer.write(c_odom, int(ns[k]), store.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
            cur = result.currents
            rows = cur.as_array("depth", "cn", "ce", "sigma_cn", "sigma_ce")
            dims = [T["std_msgs/msg/MultiArrayDimension"](label="layer", size=len(rows), stride=rows.size),
                    T["std_msgs/msg/MultiArrayDimension"](label="depth,cn,ce,sigma_cn,sigma_ce", size=5, stride=5)]
            profile = T["std_msgs/msg/Float64MultiArray"](
                layout=T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0), data=rows.ravel().astype(float))
            end = int(ns[-1])
            writer.write(c_prof, end, store.serialize_cdr(profile, "std_msgs/msg/Float64MultiArray"))
            markers = []
            for i, (depth, cn, ce) in enumerate(rows[:, :3].tolist()):
                start = Point(x=0.0, y=0.0, z=-depth)
                tip = Point(x=ce * ARROW_M_PER_MPS, y=cn * ARROW_M_PER_MPS, z=-depth)
                markers.append(default_message(
                    store, "visualization_msgs/msg/Marker", header=header(end), ns="auvgraph_currents", id=i,
                    type=0, action=0, points=[start, tip], scale=V3(x=0.05, y=0.15, z=0.2),
                    color=T["std_msgs/msg/ColorRGBA"](r=0.1, g=0.5, b=1.0, a=1.0),
                    pose=T["geometry_msgs/msg/Pose"](position=Point(x=0.0, y=0.0, z=0.0),
                                                     orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0))))
            array = T["visualization_msgs/msg/MarkerArray"](markers=markers)
            writer.write(c_mark, end, store.serialize_cdr(array, "visualization_msgs/msg/MarkerArray"))
        files = list(bagdir.glob("*.mcap"))
        os.replace(files[0], out)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return out
