"""CT volumes to skull and face meshes, one volume (:func:`ct_to_meshes`) or a cohort
(:func:`hwks_lab.cohorts.ct.ct_cohort`).

Modules: :mod:`.volume` (reading, HU), :mod:`.anatomy` (envelope, frame, skull base,
skull parts), :mod:`.surface` (marching cubes to a clean mesh), :mod:`.extract` (the steps
and their options), and :mod:`hwks_lab.cohorts.ct` (a folder of scans to a study manifest).
"""

from __future__ import annotations

from .extract import DEFAULT_ISO, CtOptions, check_thresholds, ct_to_meshes, extract, suggest_thresholds
from .volume import FRONTS, Volume, VolumeError, dicom_series, make_readable, read_volume

__all__ = ["CtOptions", "DEFAULT_ISO", "FRONTS", "Volume", "VolumeError", "check_thresholds",
           "ct_to_meshes", "dicom_series", "extract", "make_readable", "read_volume",
           "suggest_thresholds"]
