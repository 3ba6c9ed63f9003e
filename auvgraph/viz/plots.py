"""Thesis-style figures (matplotlib, Agg backend, PNG).

The figures mirror thesis §5.4:

- Figure 5.4: RMS of the horizontal velocity difference against the reference, per
  method and mission (grouped bars; ``velocity_rms_mps`` of the evaluation rows).
- Figure 5.6: horizontal current against depth, estimate (±2σ) and truth, depth
  drawn downward (one figure per mission).
- Figure 5.7: the tracks of every method and the reference, in plan view (east,
  north) and depth against time (one figure per mission).
- Figure 5.8: final position error in % of distance travelled, per method and
  mission (grouped bars; ``final_error_pct_distance``).

The bar heights are the row values themselves (no rounding or rescaling); a
missing or non-finite value draws no bar and is marked "n/a". Every bar carries
``gid = "<mission>|<method>"`` so that tests and users can read them back
(:func:`bar_values`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless; the figures are files

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from auvgraph.io.results import Result  # noqa: E402
from auvgraph.io.tables import Mission  # noqa: E402

DPI = 120
REFERENCE_COLOR = "black"


def _ordered_unique(values) -> list[str]:
    out: list[str] = []
    for v in values:
        if v not in out:
            out.append(v)
    return out


def _value(row: Mapping, key: str) -> float:
    v = row.get(key)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float("nan")
    return v


def series_names(rows: Sequence[Mapping]) -> list[str]:
    """The bar series of each row: its "method", or, when one mission has two rows of the
    same method (e.g. two graph runs with other options), every row's "label"."""
    pairs = [(str(r.get("mission", "")), str(r.get("method", ""))) for r in rows]
    if len(set(pairs)) == len(pairs):
        return [method for _, method in pairs]
    return [str(r.get("label") or r.get("method", "")) for r in rows]


def metric_table(rows: Sequence[Mapping], key: str) -> tuple[list[str], list[str], np.ndarray]:
    """Missions, series (first-appearance order) and the (missions × series) values of ``key``.

    A pair without a row, or with a missing / non-numeric value, is NaN; a pair given
    twice (same mission, same series name) keeps the last row.
    """
    names = series_names(rows)
    row_missions = [str(r.get("mission", "")) for r in rows]
    missions = _ordered_unique(row_missions)
    methods = _ordered_unique(names)
    values = np.full((len(missions), len(methods)), np.nan)
    for r, mission, name in zip(rows, row_missions, names):
        values[missions.index(mission), methods.index(name)] = _value(r, key)
    return missions, methods, values


def mean_flow(mission: Mission) -> float:
    """Mean horizontal speed of the true current over the depths the vehicle reached (m/s).

    The thesis' Table 5.2 definition: the profile averaged from the surface down to the
    descent depth (not to the seabed). Without truth.csv the whole profile is used; NaN
    without current_truth.csv.
    """
    if not mission.has("current_truth") or len(mission.current_truth) == 0:
        return float("nan")
    ct = mission.current_truth
    keep = np.ones(len(ct), dtype=bool)
    if mission.has("truth") and len(mission.truth):
        keep = ct["depth"] <= float(np.max(mission.truth["down"])) + 0.5
        if not keep.any():
            keep[:] = True
    return float(np.mean(np.hypot(ct["cn"][keep], ct["ce"][keep])))


def grouped_bar_figure(rows: Sequence[Mapping], key: str, ylabel: str, title: str,
                       flow_by_mission: Mapping[str, float] | None = None) -> Figure:
    """Grouped bars of ``key``: one group per mission, one bar per method."""
    missions, methods, values = metric_table(rows, key)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(missions) + 3.0), 4.2), dpi=DPI)
    x = np.arange(len(missions))
    width = 0.8 / max(1, len(methods))
    for j, method in enumerate(methods):
        heights = values[:, j]
        bars = ax.bar(x - 0.4 + (j + 0.5) * width, np.nan_to_num(heights, nan=0.0), width, label=method)
        for i, (bar, h) in enumerate(zip(bars, heights)):
            bar.set_gid(f"{missions[i]}|{method}")
            if not np.isfinite(h):
                bar.set_visible(False)
                ax.text(bar.get_x() + bar.get_width() / 2, 0.0, "n/a", ha="center", va="bottom",
                        fontsize=7, rotation=90)
    ticks = []
    for m in missions:
        flow = (flow_by_mission or {}).get(m, float("nan"))
        ticks.append(f"{m}\n(flow {flow:.2f} m/s)" if np.isfinite(flow) else m)
    ax.set_xticks(x, ticks, fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=min(3, max(1, len(methods))))
    fig.tight_layout()
    return fig


def bar_values(fig: Figure) -> dict[tuple[str, str], float]:
    """The drawn bars of a grouped-bar figure: (mission, method) -> height (NaN if hidden)."""
    out: dict[tuple[str, str], float] = {}
    for ax in fig.axes:
        for patch in ax.patches:
            gid = patch.get_gid()
            if gid and "|" in gid:
                mission, method = gid.split("|", 1)
                out[(mission, method)] = patch.get_height() if patch.get_visible() else float("nan")
    return out


def velocity_rms_figure(rows: Sequence[Mapping], flow_by_mission: Mapping[str, float] | None = None) -> Figure:
    """Thesis Figure 5.4: horizontal velocity RMS difference per method and mission."""
    return grouped_bar_figure(rows, "velocity_rms_mps", "horizontal velocity RMS difference (m/s)",
                              "Horizontal velocity against the reference (cf. thesis Fig. 5.4)",
                              flow_by_mission)


def final_error_figure(rows: Sequence[Mapping], flow_by_mission: Mapping[str, float] | None = None) -> Figure:
    """Thesis Figure 5.8: final position error in % of distance travelled."""
    return grouped_bar_figure(rows, "final_error_pct_distance", "final error (% of distance travelled)",
                              "Final position error (cf. thesis Fig. 5.8)", flow_by_mission)


def current_profile_figure(mission: Mission, results: Sequence[Result]) -> Figure:
    """Thesis Figure 5.6: north, east and horizontal-magnitude current against depth (down).

    Each estimate is drawn with its ±2σ band where sigmas exist; the truth
    (``current_truth.csv``, averaged over time if it varies) in black.
    """
    from auvgraph.viz.recording import true_profile

    fig, axes = plt.subplots(1, 3, figsize=(10, 5), dpi=DPI, sharey=True)
    panels = (("cn", "north current (m/s)"), ("ce", "east current (m/s)"), ("speed", "horizontal speed (m/s)"))
    for result in results:
        cur = result.currents
        if len(cur) == 0:
            continue
        order = np.argsort(cur["depth"])
        d = cur["depth"][order]
        cn, ce = cur["cn"][order], cur["ce"][order]
        series = {"cn": (cn, cur["sigma_cn"][order]), "ce": (ce, cur["sigma_ce"][order]),
                  "speed": (np.hypot(cn, ce), None)}
        for ax, (name, _) in zip(axes, panels):
            values, sigma = series[name]
            (line,) = ax.plot(values, d, label=result.method)
            if sigma is not None and np.isfinite(sigma).any():
                ax.fill_betweenx(d, values - 2 * sigma, values + 2 * sigma, color=line.get_color(), alpha=0.2)
    if mission.has("current_truth") and len(mission.current_truth):
        depth, cn, ce = true_profile(mission.current_truth)
        order = np.argsort(depth)
        truth = {"cn": cn[order], "ce": ce[order], "speed": np.hypot(cn, ce)[order]}
        for ax, (name, _) in zip(axes, panels):
            ax.plot(truth[name], depth[order], color=REFERENCE_COLOR, lw=2, ls="--", label="truth")
    for ax, (_, xlabel) in zip(axes, panels):
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("depth (m)")
    axes[0].invert_yaxis()  # depth downward (shared y)
    axes[-1].legend(fontsize=8)
    fig.suptitle(f"{mission.name}: current profile (cf. thesis Fig. 5.6)", fontsize=10)
    fig.tight_layout()
    return fig


def tracks_figure(mission: Mission, results: Sequence[Result]) -> Figure:
    """Thesis Figure 5.7: tracks in plan view (east right, north up) and depth against time."""
    fig, (plan, side) = plt.subplots(1, 2, figsize=(11, 4.8), dpi=DPI,
                                     gridspec_kw={"width_ratios": [1.1, 1.0]})
    for result in results:
        tr = result.trajectory
        if len(tr) == 0:
            continue
        (line,) = plan.plot(tr["east"], tr["north"], label=result.method)
        plan.plot(tr["east"][-1:], tr["north"][-1:], "o", color=line.get_color())
        side.plot(tr.t, tr["down"], color=line.get_color(), label=result.method)
    if mission.has("truth") and len(mission.truth):
        truth = mission.truth
        plan.plot(truth["east"], truth["north"], color=REFERENCE_COLOR, lw=2, ls="--", label="truth")
        side.plot(truth.t, truth["down"], color=REFERENCE_COLOR, lw=2, ls="--", label="truth")
    if mission.has("gps") and len(mission.gps):
        plan.plot(mission.gps["east"], mission.gps["north"], "x", color="goldenrod", ms=4, label="GPS")
    plan.set_xlabel("east (m)")
    plan.set_ylabel("north (m)")
    plan.set_aspect("equal", adjustable="datalim")
    plan.grid(alpha=0.3)
    plan.legend(fontsize=8)
    side.set_xlabel("mission time (s)")
    side.set_ylabel("depth (m)")
    side.invert_yaxis()
    side.grid(alpha=0.3)
    fig.suptitle(f"{mission.name}: tracks (cf. thesis Fig. 5.7)", fontsize=10)
    fig.tight_layout()
    return fig


def _file_part(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "mission"


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path)
    plt.close(fig)
    return path


def thesis_figures(rows: Sequence[Mapping], out_dir: str | Path,
                   missions: Mapping[str, tuple[Mission, Sequence[Result]]] | None = None,
                   *, results_by_mission: Mapping[str, tuple[Mission, Sequence[Result]]] | None = None
                   ) -> list[Path]:
    """Write the thesis-style figures as PNG files into ``out_dir``; return their paths.

    ``rows``: evaluation rows (dicts with "mission", "method", "velocity_rms_mps",
    "final_error_pct_distance", ...) for Figures 5.4 and 5.8. ``missions``
    (alias ``results_by_mission``) maps a mission name to ``(Mission, [Result, ...])``
    for Figures 5.6 and 5.7 (one file per mission) and for the mean-flow labels.
    """
    by_mission = dict(missions or results_by_mission or {})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    flow = {name: mean_flow(m) for name, (m, _) in by_mission.items()}
    written: list[Path] = []
    if rows:
        written.append(_save(velocity_rms_figure(rows, flow), out / "fig5_4_velocity_rms.png"))
        written.append(_save(final_error_figure(rows, flow), out / "fig5_8_final_error.png"))
    for name, (mission, results) in by_mission.items():
        part = _file_part(name)
        if any(len(r.currents) for r in results) or mission.has("current_truth"):
            written.append(_save(current_profile_figure(mission, results), out / f"fig5_6_currents_{part}.png"))
        written.append(_save(tracks_figure(mission, results), out / f"fig5_7_tracks_{part}.png"))
    return written
