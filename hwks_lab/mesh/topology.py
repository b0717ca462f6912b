"""Topology of a triangle mesh: edges, components, boundary loops, non-manifold edges."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..geometry import face_areas


def unique_rows(a: np.ndarray):
    """Unique rows of a 2-d array: ``(first, inverse, counts)`` like ``np.unique(axis=0)``.

    ``a[first]`` are the unique rows in lexicographic order, ``first`` the index of each
    one's first occurrence, ``a[first][inverse] == a``. A stable ``lexsort`` instead of
    ``np.unique(axis=0)``, which sorts rows as opaque byte strings and was 40x slower here
    (0.43 s for the 67k half-edges of an 11k-vertex face). Values compare as numbers, so
    ``-0.0`` and ``0.0`` are one coordinate.
    """
    a = np.asarray(a)
    if len(a) == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z, z
    order = np.lexsort(a.T[::-1])  # by column 0, then 1, ...; ties keep file order
    s = a[order]
    new = np.empty(len(a), dtype=bool)
    new[0] = True
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    inverse = np.empty(len(a), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    return order[starts], inverse, np.diff(np.append(starts, len(a)))


def edges_with_counts(faces: np.ndarray):
    """Unique undirected edges (e, 2) and how many faces use each (e,)."""
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # (3m, 2)
    half.sort(axis=1)
    first, inverse, counts = unique_rows(half)
    return half[first], counts, inverse


def vertex_components(n_vertices: int, faces: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components over face edges. Unreferenced vertices are components of their own."""
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return n_vertices, np.arange(n_vertices)
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    adj = sp.coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    return connected_components(adj, directed=False)


def face_components(n_vertices: int, faces: np.ndarray) -> tuple[int, np.ndarray]:
    """Components of the faces (the vertex components, restricted to referenced vertices)."""
    n, labels = vertex_components(n_vertices, faces)
    face_labels = labels[np.asarray(faces)[:, 0]]
    uniq, face_labels = np.unique(face_labels, return_inverse=True)
    return len(uniq), face_labels


def boundary_loops(faces: np.ndarray) -> int:
    """Number of boundary loops: connected pieces of the graph of edges used by one face."""
    edges, counts, _ = edges_with_counts(faces)
    b = edges[counts == 1]
    if len(b) == 0:
        return 0
    verts, local = np.unique(b, return_inverse=True)
    local = local.reshape(-1, 2)
    adj = sp.coo_matrix((np.ones(len(local)), (local[:, 0], local[:, 1])), shape=(len(verts), len(verts)))
    n, _ = connected_components(adj, directed=False)
    return int(n)


def topology_summary(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """The numbers ``hwks-lab info`` reports."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    edges, counts, _ = edges_with_counts(f)
    referenced = np.unique(f) if len(f) else np.zeros(0, dtype=np.int64)
    n_comp_faces = face_components(len(v), f)[0] if len(f) else 0
    areas = face_areas(v, f)
    lo = v.min(axis=0) if len(v) else np.zeros(3)
    hi = v.max(axis=0) if len(v) else np.zeros(3)
    return {
        "vertices": int(len(v)),
        "faces": int(len(f)),
        "edges": int(len(edges)),
        "components": int(n_comp_faces),
        "boundary_loops": boundary_loops(f),
        "boundary_edges": int((counts == 1).sum()),
        "non_manifold_edges": int((counts > 2).sum()),
        "unreferenced_vertices": int(len(v) - len(referenced)),
        "euler_characteristic": int(len(v) - len(edges) + len(f)),
        "area": float(areas.sum()),
        "bbox_min": [float(x) for x in lo],
        "bbox_max": [float(x) for x in hi],
    }
