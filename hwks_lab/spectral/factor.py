"""Sparse symmetric positive-definite factorisations with blocked solves.

The fast eigensolver factorises ``W - sigma M`` once and then solves for blocks of right-hand
sides. Backends, in order of preference for ``backend="auto"``:

- ``cholmod``: scikit-sparse's CHOLMOD (optional; needs SuiteSparse);
- ``cholespy``: CHOLMOD bundled in a wheel (a dependency of hwks_lab);
- ``superlu``: SciPy's SuperLU LU factorisation (always there, slower).
"""

from __future__ import annotations

import warnings
from typing import Callable

import numpy as np
import scipy.sparse as sp

BACKENDS = ("auto", "cholmod", "cholespy", "superlu")


def available_backends() -> list[str]:
    out = []
    try:
        import sksparse.cholmod  # noqa: F401
        out.append("cholmod")
    except Exception:
        pass
    try:
        import cholespy  # noqa: F401
        out.append("cholespy")
    except Exception:
        pass
    out.append("superlu")
    return out


def factorize(A: sp.spmatrix, backend: str = "auto") -> tuple[Callable[[np.ndarray], np.ndarray], str]:
    """Factorise the SPD matrix ``A``; returns ``(solve, backend_used)``.

    ``solve(B)`` takes an (n,) or (n, b) array and returns ``A^{-1} B``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"factor backend must be one of {BACKENDS}, got {backend!r}")
    have = available_backends()
    if backend == "auto":
        backend = have[0]
        if backend == "superlu":
            warnings.warn("no CHOLMOD found (neither scikit-sparse nor cholespy is installed): "
                          "factorising with SciPy's SuperLU instead, which works but is slower; "
                          "`pip install cholespy` for the fast path", RuntimeWarning, stacklevel=2)
    elif backend not in have:
        warnings.warn(f"factor backend {backend!r} is not installed; using {have[0]!r} instead",
                      RuntimeWarning, stacklevel=2)
        backend = have[0]
    A = sp.csc_matrix(A)
    n = A.shape[0]
    if backend == "cholmod":
        from sksparse.cholmod import cholesky

        fac = cholesky(A)
        return (lambda B: fac(B)), backend
    if backend == "cholespy":
        from cholespy import CholeskySolverD, MatrixType

        C = sp.tril(A).tocoo()
        solver = CholeskySolverD(n, C.row.astype(np.int32), C.col.astype(np.int32),
                                 np.ascontiguousarray(C.data, dtype=np.float64), MatrixType.COO)

        def solve(B):
            B = np.ascontiguousarray(B, dtype=np.float64)
            X = np.empty_like(B)
            solver.solve(B, X)
            return X

        return solve, backend
    lu = sp.linalg.splu(A)
    return (lambda B: lu.solve(np.asarray(B, dtype=np.float64))), "superlu"
