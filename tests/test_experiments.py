"""auvgraph.experiments: the coverage table's pooled columns on hand-made rows of known answer."""

from __future__ import annotations

from auvgraph.experiments import coverage_table, update_readme


def _row(mission, method, rows, inside, nees):
    return {"mission": mission, "method": method, "coverage_rows": rows, "coverage_inside": inside,
            "coverage_2sigma": inside / rows, "final_nees": nees, "final_inside_2sigma": nees <= 4.0}


ROWS = [
    _row("a", "graph", 100, 100, 1.0),   # all inside
    _row("b", "graph", 300, 0, 9.0),     # all outside: the pooled figure weighs rows, 100/500
    _row("c", "graph", 100, 100, 3.9),
    {"mission": "a", "method": "thesis", "coverage_2sigma": None, "coverage_rows": None,
     "coverage_inside": None, "final_nees": None, "final_inside_2sigma": None},
    {"mission": "b", "method": "thesis", "error": "RuntimeError: broken"},
]


def _cells(text: str, method: str) -> list[str]:
    line = next(ln for ln in text.splitlines() if ln.startswith(f"| {method} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_coverage_table_adds_the_pooled_rows_and_k_of_n():
    text = coverage_table(ROWS, ["graph", "thesis"], ["a", "b", "c"])
    header = _cells(text, "method")
    assert header == ["method", "a", "b", "c", "pooled", "final in 2σ"]
    assert _cells(text, "graph") == ["graph", "1.00", "0.00", "1.00", "0.40", "2/3"]
    # no sigmas, a failure and a missing mission: nothing pooled
    assert _cells(text, "thesis") == ["thesis", "–", "error", "–", "–", "–"]


def test_the_readme_block_carries_the_pooled_columns(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- methods-x-missions:start -->\nold\n<!-- methods-x-missions:end -->\ntail\n")
    rows = [dict(r, final_error_pct_distance=0.5, current_rms_mps=0.02) for r in ROWS[:3]]
    update_readme(readme, rows, ["graph"], ["a", "b", "c"], "a b c")
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith("tail\n") and "old" not in text
    assert "| graph | 1.00 | 0.00 | 1.00 | 0.40 | 2/3 |" in text
