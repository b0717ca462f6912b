"""Global Point Signature (Rustamov 2007): eigenvectors scaled by 1/sqrt(lambda)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from .base import Descriptor
from .kernels import nonzero_pairs


def gps(evals, evecs) -> np.ndarray:
    """``GPS(x) = (phi_1(x)/sqrt(lambda_1), ..., phi_K(x)/sqrt(lambda_K))``.

    Parameters
    ----------
    evals : (K,) array of non-zero eigenvalues
    evecs : (n, K) array, M-orthonormal eigenvectors

    Returns
    -------
    (n, K) float64 array

    Examples
    --------
    >>> gps(np.array([4.0]), np.array([[2.0], [-2.0]])).ravel().tolist()
    [1.0, -1.0]
    """
    evals = np.asarray(evals, dtype=np.float64)
    evecs = np.asarray(evecs, dtype=np.float64)
    return evecs / np.sqrt(evals)[None, :]  # (n, K)


def auto_gps(evals, evecs, n_eigen: int | None = None) -> np.ndarray:
    """GPS from the first ``n_eigen`` non-zero eigenpairs (all when None)."""
    if n_eigen is not None:
        evals, evecs = evals[:n_eigen], evecs[:, :n_eigen]
    return gps(evals, evecs)


class GPS(Descriptor):
    """Global Point Signature; one column per non-zero eigenpair used.

    Eigenvector signs are arbitrary, so GPS is not comparable across shapes as it is (SPEC
    section 3). Within one mesh it inherits the spectrum's deterministic signs (third-moment
    rule), which do not depend on vertex order or rigid motion where eigenvalues are simple;
    where they are repeated (symmetric shapes) GPS is not even defined up to sign.

    Parameters
    ----------
    n_eigen : int or None
        Number of non-zero eigenpairs to use (None: all of them). Output shape ``(n, K)``
        with ``K = n_eigen``; a spectrum with fewer non-zero eigenpairs is refused (it is
        not silently cut to what the spectrum holds: compute more eigenpairs).
    """

    name = "gps"
    min_k = 2  # one non-zero eigenpair gives a column
    summary = "Global Point Signature (Rustamov 2007): phi_k / sqrt(lambda_k), sign-sensitive"
    sign_invariant: ClassVar[bool] = False
    tunable: ClassVar[dict] = {"n_eigen": "number of non-zero eigenpairs used"}

    def __init__(self, n_eigen: int | None = None):
        self.n_eigen = n_eigen
        if n_eigen is not None and (not isinstance(n_eigen, (int, np.integer)) or n_eigen < 1):
            raise ValueError(f"gps: n_eigen must be a positive integer or None, got {n_eigen!r}")

    def required_k(self) -> int | None:
        return self.min_k if self.n_eigen is None else int(self.n_eigen) + 1

    def dim(self, spectrum) -> int:
        k = len(nonzero_pairs(spectrum)[0])
        return k if self.n_eigen is None else int(self.n_eigen)

    def compute(self, spectrum) -> np.ndarray:
        evals, evecs = nonzero_pairs(spectrum)
        if self.n_eigen is not None and self.n_eigen > len(evals):
            raise ValueError(f"gps: n_eigen={self.n_eigen} needs {self.n_eigen} non-zero "
                             f"eigenpairs, the spectrum has {len(evals)} (of k={spectrum.k}): "
                             f"compute at least k={self.n_eigen + 1} or lower n_eigen")
        return auto_gps(evals, evecs, self.n_eigen)
