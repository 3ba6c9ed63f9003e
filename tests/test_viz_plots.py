"""Thesis-style figures (auvgraph.viz.plots): files are written and the drawn values are the inputs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from matplotlib.collections import PolyCollection  # noqa: E402

from auvgraph.io.results import Result  # noqa: E402
from auvgraph.io.tables import Manifest, Mission, Table  # noqa: E402
from auvgraph.viz import plots  # noqa: E402

ROWS = [
    {"mission": "M1", "method": "graph", "velocity_rms_mps": 0.021, "final_error_pct_distance": 1.1},
    {"mission": "M1", "method": "thesis", "velocity_rms_mps": 0.034, "final_error_pct_distance": 1.7},
    {"mission": "M1", "method": "unaided", "velocity_rms_mps": 0.14, "final_error_pct_distance": 52.0},
    {"mission": "M5", "method": "graph", "velocity_rms_mps": 0.061, "final_error_pct_distance": 2.4},
    {"mission": "M5", "method": "thesis", "velocity_rms_mps": 0.14, "final_error_pct_distance": 5.5},
    {"mission": "M5", "method": "unaided", "velocity_rms_mps": None, "final_error_pct_distance": "n/a"},
]


def small_mission(name: str) -> tuple[Mission, list[Result]]:
    t = np.linspace(0.0, 30.0, 61)
    z = np.zeros_like(t)
    truth = Table.from_arrays("truth", t=t, north=1.8 * t, east=0.5 * t, down=0.8 * t, vn=z + 1.8, ve=z + 0.5,
                              vd=z + 0.8, roll=z, pitch=z, yaw=z)
    depth = np.linspace(0.0, 24.0, 13)
    current_truth = Table.from_arrays("current_truth", depth=depth, cn=0.3 + 0.01 * depth, ce=-0.2 + 0 * depth,
                                      cd=0 * depth)
    mission = Mission(Manifest(name=name, streams={}), {"truth": truth, "current_truth": current_truth})
    results = []
    for method, bias in (("graph", 0.02), ("unaided", 0.3)):
        traj = Table.from_arrays("trajectory", t=t, north=1.8 * t + bias * t, east=0.5 * t, down=0.8 * t,
                                 vn=z + 1.8 + bias, ve=z + 0.5, vd=z + 0.8, sigma_north=z + 1, sigma_east=z + 1,
                                 sigma_down=z + 0.1)
        cur = Table.from_arrays("currents", depth=depth, cn=0.3 + 0.01 * depth + bias, ce=-0.2 + 0 * depth,
                                sigma_cn=0.02 + 0 * depth, sigma_ce=0.02 + 0 * depth)
        results.append(Result(traj, cur, {"method": method, "mission": name}))
    return mission, results


def test_metric_table_keeps_order_and_marks_missing():
    missions, methods, values = plots.metric_table(ROWS, "final_error_pct_distance")
    assert missions == ["M1", "M5"] and methods == ["graph", "thesis", "unaided"]
    np.testing.assert_array_equal(values[0], [1.1, 1.7, 52.0])
    assert np.isnan(values[1, 2])


def test_two_runs_of_one_method_are_told_apart_by_label():
    rows = [{"mission": "M1", "method": "graph", "label": "graph-10hz", "final_error_pct_distance": 1.0},
            {"mission": "M1", "method": "graph", "label": "graph-2hz", "final_error_pct_distance": 2.0}]
    _, methods, values = plots.metric_table(rows, "final_error_pct_distance")
    assert methods == ["graph-10hz", "graph-2hz"]
    np.testing.assert_array_equal(values, [[1.0, 2.0]])


@pytest.mark.parametrize("figure, key", [(plots.velocity_rms_figure, "velocity_rms_mps"),
                                         (plots.final_error_figure, "final_error_pct_distance")])
def test_bar_heights_equal_the_rows(figure, key):
    fig = figure(ROWS)
    drawn = plots.bar_values(fig)
    assert len(drawn) == len(ROWS)
    for row in ROWS:
        value = row[key]
        height = drawn[(row["mission"], row["method"])]
        if isinstance(value, float):
            assert height == value  # exactly the number in the row
        else:
            assert np.isnan(height)
    plots.plt.close(fig)


def test_current_profile_is_drawn_depth_down_with_the_values():
    mission, results = small_mission("M5")
    fig = plots.current_profile_figure(mission, results)
    ax_north = fig.axes[0]
    assert ax_north.yaxis_inverted()  # depth downward
    graph_line = next(line for line in ax_north.get_lines() if line.get_label() == "graph")
    np.testing.assert_array_equal(graph_line.get_xdata(), results[0].currents["cn"])
    np.testing.assert_array_equal(graph_line.get_ydata(), results[0].currents["depth"])
    truth_line = next(line for line in ax_north.get_lines() if line.get_label() == "truth")
    np.testing.assert_array_equal(truth_line.get_xdata(), mission.current_truth["cn"])
    bands = [c for c in ax_north.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 2  # a ±2σ band per estimate
    speed = next(line for line in fig.axes[2].get_lines() if line.get_label() == "graph")
    np.testing.assert_allclose(speed.get_xdata(), np.hypot(results[0].currents["cn"], results[0].currents["ce"]))
    plots.plt.close(fig)


def test_tracks_plan_view_and_depth():
    mission, results = small_mission("M6")
    fig = plots.tracks_figure(mission, results)
    plan, side = fig.axes
    line = next(line for line in plan.get_lines() if line.get_label() == "unaided")
    np.testing.assert_array_equal(line.get_xdata(), results[1].trajectory["east"])
    np.testing.assert_array_equal(line.get_ydata(), results[1].trajectory["north"])
    assert side.yaxis_inverted()
    plots.plt.close(fig)


def test_thesis_figures_writes_png_files(tmp_path):
    missions = {"M1": small_mission("M1"), "M5": small_mission("M5")}
    paths = plots.thesis_figures(ROWS, tmp_path / "figs", missions)
    names = sorted(p.name for p in paths)
    assert names == sorted(["fig5_4_velocity_rms.png", "fig5_8_final_error.png",
                            "fig5_6_currents_M1.png", "fig5_6_currents_M5.png",
                            "fig5_7_tracks_M1.png", "fig5_7_tracks_M5.png"])
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert plots.thesis_figures([], tmp_path / "none") == []
    alias = plots.thesis_figures([], tmp_path / "alias", results_by_mission={"M1": missions["M1"]})
    assert len(alias) == 2


def test_mean_flow_labels_the_missions():
    mission, _ = small_mission("M5")
    flow = plots.mean_flow(mission)
    ct = mission.current_truth
    assert flow == pytest.approx(np.mean(np.hypot(ct["cn"], ct["ce"])))
    fig = plots.velocity_rms_figure(ROWS, {"M5": flow})
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert labels[0] == "M1" and f"{flow:.2f} m/s" in labels[1]
    plots.plt.close(fig)
