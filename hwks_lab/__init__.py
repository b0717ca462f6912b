"""hwks_lab: skull and face similarity with spectral shape descriptors.

The pipeline, one sub-package per stage::

    mesh  ->  spectral  ->  descriptors  ->  correspondence  ->  similarity  ->  studies
    (read,     (Laplace-      (GPS, HKS,        (ZoomOut,          (measure.py:   (cohorts,
     clean)     Beltrami)      WKS, HWKS)        nearest point)     distance)      statistics)

``import hwks_lab`` is light: sub-packages and heavy libraries (open3d, pandas, plotting,
widgets) load on first use.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    # name: (module, attribute or None for the module itself)
    "mesh": ("hwks_lab.mesh", None),
    "spectral": ("hwks_lab.spectral", None),
    "descriptors": ("hwks_lab.descriptors", None),
    "correspondence": ("hwks_lab.correspondence", None),
    "correspondences": ("hwks_lab.correspondence", None),
    "studies": ("hwks_lab.studies", None),
    "Mesh": ("hwks_lab.mesh", "Mesh"),
    "load_mesh": ("hwks_lab.mesh", "load_mesh"),
    "Spectrum": ("hwks_lab.spectral", "Spectrum"),
    "compute_spectrum": ("hwks_lab.spectral", "compute_spectrum"),
    "similarity": ("hwks_lab.measure", "similarity"),
    "measure": ("hwks_lab.measure", None),
    "MeshError": ("hwks_lab.errors", "MeshError"),
    "SpectrumError": ("hwks_lab.errors", "SpectrumError"),
    "PluginError": ("hwks_lab.errors", "PluginError"),
    "HwksError": ("hwks_lab.errors", "HwksError"),
    "predict_face": ("hwks_lab.studies.predict_face", "predict_face"),
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str):
    try:
        module_name, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'hwks_lab' has no attribute {name!r}") from None
    module = importlib.import_module(module_name)
    value = module if attr is None else getattr(module, attr)
    globals()[name] = value
    return value


def __dir__():
    return __all__
