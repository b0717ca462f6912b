"""Heat Kernel Signature (Sun, Ovsjanikov, Guibas 2009)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from .base import Descriptor, eigenvalues_at, pick
from .grids import check_index, count_or_values, heat_times
from .kernels import nonzero_pairs, squared_matmul


def hks(evals, evecs, times, scaled: bool = False) -> np.ndarray:
    """``HKS(x, t) = sum_k exp(-lambda_k t) phi_k(x)^2``, one column per time.

    Parameters
    ----------
    evals : (K,) array of non-zero eigenvalues
    evecs : (n, K) array, M-orthonormal eigenvectors
    times : (T,) array
    scaled : bool
        Divide each column by ``sum_k exp(-lambda_k t)``.

    Returns
    -------
    (n, T) float64 array, computed as one matrix product.

    Examples
    --------
    >>> hks(np.array([1.0]), np.array([[1.0], [2.0]]), [0.0]).ravel().tolist()
    [1.0, 4.0]
    """
    evals = np.asarray(evals, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    coefs = np.exp(-np.outer(t, evals))  # (T, K)
    if scaled:
        coefs = coefs / coefs.sum(axis=1, keepdims=True)
    return squared_matmul(evecs, coefs.T)  # (n, T)


def auto_hks(evals, evecs, times=100, scaled: bool = False) -> np.ndarray:
    """HKS at ``times`` (a count: log-spaced by :func:`~hwks_lab.descriptors.grids.heat_times`)."""
    _, explicit = count_or_values("hks", "times", times)
    t = heat_times(evals, times) if explicit is None else explicit
    return hks(evals, evecs, t, scaled=scaled)


class HKS(Descriptor):
    """Heat Kernel Signature over log-spaced times (SPEC section 3).

    Parameters
    ----------
    times : int or sequence of float
        A count ``T`` of times log-spaced in ``[4 ln10/lambda_K, 4 ln10/lambda_1]``
        (default 100), or explicit times. Output ``(n, T)``.
    time_index : int or None
        1-based index of one time on that grid: the descriptor is then scalar, ``(n, 1)``.
    scaled : bool
        Divide by ``sum_k exp(-lambda_k t)`` (SPEC's optional scaling; off by default).
    """

    name = "hks"
    summary = "Heat Kernel Signature (Sun et al. 2009), log-spaced times"
    tunable: ClassVar[dict] = {"times": "number of log-spaced times",
                               "time_index": "one time (1-based) for a scalar field"}

    def __init__(self, times=100, time_index: int | None = None, scaled: bool = False):
        self.times = times
        self.time_index = time_index
        self.scaled = scaled
        n, _ = count_or_values("hks", "times", times)
        if time_index is not None:
            check_index("hks", "time_index", time_index, n)
        self.scalar = time_index is not None or n == 1

    def resolve(self, spectrum) -> dict:
        """The times used on ``spectrum``."""
        evals, _ = nonzero_pairs(spectrum)
        _, explicit = count_or_values("hks", "times", self.times)
        t = heat_times(evals, self.times) if explicit is None else explicit
        if self.time_index is not None:
            t = t[self.time_index - 1:self.time_index]
        return {"times": t}

    def dim(self, spectrum) -> int:
        return len(self.resolve(spectrum)["times"])

    def spectral_filters(self, spectrum, at=None) -> dict:
        """The heat filters ``exp(-lambda t)`` of (at most six of) the times."""
        lam = eigenvalues_at(spectrum, at)
        t = np.asarray(self.resolve(spectrum)["times"], dtype=np.float64).reshape(-1)
        return {f"t = {t[i]:.3g}": np.exp(-lam * t[i]) for i in pick(t)}

    def compute(self, spectrum) -> np.ndarray:
        evals, evecs = nonzero_pairs(spectrum)
        return hks(evals, evecs, self.resolve(spectrum)["times"], scaled=self.scaled)
