"""The M-orthonormal block Krylov basis of the block Lanczos solver: its storage, block
Gram-Schmidt against it (BLAS-3), Cholesky QR of a new block, and Ritz vectors from it.

Every product here is a BLAS ``dgemm`` on Fortran-ordered arrays with the transpose flag
and an in-place update, which numpy's ``V.T @ Y`` does not do (it was 1.5x slower here,
8 vs 13 GFlop/s on one core): these products are most of the solver's time.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.linalg.blas import dgemm as _dgemm


def ritz_vectors(basis, T, S, theta, j: int, b: int):
    """The (n, k) Ritz vectors ``V S``, purified (Ericsson-Ruhe): ``phi <- Op phi / theta``,
    which the Lanczos relation gives for the cost of one (n, b) x (b, k) product; it removes
    what rounding leaves at vertices of tiny mass (slivers of real scans, where W multiplies
    it by its largest entries)."""
    phi = basis.combine(j, S)
    return _dgemm(1.0, basis.block(j), (T[j:j + b, j - b:j] @ S[j - b:j, :]) / theta,
                  1.0, phi, overwrite_c=1)


def project_out(V, Y, Mc):
    """``H = V^T M Y; Y -= V H`` in place (Y Fortran-ordered); returns H."""
    H = _dgemm(1.0, V, Mc * Y, trans_a=1)
    out = _dgemm(-1.0, V, H, 1.0, Y, overwrite_c=1)
    if out is not Y:  # pragma: no cover - only if Y was not Fortran-contiguous
        Y[...] = out
    return H


def reorthogonalize(basis, m, Y, Mc, Tcol) -> int:
    """Remove from ``Y`` its M-projection on the first ``m`` basis vectors (adding the
    coefficients to ``Tcol``); returns how many extra passes it needed.

    One pass is enough when it removed little (up to 6e-11 of what is left, on a bumpy
    torus); where it removed more, a second pass keeps the basis orthogonal ("twice is
    enough", Kahan-Parlett): a basis that loses orthogonality grows ghost copies of
    converged eigenvalues.
    """
    extra = 0
    for _ in range(3):
        MY = Mc * Y
        Hs = [(c0, Vc, _dgemm(1.0, Vc, MY, trans_a=1)) for c0, Vc in basis.chunks(m)]
        del MY
        h_max = 0.0
        for c0, Vc, H in Hs:
            out = _dgemm(-1.0, Vc, H, 1.0, Y, overwrite_c=1)
            if out is not Y:  # pragma: no cover
                Y[...] = out
            Tcol[c0:c0 + Vc.shape[1]] += H
            h_max = max(h_max, float(np.abs(H).max()))
        if h_max <= 1e-9 * float(np.sqrt((Mc * Y * Y).sum(axis=0).min())):
            break
        extra += 1
    return extra


def m_orthonormalize(Y, Mc, basis, m, rng):
    """``Y = Q R`` with ``Q^T M Q = I`` (Cholesky QR, twice); returns ``(Q, R)``.

    Each pass multiplies by the inverse of the b x b Cholesky factor (one ``dgemm``):
    triangular solves on the transposed (b, n) block cost twice as much (9 against 5 ms at
    50k vertices, b = 8), and the second pass restores what the inverse loses in accuracy.
    Where ``Y`` is (numerically) rank-deficient, as when the Krylov space has become
    invariant, the missing directions are filled with random vectors M-orthogonal to the
    first ``m`` basis vectors, and ``R = Q^T M Y``.
    """
    L = _m_cholesky(Y, Mc)
    if L is None:
        return _fill_rank(Y, Mc, basis, m, rng)
    Q = _times_inverse_transpose(Y, L)
    L2 = _m_cholesky(Q, Mc)
    if L2 is None:  # pragma: no cover - the first pass left Q far from orthonormal
        return _fill_rank(Y, Mc, basis, m, rng)
    return _times_inverse_transpose(Q, L2), L2.T @ L.T


def _m_cholesky(Y, Mc):
    """The lower Cholesky factor of ``Y^T M Y``, or None where ``Y`` is (nearly) rank-deficient."""
    G = _dgemm(1.0, Y, Mc * Y, trans_a=1)
    try:
        L = np.linalg.cholesky(G)
    except np.linalg.LinAlgError:
        return None
    d = np.diag(L)
    return L if d.min() > 1e-7 * d.max() else None


def _times_inverse_transpose(Y, L):
    """``Y L^-T`` as a new Fortran-ordered array."""
    Linv = sla.solve_triangular(L, np.eye(L.shape[0]), lower=True, check_finite=False)
    return _dgemm(1.0, Y, Linv, trans_b=1)


def _fill_rank(Y, Mc, basis, m, rng):
    """``(Q, Q^T M Y)``: an M-orthonormal Q spanning the numerical range of ``Y``, filled up
    with random directions M-orthogonal to the first ``m`` basis vectors."""
    G = Y.T @ (Mc * Y)
    w, U = np.linalg.eigh(G)
    keep = w > 1e-14 * max(w.max(), 1e-300)
    Z = np.asfortranarray(rng.standard_normal(Y.shape))
    Z[:, :int(keep.sum())] = Y @ U[:, keep]
    reorthogonalize(basis, m, Z, Mc, np.zeros((m, Y.shape[1])))
    Q, _ = m_orthonormalize(Z, Mc, basis, m, rng)
    return Q, Q.T @ (Mc * Y)


class ChunkedBasis:
    """The Krylov basis as Fortran-ordered chunks of columns, allocated as the basis grows.

    Preallocating the cap (4k vectors) would hold a third more memory than the basis that
    converges (about 3k); growing one array would copy it. Chunks of ``chunk_blocks``
    blocks keep both costs small, and a block never spans two chunks.
    """

    def __init__(self, n, b, cap, chunk_blocks=16):
        self.n, self.b, self.cap = n, b, cap
        self.width = b * chunk_blocks
        self._chunks: list[np.ndarray] = []

    def _locate(self, j):
        c, off = divmod(j, self.width)
        while len(self._chunks) <= c:
            self._chunks.append(np.empty((self.n, self.width), order="F"))
        return self._chunks[c], off

    def block(self, j):
        chunk, off = self._locate(j)
        return chunk[:, off:off + self.b]

    def set_block(self, j, Q):
        chunk, off = self._locate(j)
        chunk[:, off:off + self.b] = Q

    def chunks(self, m):
        """``(first column, (n, width) F-contiguous view)`` over the first ``m`` columns."""
        for c0 in range(0, m, self.width):
            yield c0, self._chunks[c0 // self.width][:, :min(self.width, m - c0)]

    def combine(self, m, S):
        """``V[:, :m] @ S`` as a new (n, S.shape[1]) Fortran array."""
        out = np.zeros((self.n, S.shape[1]), order="F")
        for c0, Vc in self.chunks(m):
            out = _dgemm(1.0, Vc, S[c0:c0 + Vc.shape[1]], 1.0, out, overwrite_c=1)
        return out
