"""Every notebook runs top to bottom on the embedded sample cohort (nbclient, small k)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    """A private copy of the sample cohort, so the notebooks never write into the repository."""
    from hwks_lab.studies import write_samples

    out = tmp_path_factory.mktemp("samples")
    write_samples(out)
    return out


def test_notebooks_are_saved_without_outputs():
    assert len(NOTEBOOKS) >= 4, [p.name for p in NOTEBOOKS]
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert not cell.outputs and cell.execution_count is None, \
                    f"{path.name}: saved with outputs (clear them before committing)"
        assert "widgets" not in nb.metadata, f"{path.name}: saved with widget state"


@pytest.mark.timeout(600)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, samples, tmp_path, monkeypatch):
    monkeypatch.setenv("HWKS_LAB_SAMPLES", str(samples))
    monkeypatch.setenv("HWKS_LAB_STUDY_OUT", str(tmp_path / "study"))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # raises CellExecutionError naming the cell on any error
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"]
    assert not errors
