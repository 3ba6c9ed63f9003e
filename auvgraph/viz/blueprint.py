"""The default Rerun layout of an auvgraph recording.

Left: the 3-D view of ``world`` (NED, depth drawn downward) with every track, the
vehicles, the uncertainty ellipsoids and the current arrows. Right, top to bottom:
the north / east / down velocity of each solution against the truth; the current
profile (2-D, depth downward, current in cm/s) beside the horizontal position error;
and tabs of diagnostics (current at the vehicle's depth, IMU outliers, DVL validity,
factor residuals). Entity-path filters accept only ``/**`` suffixes, so the views
that compare solutions list each label's entity explicitly; :func:`default_blueprint`
is therefore built for a given set of labels (``auvgraph view`` builds one for all
the results it opens).
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

TIMELINE = "mission_time"
TRUTH_LABEL = "truth"


def _series_contents(prefix: str, labels: Sequence[str], suffix: str = "", truth: bool = True) -> list[str]:
    names = [*labels, TRUTH_LABEL] if truth else list(labels)
    return [f"+ {prefix}/{name}{suffix}" for name in names]


def velocity_views(labels: Sequence[str], truth: bool = True) -> list[rrb.TimeSeriesView]:
    """One time-series view per NED velocity component, every solution and the truth."""
    titles = {"vn": "north velocity (m/s)", "ve": "east velocity (m/s)", "vd": "down velocity (m/s)"}
    return [
        rrb.TimeSeriesView(origin="plots/velocity", name=title,
                           contents=_series_contents("plots/velocity", labels, f"/{comp}", truth))
        for comp, title in titles.items()
    ]


def default_blueprint(labels: Sequence[str], *, truth: bool = True) -> rrb.Blueprint:
    """The layout for the solutions ``labels`` (and the truth entities when ``truth``)."""
    world = rrb.Spatial3DView(origin="world", name="tracks (NED, depth down)")
    current_profile = rrb.Spatial2DView(origin="currents", name="current profile (x: cm/s, y: depth m)")
    position_error = rrb.TimeSeriesView(origin="plots/position_error", name="horizontal position error (m)")
    diagnostics = rrb.Tabs(
        rrb.TimeSeriesView(origin="plots/current", name="current at vehicle depth (m/s)"),
        rrb.TimeSeriesView(name="IMU fx and outliers (m/s²)",
                           contents=["+ diagnostics/imu/**", "+ diagnostics/imu_outliers/**"]),
        rrb.TimeSeriesView(name="DVL / water track",
                           contents=["+ diagnostics/dvl/**", "+ diagnostics/water_track/**"]),
        rrb.TimeSeriesView(origin="diagnostics/residuals", name="whitened residuals"),
        name="diagnostics",
    )
    right = rrb.Vertical(
        rrb.Vertical(*velocity_views(labels, truth)),
        rrb.Horizontal(current_profile, position_error),
        diagnostics,
        row_shares=[3, 2, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(world, right, column_shares=[3, 2]),
        rrb.TimePanel(timeline=TIMELINE, state="expanded"),
        collapse_panels=False,
    )
