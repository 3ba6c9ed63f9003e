"""Rerun recordings of one mission and its solutions.

:func:`write_recording` writes one ``.rrd`` file holding the mission's reference data
(truth track, true current profile, sensor validity) and, for every result, its
track, vehicle pose, position uncertainty, current profile and diagnostics. All
entities live on one timeline, ``mission_time`` (the mission clock, seconds); long
series go through ``send_columns`` in bulk, never one call per sample.

Entity tree (``<label>`` is the method name of a result, or the given label):

    world                                   ViewCoordinates RIGHT_HAND_Z_DOWN (NED)
    world/<label>/track                     LineStrips3D, static, the whole track
    world/<label>/vehicle                   Transform3D over time (position, attitude)
    world/<label>/vehicle/body              Boxes3D + Arrows3D, static: hull and heading, body axes
    world/<label>/uncertainty               AnyValues keyframe_t, keyframe_index
    world/<label>/uncertainty/sigma1|sigma2 Ellipsoids3D, static, 1-σ and 2-σ at keyframes
    world/<label>/uncertainty/now           Ellipsoids3D over time, 2-σ at the vehicle
    world/<label>/currents                  Arrows3D, static, current per layer
    world/truth/track, world/truth/vehicle, world/truth/currents
    world/gps                               Points3D, static, surface fixes
    plots/velocity/<label>/vn|ve|vd         Scalars (and .../truth/...)
    plots/position_error/<label>            horizontal error against truth
    plots/current/<label>/cn|ce             current at the vehicle's depth
    currents/<label>/cn|ce|..._band         LineStrips2D: profile, depth downward
    diagnostics/imu/fx, diagnostics/imu_outliers/<label>
    diagnostics/dvl/valid, diagnostics/dvl/altitude, diagnostics/water_track/valid
    diagnostics/residuals/<label>/<factor_type>

The recording id is derived from the mission name (:func:`recording_id_for`), so
the recordings of several results of one mission merge into one recording when
opened together (``auvgraph view``).
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
from scipy.spatial.transform import Rotation

from auvgraph.frames import interpolate_euler
from auvgraph.io.results import Result
from auvgraph.io.tables import Mission, Table
from auvgraph.viz.blueprint import TIMELINE, TRUTH_LABEL, default_blueprint

APPLICATION_ID = "auvgraph"

#: Most ellipsoids drawn per solution and sigma level.
MAX_ELLIPSOIDS = 500
#: Arrow length in the 3-D view per m/s of current (metres per m/s).
CURRENT_ARROW_SCALE = 10.0
#: Horizontal scale of the 2-D current panel: units per m/s (100: centimetres per second).
CURRENT_PANEL_SCALE = 100.0
#: Gavia hull half-sizes in body axes (2.7 m long, 0.2 m diameter), metres.
HULL_HALF_SIZES = (1.35, 0.1, 0.1)
#: Length of the arrow drawn ahead of the nose along body x, metres.
HEADING_ARROW_M = 2.0

TRUTH_COLOR = (230, 230, 230)
PALETTE = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
    (148, 103, 189), (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207),
)
#: Entity-path prefixes followed by a solution label (see the module docstring).
LABELLED_PREFIXES = (
    ("world",), ("plots", "velocity"), ("plots", "current"), ("plots", "position_error"),
    ("currents",), ("diagnostics", "imu_outliers"), ("diagnostics", "residuals"),
)
_NAMESPACE = uuid.UUID("5d0c3e1a-6a0e-4f55-9a43-8c3b2b8f2f10")


@dataclass
class RecordingContents:
    """What :func:`write_recording` logged: labels, entity paths, ellipsoid keyframes."""

    path: Path
    recording_id: str
    labels: list[str]
    entities: list[str] = field(default_factory=list)
    keyframes: dict[str, np.ndarray] = field(default_factory=dict)  # label -> row indices


def recording_id_for(mission_name: str) -> str:
    """A recording id that depends only on the mission name (UUID version 5)."""
    return str(uuid.uuid5(_NAMESPACE, f"auvgraph-mission:{mission_name}"))


def entity_label(text: str) -> str:
    """``text`` made safe as one entity-path part (letters, digits, ``_ - .``)."""
    cleaned = re.sub(r"[^A-Za-z0-9_.\-]+", "_", str(text)).strip("_")
    return cleaned or "result"


def result_labels(results: Sequence[Result], labels: Sequence[str] | None = None) -> list[str]:
    """Entity labels of ``results``: the given labels, else the method names, made unique."""
    if labels is not None and len(labels) != len(results):
        raise ValueError(f"{len(labels)} labels for {len(results)} results")
    raw = list(labels) if labels is not None else [r.method or f"result{i}" for i, r in enumerate(results)]
    out: list[str] = []
    for name in raw:
        base = entity_label(name)
        if base == TRUTH_LABEL:
            base = "truth_estimate"
        candidate, n = base, 2
        while candidate in out:
            candidate, n = f"{base}_{n}", n + 1
        out.append(candidate)
    return out


def relabel_entity_path(path: str, old: str, new: str) -> str:
    """``path`` with the solution label ``old`` replaced by ``new`` (other paths unchanged)."""
    parts = path.strip("/").split("/")
    for prefix in LABELLED_PREFIXES:
        n = len(prefix)
        if tuple(parts[:n]) == prefix and len(parts) > n and parts[n] == old:
            return "/" + "/".join([*prefix, new, *parts[n + 1:]])
    return "/" + "/".join(parts)


def relabel_recording(src: str | Path, dst: str | Path, old: str, new: str) -> Path:
    """Copy the recording ``src`` to ``dst`` with the solution ``old`` renamed ``new``.

    Only the recording store is copied (same application and recording id); the
    default blueprint is not, so open the copy with a blueprint for the new label.
    """
    from rerun.chunk import LazyChunkStream, RrdReader

    reader = RrdReader(src)
    (store,) = reader.recordings()
    chunks = (c if relabel_entity_path(str(c.entity_path), old, new) == str(c.entity_path)
              else c.with_entity_path(relabel_entity_path(str(c.entity_path), old, new))
              for c in reader.stream(store=store).to_chunks())
    LazyChunkStream.from_iter(chunks).write_rrd(dst, application_id=store.application_id,
                                                recording_id=store.recording_id)
    return Path(dst)


def label_color(index: int) -> tuple[int, int, int]:
    return PALETTE[index % len(PALETTE)]


# --- small pure functions -------------------------------------------------------------

def body_to_ned_quaternions(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of the body-to-NED rotation R = Rz(yaw) Ry(pitch) Rx(roll).

    The attitude is Z-Y-X Euler, NED to body (conventions); Rerun's Transform3D maps
    child (body axes) into parent (NED) space, which is this R.
    """
    angles = np.column_stack([yaw, pitch, roll])
    return Rotation.from_euler("ZYX", angles).as_quat()


def interpolate_attitude(attitude: Table, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw at times ``t``; yaw is unwrapped before interpolation."""
    euler = interpolate_euler(attitude.t, attitude["roll"], attitude["pitch"], attitude["yaw"], t)
    return euler[:, 0], euler[:, 1], euler[:, 2]


def keyframe_indices(valid: np.ndarray, max_count: int = MAX_ELLIPSOIDS) -> np.ndarray:
    """At most ``max_count`` evenly spread row indices among the rows where ``valid``."""
    rows = np.flatnonzero(valid)
    if len(rows) <= max_count:
        return rows
    pick = np.unique(np.round(np.linspace(0, len(rows) - 1, max_count)).astype(int))
    return rows[pick]


def ellipsoids_from_covariance(cov: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Half-sizes and orientation (x, y, z, w) of the k-σ ellipsoids of (N, 3, 3) covariances.

    With cov = V diag(λ) Vᵀ, the k-σ surface xᵀ cov⁻¹ x = k² has semi-axes k·√λᵢ along
    the eigenvectors; V is made a proper rotation (det +1) before conversion.
    """
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
    eigvals, eigvecs = np.linalg.eigh(cov)
    flip = np.linalg.det(eigvecs) < 0
    eigvecs[flip, :, 2] *= -1.0
    half_sizes = k * np.sqrt(np.clip(eigvals, 0.0, None))
    return half_sizes, Rotation.from_matrix(eigvecs).as_quat()


def depth_profile_at(depth_grid: np.ndarray, values: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """A current profile (values on ``depth_grid``) sampled at ``depth`` (held at the ends)."""
    order = np.argsort(depth_grid)
    return np.interp(depth, depth_grid[order], values[order])


def true_profile(current_truth: Table) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depths and (cn, ce) of the true profile; a time-varying one is averaged over time."""
    depth, cn, ce = current_truth["depth"], current_truth["cn"], current_truth["ce"]
    if "t" not in current_truth:
        return depth, cn, ce
    levels, inverse = np.unique(depth, return_inverse=True)
    count = np.bincount(inverse)
    return (levels, np.bincount(inverse, cn) / count, np.bincount(inverse, ce) / count)


def track_positions(table: Table) -> np.ndarray:
    return table.as_array("north", "east", "down")


def positions_near_depth(positions: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Horizontal position of the track where its depth is nearest each ``depth``, placed
    at that depth (NED). Rows with NaN are ignored; sorting keeps memory O(N + L)."""
    track = positions[np.isfinite(positions).all(axis=1)]
    out = np.zeros((len(depth), 3))
    out[:, 2] = depth
    if len(track) == 0:
        return out
    order = np.argsort(track[:, 2], kind="stable")
    sorted_down = track[order, 2]
    right = np.clip(np.searchsorted(sorted_down, depth), 0, len(track) - 1)
    left = np.clip(right - 1, 0, len(track) - 1)
    pick = np.where(np.abs(sorted_down[left] - depth) <= np.abs(sorted_down[right] - depth), left, right)
    out[:, :2] = track[order[pick], :2]
    return out


# --- logging ----------------------------------------------------------------------------

def _times(t: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=float))]


class _Writer:
    """Logs into one RecordingStream and remembers the entity paths it used."""

    def __init__(self, rec: rr.RecordingStream):
        self.rec = rec
        self.entities: list[str] = []

    def static(self, path: str, *archetypes) -> None:
        for archetype in archetypes:
            self.rec.log(path, archetype, static=True)
        self._seen(path)

    def series(self, path: str, t: np.ndarray, values: np.ndarray, name: str,
               color: tuple[int, int, int], points: bool = False) -> None:
        """A scalar time series; ``points`` draws markers instead of a line."""
        finite = np.isfinite(values)
        if not finite.any():
            return
        style = (rr.SeriesPoints(colors=[color], names=[name], marker_sizes=[3.0]) if points
                 else rr.SeriesLines(colors=[color], names=[name], widths=[1.5]))
        self.rec.log(path, style, static=True)
        self.rec.send_columns(path, indexes=_times(t[finite]),
                              columns=rr.Scalars.columns(scalars=values[finite]))
        self._seen(path)

    def columns(self, path: str, t: np.ndarray, columns) -> None:
        self.rec.send_columns(path, indexes=_times(t), columns=columns)
        self._seen(path)

    def _seen(self, path: str) -> None:
        if path not in self.entities:
            self.entities.append(path)


def _log_track(w: _Writer, label: str, t: np.ndarray, positions: np.ndarray,
               attitude: Table | None, color: tuple[int, int, int]) -> None:
    finite = np.isfinite(positions).all(axis=1)  # a method may leave rows undetermined (NaN)
    if not finite.any():
        return
    t, positions = t[finite], positions[finite]
    w.static(f"world/{label}/track", rr.LineStrips3D([positions], colors=[color], radii=[0.05],
                                                     labels=[label]))
    if attitude is not None and len(attitude) > 0:
        quats = body_to_ned_quaternions(*interpolate_attitude(attitude, t))
    else:
        quats = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    w.columns(f"world/{label}/vehicle", t, rr.Transform3D.columns(translation=positions, quaternion=quats))
    w.static(f"world/{label}/vehicle/body",
             rr.Boxes3D(half_sizes=[HULL_HALF_SIZES], colors=[color], labels=[label]),
             rr.Arrows3D(vectors=[[HEADING_ARROW_M, 0.0, 0.0]], origins=[[HULL_HALF_SIZES[0], 0.0, 0.0]],
                         colors=[color], radii=[0.05]))


def _log_uncertainty(w: _Writer, label: str, result: Result, positions: np.ndarray,
                     color: tuple[int, int, int]) -> np.ndarray:
    traj = result.trajectory
    sigmas = traj.as_array("sigma_north", "sigma_east", "sigma_down")
    cov = result.diagnostics.get("position_cov")
    use_cov = cov is not None and np.shape(cov) == (len(traj), 3, 3)
    if use_cov:
        cov = np.asarray(cov, dtype=float)
        valid = np.isfinite(cov).all(axis=(1, 2))
    else:
        valid = np.isfinite(sigmas).all(axis=1)
    valid &= np.isfinite(positions).all(axis=1)
    rows = keyframe_indices(valid)
    if len(rows) == 0:
        return rows
    w.static(f"world/{label}/uncertainty",
             rr.AnyValues(keyframe_t=traj.t[rows], keyframe_index=rows.astype(float)))
    for k in (1, 2):
        if use_cov:
            half_sizes, quats = ellipsoids_from_covariance(cov[rows], float(k))
        else:
            half_sizes, quats = k * sigmas[rows], None
        alpha = 160 if k == 1 else 70
        w.static(f"world/{label}/uncertainty/sigma{k}",
                 rr.Ellipsoids3D(half_sizes=half_sizes, centers=positions[rows], quaternions=quats,
                                 colors=[(*color, alpha)], line_radii=[0.01]))
    # The 2-σ ellipsoid at the vehicle, over time (one per trajectory row with sigmas).
    now = valid if use_cov else np.isfinite(sigmas).all(axis=1) & np.isfinite(positions).all(axis=1)
    if use_cov:
        half_sizes, quats = ellipsoids_from_covariance(cov[now], 2.0)
    else:
        half_sizes, quats = 2.0 * sigmas[now], np.tile([0.0, 0.0, 0.0, 1.0], (int(now.sum()), 1))
    w.static(f"world/{label}/uncertainty/now", rr.Ellipsoids3D.from_fields(colors=[(*color, 200)],
                                                                           line_radii=[0.02]))
    w.columns(f"world/{label}/uncertainty/now", traj.t[now],
              rr.Ellipsoids3D.columns(half_sizes=half_sizes, centers=positions[now], quaternions=quats))
    return rows


def _log_current_profile(w: _Writer, label: str, depth: np.ndarray, cn: np.ndarray, ce: np.ndarray,
                         positions: np.ndarray, color: tuple[int, int, int],
                         sigma_cn: np.ndarray | None = None, sigma_ce: np.ndarray | None = None) -> None:
    finite = np.isfinite(depth) & np.isfinite(cn) & np.isfinite(ce)
    if not finite.any():
        return
    depth, cn, ce = depth[finite], cn[finite], ce[finite]
    if len(positions):
        origins = positions_near_depth(positions, depth)
        vectors = CURRENT_ARROW_SCALE * np.column_stack([cn, ce, np.zeros_like(cn)])
        w.static(f"world/{label}/currents", rr.Arrows3D(vectors=vectors, origins=origins, colors=[color],
                                                        radii=[0.04]))
    order = np.argsort(depth)
    d = depth[order]
    s = CURRENT_PANEL_SCALE
    for name, values, sigma in (("cn", cn[order], sigma_cn), ("ce", ce[order], sigma_ce)):
        shade = color if name == "cn" else tuple(int(0.6 * c) for c in color)
        w.static(f"currents/{label}/{name}",
                 rr.LineStrips2D([np.column_stack([s * values, d])], colors=[shade], radii=[0.15],
                                 labels=[f"{label} {name}"]))
        if sigma is not None:
            band = sigma[finite][order]
            ok = np.isfinite(band)
            if ok.any():
                strips = [np.column_stack([s * (values[ok] + sign * 2.0 * band[ok]), d[ok]]) for sign in (-1, 1)]
                w.static(f"currents/{label}/{name}_2sigma",
                         rr.LineStrips2D(strips, colors=[(*shade, 90)], radii=[0.05]))


def _log_velocities(w: _Writer, label: str, table: Table, color: tuple[int, int, int]) -> None:
    for comp in ("vn", "ve", "vd"):
        if comp in table:
            w.series(f"plots/velocity/{label}/{comp}", table.t, table[comp], f"{label} {comp}", color)


def _log_result(w: _Writer, label: str, result: Result, mission: Mission,
                color: tuple[int, int, int]) -> np.ndarray:
    _log_status(w, label, result)
    traj = result.trajectory
    if len(traj) == 0:
        return np.zeros(0, dtype=int)
    t = traj.t
    positions = track_positions(traj)
    attitude = mission.streams.get("attitude")
    _log_track(w, label, t, positions, attitude, color)
    rows = _log_uncertainty(w, label, result, positions, color)
    _log_velocities(w, label, traj, color)

    cur = result.currents
    if len(cur) > 0:
        _log_current_profile(w, label, cur["depth"], cur["cn"], cur["ce"], positions, color,
                             cur["sigma_cn"], cur["sigma_ce"])
        for comp in ("cn", "ce"):
            at_vehicle = depth_profile_at(cur["depth"], cur[comp], positions[:, 2])
            w.series(f"plots/current/{label}/{comp}", t, at_vehicle, f"{label} {comp}", color)

    if mission.has("truth") and len(mission.truth) > 1:
        truth = mission.truth
        tn = np.interp(t, truth.t, truth["north"])
        te = np.interp(t, truth.t, truth["east"])
        inside = (t >= truth.t[0]) & (t <= truth.t[-1])
        error = np.where(inside, np.hypot(positions[:, 0] - tn, positions[:, 1] - te), np.nan)
        w.series(f"plots/position_error/{label}", t, error, f"{label} horizontal error", color)

    diag = result.diagnostics
    outliers = np.asarray(diag.get("imu_outliers_t", ()), dtype=float).ravel()
    if len(outliers) and mission.has("imu") and len(mission.imu):
        fx_at = np.interp(outliers, mission.imu.t, mission.imu["fx"])
        w.series(f"diagnostics/imu_outliers/{label}", outliers, fx_at, f"{label} IMU outliers", color,
                 points=True)
    for factor_type, (rt, rv) in dict(diag.get("residuals", {})).items():
        w.series(f"diagnostics/residuals/{label}/{entity_label(factor_type)}",
                 np.asarray(rt, dtype=float), np.asarray(rv, dtype=float),
                 f"{label} {factor_type}", color, points=True)
    return rows


#: Rerun text-log level of each verdict status.
STATUS_LEVELS = {"ok": "INFO", "suspect": "WARN", "failed": "ERROR"}


def _log_status(w: _Writer, label: str, result: Result) -> None:
    """The solution's verdict (summary ``status`` and ``reasons``) as a static text log, ``status/<label>``."""
    status = result.summary.get("status")
    if status is None:
        return
    level = getattr(rr.TextLogLevel, STATUS_LEVELS.get(status, "WARN"))
    lines = [f"{label}: {status}"] + [f"{r.get('level')}: {r.get('code')}: {r.get('message')}"
                                      for r in result.summary.get("reasons", [])]
    w.static(f"status/{entity_label(label)}", rr.TextLog("\n".join(lines), level=level))


def _log_mission(w: _Writer, mission: Mission) -> None:
    """The reference data: truth track and profile, GPS fixes, sensor validity, IMU."""
    if mission.has("truth") and len(mission.truth):
        truth = mission.truth
        positions = track_positions(truth)
        _log_track(w, TRUTH_LABEL, truth.t, positions, truth if "roll" in truth else None, TRUTH_COLOR)
        _log_velocities(w, TRUTH_LABEL, truth, TRUTH_COLOR)
    else:
        truth, positions = None, np.zeros((0, 3))
    if mission.has("current_truth") and len(mission.current_truth):
        depth, cn, ce = true_profile(mission.current_truth)
        _log_current_profile(w, TRUTH_LABEL, depth, cn, ce, positions, TRUTH_COLOR)
        if truth is not None:
            for comp, values in (("cn", cn), ("ce", ce)):
                w.series(f"plots/current/{TRUTH_LABEL}/{comp}", truth.t,
                         depth_profile_at(depth, values, positions[:, 2]), f"truth {comp}", TRUTH_COLOR)
    if mission.has("gps") and len(mission.gps):
        gps = mission.gps
        fixes = np.column_stack([gps["north"], gps["east"], np.zeros(len(gps))])
        w.static("world/gps", rr.Points3D(fixes, radii=[0.3], colors=[(255, 215, 0)]))
    if mission.has("imu") and len(mission.imu):
        w.series("diagnostics/imu/fx", mission.imu.t, mission.imu["fx"], "IMU fx (body)", (120, 120, 120))
    if mission.has("dvl") and len(mission.dvl):
        dvl = mission.dvl
        w.series("diagnostics/dvl/valid", dvl.t, dvl["valid"], "DVL bottom lock", (0, 200, 120))
        w.series("diagnostics/dvl/altitude", dvl.t, dvl["altitude"], "DVL altitude", (0, 120, 200))
    if mission.has("water_track") and len(mission.water_track):
        wt = mission.water_track
        w.series("diagnostics/water_track/valid", wt.t, wt["valid"], "water track valid", (200, 120, 0))


def write_recording(path: str | Path, mission: Mission, results: Sequence[Result],
                    labels: Sequence[str] | None = None) -> RecordingContents:
    """Write the Rerun recording of ``mission`` and its ``results`` to ``path`` (.rrd).

    Uses its own ``rr.RecordingStream`` (no global state, nothing spawned), with the
    recording id of :func:`recording_id_for` and the default blueprint of
    :func:`auvgraph.viz.blueprint.default_blueprint`. ``labels`` name the results'
    entities (default: their method names). Returns what was logged.
    """
    path = Path(path)
    names = result_labels(results, labels)
    rid = recording_id_for(mission.name)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=rid, send_properties=False)
    blueprint = default_blueprint(names, truth=mission.has("truth"))
    rec.save(path, default_blueprint=blueprint)
    contents = RecordingContents(path=path, recording_id=rid, labels=names)
    try:
        w = _Writer(rec)
        w.static("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN)
        _log_mission(w, mission)
        for i, (label, result) in enumerate(zip(names, results)):
            contents.keyframes[label] = _log_result(w, label, result, mission, label_color(i))
        contents.entities = list(w.entities)
        rec.flush()
    finally:
        rec.disconnect()  # closes the file and writes its footer
    return contents
