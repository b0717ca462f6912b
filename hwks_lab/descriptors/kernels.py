"""The one product every spectral descriptor is made of: squared eigenvectors times filters.

``phi^2 @ W`` at 100k vertices x 300 eigenpairs would first allocate the 240 MB ``phi^2``
(and ``spectrum.nonzero()`` another copy of ``phi``); done in row blocks from a view of
the eigenvectors it is one cache-friendly pass, about twice as fast
(``benchmarks/bench_descriptors.py``).

Filter weights far in a Gaussian's or an exponential's tail are subnormal floats, and a
few of them make OpenBLAS's product 4-5 times slower (measured: 1.8-2.5 s against 0.4-0.7 s
for HKS at 100k x 300). Weights below ``1e-200`` of their column's largest one are set to
zero first: a relative change of the sums below ``K * 1e-200``.
"""

from __future__ import annotations

import numpy as np

BLOCK_ROWS = 4096
#: weights below this fraction of their column's largest are treated as zero
FLUSH = 1e-200


def nonzero_pairs(spectrum) -> tuple[np.ndarray, np.ndarray]:
    """What ``spectrum.nonzero()`` returns, as views (no copy) where the kept columns are
    contiguous (always, for ascending eigenvalues)."""
    evals = spectrum.eigenvalues
    idx = np.flatnonzero(evals > spectrum.zero_tol)
    if idx.size and idx[-1] - idx[0] + 1 == idx.size:
        keep = slice(int(idx[0]), int(idx[-1]) + 1)
        return evals[keep], spectrum.eigenvectors[:, keep]
    return spectrum.nonzero()


def squared_matmul(evecs, weights, block_rows: int = BLOCK_ROWS) -> np.ndarray:
    """``(evecs ** 2) @ weights`` in row blocks.

    Parameters
    ----------
    evecs : (n, K) array
    weights : (K, m) array

    Returns
    -------
    (n, m) float64 array
    """
    evecs = np.asarray(evecs, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    negligible = np.abs(weights) < FLUSH * np.abs(weights).max(axis=0, keepdims=True)
    if negligible.any():
        weights = np.where(negligible, 0.0, weights)  # (K, m), no subnormals
    n, k = evecs.shape
    out = np.empty((n, weights.shape[1]))  # (n, m)
    buf = np.empty((min(block_rows, n), k))  # (b, K)
    for start in range(0, n, block_rows):
        rows = evecs[start:start + block_rows]
        sq = buf[:len(rows)]
        np.square(rows, out=sq)
        np.matmul(sq, weights, out=out[start:start + len(rows)])
    return out
