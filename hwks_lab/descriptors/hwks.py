"""Harmonic Wave Kernel Signature (paper eq. 14-15): a ratio of two WKS energy levels."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from .base import Descriptor, band_pass, eigenvalues_at
from .grids import GRIDS, check_index, energy_grid, shifted_filters
from .kernels import nonzero_pairs, squared_matmul


def _logsumexp(a: np.ndarray, axis: int = -1) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    return np.squeeze(m, axis) + np.log(np.sum(np.exp(a - m), axis=axis))


def log_hwks_factor(evals, e_high: float, e_low: float, sigma: float) -> float:
    """``log H_e``, ``H_e = sum_k exp((e_H - e_L)(2 log lambda_k - e_H - e_L) / (2 sigma^2))``.

    Each term is ``g_k(e_H) / g_k(e_L)``, the ratio of the two filters; the sum is taken
    with logsumexp because the terms overflow for wide ``H - L`` or small variance factors.
    """
    log_ev = np.log(np.asarray(evals, dtype=np.float64))  # (K,)
    terms = (e_high - e_low) * (2 * log_ev - e_high - e_low) / (2 * sigma**2)  # (K,)
    return float(_logsumexp(terms))


def log_wks_levels(evals, evecs, energies, sigma: float) -> np.ndarray:
    """(n, N) ``log WKS(x, e)`` (scaled, eq. 11) without overflow or underflow of the filters.

    The filters of each energy are shifted by their largest log value (the logsumexp shift),
    which cancels in the ratio ``sum phi^2 g / sum g``.
    """
    g, _ = shifted_filters(evals, energies, sigma)  # (N, K), max 1 per row
    num = squared_matmul(evecs, g.T)  # (n, N)
    with np.errstate(divide="ignore"):
        return np.log(num) - np.log(g.sum(axis=1))[None, :]


def hwks(evals, evecs, e_high: float, e_low: float, sigma: float, log: bool = False) -> np.ndarray:
    """``HWKS(x) = H_e WKS(x, e_H) / WKS(x, e_L)`` (paper eq. 14), computed in the log domain.

    Parameters
    ----------
    evals : (K,) array of non-zero eigenvalues
    evecs : (n, K) array, M-orthonormal eigenvectors
    e_high, e_low : float
        The two log-energies ``e_H`` and ``e_L``.
    sigma : float
        The filter width of the grid.
    log : bool
        Return ``log HWKS`` (never overflows) instead of HWKS.

    Returns
    -------
    (n,) float64 array

    Examples
    --------
    With one eigenpair both WKS levels are ``phi^2``, and ``H_e`` is the single filter ratio:

    >>> float(hwks(np.array([1.0]), np.array([[2.0]]), 0.5, 0.0, 1.0)[0]) == float(np.exp(-0.125))
    True
    """
    lw = log_wks_levels(evals, evecs, [e_high, e_low], sigma)  # (n, 2)
    out = log_hwks_factor(evals, e_high, e_low, sigma) + lw[:, 0] - lw[:, 1]  # (n,)
    if log:
        return out
    if np.max(out) > np.log(np.finfo(np.float64).max):
        raise ValueError(f"hwks: values overflow float64 (log HWKS up to {np.max(out):.4g}); "
                         "use log=True")
    return np.exp(out)


def hwks_levels(evals, H: int, L: int, energies: int = 100, grid: str = "paper",
                variance: float | None = None) -> tuple[float, float, float]:
    """``(e_H, e_L, sigma)``: the ``H``-th and ``L``-th (1-based) energies of a grid."""
    n = int(energies)
    check_index("hwks", "H", H, n)
    check_index("hwks", "L", L, n)
    e, sigma = energy_grid(evals, n, grid=grid, variance=variance)
    return float(e[H - 1]), float(e[L - 1]), sigma


def auto_hwks(evals, evecs, H: int, L: int, energies: int = 100, grid: str = "paper",
              variance: float | None = None, log: bool = False) -> np.ndarray:
    """HWKS at the ``H``-th and ``L``-th energies of ``grid``."""
    e_h, e_l, sigma = hwks_levels(evals, H, L, energies, grid, variance)
    return hwks(evals, evecs, e_h, e_l, sigma, log=log)


class HWKS(Descriptor):
    """Harmonic Wave Kernel Signature, one value per vertex (SPEC section 3).

    Parameters
    ----------
    H, L : int
        1-based indices of the high and low energy levels on the grid. Presets: ``face``
        (H=80, L=30) and ``skull`` (H=60, L=10) (paper Sec. 4.2). Default: the skull's.
    energies : int
        Number of energies ``N`` of the grid (paper: 100).
    variance : float or None
        Variance factor ``c`` (None: the grid's own, 7 for the paper's grid).
    grid : {"paper", "pyfm", "aubry"}
        See :mod:`hwks_lab.descriptors.grids`.
    log : bool
        Return ``log HWKS`` instead of HWKS.
    """

    name = "hwks"
    summary = "Harmonic Wave Kernel Signature (Zhang et al.): H_e WKS(e_H) / WKS(e_L)"
    scalar: ClassVar[bool] = True
    presets: ClassVar[dict] = {"face": {"H": 80, "L": 30}, "skull": {"H": 60, "L": 10}}
    tunable: ClassVar[dict] = {"H": "high energy level (1-based)", "L": "low energy level (1-based)"}

    def __init__(self, H: int = 60, L: int = 10, energies: int = 100,
                 variance: float | None = None, grid: str = "paper", log: bool = False):
        self.H = H
        self.L = L
        self.energies = energies
        self.variance = variance
        self.grid = grid
        self.log = log
        if not isinstance(energies, (int, np.integer)) or isinstance(energies, bool) or energies < 1:
            raise ValueError(f"hwks: energies must be a positive count, got {energies!r}")
        if grid not in GRIDS:
            raise ValueError(f"hwks: unknown grid {grid!r}; grids: {', '.join(GRIDS)}")
        check_index("hwks", "H", H, energies)
        check_index("hwks", "L", L, energies)

    def resolve(self, spectrum) -> dict:
        """``e_H``, ``e_L``, ``sigma`` and ``log H_e`` on ``spectrum``."""
        evals, _ = nonzero_pairs(spectrum)
        e_h, e_l, sigma = hwks_levels(evals, self.H, self.L, self.energies, self.grid,
                                      self.variance)
        return {"e_high": e_h, "e_low": e_l, "sigma": sigma,
                "log_H_e": log_hwks_factor(evals, e_h, e_l, sigma)}

    def compute(self, spectrum) -> np.ndarray:
        evals, evecs = nonzero_pairs(spectrum)
        e_h, e_l, sigma = hwks_levels(evals, self.H, self.L, self.energies, self.grid,
                                      self.variance)
        return hwks(evals, evecs, e_h, e_l, sigma, log=self.log)[:, None]  # (n, 1)

    def spectral_filters(self, spectrum, at=None) -> dict:
        """The two band-pass filters, at the high and the low energy level."""
        r = self.resolve(spectrum)
        return band_pass({f"e_high = {r['e_high']:.3g}": r["e_high"],
                          f"e_low = {r['e_low']:.3g}": r["e_low"]}, r["sigma"],
                         eigenvalues_at(spectrum, at))

    @classmethod
    def default_grid(cls, n_energies: int = 100) -> list[dict]:
        """Every (H, L) with H and L in 10, 20, ..., 90 and H != L (72 settings; the
        paper's defaults lie on it)."""
        levels = list(range(10, n_energies, 10))
        return [{"H": h, "L": l} for h in levels for l in levels if h != l]

    def sweep(self, grid) -> list:
        """Settings that share one table of ``log WKS`` at every energy per spectrum
        (:class:`TabulatedHWKS`): a setting then only picks two columns."""
        table = {}
        base = TabulatedHWKS(**self.get_params())
        out = []
        for params in grid:
            plugin = base.set_params(**params)
            plugin.table = table
            out.append((dict(params), plugin))
        return out


class TabulatedHWKS(HWKS):
    """HWKS for sweeps over (H, L): ``log WKS`` at every energy of the grid is computed once
    per spectrum, and each setting only picks two columns (``log H_e + log WKS(e_H) -
    log WKS(e_L)``, the same log-domain formula as :class:`HWKS`). The table is shared
    between the copies :meth:`HWKS.sweep` makes; it is keyed by spectrum."""

    name = "hwks"

    @property
    def table(self) -> dict:
        return self.__dict__.setdefault("_table", {})

    @table.setter
    def table(self, value: dict) -> None:
        self.__dict__["_table"] = value

    def compute(self, spectrum) -> np.ndarray:
        table = self.table
        key = (id(spectrum), self.energies, self.grid, self.variance)
        if key not in table:
            evals, evecs = nonzero_pairs(spectrum)
            e, sigma = energy_grid(evals, self.energies, grid=self.grid, variance=self.variance)
            table[key] = (spectrum, evals, e, sigma, log_wks_levels(evals, evecs, e, sigma))
        _, evals, e, sigma, lw = table[key]
        e_h, e_l = float(e[self.H - 1]), float(e[self.L - 1])
        out = log_hwks_factor(evals, e_h, e_l, sigma) + lw[:, self.H - 1] - lw[:, self.L - 1]
        return (out if self.log else np.exp(out))[:, None]
