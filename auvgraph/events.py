"""The moments of a mission that every method and the evaluation agree on.

- the descent start t_d: the last surface GPS fix before the depth first exceeds
  the dive depth (1 m by default); the baselines start from it and ``evaluate``
  measures the distance travelled from it;
- the bottom lock: the first valid DVL bottom-track ping at or after a time.

They read the mission's streams only, so every later stage (graph, baselines,
evaluate, viz) can use them.
"""

from __future__ import annotations

import numpy as np

from auvgraph.errors import InsufficientDataError

DIVE_DEPTH_M = 1.0


def descent_start(mission, dive_depth_m: float = DIVE_DEPTH_M) -> float:
    """t_d: the last GPS fix before the depth first exceeds ``dive_depth_m``.

    Raises InsufficientDataError without GPS fixes, or without a fix before the dive.
    """
    if not mission.has("gps") or len(mission.gps) == 0:
        raise InsufficientDataError(
            f"mission {mission.name} has no gps.csv: there is no surface fix to start the descent from")
    depth = mission.depth
    deep = np.flatnonzero(depth["depth"] > dive_depth_m)
    t_dive = depth.t[deep[0]] if deep.size else depth.t[-1]
    before = mission.gps.t[mission.gps.t <= t_dive]
    if before.size == 0:
        raise InsufficientDataError(
            f"mission {mission.name}: gps.csv has no fix before the dive at t = {t_dive:.1f} s")
    return float(before[-1])


def bottom_lock_time(mission, after: float | None = None) -> float | None:
    """First valid DVL bottom-track ping at or after ``after`` (any time if None); None without lock."""
    if not mission.has("dvl") or len(mission.dvl) == 0:
        return None
    dvl = mission.dvl
    ok = dvl["valid"] > 0.5
    if after is not None:
        ok &= dvl.t >= after
    return float(dvl.t[ok][0]) if ok.any() else None
