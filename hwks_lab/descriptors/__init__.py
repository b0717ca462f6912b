"""Stage 3 of the pipeline: per-vertex spectral descriptors behind a plugin registry.

Built-ins: ``gps``, ``hks``, ``wks``, ``hwks`` (one small module each, with the pure array
functions ``gps``, ``hks``, ``wks``, ``hwks``, their ``auto_*`` forms that choose parameters
from the eigenvalues, and the plugin class). Third-party packages add descriptors through the
entry-point group ``hwks_lab.descriptors``; notebooks through :func:`register`.

Examples
--------
>>> from hwks_lab import descriptors
>>> descriptors.available()[:4]
['gps', 'hks', 'wks', 'hwks']
>>> descriptors.get("hwks", preset="face")
HWKS(H=80, L=30, energies=100, variance=None, grid='paper', log=False)
>>> values = descriptors.compute(spectrum, "wks", energies=100)     # doctest: +SKIP
"""

from __future__ import annotations

import numpy as np

from ..errors import PluginError
from ..plugins import Registry
from .base import Descriptor

GROUP = "hwks_lab.descriptors"


def _builtins():
    # here: the registry loads its built-ins on first use (import hwks_lab stays light)
    from .gps import GPS
    from .hks import HKS
    from .hwks import HWKS
    from .wks import WKS

    return [GPS, HKS, WKS, HWKS]


REGISTRY = Registry(GROUP, "descriptor", _builtins)


def available() -> list[str]:
    """Names of every installed descriptor, built-ins first."""
    return REGISTRY.available()


def get_class(name: str) -> type:
    return REGISTRY.get_class(name)


def get(name, preset: str | None = None, **params) -> Descriptor:
    """Build descriptor ``name`` from a named ``preset`` and/or explicit parameters.

    An instance passed as ``name`` is returned (with ``params`` applied, if any).
    """
    if isinstance(name, Descriptor):
        if preset is not None:
            preset_params = type(name).from_preset(preset).get_params()
            params = {**{k: preset_params[k] for k in type(name).presets[preset]}, **params}
        return name.set_params(**params) if params else name
    cls = REGISTRY.get_class(name)
    try:
        return cls.from_preset(preset, **params)
    except TypeError as exc:
        raise PluginError(f"descriptor {name!r}: bad parameters {params}: {exc}; "
                          f"parameters: {cls._param_names()}") from None


def for_modality(descriptor, modality: str | None = None, preset: str | None = None,
                 **params) -> Descriptor:
    """The descriptor a study, a sweep or a morph uses on one modality (the one resolution).

    ``descriptor`` is a registered name or an instance. A name is built with ``preset`` when
    given, else with the preset named like ``modality`` when the plugin has one (HWKS:
    ``"skull"`` and ``"face"``), else with its defaults; ``params`` override either. An
    instance is used as it is (with ``preset`` and ``params`` applied when given).

    Examples
    --------
    >>> for_modality("hwks", "skull")
    HWKS(H=60, L=10, energies=100, variance=None, grid='paper', log=False)
    >>> for_modality("hks", "skull")
    HKS(times=100, time_index=None, scaled=False)
    """
    if isinstance(descriptor, Descriptor):
        return get(descriptor, preset, **params)
    if not isinstance(descriptor, str):
        raise PluginError(f"descriptor must be a registered name or a Descriptor, got "
                          f"{type(descriptor).__name__}")
    cls = REGISTRY.get_class(descriptor)
    if preset is None and modality is not None and modality in getattr(cls, "presets", {}):
        preset = modality
    return get(descriptor, preset, **params)


def parse_names(text) -> list[str]:
    """``"hwks,hks"`` (or a list) -> ``["hwks", "hks"]``: registered names, each once."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text)]
    if not any(names):
        raise PluginError(f"no descriptor named in {text!r}")
    if not all(names):  # "hwks," or "hwks,,hks": a name left out by mistake?
        raise PluginError(f"an empty descriptor name in {text!r}: give names separated by "
                          "single commas, e.g. hwks,hks")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PluginError(f"descriptor(s) named twice: {', '.join(dup)}")
    for n in names:
        REGISTRY.get_class(n)  # an unknown name fails here, listing what is installed
    return names


def register(cls: type, name: str | None = None) -> type:
    """Add a descriptor class at run time (for notebooks); built-ins cannot be overridden.

    Usable as a decorator::

        @descriptors.register
        class Mine(Descriptor):
            name = "mine"
            ...
    """
    if not (isinstance(cls, type) and issubclass(cls, Descriptor)):
        raise PluginError(f"descriptor plugin {cls!r} must subclass hwks_lab.descriptors.Descriptor")
    return REGISTRY.register(cls, name)


def unregister(name: str) -> None:
    REGISTRY.unregister(name)


def refresh() -> None:
    """Re-read the entry points (after installing a plugin package)."""
    REGISTRY.refresh()


def compute(spectrum, name="hwks", preset: str | None = None, **params) -> np.ndarray:
    """``get(name, preset, **params).compute(spectrum)``: an (n, d) float64 array."""
    desc = get(name, preset, **params)
    n_pos = int(np.sum(spectrum.eigenvalues > spectrum.zero_tol))
    try:
        values = np.asarray(desc.compute(spectrum), dtype=np.float64)
    except ValueError as exc:
        if n_pos >= 2:
            raise
        raise ValueError(f"{desc.name}: {exc} (k = {len(spectrum.eigenvalues)} eigenpairs hold "
                         f"{n_pos} non-zero eigenvalue(s): ask for a larger k)") from None
    if values.ndim == 1:
        values = values[:, None]
    if values.shape[1] == 0:
        raise ValueError(f"{desc.name}: no descriptor values (k = {len(spectrum.eigenvalues)} "
                         f"eigenpairs hold {n_pos} non-zero eigenvalue(s): ask for a larger k)")
    return values


__all__ = ["Descriptor", "available", "get", "get_class", "for_modality", "parse_names",
           "register", "unregister", "refresh", "compute", "REGISTRY", "GROUP"]
