"""The comparison localisation methods of thesis §5.4: the filter of §5.3.4 with other aiding.

Each is ``solve(mission, model, options) -> Result`` and differs from the others
only in the velocity that aids the INS in the filter of eqs 5.4–5.5 (frames, grid,
start state and integration: :mod:`auvgraph.baselines.common`):

``dvl``          DVL bottom track (σ = max(0.004 m/s, 0.2 % of speed), Table 5.1)
                 where valid, with the OR-gated INS: the thesis' reference
                 solution. Where the bottom track is invalid (mid-water) the
                 filter runs on the gated INS alone.
``water-track``  DVL water track (σ = 0.3 m/s, Table 2.1): the vehicle's velocity
                 relative to the water, used as if it were over ground, so the
                 current is ignored (§5.4.1.2).
``model-aided``  the calm-water model's water-relative velocity (block 1,
                 σ = the model's surge fit RMS, 0.13 m/s for the baseline) fused with
                 the OR-filtered INS: block 3 of Figure 5.3, the thesis' "OR
                 filtered model-aided INS"; with ``--imu-gate none`` it is the
                 "conventional model-aided INS" of §5.4.1.3. No current.
``unaided``      INS only (free inertial from the GPS start state).

Water-relative aiding (model, water track) is used as if it were over ground;
its σ is the sensor's or model's own accuracy by default. ``BaselineConfig.
sigma_current_prior`` adds an expected current speed in quadrature (the thesis
asks for "a higher weight" on the ground-relative INS, §5.3.2, without a value);
0 by default, so R is "from the sensors". Measured on the simulated Tamar
missions, 0.2–0.3 m/s lowers the model-aided and thesis errors and removes the
M4 fall-back of Algorithm 1 (see the report of the experiments). The filters'
σ_INS is the accelerometer's noise from the mission's ``sensors`` block, 0.025
m/s² without one (:func:`.common.config_for_mission`).

INS gating, from the thesis where it says, else the same gate as block 3:

* ``water-track``: raw INS. §5.4.1.2: the DVL water-track aided INS "is
  determined by fusing the velocity measurements from the DVL water-track mode
  with raw INS accelerations" (and again: "a compromised solution between the
  raw INS acceleration measurements ... and velocity measurements relative to
  the water column").
* ``unaided``: raw INS. §5.4.1.1: "Integration of uncertainties within raw INS
  measurements", its drift a function of "the number of outlier measurements
  present during the unaided period".
* ``model-aided``: OR-gated, the "OR filtered model-aided INS" of block 3
  (§5.3.3, §5.4.1.4); with ``imu_gate = "none"`` it is the "conventional
  model-aided INS" of §5.4.1.3, which the thesis fused with the raw INS.
* ``dvl``: OR-gated. The thesis does not say which INS its reference, the DVL
  bottom-track aided INS, fused (§5.3.4 only says the same fusion algorithm was
  used); where it is silent every filter that fuses the INS gets the gate of
  the pipeline's own filter. A reference that fuses the raw INS with the
  sensor σ_INS follows the simulated IMU's spikes (8 % of the samples, σ 4 m/s²)
  between pings: velocity RMS 0.060 m/s on tamar-m5 locked throughout, against
  0.019 m/s gated, with a bottom track good to 0.004 m/s.

``imu_gate = "thesis"`` turns the gate on for all, ``"none"`` off for all.

After bottom lock ``water-track`` and ``model-aided`` switch to the bottom track
where it is valid (:class:`BaselineConfig.dvl_after_lock`), so that all descent
methods differ only by their descent. None of these methods estimates a current:
their currents table has no rows.
"""

from __future__ import annotations

import numpy as np

from auvgraph.baselines.common import (
    BaselineConfig,
    DescentData,
    base_summary,
    config_for_mission,
    dvl_sigma,
    empty_currents,
    gate_for,
    model_sigma,
    model_velocity_ned,
    prepare_descent,
    run_filter,
    stream_velocity_ned,
    trajectory_table,
    water_relative_sigma,
)
from auvgraph.errors import InsufficientDataError
from auvgraph.io.results import Result


def bottom_track_aiding(mission, data: DescentData, config: BaselineConfig) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) NED horizontal bottom-track velocity (NaN where invalid) and its σ (N,)."""
    if not mission.has("dvl"):
        return np.full((len(data.t), 2), np.nan), np.full(len(data.t), np.nan)
    vel, valid = stream_velocity_ned(mission, "dvl", data)
    sigma = np.where(valid, dvl_sigma(config, vel), np.nan)
    return vel[:, :2], sigma


def with_bottom_lock(mission, data: DescentData, config: BaselineConfig,
                     aiding: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Replace the aiding by the bottom track where it is valid after bottom lock."""
    if not config.dvl_after_lock or data.t_lock is None:
        return aiding, sigma
    dvl, dvl_sig = bottom_track_aiding(mission, data, config)
    use = (data.t >= data.t_lock) & np.isfinite(dvl_sig)
    aiding = aiding.copy()
    sigma = np.array(np.broadcast_to(sigma, (len(data.t),)), dtype=float)
    aiding[use] = dvl[use]
    sigma[use] = dvl_sig[use]
    return aiding, sigma


def _result(method: str, mission, data: DescentData, config: BaselineConfig,
            velocity: np.ndarray, extra: dict | None = None) -> Result:
    return Result(trajectory=trajectory_table(data, config, velocity), currents=empty_currents(),
                  summary=base_summary(method, mission, data, extra, config),
                  diagnostics={"imu_outliers_t": data.t[data.rejected]})


def solve_dvl(mission, model, options, config: BaselineConfig | None = None) -> Result:
    """DVL bottom-track aided INS (the reference), OR-gated INS; INS alone where the bottom track is invalid."""
    config = config_for_mission(mission, config)
    if not mission.has("dvl"):
        raise InsufficientDataError(f"mission {mission.name} has no dvl.csv for the dvl method")
    data = prepare_descent(mission, config, or_gate=gate_for(options, True))
    aiding, sigma = bottom_track_aiding(mission, data, config)
    velocity = run_filter(data, config, aiding, sigma)
    return _result("dvl", mission, data, config, velocity,
                   {"aided_fraction": float(np.mean(np.isfinite(sigma)))})


def solve_water_track(mission, model, options, config: BaselineConfig | None = None) -> Result:
    """DVL water-track aided INS: the water-relative velocity as if over ground (current ignored)."""
    config = config_for_mission(mission, config)
    if not mission.has("water_track"):
        raise InsufficientDataError(
            f"mission {mission.name} has no water_track.csv for the water-track method")
    data = prepare_descent(mission, config, or_gate=gate_for(options, False))
    vel, valid = stream_velocity_ned(mission, "water_track", data)
    sigma = np.where(valid, water_relative_sigma(config.sigma_water_track, config), np.nan)
    aiding, sigma = with_bottom_lock(mission, data, config, vel[:, :2], sigma)
    velocity = run_filter(data, config, aiding, sigma)
    return _result("water-track", mission, data, config, velocity,
                   {"aided_fraction": float(np.mean(valid))})


def solve_model_aided(mission, model, options, config: BaselineConfig | None = None) -> Result:
    """Model-aided INS (block 3 of Figure 5.3): calm-water model velocity, no current, OR-gated INS."""
    config = config_for_mission(mission, config)
    data = prepare_descent(mission, config, or_gate=gate_for(options, True))
    aiding = model_velocity_ned(mission, model, data)[:, :2]
    aiding, sigma = with_bottom_lock(mission, data, config, aiding,
                                     np.full(len(data.t), water_relative_sigma(model_sigma(model, config), config)))
    velocity = run_filter(data, config, aiding, sigma)
    return _result("model-aided", mission, data, config, velocity)


def solve_unaided(mission, model, options, config: BaselineConfig | None = None) -> Result:
    """Unaided INS from the GPS start state (free inertial mode)."""
    config = config_for_mission(mission, config)
    data = prepare_descent(mission, config, or_gate=gate_for(options, False))
    n = len(data.t)
    velocity = run_filter(data, config, np.full((n, 2), np.nan), np.full(n, np.nan))
    return _result("unaided", mission, data, config, velocity)
