"""Graph variable keys: one symbol letter per kind of state.

=======  ==========================================  ==================
symbol   variable                                     GTSAM type
=======  ==========================================  ==================
X(k)     vehicle pose at keyframe k (body FRD -> NED)  gtsam.Pose3
V(k)     vehicle velocity over ground at k, NED, m/s   3-vector
B(k)     IMU bias at keyframe k (accel, gyro)          imuBias.ConstantBias
C(j)     water velocity over ground in layer j, NED    3-vector
T(b)     depth-uniform part of the current in time     6-vector
         block b (tide, wind drift) and its rate:
         [T (NED m/s), dT/dt (NED m/s²)]
W(k)     vehicle velocity relative to the water moving 3-vector
         at T at keyframe k: V(k) − T(b(k)), NED
Q(i)     current at a reported layer state i and its   3-vector
         reference time: C(i) + T(b), NED
A(b)     model calibration (surge scale, sway and      3-vector
         heave offsets in m/s) of block b, see
         factors.model_velocity.calibration_matrix
=======  ==========================================  ==================

With T the current in layer j at time t is C(s(j, t)) + T(b(t)); see
:mod:`factors.current_layers`.
"""

from __future__ import annotations

import gtsam


def X(k: int) -> int:
    """Key of the pose (gtsam.Pose3, body FRD to NED) at keyframe ``k``."""
    return gtsam.symbol("x", int(k))


def V(k: int) -> int:
    """Key of the NED velocity over ground (m/s) at keyframe ``k``."""
    return gtsam.symbol("v", int(k))


def B(k: int) -> int:
    """Key of the IMU bias (gtsam.imuBias.ConstantBias) at keyframe ``k``."""
    return gtsam.symbol("b", int(k))


def C(j: int) -> int:
    """Key of the NED water velocity over ground (m/s) of current layer ``j``."""
    return gtsam.symbol("c", int(j))


def T(b: int) -> int:
    """Key of [T, dT/dt] (NED m/s, m/s²), the depth-uniform, time-varying current in time block ``b``."""
    return gtsam.symbol("t", int(b))


def W(k: int) -> int:
    """Key of the velocity relative to the depth-uniform water motion, V(k) − T(b(k)) (NED m/s)."""
    return gtsam.symbol("w", int(k))


def Q(i: int) -> int:
    """Key of the current reported for layer state ``i``: C(i) + T(b) at its reference time (NED m/s)."""
    return gtsam.symbol("q", int(i))


def A(i: int) -> int:
    """Key of the model calibration (k_u, b_v, b_w): surge scale and sway/heave offsets (m/s)."""
    return gtsam.symbol("a", int(i))
