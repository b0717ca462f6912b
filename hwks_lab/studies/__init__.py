"""Stage 6 of the pipeline: the study engine and the study job, with its outputs.

:mod:`hwks_lab.manifest` (the cohort file) -> ``engine`` (spectra, maps and pair results as
Dask tasks, cached and resumable) -> :mod:`hwks_lab.stats` (Pearson, Spearman, Mantel,
bootstrap) -> ``report`` (rankings, trend plots, heatmaps, index.html); ``runner.run_study``
ties them together. Parameter tuning is :mod:`hwks_lab.tuning`; the sample and CT cohorts
are :mod:`hwks_lab.cohorts`.

Names are imported lazily, so that importing the package stays cheap; the names of the
modules that moved out (manifest, statistics, sample cohorts) are still given here.
"""

from __future__ import annotations

import importlib

_LAZY = {
    # the study runner
    "run_study": ".runner",
    "StudyResult": ".runner",
    "prepare_modality": ".engine",
    "similarity_matrix": ".engine",
    "Prepared": ".engine",
    # moved out of this package; given here for one release
    "make_cohort": "hwks_lab.cohorts.samples",
    "write_samples": "hwks_lab.cohorts.samples",
    "relationship_rho": "hwks_lab.cohorts.samples",
    "rms_distances": "hwks_lab.cohorts.samples",
    "read_manifest": "hwks_lab.manifest",
    "Manifest": "hwks_lab.manifest",
    "ManifestError": "hwks_lab.manifest",
    "mantel": "hwks_lab.stats.mantel",
    "relationship": "hwks_lab.stats.mantel",
}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
