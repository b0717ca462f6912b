"""Functional maps: to and from point maps, and the descriptor fit of Ovsjanikov et al. 2012.

Conventions (as pyFM): ``fmap_ab`` (k_b, k_a) takes spectral coefficients of a function on A
to coefficients on B; ``p2p_ba`` (n_b,) gives for every vertex of B a vertex of A. The two
are dual: a point map B -> A pulls functions on A back to B, so it *is* a map of functions
A -> B, ``C_ab = Phi_b^T M_b Phi_a[p2p_ba]`` (``Phi_b^T M_b`` is the M-orthonormal
pseudo-inverse of ``Phi_b``).

The nearest-neighbour search in the spectral embedding is the hot loop of ZoomOut: a KD-tree
in low dimension and blocked matrix products above (:func:`nearest`); it never forms an
(n_a, n_b) matrix.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.spatial import cKDTree


def p2p_to_fmap(p2p_ba: np.ndarray, evecs_a: np.ndarray, evecs_b: np.ndarray,
                mass_b: np.ndarray | None = None, gram_b: np.ndarray | None = None) -> np.ndarray:
    """Functional map A -> B of the point map ``p2p_ba``.

    Parameters
    ----------
    p2p_ba : (n_b,) int array
        For every vertex (or sample) of B, a vertex (or sample row) of A.
    evecs_a : (n_a, k_a) array
    evecs_b : (n_b, k_b) array
    mass_b : (n_b,) array or None
        Lumped mass of B: ``C = Phi_b^T M_b Phi_a[p2p_ba]``. None when ``evecs_b`` is a
        subsample (the rows are then not M-orthonormal): a least-squares solve instead.
    gram_b : (>= k_b, >= k_b) array, optional
        ``evecs_b^T evecs_b`` of the subsample, computed once for all sizes: the
        least-squares solve is then a k_b x k_b Cholesky solve of the normal equations.

    Returns
    -------
    fmap_ab : (k_b, k_a) array
    """
    pulled = evecs_a[p2p_ba]                                    # (n_b, k_a)
    if mass_b is not None:
        return evecs_b.T @ (mass_b[:, None] * pulled)           # (k_b, k_a)
    k_b = evecs_b.shape[1]
    if gram_b is None:
        gram_b = evecs_b.T @ evecs_b
    return scipy.linalg.cho_solve(scipy.linalg.cho_factor(gram_b[:k_b, :k_b]),
                                  evecs_b.T @ pulled)          # (k_b, k_a)


def fmap_to_p2p(fmap_ab: np.ndarray, evecs_a: np.ndarray, evecs_b: np.ndarray,
                n_jobs: int = 1, return_distance: bool = False):
    """Point map B -> A of the functional map ``fmap_ab``: nearest neighbours (:func:`nearest`).

    Vertex ``j`` of B goes to the vertex ``i`` of A whose embedding ``Phi_a[i] C_ab^T`` is
    closest to ``Phi_b[j]`` (the delta function at ``i``, carried to B, looks most like the
    one at ``j``).

    Parameters
    ----------
    fmap_ab : (k_b, k_a) array
    evecs_a : (n_a, >= k_a) array
    evecs_b : (n_b, >= k_b) array
    n_jobs : int
        cKDTree query workers (-1: all cores).

    Returns
    -------
    p2p_ba : (n_b,) int64 array (and the (n_b,) distances when ``return_distance``)
    """
    k_b, k_a = fmap_ab.shape
    emb_a = evecs_a[:, :k_a] @ fmap_ab.T                         # (n_a, k_b)
    emb_b = np.ascontiguousarray(evecs_b[:, :k_b])              # (n_b, k_b)
    dist, p2p_ba = nearest(emb_a, emb_b, n_jobs=n_jobs)
    return (p2p_ba, dist) if return_distance else p2p_ba


#: Dimension up to which :func:`nearest` uses a KD-tree; above it, blocked products.
TREE_MAX_DIM = 16
#: Memory of one block of squared distances in the blocked search (float32 entries).
BLOCK_BYTES = 32 * 2 ** 20


def nearest(points: np.ndarray, queries: np.ndarray, n_jobs: int = 1):
    """(distances (m,), indices (m,) int64) of the nearest row of ``points`` to each query.

    Up to :data:`TREE_MAX_DIM` dimensions a KD-tree (scipy's cKDTree). Above, a KD-tree
    visits most of its leaves once the map is poor (measured: 6 s per 7k x 7k query at
    dimension 100, 200 s for a whole ZoomOut from a bad start), so the search is a blocked
    matrix product instead: ``|x|^2 - 2 x.y`` for a block of queries against all points in
    float32 (BLAS-3), arg-min per row, blocks of :data:`BLOCK_BYTES`, never an (n, m)
    matrix. float32 is enough to rank distances between embeddings of unit-scale
    eigenvectors (the same matches as float64 on the face meshes); the returned distances
    are recomputed in float64. BLAS threads are the caller's to limit (ZoomOut runs with
    ``n_jobs`` of them: more threads than free cores made each product ten times slower on a
    shared machine).
    """
    points = np.ascontiguousarray(points)
    queries = np.ascontiguousarray(queries)
    if points.shape[1] <= TREE_MAX_DIM:
        tree = cKDTree(points)
        dist, idx = tree.query(queries, k=1, workers=n_jobs)
        return dist, idx.astype(np.int64)
    p32 = points.astype(np.float32)
    sq = np.einsum("ij,ij->i", p32, p32)                      # (n,)
    idx = np.empty(len(queries), dtype=np.int64)
    block = max(1, BLOCK_BYTES // (4 * len(points)))
    for start in range(0, len(queries), block):
        q = queries[start:start + block].astype(np.float32)
        d = q @ p32.T                                          # (b, n)
        d *= -2.0
        d += sq
        idx[start:start + block] = np.argmin(d, axis=1)
    dist = np.linalg.norm(points[idx] - queries, axis=1)
    return dist, idx


def neighbour_graph(points: np.ndarray, n_neighbours: int = 16) -> np.ndarray:
    """(n, K) for each point its ``n_neighbours`` nearest points in 3D (itself first), the
    graph :func:`local_nearest` descends over."""
    return cKDTree(points).query(points, k=min(int(n_neighbours), len(points)))[1]


def local_nearest(points: np.ndarray, queries: np.ndarray, start: np.ndarray,
                  neighbours: np.ndarray, max_rounds: int = 8, block: int = 2048) -> np.ndarray:
    """Nearest row of ``points`` to each query by descent over a neighbour graph.

    From ``start[j]`` (last iteration's match of query ``j``), move to the closest of its
    ``neighbours`` until no neighbour is closer (or ``max_rounds``). Exact where the
    distance to the query has no other local minimum near the start, which is what ZoomOut
    provides: one step of k moves every match a little. Cost ``m * K * d`` for the first
    round instead of ``n * m * d``; later rounds only revisit the queries that moved.

    Parameters
    ----------
    points : (n, d) array
    queries : (m, d) array
    start : (m,) int array, a guess for each query
    neighbours : (n, K) int array, for each point its K nearest points (itself included)

    Returns
    -------
    (m,) int64 array
    """
    p32 = np.ascontiguousarray(points, dtype=np.float32)
    sq = np.einsum("ij,ij->i", p32, p32)                          # (n,)
    out = np.asarray(start, dtype=np.int64).copy()
    for s0 in range(0, len(queries), block):
        q = np.ascontiguousarray(queries[s0:s0 + block], dtype=np.float32)   # (b, d)
        cur = out[s0:s0 + block]                                      # a view: updated in place
        active = np.arange(len(q))                                    # queries still moving
        for _ in range(max_rounds):
            cand = neighbours[cur[active]]                            # (a, K)
            # np.take + batched matmul: 1.5x faster than fancy indexing + einsum
            dots = np.matmul(np.take(p32, cand, axis=0), q[active][:, :, None])[..., 0]
            d = sq[cand] - 2.0 * dots
            best = cand[np.arange(len(active)), np.argmin(d, axis=1)]
            moved = best != cur[active]
            if not moved.any():
                break
            active = active[moved]
            cur[active] = best[moved]
    return out


def spectral_coefficients(values: np.ndarray, evecs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """(k, d) coefficients ``Phi^T M F`` of per-vertex functions ``values`` (n, d)."""
    return evecs.T @ (mass[:, None] * values)


def fit_descriptors(desc_a: np.ndarray, desc_b: np.ndarray, evals_a: np.ndarray,
                    evals_b: np.ndarray, evecs_a: np.ndarray, evecs_b: np.ndarray,
                    mass_a: np.ndarray, mass_b: np.ndarray, alpha: float = 1e-1) -> np.ndarray:
    """The functional map that preserves descriptors and commutes with the Laplacians.

    Ovsjanikov et al. 2012: ``min_C ||C A - B||^2 + alpha ||C L_a - L_b C||^2``, with ``A``
    and ``B`` the spectral coefficients of the descriptors and ``L`` the diagonal matrices of
    eigenvalues. Both terms separate by rows of ``C`` (``L`` is diagonal), so each row is one
    small symmetric solve: ``c_i (A A^T + alpha diag((l_a - l_b_i)^2)) = b_i A^T``.

    Descriptor columns are scaled to unit norm on A (and the same factor on B), and the
    eigenvalues are made dimensionless (times the area, over the largest), so that ``alpha``
    means the same on meshes of any size or unit.

    Parameters
    ----------
    desc_a, desc_b : (n_a, d), (n_b, d) arrays
        The same descriptors computed on each mesh.
    evals_a, evals_b : (k_a,), (k_b,) arrays
    evecs_a, evecs_b : (n_a, k_a), (n_b, k_b) arrays
    mass_a, mass_b : (n_a,), (n_b,) arrays

    Returns
    -------
    fmap_ab : (k_b, k_a) array
    """
    coef_a = spectral_coefficients(desc_a, evecs_a, mass_a)      # (k_a, d)
    coef_b = spectral_coefficients(desc_b, evecs_b, mass_b)      # (k_b, d)
    scale = np.linalg.norm(coef_a, axis=0)
    scale[scale == 0] = 1.0
    coef_a = coef_a / scale
    coef_b = coef_b / scale
    la = evals_a * mass_a.sum()
    lb = evals_b * mass_b.sum()
    top = max(la.max(), lb.max(), 1e-300)
    la, lb = la / top, lb / top
    gram = coef_a @ coef_a.T                                     # (k_a, k_a)
    rhs = coef_b @ coef_a.T                                      # (k_b, k_a)
    fmap = np.empty((len(lb), len(la)))
    for i, lam in enumerate(lb):
        system = gram + alpha * np.diag((la - lam) ** 2)
        fmap[i] = np.linalg.solve(system, rhs[i])
    return fmap
