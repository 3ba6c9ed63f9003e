"""INS attitude stream (``attitude.csv``: t, roll, pitch, yaw): a rotation prior on every keyframe.

The attitude is slerped to each keyframe time, so keyframe k needs the first row
after t_k (latency: one attitude interval). No check: the INS attitude is the
graph's reference for the rotation (its outliers would show in the IMU residuals).
Factor: ``attitude`` (PriorFactorPose3 with a free translation, :func:`factors.anchors.attitude_factor`).
"""

from __future__ import annotations

import numpy as np

from factors import anchors
from factors.keys import X

NAME = "attitude"
COLUMNS = ("roll", "pitch", "yaw")


def emit(book, layout, k0: int, k1: int) -> None:
    """Attitude priors on keyframes k0 … k1 − 1."""
    sig_rpy = np.asarray(layout.config.attitude_sigma_rpy, dtype=float)
    for k in range(k0, k1):
        book.add(anchors.attitude_factor(X(k), layout.R_kf[k], sig_rpy, position=layout.nav_p[k]),
                 "attitude", layout.t_kf[k], k)
