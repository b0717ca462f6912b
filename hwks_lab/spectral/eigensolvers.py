"""Eigensolvers for the k smallest eigenpairs of ``W phi = lambda M phi`` (M diagonal).

- ``"lanczos"`` (default for meshes above ``DENSE_MAX`` vertices): block shift-invert Lanczos
  with full reorthogonalisation. ``W - sigma M`` is factorised once (CHOLMOD through
  cholespy or scikit-sparse, else SuperLU); the Krylov basis of ``Op = (W - sigma M)^-1 M``
  grows by blocks of ``block`` vectors, M-orthonormal, reorthogonalised by block classical
  Gram-Schmidt (BLAS-3), and Rayleigh-Ritz on the projected matrix gives the eigenpairs; it
  stops on residuals. PERF-NOTES: blocked solves and BLAS-3 orthogonalisation are where the
  speed comes from, not the factorisation.
- ``"eigsh"``: SciPy's ARPACK in shift-invert mode with a SuperLU factor (the baseline).
- ``"dense"``: LAPACK on the full matrices, for small meshes and tests.

``Op`` is self-adjoint in the M inner product, so the Lanczos method works on ``phi``
directly (as ARPACK's generalized shift-invert mode does). The symmetric form
``D (W - sigma M)^-1 D`` with ``D = M^{1/2}`` would need ``phi = D^-1 psi`` at the end, and
on real scans with slivers (vertex masses down to 1e-9 of the median, openforge skull a)
``D^-1`` amplifies rounding until the residuals stall near 1e-7.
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
from .krylov import ChunkedBasis, m_orthonormalize, project_out, reorthogonalize, ritz_vectors
from .options import SOLVER_NAMES as SOLVERS  # their one home

DENSE_MAX = 1500


def default_shift(W: sp.spmatrix, M: np.ndarray) -> float:
    """A small negative shift, relative to the mesh's scale (eigenvalues scale as 1/area).

    ``-1e-3`` on a unit sphere (area 4 pi); ``W - sigma M`` is then positive definite even
    with one zero eigenvalue per component.
    """
    return -1e-3 * 4.0 * np.pi / float(np.sum(M))


def relative_residuals(W, M, evals, evecs, *, chunk: int = 64) -> np.ndarray:
    """``|W phi - lambda M phi| / (max(|lambda|, lambda_ref) |M phi|)`` per eigenpair.

    ``lambda_ref`` is the smallest eigenvalue above the zero tolerance, so that zero
    eigenvalues (one per component) are measured on the scale of the first non-zero one
    (or on :func:`area_scale` when every eigenvalue computed is zero, e.g. ``k=1``).
    Computed ``chunk`` eigenvectors at a time, so that it needs no (n, k) temporaries.
    """
    evals = np.asarray(evals, dtype=np.float64)
    ref = _residual_ref(evals, float(np.sum(M)))
    out = np.empty(len(evals))
    for c in range(0, len(evals), chunk):
        X = evecs[:, c:c + chunk]
        Mphi = M[:, None] * X
        R = W @ X
        R -= Mphi * evals[None, c:c + chunk]
        out[c:c + chunk] = np.linalg.norm(R, axis=0) / (
            np.maximum(np.abs(evals[c:c + chunk]), ref) * np.linalg.norm(Mphi, axis=0))
    return out


def area_scale(area: float | None) -> float:
    """``4 pi / area``: the eigenvalue scale of a surface of this area (the unit sphere's
    first non-zero eigenvalue is 2 of it). 0 when the area is not known."""
    return 4.0 * np.pi / float(area) if area else 0.0


def zero_tolerance(evals: np.ndarray, area: float | None = None) -> float:
    """Eigenvalues at or below this count as zero: 1e-8 of the largest one computed, or of
    :func:`area_scale` where that is larger.

    The area matters when every eigenvalue computed is (near) zero, e.g. ``k=1`` or as many
    components as k: 1e-8 of a rounding-level "largest" eigenvalue would call the zero
    eigenvalue non-zero.
    """
    return 1e-8 * max(float(np.max(np.abs(evals))), area_scale(area), 1e-300)


def _residual_ref(evals: np.ndarray, area: float | None) -> float:
    """The eigenvalue scale residuals of zero eigenvalues are measured on: the smallest
    non-zero eigenvalue computed, else the area's scale."""
    pos = evals[evals > zero_tolerance(evals, area)]
    return float(pos.min()) if len(pos) else (area_scale(area) or 1.0)


def fix_signs(evecs: np.ndarray, M: np.ndarray, *, inplace: bool = False) -> np.ndarray:
    """Deterministic signs that do not depend on vertex order or rigid motion.

    Each eigenvector gets the sign that makes its third moment ``sum_i M_i phi_i^3`` positive;
    where that moment vanishes (symmetric eigenfunctions), the entry of largest magnitude is
    made positive. ``inplace=True`` flips the columns of ``evecs`` itself.
    """
    k = evecs.shape[1]
    third = np.empty(k)
    scale = np.empty(k)
    for c in range(0, k, 64):  # no (n, k) temporaries
        X = evecs[:, c:c + 64]
        X2 = X * X
        third[c:c + 64] = M @ (X2 * X)
        scale[c:c + 64] = M @ (X2 * np.abs(X))
    s = np.sign(third)
    weak = np.abs(third) <= 1e-6 * scale
    if weak.any():
        idx = np.argmax(np.abs(evecs[:, weak]), axis=0)
        s[weak] = np.sign(evecs[idx, np.flatnonzero(weak)])
    s[s == 0] = 1.0
    if inplace:
        evecs *= s[None, :]
        return evecs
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


def solve_lanczos(W, M, k, *, sigma=None, block=8, tol=None, max_basis=None,
                  factor="auto", seed=0, progress=None, target_residual=1e-9):
    """Block shift-invert Lanczos with full reorthogonalisation (see module docstring).

    Stops when every one of the k eigenpairs has a relative residual
    ``|W phi - lambda M phi| / (max(|lambda|, lambda_1) |M phi|)`` (:func:`relative_residuals`)
    below ``target_residual``, or, on badly conditioned meshes, when the residuals have
    reached their rounding floor (within 10x of the target and no longer improving); the
    residuals come back in ``info["residuals"]``. During the iteration they are estimated without
    forming a Ritz vector (the Lanczos relation gives them from the next block: see
    ``_estimated_residuals``); ``tol``, if given, is the bound those estimates must reach
    before the exact check (default ``target_residual / 2``). ``max_basis`` caps the basis
    (default ``max(4k, k + 40 block)``, at most n); the basis is stored in chunks allocated
    as it grows, so memory follows the basis actually needed (about 3k vectors), not the cap.

    Speed (PERF-NOTES): the time goes into the full reorthogonalisation, a pass of two
    matrix products over the whole basis per block. They are called as BLAS ``dgemm`` on the
    Fortran-ordered chunks with the transpose flag and an in-place update, which numpy's
    ``V.T @ Y`` does not do (it was 1.5x slower here, 8 vs 13 GFlop/s on one core).
    """
    n = W.shape[0]
    sigma = default_shift(W, M) if sigma is None else sigma
    t0 = time.perf_counter()
    shifted = (W - sigma * sp.diags(M)).tocsc()
    solve, backend = factorize(shifted, factor)
    t_factor = time.perf_counter() - t0
    Mc = np.ascontiguousarray(M, dtype=np.float64)[:, None]  # (n, 1)
    b = int(block)
    m_max = _basis_cap(n, k, b, max_basis)
    basis = ChunkedBasis(n, b, m_max + b)
    T = np.zeros((m_max + b, m_max + b))
    rng = np.random.default_rng(seed)
    # start in the range of Op, as ARPACK does in its generalized shift-invert mode: a
    # random start has arbitrary values at vertices of tiny mass (slivers of real scans),
    # which W multiplies by its largest entries, and the Ritz vectors would keep them
    X = np.asfortranarray(solve(Mc * rng.standard_normal((n, b))))
    basis.set_block(0, m_orthonormalize(X, Mc, basis, 0, rng)[0])
    gate = 0.5 * target_residual if tol is None else tol
    mean_mass = float(np.mean(M))
    j = 0
    next_check = max(k + 2 * b, int(2.2 * k) // b * b)  # it converges near 2.8k
    history = []  # (basis size, largest estimated residual) at each check
    converged = False
    n_solves = n_checks = n_extra_passes = 0
    max_est = max_true = prev_true = np.inf
    last_exact = 0
    while True:
        n_extra_passes += _extend(basis, T, j, b, solve, Mc, rng)
        n_solves += 1
        j += b
        if progress is not None:
            progress(j, m_max)
        if j >= next_check or j >= m_max:
            n_checks += 1
            theta, S, evals, max_est = _rayleigh_ritz(T, j, k, b, sigma, shifted, basis,
                                                      mean_mass)
            history.append((j, max_est))
            # the estimate has a rounding floor: when it stalls near the end, or the basis is
            # full, check the exact residuals anyway
            stalled = (len(history) >= 2 and max_est < 1e-4 and max_est > 0.5 * history[-2][1]
                       and j - last_exact >= max(4 * b, k // 4))
            if max_est <= gate or stalled or j >= m_max:
                last_exact = j
                phi = ritz_vectors(basis, T, S, theta, j, b)
                true_res = relative_residuals(W, M, evals, phi)
                prev_true, max_true = max_true, float(true_res.max())
                # below the target, or at the rounding floor of W phi - lambda M phi (about
                # 2e-9 on openforge skull a, where W has entries of 4e5 at slivers; eigsh
                # reaches 1.5e-9 there): no better than at the last check and within 10x
                if max_true <= target_residual or (
                        max_true <= 10 * target_residual and max_true > 0.5 * prev_true):
                    converged = True
                    break
                del phi
                if max_est <= gate:
                    gate *= max(0.01, target_residual / max_true)
            if j >= m_max:
                break
            next_check = j + _next_step(history, gate, b, k)
    if not converged:
        raise SpectrumError(
            f"block Lanczos did not converge: eigenpairs have relative residuals up to "
            f"{min(max_est, max_true):.2e} (target {target_residual:.0e}) after a basis of {j} "
            "vectors; try solver='eigsh' or a larger max_basis")
    order = np.argsort(evals)
    info = {"solver": "lanczos", "sigma": sigma, "block": b, "basis": j, "solves": n_solves,
            "checks": n_checks, "extra_passes": n_extra_passes, "factor": backend,
            "factor_seconds": t_factor, "residuals": true_res[order]}
    return evals[order], phi[:, order], info


def _rayleigh_ritz(T, j: int, k: int, b: int, sigma: float, shifted, basis, mean_mass):
    """``(theta, S, evals, max_est)``: the k largest Ritz values of the projected matrix
    ``T[:j, :j]``, its eigenvectors, the eigenvalues ``sigma + 1 / theta`` and the largest
    estimated residual (:func:`_estimated_residuals`)."""
    Ts = T[:j, :j]
    Ts = 0.5 * (Ts + Ts.T)
    # all eigenpairs, keeping the k largest: LAPACK's divide and conquer is faster
    # here than its subset driver (0.12 s against 0.16 s at 880 x 880)
    theta, S = sla.eigh(Ts, driver="evd", check_finite=False)
    theta, S = theta[j - k:], S[:, j - k:]
    evals = sigma + 1.0 / theta
    est = _estimated_residuals(shifted, basis.block(j), T[j:j + b, j - b:j],
                               S[j - b:j, :], theta, evals, mean_mass)
    return theta, S, evals, float(est.max())


def _basis_cap(n: int, k: int, b: int, max_basis=None) -> int:
    """The largest Krylov basis (a multiple of the block ``b``, below ``n``)."""
    m_max = max_basis or max(4 * k, k + 40 * b)
    m_max = min(m_max, n - b)
    m_max -= m_max % b
    if m_max <= k:
        raise SpectrumError(f"the mesh ({n} vertices) is too small for a Krylov basis of {k} + vectors; "
                            "use solver='dense'")
    return m_max


def _extend(basis, T, j: int, b: int, solve, Mc, rng) -> int:
    """One block step: ``Y = Op V_j``, the block Lanczos recurrence (previous and current
    block), full reorthogonalisation over the whole basis in the M inner product, and the
    new block ``V_{j+b}`` with its ``T`` entries; returns the extra passes it needed."""
    Y = np.asfortranarray(solve(Mc * basis.block(j)))  # (n, b) = Op Vj
    for lo in (j - b, j):
        if lo >= 0:
            T[lo:lo + b, j:j + b] += project_out(basis.block(lo), Y, Mc)
    extra = reorthogonalize(basis, j + b, Y, Mc, T[:, j:j + b])
    Q, R = m_orthonormalize(Y, Mc, basis, j + b, rng)
    basis.set_block(j + b, Q)
    T[j + b:j + 2 * b, j:j + b] = R
    return extra


def _estimated_residuals(shifted, Q, R, S_last, theta, evals, mean_mass):
    """Relative residuals of the Ritz pairs, from the Lanczos relation, without Ritz vectors.

    ``Op V = V T + Q R E^T`` with ``Op = (W - sigma M)^-1 M`` gives, for a Ritz pair
    ``(theta, phi = V s)``, ``W phi - lambda M phi = -(W - sigma M) Q R s_last / theta``
    (``lambda = sigma + 1/theta``). Its norm comes from the b x b Gram matrix of
    ``Z = (W - sigma M) Q``; ``|M phi|`` is taken as ``sqrt(mean(M))`` (exact for an
    M-normalised vector spread evenly), so this is an estimate: the exact residuals are
    checked before the iteration stops.
    """
    Z = shifted @ Q  # (n, b)
    G = Z.T @ Z  # (b, b)
    C = R @ S_last  # (b, k)
    norms = np.sqrt(np.maximum(np.einsum("ik,ij,jk->k", C, G, C), 0.0)) / np.abs(theta)
    ref = _residual_ref(evals, mean_mass * Q.shape[0])
    return norms / (np.maximum(np.abs(evals), ref) * np.sqrt(mean_mass))


def _next_step(history, gate, b, k):
    """How far to grow the basis before the next check.

    The largest residual falls faster than geometrically with the basis size (about tenfold
    per 24 vectors near the end, with 300 eigenpairs); extrapolating geometrically from the last two
    checks overestimates the vectors still needed, so take three quarters of that, between
    one block and a quarter of k. A check costs an eigendecomposition of the projected
    matrix (about three blocks' worth of work at 20k vertices, a fraction of one at 200k).
    """
    first = max(2 * b, int(0.1 * k) // b * b)
    if len(history) < 2:
        return first
    (j0, r0), (j1, r1) = history[-2], history[-1]
    if not (0 < r1 < r0):
        return first
    slope = (np.log(r1) - np.log(r0)) / (j1 - j0)  # negative
    need = (np.log(gate) - np.log(r1)) / slope
    step = int(np.ceil(0.75 * need / b)) * b
    return int(min(max(step, b), max(first, int(0.25 * k) // b * b)))


def eigenpairs(W, M, k, *, solver="auto", sigma=None, threads=1, source=None, **solver_kwargs):
    """The k smallest eigenpairs, M-orthonormal, ascending, with deterministic signs.

    ``threads`` limits BLAS threads around the solve (the dense solver always uses one);
    ``None`` leaves them as they are. The callers' policy is ``hwks_lab._threads.solve_threads``.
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
    if solver == "dense" and threads is not None:
        # small problems: a second thread saves little, and one thread makes their bits the
        # same under every thread setting (a study's pair equals similarity() exactly)
        threads = 1
    from .._threads import blas_threads

    t0 = time.perf_counter()
    try:
        with blas_threads(threads):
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
    if not (np.all(np.isfinite(evals)) and np.all(np.isfinite(evecs))):
        raise SpectrumError(f"{where}the {solver} eigensolve returned NaN or inf")
    # M-normalise (Ritz vectors already are, up to rounding) and fix signs, in place: the
    # solvers return arrays of their own, and an (n, k) copy is 480 MB at 200k vertices
    evecs = np.asarray(evecs, dtype=np.float64)
    norms = np.sqrt(np.einsum("i,ik,ik->k", M, evecs, evecs))
    evecs /= norms[None, :]
    evecs = fix_signs(evecs, M, inplace=True)
    # the relative residual does not change with the scale or sign of phi: reuse the
    # solver's where it checked them (block Lanczos does, as its stopping test)
    res = info.pop("residuals", None)
    if res is None:
        res = relative_residuals(W, M, evals, evecs)
    seconds = time.perf_counter() - t0
    info = {**info, "seconds": seconds, "max_residual": float(res.max()), "threads": threads}
    if res.max() > 1e-8:
        warnings.warn(f"{where}eigenpairs have relative residuals up to {res.max():.2e}",
                      RuntimeWarning, stacklevel=2)
    return evals, evecs, info
