"""Point signatures for the descriptor-based initial map (a minimal WKS of our own).

ZoomOut's descriptor start needs some intrinsic, multi-scale signature on both meshes. The
descriptor package (``hwks_lab.descriptors``) is the place for these; while it has no
``wks`` plugin, this module computes a plain Wave Kernel Signature (Aubry et al. 2011) so that
the correspondence stage does not depend on it. :func:`signature` says which one it used.
"""

from __future__ import annotations

import numpy as np


def wks(evals: np.ndarray, evecs: np.ndarray, n_energies: int = 100,
        variance: float = 6.0) -> np.ndarray:
    """Wave Kernel Signature at ``n_energies`` log-energies (Aubry et al. 2011).

    Parameters
    ----------
    evals : (K,) array, non-zero eigenvalues, ascending
    evecs : (n, K) array, the matching M-orthonormal eigenvectors
    n_energies : int
    variance : float
        Width of the energy band, in multiples of the energy step (Aubry et al. use 6-7).

    Returns
    -------
    (n, n_energies) array, each column normalised by its band's weight
    """
    log_e = np.log(np.maximum(evals, 1e-300))                     # (K,)
    energies = np.linspace(log_e[0], log_e[-1], n_energies)       # (E,)
    sigma = variance * (energies[1] - energies[0]) if n_energies > 1 else 1.0
    weights = np.exp(-(energies[None, :] - log_e[:, None]) ** 2 / (2 * sigma ** 2))  # (K, E)
    weights /= weights.sum(axis=0, keepdims=True)
    return (evecs ** 2) @ weights                                   # (n, E)


def signature(spectrum, name: str = "wks", n_eigen: int = 100) -> tuple[np.ndarray, str]:
    """(n, d) signature of ``spectrum`` and where it came from.

    ``name`` is looked up in :mod:`hwks_lab.descriptors` first (when that package has a
    registry with this name); otherwise the local WKS of this module is used.
    """
    try:
        from .. import descriptors as registry

        if name in registry.available():
            return np.asarray(registry.get(name).compute(spectrum), dtype=np.float64), \
                f"hwks_lab.descriptors:{name}"
    except (ImportError, AttributeError):
        pass
    if name != "wks":
        from ..errors import PluginError

        raise PluginError(f"descriptor {name!r} is not installed; the built-in fallback is 'wks'")
    evals, evecs = spectrum.nonzero()
    n = min(n_eigen, len(evals))
    return wks(evals[:n], evecs[:, :n]), "local wks"
