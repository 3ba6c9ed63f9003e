"""Any vehicle, as a property: randomly scaled 6-DOF vehicles go through the user's path.

For a vehicle drawn by :func:`auvgraph.sim.sixdof.scaled_vehicle` (length × 0.5–2,
mass about λ³, propeller range × 0.4–2 of its class), with default options only:
simulate its calm-water identification run, identify the model from it (every range
from the run itself), simulate a descent of the same vehicle and smooth it with that
model. What must hold for every such vehicle: nearly all valid samples are used, the
model passes its own open-loop validation (identify would refuse it otherwise), the
graph ends within 1 % of the distance travelled, and its verdict is "ok".

Hypothesis draws the seed (derandomised, so CI sees the same vehicles every run); one
vehicle per class keeps the sweep near a minute on two cores. ``make studies`` runs a
wider sweep (``benchmarks/vehicle_sweep.py``).
"""

from __future__ import annotations

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from auvgraph.experiments import scaled_vehicle_run  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("vehicle_class", ["npsauv", "delphin2"])
@settings(max_examples=1, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(min_value=0, max_value=100_000))
def test_a_scaled_vehicle_identifies_and_smooths(vehicle_class, seed):
    out = scaled_vehicle_run(vehicle_class, seed)
    context = (f"{vehicle_class} seed {seed}: length ×{out['length_scale']:.2f}, mass ×{out['mass_scale']:.2f}, "
               f"rpm {out['rpm_range'][0]:.0f}–{out['rpm_range'][1]:.0f}")
    assert out["used_fraction"] >= 0.95, context
    assert out["validation_passed"], context
    assert out["final_pct"] <= 1.0, f"{context}: {out['final_pct']:.2f} % of distance"
    assert out["status"] == "ok", f"{context}: {out['reasons']}"
