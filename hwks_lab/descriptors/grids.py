"""Energy and time grids, and the log-normal band-pass filters that WKS and HWKS share.

Three energy grids (``grid=`` in :class:`~hwks_lab.descriptors.wks.WKS` and
:class:`~hwks_lab.descriptors.hwks.HWKS`), with ``a = log lambda_1`` and ``b = log lambda_K``
of the non-zero eigenvalues:

- ``"paper"`` (SPEC section 3, paper eq. 12; variance factor ``c = 7``):
  ``delta = (b - a)/(N + 4c)``, ``sigma = c delta``, energies
  ``linspace(a + 2 sigma, b - 2 sigma, N)``;
- ``"pyfm"`` (pyFM's ``auto_WKS``; ``c = 7``): ``sigma = c (b - a)/N``, energies
  ``linspace(a + 2 sigma, b - 2 sigma, N)``;
- ``"aubry"`` (Aubry et al.'s original MATLAB code; ``c = 6``): energies
  ``linspace(a, b / 1.02, N)``, ``sigma = c (e_2 - e_1)``. Dividing a logarithm by 1.02
  makes this grid depend on the mesh's scale (units); it is here for comparison only.
"""

from __future__ import annotations

import numpy as np

#: default variance factor of each grid
DEFAULT_VARIANCE = {"paper": 7.0, "pyfm": 7.0, "aubry": 6.0}
GRIDS = tuple(DEFAULT_VARIANCE)


def _log_range(evals: np.ndarray) -> tuple[float, float]:
    evals = np.asarray(evals, dtype=np.float64)
    if evals.size < 2 or np.any(evals <= 0):
        raise ValueError("an energy grid needs at least two positive (non-zero) eigenvalues, "
                         f"got {evals.size}")
    return float(np.log(evals.min())), float(np.log(evals.max()))


def energy_grid(evals, n: int = 100, grid: str = "paper",
                variance: float | None = None) -> tuple[np.ndarray, float]:
    """The ``n`` log-energies and the filter width ``sigma`` of a WKS grid.

    Parameters
    ----------
    evals : (K,) array
        Non-zero eigenvalues (``spectrum.nonzero()[0]``).
    n : int
        Number of energies (paper: 100).
    grid : {"paper", "pyfm", "aubry"}
        See the module docstring.
    variance : float or None
        The variance factor ``c``; None takes the grid's own (7, 7, 6).

    Returns
    -------
    energies : (n,) float64, ascending
    sigma : float

    Examples
    --------
    >>> e, s = energy_grid(np.array([1.0, np.e ** 10]), n=2, grid="paper", variance=1.0)
    >>> bool(np.isclose(s, 10 / 6)), bool(np.isclose(e[0], 2 * s))
    (True, True)
    """
    if grid not in DEFAULT_VARIANCE:
        raise ValueError(f"unknown energy grid {grid!r}; grids: {', '.join(GRIDS)}")
    n = int(n)
    if n < 1:
        raise ValueError(f"the number of energies must be positive, got {n}")
    c = DEFAULT_VARIANCE[grid] if variance is None else float(variance)
    if not c > 0:
        raise ValueError(f"the variance factor must be positive, got {variance!r}")
    a, b = _log_range(evals)
    if grid == "paper":
        sigma = c * (b - a) / (n + 4 * c)
        energies = np.linspace(a + 2 * sigma, b - 2 * sigma, n)
    elif grid == "pyfm":
        sigma = c * (b - a) / n
        energies = np.linspace(a + 2 * sigma, b - 2 * sigma, n)
    else:  # aubry
        energies = np.linspace(a, b / 1.02, n)
        step = energies[1] - energies[0] if n > 1 else (b - a)
        sigma = c * abs(step)
    return energies, float(sigma)


def log_filters(evals, energies, sigma: float) -> np.ndarray:
    """(N, K) log of the band-pass filters ``g_k(e) = exp(-(e - log lambda_k)^2 / (2 sigma^2))``."""
    log_ev = np.log(np.asarray(evals, dtype=np.float64))  # (K,)
    e = np.asarray(energies, dtype=np.float64).reshape(-1)  # (N,)
    return -np.square(e[:, None] - log_ev[None, :]) / (2.0 * sigma**2)  # (N, K)


def heat_times(evals, n: int = 100) -> np.ndarray:
    """``n`` times log-spaced in ``[4 ln10 / lambda_K, 4 ln10 / lambda_1]`` (Sun et al. 2009).

    At the smallest time the last eigenpair is damped by ``1e-4``, at the largest the first
    one is: the range over which the K computed eigenpairs carry the heat kernel.
    """
    evals = np.asarray(evals, dtype=np.float64)
    if evals.size < 1 or np.any(evals <= 0):
        raise ValueError("heat times need positive (non-zero) eigenvalues")
    n = int(n)
    if n < 1:
        raise ValueError(f"the number of times must be positive, got {n}")
    return np.geomspace(4 * np.log(10) / evals.max(), 4 * np.log(10) / evals.min(), n)


def count_or_values(owner: str, what: str, value) -> tuple[int, np.ndarray | None]:
    """A parameter that is either a count (``100``) or explicit values (``[0.1, 0.2]``)."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        if value < 1:
            raise ValueError(f"{owner}: {what} must be a positive count or a list, got {value!r}")
        return int(value), None
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.size < 1 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}: {what} must be a positive count or finite values, got {value!r}")
    return arr.size, arr


def check_index(owner: str, what: str, index, n: int) -> int:
    """A 1-based index on a grid of ``n`` points (the paper's ``H`` and ``L``)."""
    if not isinstance(index, (int, np.integer)) or isinstance(index, bool) or not 1 <= index <= n:
        raise ValueError(f"{owner}: {what} must be a 1-based index in 1..{n}, got {index!r}")
    return int(index)


def shifted_filters(evals, energies, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """``(g, shift)``: the filters divided by their largest value per energy, and its log.

    ``g_k(e) = exp(shift(e)) * g[e, k]`` with every row of ``g`` peaking at 1 (the logsumexp
    shift), so that no row underflows to zeros even where ``sigma`` is small.

    Returns
    -------
    g : (N, K) float64
    shift : (N,) float64
    """
    if not sigma > 0:
        raise ValueError(f"sigma must be positive, got {sigma!r}")
    log_g = log_filters(evals, energies, sigma)  # (N, K)
    shift = log_g.max(axis=1)  # (N,)
    return np.exp(log_g - shift[:, None]), shift
