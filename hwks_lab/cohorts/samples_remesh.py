"""Linear remeshing operators for the sample cohort: any vertex count from one basis mesh.

Every subject of a sample cohort is a linear function of the basis (mean + modes), so a
mesh of another resolution is ``W @ vertices`` with one sparse matrix ``W`` (rows:
barycentric weights of a new vertex in a triangle of the basis mesh) computed once per
cohort. Refining is midpoint subdivision (exact on the piecewise-linear surface),
coarsening is open3d's quadric decimation of the mean shape followed by a closest-point
projection back onto it (so the new vertices lie on the basis surface).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp

from ..mesh import from_arrays
from ..mesh.topology import unique_rows


def barycentric_operator(vertices, faces, points) -> sp.csr_matrix:
    """Sparse ``W`` (len(points), len(vertices)): ``W @ vertices`` is each point's closest
    point on the mesh, as barycentric weights of the three corners of its triangle."""
    import open3d as o3d  # heavy (about 1 s): loaded when a mesh is remeshed

    v = np.asarray(vertices, dtype=np.float32)
    f = np.asarray(faces, dtype=np.uint32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
    ans = scene.compute_closest_points(o3d.core.Tensor(np.asarray(points, dtype=np.float32)),
                                       nthreads=1)
    tri = ans["primitive_ids"].numpy().astype(np.int64)
    uv = ans["primitive_uvs"].numpy().astype(np.float64)
    w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    w = np.clip(w, 0.0, 1.0)
    w /= w.sum(axis=1, keepdims=True)
    rows = np.repeat(np.arange(len(tri)), 3)
    return sp.csr_matrix((w.ravel(), (rows, f[tri].astype(np.int64).ravel())),
                         shape=(len(tri), len(v)))


def subdivide_operator(n_vertices: int, faces) -> tuple[sp.csr_matrix, np.ndarray]:
    """One midpoint subdivision: ``(S, new_faces)``; ``S @ vertices`` are the old vertices
    followed by one midpoint per edge (each triangle becomes four)."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    first, inverse, _ = unique_rows(e)
    edges = e[first]
    mid = n_vertices + inverse.reshape(3, -1).T           # (m, 3): midpoints of 01, 12, 20
    a, b, c = f.T
    m01, m12, m20 = mid.T
    new_faces = np.concatenate([np.stack(x, 1) for x in (
        (a, m01, m20), (m01, b, m12), (m20, m12, c), (m01, m12, m20))])
    n_e = len(edges)
    rows = np.concatenate([np.arange(n_vertices), np.repeat(n_vertices + np.arange(n_e), 2)])
    cols = np.concatenate([np.arange(n_vertices), edges.ravel()])
    vals = np.concatenate([np.ones(n_vertices), np.full(2 * n_e, 0.5)])
    S = sp.csr_matrix((vals, (rows, cols)), shape=(n_vertices + n_e, n_vertices))
    return S, new_faces


def decimate(vertices, faces, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation (open3d, boundaries kept) to about ``n_vertices`` vertices, cleaned
    to one vertex-manifold component. Returns ``(vertices, faces)``."""
    import open3d as o3d  # heavy (about 1 s): loaded when a mesh is remeshed


    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    # triangles per vertex of the input, so that the target count comes out near n_vertices
    ratio = len(f) / len(v)
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    om = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(
        f.astype(np.int32)))
    om = om.simplify_quadric_decimation(int(round(ratio * n_vertices)), boundary_weight=1e3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mesh = from_arrays(np.asarray(om.vertices), np.asarray(om.triangles), name="decimated")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def resample_operator(vertices, faces, n_vertices: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """``(W, new_faces)`` for a mesh of about ``n_vertices`` vertices on the surface of
    ``(vertices, faces)``: midpoint subdivision while the mesh has too few vertices, then
    decimation of the subdivided mean shape and projection of its vertices back onto it."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    W = sp.identity(len(v), format="csr")
    while W.shape[0] < n_vertices:
        S, f = subdivide_operator(W.shape[0], f)
        W = (S @ W).tocsr()
    if W.shape[0] > n_vertices * 1.02:
        fine = W @ v                                       # (n_fine, 3)
        dv, new_f = decimate(fine, f, n_vertices)
        W = (barycentric_operator(fine, f, dv) @ W).tocsr()
        f = new_f
    return W, f
