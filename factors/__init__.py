"""factors: GTSAM factors for model-aided AUV navigation (importable on their own).

One relation per module, each a documented constructor over a GTSAM C++ built-in
(no Python callback on the estimator's hot path):

- keys            X(k) pose, V(k) NED velocity, B(k) IMU bias, C(j) layer current
- imu             preintegration, ImuFactor, bias random walk, IMU outlier gates
- model_velocity  V_k − C_j − R_nb v_model (the hydrodynamic model's prior)
- current_layers  depth layers, smoothness in depth and time, current priors
- anchors         GPS, depth, DVL bottom track, attitude, position priors
- water           DVL water track, ADCP bins
- robust          M-estimator kernels, body-to-NED Gaussian noise
- custom          the same relations as gtsam.CustomFactor (tests, benchmark only)

Frames: NED navigation frame, FRD body axes, SI units, time in seconds.
"""

from .anchors import attitude_factor, depth_factor, dvl_velocity_factor, gps_factor, position_prior_factor
from .current_layers import (
                  current_prior_factor,
                  current_time_walk_factor,
                  layer_centre_depth,
                  layer_of_depth,
                  layer_smoothness_factor,
)
from .imu import (
                  ImuNoise,
                  bias_prior_factor,
                  bias_random_walk_factor,
                  hampel_gate,
                  imu_factor,
                  or_gate,
                  preintegrate,
                  preintegration_params,
)
from .keys import B, C, V, X
from .model_velocity import correlated_sigma, model_sigma, model_velocity_factor
from .robust import gaussian_ned, robust
from .water import adcp_bin_depth, adcp_bin_factor, water_track_factor

__all__ = [
    "X", "V", "B", "C", "robust", "gaussian_ned",
    "ImuNoise", "preintegration_params", "preintegrate", "imu_factor", "bias_random_walk_factor",
    "bias_prior_factor", "or_gate", "hampel_gate",
    "model_velocity_factor", "model_sigma", "correlated_sigma",
    "layer_of_depth", "layer_centre_depth", "layer_smoothness_factor", "current_time_walk_factor",
    "current_prior_factor",
    "gps_factor", "depth_factor", "dvl_velocity_factor", "attitude_factor", "position_prior_factor",
    "water_track_factor", "adcp_bin_factor", "adcp_bin_depth",
]
