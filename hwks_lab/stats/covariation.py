"""Where and how strongly two blocks covary: GPA, two-block PLS, RV and ridge CCA on arrays.

A *block* is one row per subject (``X`` (n, p): a descriptor field on the template vertices,
or template-vertex positions after :func:`gpa`), p of the order of 10^5. Nothing here forms a
(p, q) cross-covariance: :func:`subject_space` reduces a block once to ``K`` (n, r), r <= n,
with ``X_c = K V^T`` and ``V`` orthonormal (``X_c`` the column-centred block). Every inner
product of centred rows, hence every singular value, score, correlation and distance of two
blocks, is the same in ``K`` as in ``X``, so PLS, RV, CCA and their permutation tests run on
n x n matrices (the reduction is the Gram matrix ``X_c X_c^T``, computed in column chunks).

Permutation tests permute subjects of the second block: ``(1 + #{T_perm >= T}) / (1 +
permutations)``, one-sided (more covariation than by chance), as SPEC section 6 reads the
Mantel test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._threads import blas_threads
from ..errors import HwksError
from .mantel import permutation_p
from .options import PERMUTATIONS

RIDGE_GRID = tuple(10.0 ** np.arange(-3, 4))  # CCA ridge, in units of the mean variance
_CHUNK = 1 << 22  # elements of a block read at once for the Gram matrix


@dataclass(frozen=True)
class SubjectSpace:
    """A block reduced to subject space: ``X - mean = K @ V.T`` with ``V`` orthonormal.

    Attributes
    ----------
    K : (n, r) array
        Coordinates of the centred subjects (``U * s`` of the centred block's thin SVD).
    U : (n, r) array
        Left singular vectors (orthonormal, orthogonal to the vector of ones).
    s : (r,) array
        Singular values of the centred block, descending, all > 0.
    """

    K: np.ndarray
    U: np.ndarray
    s: np.ndarray

    def vectors(self, X, w) -> np.ndarray:
        """``V @ w`` (p, m) for coordinates ``w`` (r, m): axes of K as vertex-space vectors."""
        X = np.asarray(X).reshape(len(self.K), -1)
        return np.asarray(X.T @ (self.U / self.s) @ w)  # U is orthogonal to ones: no centring


def _as_block(X, name) -> np.ndarray:
    X = np.asarray(X)
    if X.ndim < 2:
        raise HwksError(f"{name}: a block needs one row per subject, got shape {X.shape}")
    X = X.reshape(len(X), -1)
    if len(X) < 3:
        raise HwksError(f"{name}: {len(X)} subjects; covariation needs at least 3")
    return X


def subject_space(X, name: str = "block", rtol: float = 1e-6) -> SubjectSpace:
    """Reduce a block (n, ...) to subject space through its Gram matrix (see the module).

    Columns are read and centred in chunks, so a memory-mapped ``.npy`` block is never
    loaded whole. Directions with a singular value below ``rtol`` times the largest are
    dropped: a centred block has rank at most n - 1, and the eigenvalues of a Gram matrix are
    known to about 1e-15 of the largest, so smaller singular values are rounding noise (they
    carry less than 1e-12 of the variance).
    """
    X = _as_block(X, name)
    n, p = X.shape
    G = np.zeros((n, n))
    raw = 0.0
    step = max(1, _CHUNK // n)
    for a in range(0, p, step):
        C = np.asarray(X[:, a:a + step], dtype=np.float64)
        if not np.all(np.isfinite(C)):
            raise HwksError(f"{name}: the block holds NaN or inf values")
        raw += float((C * C).sum())
        C = C - C.mean(axis=0)  # column means are per column: chunk-wise centring is exact
        G += C @ C.T
    lam, U = np.linalg.eigh(G)
    lam, U = lam[::-1], U[:, ::-1]
    if lam[0] <= 1e-24 * max(raw, 1e-300):
        raise HwksError(f"{name}: every subject has the same block; nothing can covary")
    keep = lam > rtol ** 2 * lam[0]
    s = np.sqrt(lam[keep])
    U = U[:, keep]
    U = U - U.mean(axis=0)  # exactly orthogonal to the vector of ones (rounding aside)
    return SubjectSpace(U * s, U, s)


def gpa(positions, tol: float = 1e-12, max_iter: int = 200) -> np.ndarray:
    """Generalised Procrustes superimposition of (n, v, 3) corresponding point sets.

    Each configuration is centred and scaled to unit centroid size, then rotated (Kabsch,
    no reflection: :func:`hwks_lab.geometry.procrustes`) onto the mean, which is recomputed and
    rescaled to unit size until it moves less than ``tol``. Returns the aligned (n, v, 3)
    configurations (shape in Kendall's sense: location, scale and rotation removed).
    """
    from ..morph import procrustes

    P = np.asarray(positions, dtype=np.float64)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[1] < 3:
        raise HwksError(f"positions: expected (subjects, vertices >= 3, 3), got {P.shape}")
    P = P - P.mean(axis=1, keepdims=True)
    size = np.sqrt((P ** 2).sum(axis=(1, 2)))
    if np.any(size <= 0):
        raise HwksError("positions: a configuration with all its points at one place")
    P = P / size[:, None, None]
    mean = P[0]
    for _ in range(max_iter):
        P = np.stack([x @ procrustes(x, mean)[0].T for x in P])
        new = P.mean(axis=0)
        new /= np.sqrt((new ** 2).sum())
        moved = np.sqrt(((new - mean) ** 2).sum())
        mean = new
        if moved < tol:
            break
    return P


# ---------------------------------------------------------------------------------------
# permutation helpers
# ---------------------------------------------------------------------------------------
def effect_size(observed, null) -> np.ndarray:
    """Z of ``observed`` among the permutation values (observed included), as geomorph does.

    ``(T - mean) / sd`` over the observed and permuted values together, with the population
    standard deviation (geomorph's ``effect.size``, without its Box-Cox transform).
    """
    null = np.asarray(null, dtype=np.float64)
    allv = np.vstack([np.atleast_1d(observed)[None, :], null.reshape(len(null), -1)])
    sd = allv.std(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(sd > 0, (allv[0] - allv.mean(axis=0)) / sd, np.nan)


def _check_pair(Kx, Ky):
    if len(Kx) != len(Ky):
        raise HwksError(f"the two blocks have different numbers of subjects: {len(Kx)} vs {len(Ky)}")


def _column_corr(a, b) -> np.ndarray:
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    den = np.sqrt((a * a).sum(axis=0) * (b * b).sum(axis=0))
    return np.where(den > 0, (a * b).sum(axis=0) / np.where(den > 0, den, 1), np.nan)


# ---------------------------------------------------------------------------------------
# two-block PLS
# ---------------------------------------------------------------------------------------
def _pls_core(Kx, Ky, axes):
    A, d, Bt = np.linalg.svd(Kx.T @ Ky, full_matrices=False)  # (rx, m), (m,), (m, ry)
    m = min(axes, len(d))
    r = _column_corr(Kx @ A[:, :m], Ky @ Bt[:m].T)
    return A[:, :m], d, Bt[:m].T, r


def pls(Kx, Ky, axes: int = 5, permutations: int = PERMUTATIONS, seed: int = 0) -> dict:
    """Two-block PLS of two subject-space blocks (``SubjectSpace.K``, same subject order).

    The SVD of the cross-covariance ``X_c^T Y_c / (n - 1)`` is that of ``K_x^T K_y / (n -
    1)`` rotated by the blocks' ``V``. Per axis (the first ``axes``): ``singular_value`` (of
    the cross-covariance matrix), ``covariance_fraction`` (its square over the sum of all
    squares: the share of the total squared cross-covariance), ``r`` (correlation of the
    paired scores, r-PLS), its permutation ``p`` and effect size ``z``. Each permutation
    re-pairs the subjects and recomputes the SVD; the k-th r-PLS of the observed data is
    compared with the k-th of each permutation.

    Returns
    -------
    dict
        ``axes`` (list of dicts as above), ``a`` (rx, m) and ``b`` (ry, m): the axes in
        subject-space coordinates (:meth:`SubjectSpace.vectors` turns them into loadings),
        ``scores_x``, ``scores_y`` (n, m), ``permutations``, ``seed``.
    """
    Kx, Ky = np.asarray(Kx, np.float64), np.asarray(Ky, np.float64)
    _check_pair(Kx, Ky)
    n = len(Kx)
    A, d, B, r = _pls_core(Kx, Ky, axes)
    m = len(r)
    rng = np.random.default_rng(seed)
    null = np.full((permutations, m), np.nan)
    with blas_threads(1):  # n x n SVDs: threads cost more than they save (about 5x here)
        for t in range(permutations):
            perm = rng.permutation(n)
            rp = _pls_core(Kx, Ky[perm], m)[3]
            null[t, :len(rp)] = rp
    p = permutation_p(r, null) if permutations else np.full(m, np.nan)
    z = effect_size(r, null) if permutations else np.full(m, np.nan)
    total = float((d ** 2).sum())
    out_axes = [{"singular_value": float(d[k] / (n - 1)),
                 "covariance_fraction": float(d[k] ** 2 / total) if total > 0 else float("nan"),
                 "r": float(r[k]), "p": float(p[k]), "z": float(z[k])} for k in range(m)]
    return {"axes": out_axes, "a": A, "b": B, "scores_x": Kx @ A, "scores_y": Ky @ B,
            "permutations": int(permutations), "seed": int(seed)}


# ---------------------------------------------------------------------------------------
# RV coefficient
# ---------------------------------------------------------------------------------------
def rv(Kx, Ky, permutations: int = PERMUTATIONS, seed: int = 0) -> dict:
    """RV coefficient ``tr(S_xy S_yx) / sqrt(tr(S_xx^2) tr(S_yy^2))`` and its permutation p.

    Computed from the subjects' Gram matrices ``G = K K^T``: ``<G_x, G_y> / (|G_x| |G_y|)``.
    """
    Kx, Ky = np.asarray(Kx, np.float64), np.asarray(Ky, np.float64)
    _check_pair(Kx, Ky)
    Gx, Gy = Kx @ Kx.T, Ky @ Ky.T
    den = np.sqrt((Gx * Gx).sum() * (Gy * Gy).sum())
    value = float((Gx * Gy).sum() / den)
    rng = np.random.default_rng(seed)
    null = np.empty(permutations)
    for t in range(permutations):
        perm = rng.permutation(len(Kx))
        null[t] = (Gx * Gy[np.ix_(perm, perm)]).sum() / den
    p = float(permutation_p(value, null[:, None])[0]) if permutations else float("nan")
    return {"value": value, "p": p, "permutations": int(permutations), "seed": int(seed)}


# ---------------------------------------------------------------------------------------
# ridge CCA
# ---------------------------------------------------------------------------------------
def _whiten(K, ridge):
    """``(U, f, W, s)`` of a centred K = U s W^T; f = s / sqrt(s^2 + lambda)."""
    U, s, Wt = np.linalg.svd(K - K.mean(axis=0), full_matrices=False)
    keep = s > 1e-12 * s[0]
    U, s, Wt = U[:, keep], s[keep], Wt[keep]
    lam = ridge * float(np.mean(s ** 2))
    return U, s / np.sqrt(s ** 2 + lam), Wt.T, s, lam


def _cca_fit(Kx, Ky, ridge, m):
    """Weights (rx, m), (ry, m) and the in-sample canonical correlations."""
    Ux, fx, Wx, sx, lx = _whiten(Kx, ridge)
    Uy, fy, Wy, sy, ly = _whiten(Ky, ridge)
    P, rho, Qt = np.linalg.svd((Ux * fx).T @ (Uy * fy), full_matrices=False)
    m = min(m, len(rho))
    a = Wx @ (P[:, :m] / np.sqrt(sx ** 2 + lx)[:, None])
    b = Wy @ (Qt[:m].T / np.sqrt(sy ** 2 + ly)[:, None])
    return a, b


def _cca_cv(Kx, Ky, ridge, folds, seed):
    """Out-of-fold correlation of the first canonical variates at one ridge.

    Each fold's held-out scores are centred on their own mean, then pooled: the sign of a
    fold's pair of canonical vectors is arbitrary (the SVD's), and a pooled correlation of
    uncentred scores would change with it.
    """
    n = len(Kx)
    fold = np.random.default_rng(seed).permutation(n) % folds
    tx, ty = np.empty(n), np.empty(n)
    for f in range(folds):
        tr, te = fold != f, fold == f
        a, b = _cca_fit(Kx[tr], Ky[tr], ridge, 1)
        tx[te] = Kx[te] @ a[:, 0]
        ty[te] = Ky[te] @ b[:, 0]
        tx[te] -= tx[te].mean()
        ty[te] -= ty[te].mean()
    den = np.sqrt((tx @ tx) * (ty @ ty))
    return float(tx @ ty / den) if den > 0 else float("nan")


def cca(Kx, Ky, components: int = 5, ridge=None, folds: int = 5, seed: int = 0) -> dict:
    """Ridge-regularised canonical correlation analysis of two subject-space blocks.

    Maximises ``corr(X_c a, Y_c b)`` with ``a^T (X_c^T X_c + lambda_x I) a = 1`` (and the same
    for b): with p >> n the unregularised canonical correlations are all 1. ``lambda =
    ridge * mean(s^2)`` (s: the block's singular values), so ``ridge`` is relative to the mean
    variance per direction and the same for both blocks. ``ridge=None`` chooses it from
    :data:`RIDGE_GRID` by ``folds``-fold cross-validation: the ridge whose out-of-fold first
    canonical variates correlate best (the smaller on a tie).

    Returns
    -------
    dict
        ``r``: the in-sample correlations of the first ``components`` canonical variate
        pairs at the chosen ridge; ``r_cv``: the out-of-fold correlation of the first pair
        (None when ``ridge`` is given); ``ridge``, ``lambda_x``, ``lambda_y``.
    """
    Kx, Ky = np.asarray(Kx, np.float64), np.asarray(Ky, np.float64)
    _check_pair(Kx, Ky)
    r_cv = None
    if ridge is None:
        if len(Kx) < 2 * folds:
            raise HwksError(f"cca: {len(Kx)} subjects are too few for {folds}-fold "
                            "cross-validation of the ridge; pass ridge=")
        with blas_threads(1):
            scores = [_cca_cv(Kx, Ky, c, folds, seed) for c in RIDGE_GRID]
        best = int(np.nanargmax(scores))
        ridge, r_cv = RIDGE_GRID[best], scores[best]
    if not ridge >= 0:
        raise HwksError(f"cca: ridge must be >= 0, got {ridge}")
    a, b = _cca_fit(Kx, Ky, ridge, components)
    r = _column_corr((Kx - Kx.mean(axis=0)) @ a, (Ky - Ky.mean(axis=0)) @ b)
    return {"r": [float(x) for x in r], "r_cv": r_cv, "ridge": float(ridge),
            "folds": int(folds), "a": a, "b": b}
