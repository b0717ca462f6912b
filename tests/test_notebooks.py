"""Every notebook runs top to bottom on the embedded sample cohort (nbclient, small k)."""

from __future__ import annotations

import json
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
    from hwks_lab.cohorts.samples import write_samples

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
    text, images, widgets = _shown(nb)
    expected = SHOWS[path.stem]
    for what in expected["text"]:
        assert what in text, f"{path.name} does not show {what!r}"
    assert images >= expected["images"], f"{path.name}: {images} figures, expected {expected['images']}"
    assert widgets >= expected["widgets"], f"{path.name}: {widgets} widgets, expected {expected['widgets']}"
    if path.stem.startswith("03"):  # the study it ran is on disk, with its statistics
        rel = json.loads((tmp_path / "study" / "relationship.json").read_text())
        assert -1 <= rel["mantel_r"] <= 1 and 0 < rel["mantel_p"] <= 1 and rel["permutations"] == 199
        # a template study: the covariation panel's numbers, shown as the file has them
        cov = json.loads((tmp_path / "study" / "covariation.json").read_text())
        assert f"{cov['subjects']} subjects, 199 permutations" in text
        assert (tmp_path / "study" / "covariation_loadings.npz").is_file()
    if path.stem.startswith("05"):  # the panel showed the study's own per-subject errors
        doc = json.loads((tmp_path / "study" / "prediction.json").read_text())
        worst = max(doc["per_subject"], key=lambda r: r["error_mean"])
        assert f"{worst['subject']}: mean of the colours {worst['error_mean']:.4f}" in text


#: what each notebook must show once run: texts in its outputs, and at least so many
#: figures (PNG outputs) and widgets
SHOWS = {
    "01_spectral_descriptors": {"text": ["Spectrum(k=", "zeros=1"], "images": 4, "widgets": 3},
    "02_morph_experiment": {"text": ["theoretical", "hwks", "kendall_tau", "turning"], "images": 1,
                            "widgets": 1},
    "03_craniofacial_study": {"text": ["relationship.json", "index.html", "skull_similarity.csv",
                                       "face_similarity", "covariation.json",
                                       "covariance_fraction"], "images": 1, "widgets": 2},
    "04_descriptor_variants": {"text": ["hwks", "band_energy", "kendall_tau"], "images": 1,
                               "widgets": 1},
    "05_skull_to_face": {"text": ["prediction.json", "improvement", "error_mean",
                                  "equals the panel's mean error map: True",
                                  "tissue_depth_landmarks.csv", "suspect: False"],
                         "images": 2, "widgets": 2},
}


def _shown(nb) -> tuple[str, int, int]:
    """All text a run notebook shows, its number of PNG figures and of widget views."""
    text, images, widgets = [], 0, 0
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            if o.output_type == "stream":
                text.append(o.text)
            data = o.get("data", {})
            text += [data.get("text/plain", ""), data.get("text/html", "")]
            images += "image/png" in data
            widgets += "application/vnd.jupyter.widget-view+json" in data
    return "\n".join(text), images, widgets


def test_every_notebook_has_expectations():
    assert sorted(SHOWS) == sorted(p.stem for p in NOTEBOOKS)
