"""IMU stream (``imu.csv``: t, fx, fy, fz, wx, wy, wz): preintegrated ImuFactors between keyframes.

Checks:

* outlier gate on the specific force (``GraphConfig.imu_gate``): the Hampel gate
  judges a sample against the median of a centred window of
  ``imu_gate_window_s``, so it decides with a fixed latency of half that window
  (0.25 s by default); the OR gate of the thesis compares consecutive samples
  (latency one sample). The Hampel gate interpolates a rejected sample between its
  accepted neighbours (``imu_gate_fill``); the OR gate holds the last accepted value.
* gaps: an interval longer than ``FaultChecks.imu_gap_s`` (and 10 median
  intervals of the samples so far) is bridged by a zero-acceleration segment with
  inflated noise (:func:`gap_bridge`); decided when the sample after the gap arrives.

Factors: ``bias_prior`` on the first bias, ``imu`` (GTSAM's ImuFactor, C++) per
keyframe interval, ``bias_walk`` where the bias block changes.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from auvgraph.graph.keyframes import rotations_at, split_imu
from auvgraph.graph.streams import median_of, runs
from factors import imu
from factors.keys import B, V, X

NAME = "imu"
COLUMNS = ("fx", "fy", "fz", "wx", "wy", "wz")


def noise(config) -> imu.ImuNoise:
    return imu.ImuNoise(
        accel_noise_density=config.accel_noise_density, gyro_noise_density=config.gyro_noise_density,
        accel_bias_rw=config.accel_bias_rw, gyro_bias_rw=config.gyro_bias_rw,
        accel_bias_sigma=config.accel_bias_sigma, gyro_bias_sigma=config.gyro_bias_sigma,
        integration_sigma=config.integration_sigma)


def gate_window(rate_hz: float, config) -> int:
    """Samples in the Hampel window (odd, at least 5)."""
    return max(5, int(round(config.imu_gate_window_s * rate_hz)) | 1)


def gate_latency_s(config) -> float:
    """How long after a sample the gate has decided on it (half the Hampel window)."""
    return 0.5 * config.imu_gate_window_s if config.imu_gate == "robust" else 0.0


def gate(specific_force: np.ndarray, rate_hz: float, config) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``config.imu_gate`` to the specific force: (clean (N,3), rejected (N,) bool)."""
    if config.imu_gate == "none":
        return specific_force, np.zeros(len(specific_force), bool)
    if config.imu_gate == "thesis":
        return imu.or_gate(specific_force, threshold=config.imu_gate_threshold, axes=config.imu_gate_or_axes)
    return imu.hampel_gate(specific_force, window=gate_window(rate_hz, config), n_sigmas=config.imu_gate_n_sigmas,
                           min_scale=config.imu_gate_floor_mps2 / config.imu_gate_n_sigmas,
                           scale_quantile=config.imu_gate_scale_quantile, fill=config.imu_gate_fill)


def gate_reports(t: np.ndarray, rejected: np.ndarray, config) -> list[dict]:
    return [{"stream": NAME, "t0": t0, "t1": t1, "reason": f"specific-force outlier ({config.imu_gate} gate)"}
            for t0, t1 in runs(t, rejected, 1.0)]  # spikes less than 1 s apart: one entry


def gaps(t_imu: np.ndarray, min_gap_s: float) -> np.ndarray:
    """(N,) bool: sample i is followed by a gap longer than ``min_gap_s`` (the last sample: False)."""
    t_imu = np.asarray(t_imu)
    out = np.zeros(max(len(t_imu), 1), bool)
    out[:len(t_imu) - 1] = t_imu[1:] - t_imu[:-1] > min_gap_s
    return out


def gap_limit(t_imu: np.ndarray, checks, rate: float | None = None) -> float:
    """The gap threshold (s): ``FaultChecks.imu_gap_s`` and 10 median intervals (``rate``: 1 / the
    median interval of ``t_imu``, when the caller has it)."""
    if rate is None:
        rate = 1.0 / median_of(np.diff(t_imu))
    return max(checks.imu_gap_s, 10.0 / rate)


def gap_reports(t_imu: np.ndarray, gap_after: np.ndarray, checks) -> list[dict]:
    return [{"stream": NAME, "t0": float(t_imu[i]), "t1": float(t_imu[i + 1]),
             "reason": f"IMU gap of {t_imu[i + 1] - t_imu[i]:.2f} s bridged by a zero-acceleration "
                       "segment (angular rate from the INS attitude, accelerometer noise "
                       f"{checks.gap_accel_noise_density:g} m/s/√s)"}
            for i in np.flatnonzero(gap_after)]


def gap_bridge(attitude, t0: np.ndarray, dt: np.ndarray, gravity: float) -> tuple[np.ndarray, np.ndarray]:
    """Synthetic IMU samples (N,3) specific force and (N,3) angular rate, body axes, for gap segments.

    Zero acceleration over each segment [t0, t0 + dt]: f_b = R_nbᵀ (0 − g) with
    g = [0, 0, gravity] NED, R_nb the INS attitude at the segment's middle; the
    angular rate is the attitude change, ω_b = log(R_nb(t0)ᵀ R_nb(t0 + dt)) / dt.
    ``attitude``: (t, roll, pitch, yaw) arrays.
    """
    ta, roll, pitch, yaw = attitude
    R0 = rotations_at(ta, roll, pitch, yaw, t0)
    R1 = rotations_at(ta, roll, pitch, yaw, t0 + dt)
    Rm = rotations_at(ta, roll, pitch, yaw, t0 + 0.5 * dt)
    f = np.einsum("kji,j->ki", Rm, np.array([0.0, 0.0, -gravity]))
    from scipy.spatial.transform import Rotation  # imported here: the solving path starts faster

    w = Rotation.from_matrix(np.einsum("kji,kjl->kil", R0, R1)).as_rotvec() / dt[:, None]
    return f, w


class Preintegration:
    """The preintegration parameters of the graph (normal and gap-bridging noise)."""

    def __init__(self, config, checks) -> None:
        self.noise = noise(config)
        self.params = imu.preintegration_params(self.noise, config.gravity)
        self.gap_params = imu.preintegration_params(dataclasses.replace(
            self.noise, accel_noise_density=max(self.noise.accel_noise_density, checks.gap_accel_noise_density),
            gyro_noise_density=max(self.noise.gyro_noise_density, checks.gap_gyro_noise_density)), config.gravity)
        self.gravity = config.gravity
        self.bias_block_s = config.bias_block_s


def emit_start(book, layout, pre: Preintegration) -> None:
    """The prior on the first bias state."""
    book.add(imu.bias_prior_factor(int(layout.bias_of_kf[0]), pre.noise), "bias_prior", layout.t_kf[0], 0)


def emit(book, layout, pre: Preintegration, t_imu: np.ndarray, f_clean: np.ndarray, w_raw: np.ndarray,
         gap_after: np.ndarray, k0: int, k1: int, pims: list) -> None:
    """ImuFactors (and bias walks) of the keyframe intervals k0→k0+1 … k1−1→k1.

    ``t_imu`` etc. are the (gated) samples from the last one at or before t_kf[k0]
    on; each sample is held until the next (zero-order hold, :func:`split_imu`).
    """
    t_kf = layout.t_kf[k0:k1 + 1]
    split = split_imu(t_imu, t_kf)
    f_seg, w_seg = f_clean[split.sample], w_raw[split.sample]
    gap_seg = gap_after[split.sample]
    # zero-length segments (a keyframe on a sample time) carry nothing; an interval is a gap
    # interval if any of its segments is
    if gap_seg.any():
        f_seg, w_seg = f_seg.copy(), w_seg.copy()
        seg_t0 = t_kf[0] + np.cumsum(split.dt) - split.dt
        f_seg[gap_seg], w_seg[gap_seg] = gap_bridge(layout.attitude, seg_t0[gap_seg], split.dt[gap_seg],
                                                    pre.gravity)
        counts = np.r_[0, np.cumsum(gap_seg)]
        in_gap = (counts[split.start[1:]] - counts[split.start[:-1]] > 0).tolist()
    else:
        in_gap = [False] * (len(t_kf) - 1)
    params = [pre.gap_params if g else pre.params for g in in_gap]
    if np.all(split.dt > 1e-9):   # (the common case: no keyframe on a sample time)
        made = imu.preintegrate_intervals(params, gtsam.imuBias.ConstantBias(), f_seg, w_seg, split.dt, split.start)
    else:
        kept = np.flatnonzero(split.dt > 1e-9)
        made = imu.preintegrate_intervals(params, gtsam.imuBias.ConstantBias(), f_seg[kept], w_seg[kept],
                                          split.dt[kept], np.searchsorted(kept, split.start))
    bias_of = layout.bias_of_kf[k0:k1 + 1].tolist()   # of these keyframes only (online: one interval)
    t_next = layout.t_kf[k0 + 1:k1 + 1].tolist()
    for i, pim in enumerate(made):
        k = k0 + i
        pims.append(pim)
        book.add(gtsam.ImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(bias_of[i]), pim), "imu", t_next[i], k + 1)
        b0, b1 = bias_of[i], bias_of[i + 1]
        if b1 != b0:
            dt_b = pre.bias_block_s if pre.bias_block_s > 0 else layout.t_kf[k + 1] - layout.t_kf[k]
            book.add(imu.bias_random_walk_factor(b0, b1, dt_b, pre.noise), "bias_walk", t_next[i], k + 1)
