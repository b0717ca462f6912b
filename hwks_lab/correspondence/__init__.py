"""Stage 4 of the pipeline: vertex-to-vertex correspondences between two meshes.

A registry in the manner of xarray's backends: the built-in methods (``zoomout``,
``nearest``, ``identity`` for meshes that share a topology) plus third-party plugins from the entry-point group
``hwks_lab.correspondences`` and classes added at run time with :func:`register`.

Examples
--------
>>> from hwks_lab import correspondence as corr
>>> corr.available()                                         # doctest: +SKIP
['zoomout', 'nearest', 'identity']
>>> pm = corr.match(mesh_a, mesh_b)                          # doctest: +SKIP
>>> pm.p2p_ab.shape, pm.info["init"]                         # doctest: +SKIP
((7118,), 'auto: aligned nearest point')
"""

from __future__ import annotations

from ..plugins import Registry
from .base import Correspondence, PointMap

__all__ = ["Correspondence", "PointMap", "available", "get", "get_class", "classes",
           "register", "unregister", "refresh", "match", "REGISTRY"]


def _builtins():
    # here: the registry loads its built-ins on first use (import hwks_lab stays light)
    from .identity import Identity
    from .nearest import NearestPoint
    from .zoomout import ZoomOut

    return [ZoomOut, NearestPoint, Identity]


REGISTRY = Registry("hwks_lab.correspondences", "correspondence", _builtins)
available = REGISTRY.available
get = REGISTRY.get
get_class = REGISTRY.get_class
classes = REGISTRY.classes
register = REGISTRY.register
unregister = REGISTRY.unregister
refresh = REGISTRY.refresh


def match(mesh_a, mesh_b, method="zoomout", spectra=None, k: int | None = None,
          cache="default", **params) -> PointMap:
    """Maps in both directions between ``mesh_a`` and ``mesh_b``.

    Parameters
    ----------
    mesh_a, mesh_b : Mesh
    method : str or Correspondence
        A registered name (:func:`available`) or a plugin instance.
    spectra : (Spectrum, Spectrum) or None
        Precomputed spectra; computed (through the cache) when the method needs them.
    k : int or None
        Eigenpairs to compute; None: what the method needs (``required_k()``, else 100).
    cache : passed to :func:`hwks_lab.spectral.compute_spectrum`
    **params : parameters of the method

    Returns
    -------
    PointMap
    """
    plugin = get(method, **params)
    spectrum_a = spectrum_b = None
    if spectra is not None:
        spectrum_a, spectrum_b = spectra
    elif plugin.needs_spectra:
        from ..spectral import compute_spectrum   # here: the spectral stack loads scipy

        if k is None:
            k = plugin.required_k() if hasattr(plugin, "required_k") else 100
        spectrum_a = compute_spectrum(mesh_a, k, cache=cache)
        spectrum_b = compute_spectrum(mesh_b, k, cache=cache)
    return plugin.match(mesh_a, spectrum_a, mesh_b, spectrum_b)
