"""How the issue-16 benchmarks read their targets: the deep descents against the graph's own σ
(benchmarks.deep_descents.chance_beyond), the model mismatch on its right and degraded rows."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.deep_descents import chance_beyond


@pytest.mark.parametrize("radius", [0.3, 1.0, 2.5])
def test_chance_beyond_matches_draws_of_a_circular_gaussian(radius):
    sigma_axis = 0.63                              # per axis; the 1-σ radius is √2 × that
    e = np.random.default_rng(7).normal(0.0, sigma_axis, size=(400_000, 2))
    drawn = float(np.mean(np.hypot(e[:, 0], e[:, 1]) > radius))
    assert chance_beyond(radius, np.sqrt(2) * sigma_axis) == pytest.approx(drawn, abs=3e-3)


def test_chance_beyond_without_a_sigma_is_certain_or_impossible():
    assert chance_beyond(1.0, 0.0) == 0.0
    assert chance_beyond(-1.0, 0.0) == 1.0


def test_model_mismatch_reads_its_targets_on_the_right_rows():
    """The model-right target on the ``right`` rows only; the degraded-vehicle target on changed
    vehicles whose own model holds their mission within 1 % and where the fixed model is > 1.05 ×
    worse than that own model on the same mission (not against the unchanged vehicle's mission)."""
    from benchmarks.model_mismatch import RIGHT, _verdict

    def row(mission, change, fixed, tested, free=None, own=None):
        return {"mission": mission, "change": change, "fixed_pct": fixed, "calibrated_pct": tested,
                "free_pct": tested if free is None else free, "own_model_pct": own}

    rows = [row("a", RIGHT, 0.40, 0.41, free=0.60), row("a", "none", 0.30, 0.36, own=0.30),
            row("a", "thrust-10%", 1.10, 0.45, own=0.40),
            row("a", "drag+15%", 0.41, 0.40, own=0.40),                    # 0.41 < 1.05 × 0.40
            row("b", RIGHT, 1.20, 1.20), row("b", "thrust-10%", 1.60, 1.10, own=1.20),   # own model above 1 %
            # the changed vehicle flies a harder mission: its own model 1.13 % where the unchanged
            # vehicle's gave 0.98; the fixed model, 1.125 %, is no worse than its own
            row("c", RIGHT, 0.98, 0.98), row("c", "drag+15%", 1.125, 1.128, own=1.133),
            # and the other way: its own model 0.50 % where the unchanged vehicle's was 1.2 %
            row("d", RIGHT, 1.20, 1.20), row("d", "thrust-10%", 0.90, 0.60, own=0.50)]
    v = _verdict(rows)
    assert v["worst_change_where_model_right_pct"] == pytest.approx(2.5)           # 0.41 / 0.40, not none's +20 %
    assert v["worst_change_where_model_right_free_pct"] == pytest.approx(50.0)
    assert v["worst_change_unchanged_vehicle_pct"] == pytest.approx(20.0)
    # a thrust-10% and d thrust-10%: both tested ≤ 1 %, the fixed model on one of them
    assert v["degraded_rows"] == 2 and v["degraded_within_1pct"] == 1.0 and v["degraded_fixed_within_1pct"] == 0.5
