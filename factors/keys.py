"""Graph variable keys: one symbol letter per kind of state.

=======  ==========================================  ==================
symbol   variable                                     GTSAM type
=======  ==========================================  ==================
X(k)     vehicle pose at keyframe k (body FRD -> NED)  gtsam.Pose3
V(k)     vehicle velocity over ground at k, NED, m/s   3-vector
B(k)     IMU bias at keyframe k (accel, gyro)          imuBias.ConstantBias
C(j)     water velocity over ground in layer j, NED    3-vector
=======  ==========================================  ==================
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
