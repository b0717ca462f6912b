"""From a skull block, its face block: PLS (or ridge) regression with nested cross-validation.

Blocks are one row per subject, ``X`` (n, p) the skull, ``Y`` (n, q) the face. Everything is
fitted in subject space (:func:`hwks_lab.stats.covariation.subject_space`: ``X - mean = K
V^T``, V orthonormal, computed once for the whole cohort). Both regressions are equivariant
under orthogonal changes of the columns and depend on a training set only through it, so a
model fitted on the training rows of ``K`` predicts exactly what the same model fitted on the
training rows of ``X`` predicts (V only changes coordinates; every held-out row lies in its
span). The held-out subjects never enter a fit: the whole-cohort V is an isometry, not an
estimate.

- **PLS regression** (:func:`fit_pls`): NIPALS PLS2 as scikit-learn's ``PLSRegression(scale=
  False)`` computes it, each weight vector the first left singular vector of the deflated
  ``X_k^T Y_k`` (by an SVD, not power iterations), ``X`` and ``Y`` deflated by their
  regressions on the score, coefficients ``W (P^T W)^-1 Q^T``.
- **Ridge** (:func:`fit_ridge`): ``B = (X_c^T X_c + lambda I)^-1 X_c^T Y_c``, ``lambda =
  ridge * mean(s^2)`` as the covariation's CCA scales it (:data:`RIDGE_GRID`).

Cross-validation (:func:`cross_validate`): an **outer** k-fold split (``k = min(10, n // 2)``,
seeded; 10 folds as in Nguyen et al. 2020, and at least two held-out faces per fold for the
identification) gives every subject a held-out prediction; in each training set an **inner**
``min(5, n_train)``-fold split chooses the complexity (PLS components 0 .. 10, or the ridge)
with the least inner squared error (the smaller on a tie), on the training subjects only;
0 components, the training mean face, is one of the choices, so that a skull that predicts
nothing costs nothing.
The baseline of a held-out subject is its training folds' mean face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._threads import blas_threads
from ..errors import HwksError
from .covariation import RIDGE_GRID
from .identification import _rank_of_truth, folds_of, identification

METHODS = ("pls", "ridge")
MAX_COMPONENTS = 10
OUTER_FOLDS = 10
INNER_FOLDS = 5
PERMUTATIONS = 99  # each permutation re-runs the outer cross-validation


@dataclass(frozen=True)
class LinearModel:
    """``predict(x) = y_mean + (x - x_mean) @ A @ B.T``: a fitted regression, factored.

    Attributes
    ----------
    x_mean : (p,) array
    y_mean : (q,) array
    A : (p, c) array
        PLS: the x rotations ``W (P^T W)^-1``; ridge: ``W diag(s / (s^2 + lambda))``.
    B : (q, c) array
        PLS: the y loadings ``Q``; ridge: ``Y_c^T U``.
    """

    x_mean: np.ndarray
    y_mean: np.ndarray
    A: np.ndarray
    B: np.ndarray

    def predict(self, X) -> np.ndarray:
        """(m, q) the predicted rows of the new rows ``X`` (m, p)."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        return self.y_mean + ((X - self.x_mean) @ self.A) @ self.B.T

    def coef(self) -> np.ndarray:
        """(p, q) the coefficient matrix ``A B^T`` (small blocks only)."""
        return self.A @ self.B.T


def _centre(X, Y):
    X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
    if len(X) != len(Y):
        raise HwksError(f"prediction: the blocks have {len(X)} and {len(Y)} rows")
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    return X - mx, Y - my, mx, my


def _coordinates(M):
    """``(K, V)`` with ``M = K V^T``, V orthonormal: M's row space (M itself when it has no
    more columns than rows, V None). PLS is equivariant under V, so it runs on K."""
    if M.shape[1] <= len(M):
        return M, None
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    keep = s > 1e-12 * s[0] if s[0] > 0 else s > 0
    return U[:, keep] * s[keep], Vt[keep].T


def pls_path(X, Y, components: int) -> list[LinearModel]:
    """NIPALS PLS2 models with 1 .. ``components`` components (one run: each is a prefix).

    Wide blocks (more columns than rows) are first written in their row space (one thin
    SVD each), so every SVD of the loop is at most n x n, and the factors are mapped back.
    """
    Xc, Yc, mx, my = _centre(X, Y)
    Xk, Vx = _coordinates(Xc)
    Yk, Vy = _coordinates(Yc)
    scale = max(1.0, float(np.abs(Yc).max())) if Yc.size else 1.0
    W, P, Q, models = [], [], [], []
    for _ in range(components):
        if not np.any(np.abs(Yk) > 1e-13 * scale):
            break  # Y fully explained: scikit-learn stops here too
        u, s, _ = np.linalg.svd(Xk.T @ Yk, full_matrices=False)
        t = Xk @ u[:, 0]
        tt = float(t @ t)
        if s[0] == 0 or tt <= 0:
            break
        p, q = Xk.T @ t / tt, Yk.T @ t / tt
        Xk, Yk = Xk - np.outer(t, p), Yk - np.outer(t, q)
        W.append(u[:, 0]), P.append(p), Q.append(q)
        Wm, Pm, Qm = np.array(W).T, np.array(P).T, np.array(Q).T
        A = Wm @ np.linalg.inv(Pm.T @ Wm)
        models.append(LinearModel(mx, my, A if Vx is None else Vx @ A,
                                  Qm if Vy is None else Vy @ Qm))
    if not models:
        raise HwksError("prediction: the skull block explains nothing of the face block "
                        "(a block is constant)")
    return models


def mean_model(X, Y) -> LinearModel:
    """The model of no components: every prediction is the training mean of ``Y``."""
    X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
    return LinearModel(X.mean(axis=0), Y.mean(axis=0), np.zeros((X.shape[1], 1)),
                       np.zeros((Y.shape[1], 1)))


def fit_pls(X, Y, components: int) -> LinearModel:
    """PLS regression of ``Y`` on ``X`` with ``components`` components (scale=False; 0: the
    training mean, :func:`mean_model`)."""
    return pls_path(X, Y, components)[-1] if components > 0 else mean_model(X, Y)


def ridge_path(X, Y, ridges) -> list[LinearModel]:
    """Ridge regressions of ``Y`` on ``X``, one per relative ridge (``lambda = r mean(s^2)``)."""
    Xc, Yc, mx, my = _centre(X, Y)
    U, s, Vt = np.linalg.svd(Xc, full_matrices=False)
    keep = s > 1e-12 * s[0]
    U, s, Vt = U[:, keep], s[keep], Vt[keep]
    B = Yc.T @ U                                          # (q, r)
    out = []
    for r in ridges:
        lam = float(r) * float(np.mean(s ** 2))
        out.append(LinearModel(mx, my, Vt.T * (s / (s ** 2 + lam)), B))
    return out


def fit_ridge(X, Y, ridge: float) -> LinearModel:
    """Ridge regression of ``Y`` on ``X`` at the relative ridge ``ridge`` (see the module)."""
    return ridge_path(X, Y, [ridge])[0]


def kfold(n: int, folds: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(train, test)]`` index arrays of a seeded balanced k-fold split of n subjects."""
    fold = folds_of(n, folds, seed)
    return [(np.flatnonzero(fold != f), np.flatnonzero(fold == f)) for f in range(folds)]


def outer_folds(n: int) -> int:
    """``min(OUTER_FOLDS, n // 2)``: at least two held-out faces in each fold."""
    return int(min(OUTER_FOLDS, n // 2))


def _grid(method, n_train_inner):
    if method == "pls":  # 0: the mean face, when no component predicts better
        return list(range(0, max(1, min(MAX_COMPONENTS, n_train_inner - 1)) + 1))
    return list(RIDGE_GRID)


def _path(method, X, Y, grid):
    if method == "pls":
        return [mean_model(X, Y)] + pls_path(X, Y, max(grid))  # index g: g components
    return ridge_path(X, Y, grid)


def choose(X, Y, method: str = "pls", folds: int = INNER_FOLDS, seed: int = 0,
           split=kfold):
    """The complexity (components or ridge) of least ``folds``-fold squared error on X, Y."""
    n = len(X)
    splits = split(n, min(folds, n), seed)
    grid = _grid(method, min(len(tr) for tr, _ in splits))
    sse = np.zeros(len(grid))
    for tr, te in splits:
        models = _path(method, X[tr], Y[tr], grid)
        for g in range(len(grid)):
            m = models[min(g, len(models) - 1)]
            sse[g] += float(((m.predict(X[te]) - Y[te]) ** 2).sum())
    return grid[int(np.argmin(sse))]  # argmin: the first (smallest) of equal errors


def fit(method: str, X, Y, complexity) -> LinearModel:
    """The ``method`` model at ``complexity`` (components or relative ridge)."""
    return fit_pls(X, Y, complexity) if method == "pls" else fit_ridge(X, Y, complexity)


def cross_validate(X, Y, method: str = "pls", folds: int | None = None, seed: int = 0,
                   inner_folds: int = INNER_FOLDS, split=kfold, complexity=None) -> dict:
    """Held-out predictions of every row of ``Y`` from ``X`` (nested, see the module).

    Parameters
    ----------
    X, Y : (n, p), (n, q) arrays
        Blocks (subject-space coordinates or full blocks: the predictions are the same).
    method : "pls" or "ridge"
    folds : int or None
        Outer folds (None: :func:`outer_folds`).
    split : callable
        ``split(n, folds, seed) -> [(train, test)]`` (:func:`kfold`), used for the outer and
        the inner splits (a test can pass a leaky one and see the leak).
    complexity : list or None
        Per outer fold, a fixed complexity instead of the inner choice (the permutations).

    Returns
    -------
    dict
        ``predictions`` and ``baseline`` (n, q), ``fold`` (n,), ``complexity`` (per fold),
        ``folds``, ``method``.
    """
    X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
    if method not in METHODS:
        raise HwksError(f"prediction: method must be one of {', '.join(METHODS)}, got {method!r}")
    n = len(X)
    folds = outer_folds(n) if folds is None else int(folds)
    if not 2 <= folds <= n or n - -(-n // folds) < 3:
        raise HwksError(f"prediction: {n} subjects are too few for {folds}-fold cross-validation "
                        "(each training set needs at least 3)")
    pred, base, fold = np.empty_like(Y), np.empty_like(Y), np.empty(n, int)
    chosen = []
    with blas_threads(1):  # many small fits: threads cost more than they save
        _outer(X, Y, method, folds, seed, inner_folds, split, complexity, pred, base, fold, chosen)
    return {"predictions": pred, "baseline": base, "fold": fold, "complexity": chosen,
            "folds": folds, "method": method}


def _outer(X, Y, method, folds, seed, inner_folds, split, complexity, pred, base, fold, chosen):
    n = len(X)
    for f, (tr, te) in enumerate(split(n, folds, seed)):
        c = complexity[f] if complexity is not None else \
            choose(X[tr], Y[tr], method, inner_folds, seed + 1 + f, split)
        pred[te] = fit(method, X[tr], Y[tr], c).predict(X[te])
        base[te] = Y[tr].mean(axis=0)
        fold[te] = f
        chosen.append(c)


def vertex_errors(predicted, actual) -> np.ndarray:
    """(n, v) Euclidean distance per vertex of (n, v, 3) predicted and actual positions."""
    d = np.asarray(predicted, np.float64) - np.asarray(actual, np.float64)
    n = len(d)
    return np.sqrt((d.reshape(n, -1, 3) ** 2).sum(axis=2))


def error_summary(E) -> dict:
    """``mean``, ``median``, ``p90`` of per-vertex distances ``E`` (any shape)."""
    E = np.asarray(E, np.float64).ravel()
    return {"mean": float(E.mean()), "median": float(np.median(E)),
            "p90": float(np.percentile(E, 90))}


def improvement(face_error, baseline_error) -> float:
    """``1 - mean(face_error) / mean(baseline_error)`` (0: no better than the mean face)."""
    b = float(np.mean(baseline_error))
    return float(1.0 - np.mean(face_error) / b) if b > 0 else float("nan")


def fold_ranks(pred, Y, fold) -> tuple[np.ndarray, np.ndarray]:
    """Rank of each held-out face among its fold's faces by distance to its own prediction.

    The gallery is the held-out fold (faces no model of that fold saw), as in
    :func:`hwks_lab.stats.identification.block_ranks`, so chance is 1 / fold size.
    """
    ranks, gallery = np.empty(len(Y), int), np.empty(len(Y), int)
    for f in np.unique(fold):
        te = np.flatnonzero(fold == f)
        D = ((pred[te][:, None, :] - Y[te][None, :, :]) ** 2).sum(axis=2)
        ranks[te], gallery[te] = _rank_of_truth(D), len(te)
    return ranks, gallery


def identify(X, Y, result: dict, permutations: int = PERMUTATIONS, seed: int = 0,
             split=kfold) -> dict:
    """``rank1``, ``mean_rank``, ``cmc``, ``chance``, permutation ``p`` of a cross-validation.

    Each permutation re-pairs faces with skulls and re-runs the outer cross-validation with
    each fold's complexity held at the observed choice (re-choosing it would cost the inner
    cross-validation per permutation).
    """
    X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)

    def ranker(perm):
        if perm is None:
            return fold_ranks(result["predictions"], Y, result["fold"])
        r = cross_validate(X, Y[perm], result["method"], result["folds"], seed, split=split,
                           complexity=result["complexity"])
        return fold_ranks(r["predictions"], Y[perm], r["fold"])

    with blas_threads(1):
        out = identification(ranker, permutations, seed)
    ranks = ranker(None)[0]
    out["mean_rank"] = float(np.mean(ranks))
    return out
