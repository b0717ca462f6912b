"""Does a skull pick out its own face? Leave-one-out identification and its CMC curve.

Two rankings of faces for every skull, each scored the same way (the rank of the true face,
1 = first; ties count against it): from the blocks, by predicting held-out subjects' face
blocks from their skull blocks and ranking the faces the model never saw
(:func:`block_ranks`), and from the similarity matrices alone, every face
(:func:`similarity_ranks`). :func:`identification` turns ranks into the
rank-1 rate, the cumulative match characteristic (CMC), the chance level and a permutation
p-value (faces re-paired with skulls at random, everything recomputed).
"""

from __future__ import annotations

import numpy as np

from .._threads import blas_threads
from ..errors import HwksError
from .mantel import permutation_p

COMPONENTS = 3
FOLDS = 5  # at most; fewer for small cohorts (auto_folds)
PERMUTATIONS = 199  # each permutation re-ranks everything


def _rank_of_truth(D) -> np.ndarray:
    """Rank of the diagonal in each row of a distance matrix (1 + #{j != i: D_ij <= D_ii})."""
    D = np.asarray(D)
    return (D <= np.diag(D)[:, None] + 1e-12).sum(axis=1)  # the diagonal itself counts 1


def pls_predict(Kx_train, Ky_train, Kx_new, components: int = COMPONENTS) -> np.ndarray:
    """Face-block prediction by PLS-SVD regression fitted on training subjects.

    The predictors are the first ``components`` two-block PLS scores of the training skull
    block (left singular vectors of ``X_c^T Y_c``); the face block is regressed on them by
    least squares. With one component this is PLS regression (NIPALS PLS2's first
    component); with more, the SVD axes replace NIPALS's deflated ones (Wegelin's PLS-SVD).
    """
    mx, my = Kx_train.mean(axis=0), Ky_train.mean(axis=0)
    Xc, Yc = Kx_train - mx, Ky_train - my
    W = np.linalg.svd(Xc.T @ Yc, full_matrices=False)[0][:, :components]  # (rx, c)
    T = Xc @ W
    B = np.linalg.lstsq(T, Yc, rcond=None)[0]  # (c, ry)
    return my + (np.atleast_2d(Kx_new) - mx) @ W @ B


def auto_folds(n: int) -> int:
    """``min(FOLDS, max(2, n // 10))``: galleries of about 10 unseen faces or more."""
    return int(min(FOLDS, max(2, n // 10)))


def folds_of(n: int, folds: int = FOLDS, seed: int = 0) -> np.ndarray:
    """The fold (0 .. folds - 1) of each of n subjects: a seeded random balanced split."""
    if not 2 <= folds <= n:
        raise HwksError(f"identification: folds must be in 2..{n} for {n} subjects, got {folds}")
    return np.random.default_rng(seed).permutation(n) % folds


def block_ranks(Kx, Ky, components: int = COMPONENTS, folds: int = FOLDS,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rank of each subject's own face among the faces the model never saw.

    The subjects are split into ``folds``; a model fitted on the other folds
    (:func:`pls_predict`) predicts the face block of every skull of the held-out fold, and
    each skull ranks the held-out fold's faces by Euclidean distance to its prediction (exact
    in subject space, see covariation).

    Departure from a plain leave-one-out with every face in the gallery: the other faces
    would then be faces the model was fitted on, which lie closer to its predictions (the
    training mean, the fitted directions); with many more vertices than subjects the own face
    comes last even without any coupling. A gallery of unseen faces is exchangeable with the
    own face under no coupling, so the rank-1 rate is calibrated (chance = 1 / gallery size).

    Returns
    -------
    (ranks, gallery) : (n,) int arrays
        The rank of the own face (1 = first; ties count against it) and the gallery size.
    """
    Kx, Ky = np.asarray(Kx, np.float64), np.asarray(Ky, np.float64)
    n = len(Kx)
    fold = folds_of(n, folds, seed)
    train = n - np.bincount(fold).max()
    if components < 1 or components > train - 2:
        raise HwksError(f"identification: components must be in 1..{train - 2} for {n} subjects "
                        f"in {folds} folds, got {components}")
    ranks, gallery = np.empty(n, int), np.empty(n, int)
    for f in range(folds):
        te = fold == f
        pred = pls_predict(Kx[~te], Ky[~te], Kx[te], components)  # (|te|, ry)
        D = ((pred[:, None, :] - Ky[te][None, :, :]) ** 2).sum(axis=2)
        ranks[te], gallery[te] = _rank_of_truth(D), te.sum()
    return ranks, gallery


def similarity_ranks(S_skull, S_face) -> np.ndarray:
    """Rank of each subject's face from the similarity matrices alone (one row per subject).

    Skull i is described by its similarities to the other skulls, face j by its
    similarities to the other faces; face j's score for skull i is the Pearson correlation
    of ``S_skull[i, k]`` and ``S_face[j, k]`` over the subjects k other than i and j, and the
    faces are ranked by ``1 - correlation``.
    """
    A = np.asarray(S_skull, np.float64)
    B = np.asarray(S_face, np.float64)
    n = len(A)
    if A.shape != (n, n) or B.shape != (n, n) or n < 4:
        raise HwksError(f"identification: needs two square matrices of the same size >= 4, got "
                        f"{A.shape} and {B.shape}")
    W = np.ones((n, n, n))  # W[i, j, k]: k is used for skull i and face j
    idx = np.arange(n)
    W[idx, :, idx] = 0
    W[:, idx, idx] = 0
    m = W.sum(axis=2)
    a = W * A[:, None, :]
    b = W * B[None, :, :]
    ma, mb = a.sum(axis=2) / m, b.sum(axis=2) / m
    cov = (a * B[None]).sum(axis=2) / m - ma * mb
    va = (a * A[:, None, :]).sum(axis=2) / m - ma ** 2
    vb = (b * B[None]).sum(axis=2) / m - mb ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.where((va > 0) & (vb > 0), cov / np.sqrt(va * vb), 0.0)
    return _rank_of_truth(1.0 - corr)


def cmc(ranks, n: int | None = None) -> np.ndarray:
    """Cumulative match characteristic: fraction of subjects with rank <= k, k = 1..n."""
    ranks = np.asarray(ranks)
    n = n or len(ranks)
    return np.array([(ranks <= k).mean() for k in range(1, n + 1)])


def identification(ranker, permutations: int = PERMUTATIONS, seed: int = 0) -> dict:
    """Rank-1 rate, CMC, chance and permutation p of a ranking.

    Parameters
    ----------
    ranker : callable
        ``ranker(perm)`` returns ``(ranks, gallery)`` (n,) with the faces re-ordered by
        ``perm`` (``perm = None``: the observed pairing).

    Returns
    -------
    dict
        ``rank1``, ``cmc`` (list, k = 1 .. the largest gallery), ``chance`` (the mean of 1 /
        gallery size: the rank-1 rate of a random ranking), ``p`` (one-sided, more rank-1
        hits than by chance), ``permutations``.
    """
    ranks, gallery = (np.asarray(x) for x in ranker(None))
    n = len(ranks)
    curve = cmc(ranks, int(gallery.max()))
    rng = np.random.default_rng(seed)
    with blas_threads(1):  # many small fits: threads cost more than they save
        hits = np.array([(ranker(rng.permutation(n))[0] == 1).sum() for _ in range(permutations)])
    observed = int((ranks == 1).sum())
    p = float(permutation_p(observed, hits)) if permutations else float("nan")
    return {"rank1": float(curve[0]), "cmc": [float(x) for x in curve],
            "chance": float(np.mean(1.0 / gallery)), "p": float(p),
            "permutations": int(permutations), "seed": int(seed)}


def identify_blocks(Kx, Ky, components: int = COMPONENTS, permutations: int = PERMUTATIONS,
                    seed: int = 0, folds: int | None = None) -> dict:
    """:func:`identification` of :func:`block_ranks` (faces = rows of ``Ky``; folds fixed).

    ``folds=None``: :func:`auto_folds`; ``components`` is capped to what the training folds
    allow (their size minus 2).
    """
    Ky = np.asarray(Ky)
    n = len(Ky)
    folds = auto_folds(n) if folds is None else folds
    components = max(1, min(components, n - -(-n // folds) - 2))

    def ranker(perm):
        return block_ranks(Kx, Ky if perm is None else Ky[perm], components, folds, seed)

    return {**identification(ranker, permutations, seed), "components": int(components),
            "folds": int(folds)}


def identify_similarity(S_skull, S_face, permutations: int = PERMUTATIONS, seed: int = 0) -> dict:
    """:func:`identification` of :func:`similarity_ranks` (one row per subject, all faces)."""
    B = np.asarray(S_face)
    n = len(B)

    def ranker(perm):
        ranks = similarity_ranks(S_skull, B if perm is None else B[np.ix_(perm, perm)])
        return ranks, np.full(n, n)

    return identification(ranker, permutations, seed)
