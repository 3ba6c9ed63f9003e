"""smooth-archive: every mission of a tree is solved; an invalid one is skipped and reported."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from auvgraph.archive import find_missions
from auvgraph.cli.main import main

DATASETS = Path(__file__).resolve().parents[1] / "datasets"


def _archive(tmp_path: Path) -> Path:
    root = tmp_path / "archive"
    shutil.copytree(DATASETS / "tamar-m1", root / "2026-12-01" / "dive-a")
    shutil.copytree(DATASETS / "tamar-m3", root / "2026-12-01" / "dive-b")
    bad = root / "2026-12-02" / "dive-c"
    shutil.copytree(DATASETS / "tamar-m4", bad)
    # A unit mistake in one file: depth logged in millimetres.
    lines = (bad / "depth.csv").read_text().splitlines()
    t, depth = lines[5].split(",")
    lines[5] = f"{t},{float(depth) * 1000 + 20000}"
    (bad / "depth.csv").write_text("\n".join(lines) + "\n")
    return root


def test_archive_solves_the_valid_missions_and_reports_the_invalid_one(tmp_path, capsys):
    root = _archive(tmp_path)
    out = tmp_path / "out"
    assert len(find_missions(root)) == 3

    status = main(["--quiet", "smooth-archive", str(root), "--out", str(out), "--workers", "2"])

    text = capsys.readouterr().out
    assert status == 2  # one mission skipped
    summary = json.loads((out / "archive-summary.json").read_text())
    by_mission = {row["mission"]: row for row in summary}
    assert set(by_mission) == {"2026-12-01/dive-a", "2026-12-01/dive-b", "2026-12-02/dive-c"}
    assert [m for m, row in by_mission.items() if row["status"] != "ok"] == ["2026-12-02/dive-c"]
    bad = by_mission["2026-12-02/dive-c"]
    assert bad["status"] == "invalid"
    assert "depth.csv" in bad["message"] and "line 6" in bad["message"]
    for good in ("2026-12-01/dive-a", "2026-12-01/dive-b"):
        assert (out / good / "trajectory.csv").is_file()
        assert json.loads((out / good / "summary.json").read_text())["mission"].startswith("tamar-m")
    assert not (out / "2026-12-02" / "dive-c").exists()
    assert "2 of 3 missions solved; 1 skipped: 2026-12-02/dive-c" in text


def test_a_failed_verdict_is_not_written_and_a_suspect_one_says_so(tmp_path, monkeypatch):
    """smooth_one keeps the solution's verdict: "failed" is rejected unwritten, as smooth does."""
    import auvgraph.methods as methods
    from auvgraph.archive import exit_status, smooth_one
    from auvgraph.methods import SmoothOptions

    real = methods.method_function("unaided")

    def with_verdict(level):
        def solve(mission, model, options):
            result = real(mission, model, options)
            result.summary["status"] = level
            result.summary["reasons"] = [{"code": "test", "level": level, "message": f"made {level}"}]
            return result
        return solve

    outcomes = {}
    for level in ("failed", "suspect"):
        monkeypatch.setattr(methods, "method_function", lambda name, level=level: with_verdict(level))
        outcomes[level] = smooth_one(str(DATASETS / "tamar-m1"), str(tmp_path / level), level, "unaided",
                                     SmoothOptions())
    assert outcomes["failed"].status == "rejected" and outcomes["failed"].verdict == "failed"
    assert outcomes["failed"].message == "failed: made failed"
    assert not (tmp_path / "failed").exists()
    assert outcomes["suspect"].status == "ok" and outcomes["suspect"].message == "suspect: made suspect"
    assert json.loads((tmp_path / "suspect" / "summary.json").read_text())["status"] == "suspect"
    assert exit_status(list(outcomes.values())) == 3
    assert exit_status([outcomes["suspect"]]) == 0
