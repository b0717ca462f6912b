"""How good a point map is: mean geodesic error against ground truth, and orientation.

The error measure is the ZoomOut paper's (Melzi et al. 2019): for a vertex ``i`` of A with
true image ``t_i`` and predicted image ``p_i`` on B, ``d_B(t_i, p_i) / sqrt(area(B))``,
averaged over vertices. Geodesic distances are shortest paths along the edges of B
(Dijkstra, ``scipy.sparse.csgraph``) from the true targets. Edge paths zig-zag, so they
overestimate the surface geodesic by a few percent on regular triangulations; the bias is
the same for every method compared on the same mesh, which is what the benchmark needs.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ..geometry import face_normals, vertex_normals


def edge_graph(mesh) -> sp.csr_matrix:
    """(n, n) sparse symmetric matrix of edge lengths of ``mesh``."""
    f = mesh.faces
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    lengths = np.linalg.norm(mesh.vertices[i] - mesh.vertices[j], axis=1)
    n = mesh.n_vertices
    g = sp.coo_matrix((lengths, (i, j)), shape=(n, n)).tocsr()
    g = g.maximum(g.T)  # each undirected edge once, whatever the winding
    return g.tocsr()


def geodesic_errors(mesh_b, p2p_ab: np.ndarray, truth_ab: np.ndarray, n_samples: int | None = 1000,
                    seed: int = 0, chunk: int = 128) -> np.ndarray:
    """Per-vertex geodesic errors on B, normalised by ``sqrt(area(B))``.

    Parameters
    ----------
    mesh_b : Mesh
    p2p_ab : (n_a,) int array, predicted vertex of B for each vertex of A
    truth_ab : (n_a,) int array, true vertex of B (-1 where A's vertex has no counterpart,
        e.g. inside a hole cut in B; those are left out)
    n_samples : int or None
        Vertices of A evaluated, drawn at random with ``seed`` (None: all). Each needs one
        Dijkstra run on B; 1000 give the mean to about 2% on the face meshes.

    Returns
    -------
    (m,) float array of normalised errors, one per evaluated vertex
    """
    p2p_ab = np.asarray(p2p_ab)
    truth_ab = np.asarray(truth_ab)
    valid = np.flatnonzero(truth_ab >= 0)
    if n_samples is not None and len(valid) > n_samples:
        valid = np.sort(np.random.default_rng(seed).choice(valid, n_samples, replace=False))
    graph = edge_graph(mesh_b)
    sources, inverse = np.unique(truth_ab[valid], return_inverse=True)
    errors = np.empty(len(valid))
    for start in range(0, len(sources), chunk):
        block = sources[start:start + chunk]
        dist = dijkstra(graph, directed=False, indices=block)          # (c, n_b)
        rows = np.flatnonzero((inverse >= start) & (inverse < start + len(block)))
        errors[rows] = dist[inverse[rows] - start, p2p_ab[valid[rows]]]
    # a prediction in another connected component than the truth is as far as it can be
    finite = np.isfinite(errors)
    if not finite.all():
        errors[~finite] = np.nanmax(errors[finite]) if finite.any() else np.sqrt(mesh_b.area)
    return errors / np.sqrt(mesh_b.area)


def mean_geodesic_error(mesh_b, p2p_ab, truth_ab, **kwargs) -> float:
    """Mean of :func:`geodesic_errors` (the number the benchmark tables report)."""
    return float(np.mean(geodesic_errors(mesh_b, p2p_ab, truth_ab, **kwargs)))


def orientation_score(mesh_a, mesh_b, p2p_ab: np.ndarray) -> float:
    """Area-weighted mean sign of how the map carries the orientation of A's triangles.

    Each triangle of A whose three vertices map to three distinct vertices of B gives +1
    when the image triangle turns the same way as B's surface normals there, -1 when it is
    mirrored. About +1 for a correct map; about -1 for a left-right (or any
    orientation-reversing) flip, the symmetric failure of descriptor-only starts. Both
    meshes must wind their triangles the same way (outward normals), as scans of one kind do.

    Returns
    -------
    float in [-1, 1] (0 when no triangle has three distinct images)
    """
    f = mesh_a.faces
    img = np.asarray(p2p_ab)[f]                                           # (m, 3)
    distinct = (img[:, 0] != img[:, 1]) & (img[:, 1] != img[:, 2]) & (img[:, 0] != img[:, 2])
    if not distinct.any():
        return 0.0
    img = img[distinct]
    vb = mesh_b.vertices
    n_img = face_normals(vb, img)
    n_ref = vertex_normals(vb, mesh_b.faces)[img].sum(axis=1)
    sign = np.sign(np.einsum("ij,ij->i", n_img, n_ref))
    weight = mesh_a.face_areas()[distinct]
    return float(np.sum(sign * weight) / np.sum(weight))
