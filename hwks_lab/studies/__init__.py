"""Stage 6 of the pipeline: craniofacial cohort studies.

``manifest`` (the cohort file) -> ``engine`` (spectra, maps and pair results as Dask tasks,
cached and resumable) -> ``stats`` (Pearson, Spearman, Mantel, bootstrap) -> ``report``
(rankings, trend plots, heatmaps, index.html); ``runner.run_study`` ties them together.
``tune`` chooses descriptor parameters from a cohort; ``samples`` writes the synthetic
cohort of ``data_samples/``.

Names are imported lazily, so that importing the package stays cheap.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "make_cohort": "samples",
    "write_samples": "samples",
    "relationship_rho": "samples",
    "rms_distances": "samples",
    # the study runner
    "run_study": "runner",
    "StudyResult": "runner",
    "read_manifest": "manifest",
    "Manifest": "manifest",
    "ManifestError": "manifest",
    "prepare_modality": "engine",
    "similarity_matrix": "engine",
    "Prepared": "engine",
    "mantel": "stats",
    "relationship": "stats",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
