"""Wave Kernel Signature (Aubry, Schlickewei, Cremers 2011; paper eq. 11-12)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from .base import Descriptor, band_pass, eigenvalues_at, pick
from .grids import GRIDS, check_index, count_or_values, energy_grid, shifted_filters
from .kernels import nonzero_pairs, squared_matmul


def wks(evals, evecs, energies, sigma: float, scaled: bool = True) -> np.ndarray:
    """``WKS(x, e) = sum_k phi_k(x)^2 g_k(e) / sum_k g_k(e)``, one column per energy.

    Parameters
    ----------
    evals : (K,) array of non-zero eigenvalues
    evecs : (n, K) array, M-orthonormal eigenvectors
    energies : (N,) array of log-energies
    sigma : float
        Width of the filters ``g_k(e) = exp(-(e - log lambda_k)^2 / (2 sigma^2))``.
    scaled : bool
        Divide by ``sum_k g_k(e)`` (paper eq. 11's ``C_e``; on by default).

    Returns
    -------
    (n, N) float64 array: one matrix product ``phi^2 @ g^T``, no loop over energies.

    Examples
    --------
    >>> w = wks(np.array([1.0, 2.0]), np.array([[1.0, 3.0]]), [0.0, np.log(2.0)], 1e-3)
    >>> np.round(w, 12).tolist()
    [[1.0, 9.0]]
    """
    g, shift = shifted_filters(evals, energies, sigma)  # (N, K), (N,)
    # the normalisation goes into the weights, so the output is written once
    scale = 1.0 / g.sum(axis=1) if scaled else np.exp(shift)  # (N,), the shift cancels if scaled
    return squared_matmul(evecs, g.T * scale[None, :])  # (n, N)


def wks_energies(evals, energies=100, grid: str = "paper", variance: float | None = None,
                 sigma: float | None = None) -> tuple[np.ndarray, float]:
    """The energies and ``sigma`` of a WKS: a count on a grid, or explicit log-energies.

    For explicit energies without ``sigma``, sigma is the grid's for that many energies.
    """
    n, explicit = count_or_values("wks", "energies", energies)
    e, s = energy_grid(evals, n, grid=grid, variance=variance)
    if explicit is not None:
        e = explicit
    return e, float(s if sigma is None else sigma)


def auto_wks(evals, evecs, energies=100, grid: str = "paper", variance: float | None = None,
             scaled: bool = True) -> np.ndarray:
    """WKS with the energies and sigma of ``grid`` (see :mod:`hwks_lab.descriptors.grids`)."""
    e, s = wks_energies(evals, energies, grid, variance)
    return wks(evals, evecs, e, s, scaled=scaled)


class WKS(Descriptor):
    """Wave Kernel Signature on an energy grid (SPEC section 3).

    Parameters
    ----------
    energies : int or sequence of float
        A count ``N`` of energies on ``grid`` (default 100, paper Sec. 3.2) or explicit
        log-energies. Output ``(n, N)``.
    variance : float or None
        The variance factor ``c`` (None: the grid's own, 7 for "paper" and "pyfm", 6 for
        "aubry").
    grid : {"paper", "pyfm", "aubry"}
        "paper" is SPEC's reading of eq. 12; "pyfm" agrees with pyFM's ``auto_WKS``;
        "aubry" is the original code's (scale-dependent) grid.
    energy_index : int or None
        1-based index of one energy on the grid: the descriptor is then scalar ``(n, 1)``.
    sigma : float or None
        Explicit filter width (None: the grid's).
    scaled : bool
        Normalise by ``sum_k g_k(e)`` (eq. 11; on by default).

    Notes
    -----
    Departure: Aubry et al.'s code keeps the zero eigenvalue (clamped to 1e-6) in the sums;
    here, as everywhere, only eigenvalues above ``spectrum.zero_tol`` enter (SPEC section 3).
    """

    name = "wks"
    summary = "Wave Kernel Signature (Aubry et al. 2011), N energies on the paper's grid"
    tunable: ClassVar[dict] = {"energies": "number of energies", "variance": "variance factor c",
                               "energy_index": "one energy (1-based) for a scalar field"}

    def __init__(self, energies=100, variance: float | None = None, grid: str = "paper",
                 energy_index: int | None = None, sigma: float | None = None,
                 scaled: bool = True):
        self.energies = energies
        self.variance = variance
        self.grid = grid
        self.energy_index = energy_index
        self.sigma = sigma
        self.scaled = scaled
        n, _ = count_or_values("wks", "energies", energies)
        if grid not in GRIDS:
            raise ValueError(f"wks: unknown grid {grid!r}; grids: {', '.join(GRIDS)}")
        if energy_index is not None:
            check_index("wks", "energy_index", energy_index, n)
        if sigma is not None and not sigma > 0:
            raise ValueError(f"wks: sigma must be positive, got {sigma!r}")
        self.scalar = energy_index is not None or n == 1

    def resolve(self, spectrum) -> dict:
        """The energies and sigma used on ``spectrum``."""
        evals, _ = nonzero_pairs(spectrum)
        e, s = wks_energies(evals, self.energies, self.grid, self.variance, self.sigma)
        if self.energy_index is not None:
            e = e[self.energy_index - 1:self.energy_index]
        return {"energies": e, "sigma": s}

    def dim(self, spectrum) -> int:
        return len(self.resolve(spectrum)["energies"])

    def spectral_filters(self, spectrum, at=None) -> dict:
        """The band-pass filters of (at most six of) the energies."""
        r = self.resolve(spectrum)
        es = np.asarray(r["energies"], dtype=np.float64).reshape(-1)
        return band_pass({f"e = {es[i]:.3g}": es[i] for i in pick(es)}, r["sigma"],
                         eigenvalues_at(spectrum, at))

    def compute(self, spectrum) -> np.ndarray:
        evals, evecs = nonzero_pairs(spectrum)
        r = self.resolve(spectrum)
        return wks(evals, evecs, r["energies"], r["sigma"], scaled=self.scaled)
