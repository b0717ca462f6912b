"""Eigensolvers for the k smallest eigenpairs of ``W phi = lambda M phi`` (M diagonal).

- ``"lanczos"`` (default for meshes above ``DENSE_MAX`` vertices): block shift-invert Lanczos
  with full reorthogonalisation. ``W - sigma M`` is factorised once (CHOLMOD through
  cholespy or scikit-sparse, else SuperLU); the Krylov basis grows by blocks of ``block``
  vectors with two passes of block classical Gram-Schmidt (BLAS-3), and Rayleigh-Ritz on the
  projected matrix gives the eigenpairs; it stops on residuals. PERF-NOTES: blocked solves and
  BLAS-3 orthogonalisation are where the speed comes from, not the factorisation.
- ``"eigsh"``: SciPy's ARPACK in shift-invert mode with a SuperLU factor (the baseline).
- ``"dense"``: LAPACK on the full matrices, for small meshes and tests.

The generalized problem is turned into a standard symmetric one with ``D = M^{1/2}``:
``A = D^-1 W D^-1``, ``psi = D phi``; shift-invert applies ``(A - sigma)^-1 = D (W - sigma M)^-1 D``.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import SpectrumError
from .factor import factorize

SOLVERS = ("auto", "lanczos", "eigsh", "dense")
DENSE_MAX = 1500


def default_shift(W: sp.spmatrix, M: np.ndarray) -> float:
    """A small negative shift, relative to the mesh's scale (eigenvalues scale as 1/area).

    ``-1e-3`` on a unit sphere (area 4 pi); ``W - sigma M`` is then positive definite even
    with one zero eigenvalue per component.
    """
    return -1e-3 * 4.0 * np.pi / float(np.sum(M))


def relative_residuals(W, M, evals, evecs) -> np.ndarray:
    """``|W phi - lambda M phi| / (max(|lambda|, lambda_ref) |M phi|)`` per eigenpair.

    ``lambda_ref`` is the smallest eigenvalue above the zero tolerance, so that zero
    eigenvalues (one per component) are measured on the scale of the first non-zero one.
    """
    Mphi = M[:, None] * evecs
    R = W @ evecs - Mphi * evals[None, :]
    pos = evals[evals > zero_tolerance(evals)]
    ref = pos[0] if len(pos) else 1.0
    return np.linalg.norm(R, axis=0) / (np.maximum(np.abs(evals), ref) * np.linalg.norm(Mphi, axis=0))


def zero_tolerance(evals: np.ndarray) -> float:
    """Eigenvalues at or below this count as zero: 1e-8 of the largest one computed."""
    return 1e-8 * max(float(np.max(np.abs(evals))), 1e-300)


def fix_signs(evecs: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Deterministic signs that do not depend on vertex order or rigid motion.

    Each eigenvector gets the sign that makes its third moment ``sum_i M_i phi_i^3`` positive;
    where that moment vanishes (symmetric eigenfunctions), the entry of largest magnitude is
    made positive.
    """
    third = (M[:, None] * evecs**3).sum(axis=0)
    scale = (M[:, None] * np.abs(evecs) ** 3).sum(axis=0)
    s = np.sign(third)
    weak = np.abs(third) <= 1e-6 * scale
    if weak.any():
        idx = np.argmax(np.abs(evecs[:, weak]), axis=0)
        s[weak] = np.sign(evecs[idx, np.flatnonzero(weak)])
    s[s == 0] = 1.0
    return evecs * s[None, :]


def solve_dense(W, M, k):
    A = W.toarray() if sp.issparse(W) else np.asarray(W)
    evals, evecs = sla.eigh(A, np.diag(M), subset_by_index=[0, k - 1])
    return evals, evecs, {"solver": "dense"}


def solve_eigsh(W, M, k, sigma=None):
    sigma = default_shift(W, M) if sigma is None else sigma
    Ms = sp.diags(M).tocsc()
    evals, evecs = spla.eigsh(W, k=k, M=Ms, sigma=sigma, which="LM")
    order = np.argsort(evals)
    return evals[order], evecs[:, order], {"solver": "eigsh", "sigma": sigma}


def solve_lanczos(W, M, k, *, sigma=None, block=8, tol=1e-11, max_basis=None,
                  factor="auto", seed=0, progress=None, target_residual=1e-9):
    """Block shift-invert Lanczos with full reorthogonalisation (see module docstring).

    ``tol`` bounds each Ritz residual of the shift-invert operator relative to its Ritz
    value; once all k pass, the eigenpairs are checked against ``W phi = lambda M phi``
    (:func:`relative_residuals`) and the basis keeps growing until they are below
    ``target_residual``. ``max_basis`` caps the basis (default ``max(4k, k + 40 block)``, at most n).
    """
    n = W.shape[0]
    sigma = default_shift(W, M) if sigma is None else sigma
    t0 = time.perf_counter()
    solve, backend = factorize((W - sigma * sp.diags(M)).tocsc(), factor)
    t_factor = time.perf_counter() - t0
    d = np.sqrt(M)
    b = block
    m_max = max_basis or max(4 * k, k + 40 * b)
    m_max = min(m_max, n - b)
    m_max -= m_max % b
    if m_max <= k:
        raise SpectrumError(f"the mesh ({n} vertices) is too small for a Krylov basis of {k} + vectors; "
                            "use solver='dense'")
    V = np.empty((n, m_max + b), order="F")
    T = np.zeros((m_max + b, m_max + b))
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, b)) * d[:, None]  # smooth-ish start in the psi space
    V[:, :b], _ = np.linalg.qr(X)
    j = 0
    check_from = k + 2 * b
    next_check = max(check_from, int(2.4 * k) // b * b)
    converged = False
    n_solves = 0
    while True:
        Vj = V[:, j:j + b]
        Y = np.asfortranarray(d[:, None] * solve(d[:, None] * Vj))  # (n, b) = Op Vj
        n_solves += 1
        # local block Lanczos recurrence, then one full reorthogonalisation pass: the
        # recurrence removes most of the projection at the cost of two blocks, so one
        # BLAS-3 pass over the whole basis is enough (instead of two).
        lo = max(0, j - b)
        H = V[:, lo:j + b].T @ Y  # (<=2b, b)
        Y -= V[:, lo:j + b] @ H
        T[lo:j + b, j:j + b] += H
        basis = V[:, :j + b]
        H = basis.T @ Y  # (j+b, b)
        Y -= basis @ H
        T[:j + b, j:j + b] += H
        Q, R = np.linalg.qr(Y)
        V[:, j + b:j + 2 * b] = Q
        T[j + b:j + 2 * b, j:j + b] = R
        j += b
        if progress is not None:
            progress(j, m_max)
        if j >= next_check or j >= m_max:
            Tj = T[:j, :j]
            Ts = 0.5 * (Tj + Tj.T)
            theta, S = sla.eigh(Ts, subset_by_index=[j - k, j - 1])  # the k largest
            Rlast = T[j:j + b, j - b:j]
            res = np.linalg.norm(Rlast @ S[j - b:j, :], axis=0)
            bad = res > tol * theta
            if not bad.any():
                psi = V[:, :j] @ S  # (n, k)
                phi = psi / d[:, None]
                evals = sigma + 1.0 / theta
                true_res = relative_residuals(W, M, evals, phi)
                if true_res.max() <= target_residual:
                    converged = True
                    break
                tol = tol * max(0.01, target_residual / true_res.max())
                bad = true_res > target_residual
            if j >= m_max:
                break
            # grow by about the share that has not converged yet
            next_check = j + max(4 * b, int(0.2 * k) // b * b)
    if not converged:
        raise SpectrumError(
            f"block Lanczos did not converge: {int(bad.sum())} of {k} eigenpairs above tolerance "
            f"after a basis of {j} vectors; try solver='eigsh' or a larger max_basis")
    order = np.argsort(evals)
    info = {"solver": "lanczos", "sigma": sigma, "block": b, "basis": j, "solves": n_solves,
            "factor": backend, "factor_seconds": t_factor}
    return evals[order], phi[:, order], info


def eigenpairs(W, M, k, *, solver="auto", sigma=None, threads=1, source=None, **solver_kwargs):
    """The k smallest eigenpairs, M-orthonormal, ascending, with deterministic signs.

    ``threads`` limits BLAS threads around the solve (PERF-NOTES: 2 BLAS threads made ARPACK
    ten times slower on a 2-core machine); ``None`` leaves them as they are.
    Returns ``(evals (k,), evecs (n, k), info)``; ``info["max_residual"]`` is the largest
    :func:`relative_residuals`.
    """
    n = W.shape[0]
    where = f"{source}: " if source else ""
    if k < 1:
        raise SpectrumError(f"{where}k must be at least 1, got {k}")
    if k >= n:
        raise SpectrumError(f"{where}the mesh has {n} vertices: fewer than the {k} eigenpairs "
                            f"asked for (k must be below the number of vertices)")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if solver == "auto":
        solver = "dense" if n <= DENSE_MAX else "lanczos"
    from threadpoolctl import threadpool_limits

    t0 = time.perf_counter()
    try:
        with threadpool_limits(limits=threads) if threads else _nullcontext():
            if solver == "dense":
                evals, evecs, info = solve_dense(W, M, k)
            elif solver == "eigsh":
                evals, evecs, info = solve_eigsh(W, M, k, sigma)
            else:
                evals, evecs, info = solve_lanczos(W, M, k, sigma=sigma, **solver_kwargs)
    except SpectrumError as exc:
        raise SpectrumError(f"{where}{exc}") from None
    except (RuntimeError, np.linalg.LinAlgError, spla.ArpackError) as exc:
        raise SpectrumError(f"{where}the {solver} eigensolve failed: {exc}") from exc
    seconds = time.perf_counter() - t0
    if not (np.all(np.isfinite(evals)) and np.all(np.isfinite(evecs))):
        raise SpectrumError(f"{where}the {solver} eigensolve returned NaN or inf")
    # M-normalise (Ritz vectors already are, up to rounding) and fix signs
    norms = np.sqrt(np.einsum("i,ik,ik->k", M, evecs, evecs))
    evecs = fix_signs(evecs / norms[None, :], M)
    res = relative_residuals(W, M, evals, evecs)
    info = {**info, "seconds": seconds, "max_residual": float(res.max()), "threads": threads}
    if res.max() > 1e-8:
        warnings.warn(f"{where}eigenpairs have relative residuals up to {res.max():.2e}",
                      RuntimeWarning, stacklevel=2)
    return evals, evecs, info


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False
