"""IMU factors: on-manifold preintegration, bias random walk, IMU outlier gates.

Preintegration (Forster et al. 2017, as implemented by gtsam.ImuFactor) sums the
specific force f̃ (body axes, m/s²) and angular rate ω̃ (body axes, rad/s) between
keyframes k0 and k1 into ΔR, Δv, Δp; the factor's 9-dim error, in GTSAM's
order [rotation, position, velocity] and sign (preintegrated minus state-implied,
checked in tests/test_factors_imu.py), is to first order

    e = [ −Log(ΔR(b)ᵀ R_0ᵀ R_1),
          Δp(b) − R_0ᵀ (p_1 − p_0 − v_0 Δt − ½ g Δt²),
          Δv(b) − R_0ᵀ (v_1 − v_0 − g Δt) ]

with NED gravity g = [0, 0, +9.81] m/s² (so a vehicle at rest measures
f̃ = [0, 0, −9.81]) and the bias b = B(k0) entering to first order.
The thesis (§5.3, block 3) fuses INS accelerations in a 4-state Kalman filter;
here the same accelerations drive the ImuFactor between keyframes.

The bias is a random walk: b_1 − b_0 ~ N(0, σ_rw² Δt), σ_rw the bias
random-walk density.

Outliers (thesis §5.3.3, block 2): 2–25 % of the INS acceleration samples were
spikes; :func:`or_gate` is the thesis' gate, :func:`hampel_gate` a robust
alternative that wins on spike-laden data (see tests/test_factors_imu.py).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from statistics import NormalDist

import gtsam
import numpy as np

from .keys import B, V, X

GRAVITY = 9.81


@dataclass(frozen=True)
class ImuNoise:
    """IMU noise densities (continuous-time) and the prior on the initial bias.

    accel_noise_density : m/s²/√Hz, white noise on the specific force.
    gyro_noise_density  : rad/s/√Hz, white noise on the angular rate.
    accel_bias_rw       : m/s³/√Hz, accelerometer bias random walk.
    gyro_bias_rw        : rad/s²/√Hz, gyro bias random walk.
    accel_bias_sigma    : m/s², 1-σ of the prior on the initial accelerometer bias.
    gyro_bias_sigma     : rad/s, 1-σ of the prior on the initial gyro bias.
    integration_sigma   : 1-σ (m/s per √s) of the preintegration's position
                          integration noise; 1e-8 made GTSAM's systems
                          indeterminate, 1e-6 and above were fine.

    Defaults are of the order of a navigation-grade INS such as the Kearfott T24
    (thesis Table 2.1 gives attitude and rate accuracies, not densities).
    """

    accel_noise_density: float = 1e-3
    gyro_noise_density: float = 1e-5
    accel_bias_rw: float = 1e-5
    gyro_bias_rw: float = 1e-7
    accel_bias_sigma: float = 1e-2
    gyro_bias_sigma: float = 1e-4
    integration_sigma: float = 1e-3


def preintegration_params(noise: ImuNoise, gravity: float = GRAVITY) -> gtsam.PreintegrationParams:
    """GTSAM preintegration parameters for a NED navigation frame (g = [0, 0, +gravity]).

    Covariances are σ² I from the noise densities of ``noise`` (per unit time, as
    GTSAM expects); no Coriolis term (the descent lasts minutes, Earth rate
    7.3e-5 rad/s is below the gyro noise integrated over it).
    """
    params = gtsam.PreintegrationParams.MakeSharedD(float(gravity))
    eye = np.eye(3)
    params.setAccelerometerCovariance(noise.accel_noise_density ** 2 * eye)
    params.setGyroscopeCovariance(noise.gyro_noise_density ** 2 * eye)
    params.setIntegrationCovariance(noise.integration_sigma ** 2 * eye)
    return params


def preintegrate(params: gtsam.PreintegrationParams, bias: gtsam.imuBias.ConstantBias,
                 specific_force: np.ndarray, angular_rate: np.ndarray,
                 dt: np.ndarray) -> gtsam.PreintegratedImuMeasurements:
    """Preintegrate IMU samples (body axes) between two keyframes.

    ``specific_force`` (N, 3) m/s², ``angular_rate`` (N, 3) rad/s and ``dt`` (N,) s:
    sample i is held over dt[i]. One C++ ``integrateMeasurement`` call per sample
    (about 11 µs each: 2.2 s for 200 000 samples, GTSAM-NOTES.md; 1.1 µs here).
    """
    n = len(np.asarray(specific_force).reshape(-1, 3))
    return preintegrate_intervals(params, bias, specific_force, angular_rate,
                                  np.broadcast_to(np.asarray(dt, dtype=float), (n,)), [0, n])[0]


def preintegrate_intervals(params, bias: gtsam.imuBias.ConstantBias, specific_force: np.ndarray,
                           angular_rate: np.ndarray, dt: np.ndarray, start) -> list:
    """Preintegrate consecutive intervals of IMU samples: interval i holds samples
    ``start[i]:start[i+1]`` (as :func:`preintegrate`); ``params`` one
    PreintegrationParams or one per interval. The arrays are checked and turned into
    the rows GTSAM takes once for all intervals.

    GTSAM's Python API integrates one sample per call: the C++
    ``PreintegratedImuMeasurements::integrateMeasurements`` (many samples, in matrix
    columns) is not wrapped in gtsam 4.3, nor is any other batched form. So the calls
    are driven by map() over prepared rows, without a Python loop body (10-15 % less
    than a for loop, same result).
    """
    f = np.ascontiguousarray(specific_force, dtype=float).reshape(-1, 3)
    w = np.ascontiguousarray(angular_rate, dtype=float).reshape(-1, 3)
    dts = np.asarray(dt, dtype=float).reshape(-1)
    if len(w) != len(f) or len(dts) != len(f):
        raise ValueError("specific_force, angular_rate and dt must have the same number of samples")
    if np.any(dts <= 0):
        raise ValueError("IMU sample intervals dt must be positive")
    start = [int(i) for i in start]
    if start[0] != 0 or start[-1] != len(f) or any(b < a for a, b in zip(start, start[1:])):
        raise ValueError("start must rise from 0 to the number of samples")
    per_interval = isinstance(params, (list, tuple))
    f_rows, w_rows, dt_list = list(f), list(w), dts.tolist()
    pims = []
    for i in range(len(start) - 1):
        a, b = start[i], start[i + 1]
        pim = gtsam.PreintegratedImuMeasurements(params[i] if per_interval else params, bias)
        deque(map(pim.integrateMeasurement, f_rows[a:b], w_rows[a:b], dt_list[a:b]), maxlen=0)
        pims.append(pim)
    return pims


def imu_factor(k0: int, k1: int, pim: gtsam.PreintegratedImuMeasurements) -> gtsam.ImuFactor:
    """ImuFactor(X(k0), V(k0), X(k1), V(k1), B(k0)): the preintegrated motion between keyframes."""
    return gtsam.ImuFactor(X(k0), V(k0), X(k1), V(k1), B(k0), pim)


def _bias_sigmas(accel: float, gyro: float) -> np.ndarray:
    # ConstantBias tangent vector is [accelerometer(3), gyroscope(3)].
    return np.array([accel] * 3 + [gyro] * 3, dtype=float)


def bias_random_walk_factor(k0: int, k1: int, dt: float, noise: ImuNoise) -> gtsam.BetweenFactorConstantBias:
    """B(k1) − B(k0) = 0 with σ = σ_rw √Δt per axis (accelerometer then gyro).

    The bias is a Wiener process: over Δt its increment has variance σ_rw² Δt.
    """
    if dt <= 0:
        raise ValueError("keyframe interval dt must be positive")
    sigmas = _bias_sigmas(noise.accel_bias_rw, noise.gyro_bias_rw) * np.sqrt(float(dt))
    return gtsam.BetweenFactorConstantBias(B(k0), B(k1), gtsam.imuBias.ConstantBias(),
                                           gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def bias_prior_factor(k: int, noise: ImuNoise,
                      bias: gtsam.imuBias.ConstantBias | None = None) -> gtsam.PriorFactorConstantBias:
    """Prior B(k) ~ N(bias, diag(σ_a², σ_a², σ_a², σ_g², σ_g², σ_g²)); bias defaults to zero."""
    sigmas = _bias_sigmas(noise.accel_bias_sigma, noise.gyro_bias_sigma)
    return gtsam.PriorFactorConstantBias(B(k), gtsam.imuBias.ConstantBias() if bias is None else bias,
                                         gtsam.noiseModel.Diagonal.Sigmas(sigmas))


# ---------------------------------------------------------------------------
# IMU outlier gates
# ---------------------------------------------------------------------------

def or_gate(specific_force: np.ndarray, threshold: float = 0.25, axes=(0, 1),
            reference: str = "held", max_hold: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The thesis' Outlier Rejection (OR) filter (§5.3.3, Figure 5.3 block 2).

    Reading of the thesis: the filter "evaluates the reasonableness of the
    difference between two immediate INS acceleration measurements in x and y";
    if the difference exceeds the threshold (0.25 m/s², ten times the mean
    fluctuation of 0.025 m/s² between 25 Hz samples) "the time step is neglected.
    That is, no change in vehicle acceleration will be assumed during that time
    step." So, per axis in ``axes`` (body x and y, as in the thesis), sample i is
    rejected when |a_i − a_held| > threshold on any checked axis, where a_held is
    the last accepted sample; a rejected sample is replaced by a_held on all
    three axes (the whole time step is neglected). A neglected sample is no
    longer a measurement, so the next one is compared with the held value, not
    with the spike (otherwise a spike would also reject the sample after it).
    The first sample is accepted.

    Known weakness of the rule, kept on purpose: a genuine step larger than the
    threshold is held forever, and so is an accepted spike (two spikes in a row
    within the threshold of each other) until a later sample comes within the
    threshold of it; ``max_hold`` (samples, default None = thesis) re-accepts
    after that many consecutive rejections.

    ``reference="previous"`` is the other literal reading ("the variation of the
    acceleration within 0.04 seconds"): sample i is rejected when it differs from
    the raw sample i − 1 by more than the threshold, whatever happened to i − 1;
    it cannot lock out, but it also rejects the clean sample after each spike.
    Fully vectorised.

    Returns (clean (N, 3), rejected (N,) bool).
    """
    a = np.asarray(specific_force, dtype=float).reshape(-1, 3)
    n = len(a)
    rejected = np.zeros(n, dtype=bool)
    if n == 0:
        return a.copy(), rejected
    axes = tuple(int(i) for i in axes)
    step = np.abs(np.diff(a[:, axes], axis=0)) if n > 1 else np.zeros((0, len(axes)))
    # While the last accepted sample is the previous sample (no hold active), the
    # test is on raw consecutive differences: vectorised. Only from a rejection
    # until the next acceptance is the comparison with the held value needed.
    jumps = np.flatnonzero(np.any(step > threshold, axis=1)) + 1
    if reference == "previous":
        rejected[jumps] = True
        return _hold_last_accepted(a, rejected), rejected
    if reference != "held":
        raise ValueError(f"reference must be 'held' or 'previous', not {reference!r}")
    cols = a[:, axes]
    limit = n if max_hold is None else int(max_hold)
    i_next = 0  # first index not yet decided by the sequential part
    for i in jumps.tolist():
        if i < i_next:
            continue
        j = _first_within(cols, cols[i - 1], threshold, i, min(n, i + limit))
        rejected[i:j] = True
        i_next = j + 1
    return _hold_last_accepted(a, rejected), rejected


def _hold_last_accepted(a: np.ndarray, rejected: np.ndarray) -> np.ndarray:
    """Replace each rejected row of ``a`` by the last accepted row before it (forward fill)."""
    last_good = np.where(~rejected, np.arange(len(a)), 0)
    np.maximum.accumulate(last_good, out=last_good)
    return a[last_good]


def _first_within(cols: np.ndarray, held: np.ndarray, threshold: float, start: int, stop: int) -> int:
    """First index j in [start, stop) with |cols[j] − held| ≤ threshold on every axis, else stop.

    Searched in blocks that double in size, so a short spike costs one small
    array operation and a long lock-out costs O(log) of them.
    """
    block = 8
    j = start
    while j < stop:
        end = min(stop, j + block)
        ok = np.flatnonzero(np.all(np.abs(cols[j:end] - held) <= threshold, axis=1))
        if ok.size:
            return j + int(ok[0])
        j = end
        block *= 2
    return stop


def hampel_gate(specific_force: np.ndarray, window: int = 51, n_sigmas: float = 3.0,
                axes=(0, 1, 2), min_scale: float = 1e-6, scale_quantile: float = 0.5,
                fill: str = "median") -> tuple[np.ndarray, np.ndarray]:
    """Hampel identifier: reject samples far from the running median, in units of a robust running scale.

    For each axis and a centred window of ``window`` samples (odd; at 25 Hz the
    default spans 2 s), the local level is the median m_i and the local scale is

        s_i = Q_q(|a_j − m_i|) / Φ⁻¹((1 + q) / 2),   q = ``scale_quantile``,

    the q-quantile of the absolute deviations in the window, scaled to equal σ for
    Gaussian noise (q = 0.5 is the classical MAD, s = 1.4826 · MAD). Sample i is
    rejected when |a_i − m_i| > n_sigmas · s_i on any axis in ``axes``.

    What the lower quartile (q = 0.25, ``GraphConfig.imu_gate_scale_quantile``) buys
    over the MAD (the default, the classical identifier): the scale breaks
    down when more than 1 − q of the window are spikes, so the MAD breaks at 50 %
    and the quartile at 75 %. With 30 % spikes (issue 16's deep descents, 100 Hz,
    a 51-sample window) a window holds a majority of spikes about once in a
    thousand; the MAD then jumps to the spikes' own size and lets whole spikes
    through: measured on gavia-deep-opposed (53 600 samples, 30 % spikes of σ 4
    m/s²) 5 spikes above 0.3 m/s² passed with the MAD, 0 with the quartile. The
    median level itself has a 50 % breakdown point (for spikes of random sign it
    stays near the clean level well beyond that). The price of the quartile: its
    estimate from one window is noisier, and next to a genuine step the samples of
    the other side are flagged, so it needs a floor on the threshold (the graph's
    ``imu_gate_floor_mps2``, 0.1 m/s²) and the interpolating fill, which makes a
    wrongly rejected clean sample cost almost nothing.

    Rejected samples are replaced by ``fill``:

    * ``"interpolate"``: the whole sample (a spike spoils every axis), by linear
      interpolation, in sample index, between
      the nearest accepted samples before and after (the nearest one at the ends).
      The window median lags a signal that curves within the window: at the
      pitch-over of gavia-deep-opposed (surge acceleration −1.1 m/s² changing
      within 0.5 s) median-filled samples were up to 2.7 m/s² off and the
      gated record's 10 s means up to 0.011 m/s² off; interpolated, 0.0009
      (the white noise's own 10 s mean is ~0.0005).
    * ``"median"`` (the default here and the graph's): the flagged axis only, by its window median
      (the classical identifier).

    Why it is principled where the OR gate is not: the level and scale stay
    correct while most samples in a window are clean; the threshold is relative
    to the noise actually present rather than a fixed 0.25 m/s²; the test uses no
    sample-to-sample difference, so it neither rejects the clean sample after a
    spike nor locks out after a genuine step (a step is the median's own level
    within half a window). ``min_scale`` (m/s²) keeps a noise-free signal from
    flagging rounding differences.

    Computed by :func:`factors.hampel.running_median_flags` (compiled): one pass per axis
    over the column with its edges reflected, the window kept sorted; the scale only where
    the deviation exceeds the floor n_sigmas · ``min_scale`` (below it no scale can flag
    the sample; bluewater-1h: 8 % of the samples), which gives the flags of a scale
    computed at every sample. The gated axes must be finite (the loaders and the
    navigator drop non-finite IMU rows): a non-finite sample there is a ValueError.
    """
    if not 0.0 < scale_quantile < 1.0:
        raise ValueError(f"scale_quantile must be in (0, 1), not {scale_quantile!r}")
    if fill not in ("interpolate", "median"):
        raise ValueError(f"fill must be 'interpolate' or 'median', not {fill!r}")
    a = np.asarray(specific_force, dtype=float).reshape(-1, 3)
    n = len(a)
    if not np.isfinite(a[:, list(axes)]).all():
        raise ValueError("hampel_gate needs finite specific force on the gated axes")
    if window % 2 == 0:
        window += 1
    clean = a.copy()
    flagged = np.zeros((n, 3), dtype=bool)
    if n == 0:
        return clean, np.zeros(0, dtype=bool)
    rank = int(round(scale_quantile * (window - 1)))
    to_sigma = 1.0 / NormalDist().inv_cdf(0.5 + 0.5 * scale_quantile)
    from .hampel import running_median_flags  # (Numba: imported where it is used)

    medians = np.empty((n, 3))
    floor = n_sigmas * min_scale
    for axis in axes:
        col = np.array(a[:, axis], order="C")   # writable: one compiled signature
        medians_axis, flags_axis = np.empty(n), np.empty(n, dtype=bool)
        running_median_flags(col, int(window), rank, to_sigma, float(n_sigmas), float(min_scale), float(floor),
                             medians_axis, flags_axis)
        medians[:, axis], flagged[:, axis] = medians_axis, flags_axis
    rejected = flagged.any(axis=1)
    if not rejected.any():
        return clean, rejected
    good = np.flatnonzero(~rejected)
    bad = np.flatnonzero(rejected)
    for axis in range(3):
        if fill == "interpolate" and good.size:
            clean[bad, axis] = np.interp(bad, good, a[good, axis])
        elif axis in axes:   # the classical identifier: the flagged axis only, at its window median
            hit = flagged[:, axis]
            clean[hit, axis] = medians[hit, axis]
    return clean, rejected
