"""Does a skull pick out its own face? Leave-one-out identification and its CMC curve.

Two rankings of every face for every skull, each scored the same way (the rank of the true
face, 1 = first; ties count against it): from the blocks, by predicting the held-out
subject's face block from its skull block (:func:`block_ranks`), and from the similarity
matrices alone (:func:`similarity_ranks`). :func:`identification` turns ranks into the
rank-1 rate, the cumulative match characteristic (CMC), the chance level and a permutation
p-value (faces re-paired with skulls at random, everything recomputed).
"""

from __future__ import annotations

import numpy as np

from ..errors import HwksError

COMPONENTS = 3
PERMUTATIONS = 199  # each permutation refits n leave-one-out models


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


def block_ranks(Kx, Ky, components: int = COMPONENTS) -> np.ndarray:
    """Rank of each subject's own face among all n faces, by distance to its prediction.

    Leave one subject out: the model is fitted on the other n - 1 subjects, the held-out
    skull predicts a face block, and every face (the held-out one included) is ranked by its
    Euclidean distance to the prediction (exact in subject space: see covariation).
    """
    Kx, Ky = np.asarray(Kx, np.float64), np.asarray(Ky, np.float64)
    n = len(Kx)
    if components < 1 or components > n - 2:
        raise HwksError(f"identification: components must be in 1..{n - 2} for {n} subjects, "
                        f"got {components}")
    D = np.empty((n, n))
    others = ~np.eye(n, dtype=bool)
    for i in range(n):
        y = pls_predict(Kx[others[i]], Ky[others[i]], Kx[i], components)[0]
        D[i] = ((Ky - y) ** 2).sum(axis=1)
    return _rank_of_truth(D)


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
        ``ranker(perm)`` returns the ranks (n,) with the faces re-ordered by ``perm``
        (``perm = arange(n)``: the observed pairing).

    Returns
    -------
    dict
        ``rank1``, ``cmc`` (list, k = 1..n), ``chance`` (1 / n: the rank-1 rate of a random
        ranking), ``p`` (one-sided, more rank-1 hits than by chance), ``permutations``.
    """
    ranks = np.asarray(ranker(None))
    n = len(ranks)
    curve = cmc(ranks)
    rng = np.random.default_rng(seed)
    hits = np.array([(ranker(rng.permutation(n)) == 1).sum() for _ in range(permutations)])
    observed = int((ranks == 1).sum())
    p = (1 + int((hits >= observed).sum())) / (1 + permutations) if permutations else float("nan")
    return {"rank1": float(curve[0]), "cmc": [float(x) for x in curve], "chance": 1.0 / n,
            "p": float(p), "permutations": int(permutations), "seed": int(seed)}


def identify_blocks(Kx, Ky, components: int = COMPONENTS, permutations: int = PERMUTATIONS,
                    seed: int = 0) -> dict:
    """:func:`identification` of :func:`block_ranks` (faces = rows of ``Ky``)."""
    Ky = np.asarray(Ky)

    def ranker(perm):
        return block_ranks(Kx, Ky if perm is None else Ky[perm], components)

    return {**identification(ranker, permutations, seed), "components": int(components)}


def identify_similarity(S_skull, S_face, permutations: int = PERMUTATIONS, seed: int = 0) -> dict:
    """:func:`identification` of :func:`similarity_ranks` (one row per subject)."""
    B = np.asarray(S_face)

    def ranker(perm):
        return similarity_ranks(S_skull, B if perm is None else B[np.ix_(perm, perm)])

    return identification(ranker, permutations, seed)
