"""Every notebook in notebooks/ runs top to bottom (on the small data it uses)."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("RERUN_ANALYTICS", "0")
    monkeypatch.setenv("AUVGRAPH_NOTEBOOK_SMALL", "1")  # notebooks use their small-data variant
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()   # the kernel's own timeout (120 s a cell) bounds a notebook that grew
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


def test_the_four_notebooks_exist():
    names = {p.name for p in NOTEBOOKS}
    for expected in ("quickstart.ipynb", "thesis-figures.ipynb", "online-smoothing.ipynb",
                     "identification.ipynb"):
        assert expected in names, f"notebooks/{expected} is missing"


def test_committed_notebooks_match_their_builder():
    """notebooks/build_notebooks.py is the source; the committed .ipynb files must be in step."""
    import subprocess
    import sys

    builder = Path(__file__).resolve().parents[1] / "notebooks" / "build_notebooks.py"
    proc = subprocess.run([sys.executable, str(builder), "--check"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
