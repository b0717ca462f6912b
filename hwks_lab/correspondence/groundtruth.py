"""Pairs of meshes with a known correspondence, for tests and benchmarks.

Each function returns ``(mesh_b, truth_ab)``: the new mesh and, for every vertex of the input
mesh A, its true vertex on B (-1 where it has none). The truths do not depend on any
correspondence code: shared topology (vertex ``i`` is the same point in every file of a
morphable model), a vertex permutation we made, or closest points on the original surface.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..mesh import Mesh, from_arrays


def shared_topology_truth(mesh_a: Mesh, mesh_b: Mesh) -> np.ndarray:
    """Truth for two meshes read from files with the same vertex numbering (file order)."""
    return mesh_b.file_to_mesh[mesh_a.mesh_to_file]


def rotation(axis: str = "y", degrees: float = 90.0) -> np.ndarray:
    """(3, 3) rotation about a coordinate axis."""
    t = np.radians(degrees)
    c, s = np.cos(t), np.sin(t)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    rot = np.eye(3)
    rot[i, i] = rot[j, j] = c
    rot[i, j], rot[j, i] = -s, s
    return rot


def rigid_permuted(mesh_b: Mesh, truth_ab: np.ndarray, rot: np.ndarray | None = None,
                   shift=(0.0, 0.0, 0.0), seed: int = 0) -> tuple[Mesh, np.ndarray]:
    """``mesh_b`` moved rigidly (about its centroid, then shifted) with its vertices shuffled."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(mesh_b.n_vertices)       # new vertex j is old vertex perm[j]
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    centre = mesh_b.vertices.mean(axis=0)
    v = mesh_b.vertices - centre
    if rot is not None:
        v = v @ np.asarray(rot).T
    v = v + centre + np.asarray(shift)
    moved = Mesh(v[perm], inverse[mesh_b.faces], name=f"{mesh_b.name}-moved")
    truth = np.where(truth_ab >= 0, inverse[np.maximum(truth_ab, 0)], -1)
    return moved, truth


def decimated(mesh_b: Mesh, truth_ab: np.ndarray, n_faces: int) -> tuple[Mesh, np.ndarray]:
    """``mesh_b`` remeshed by open3d's quadric decimation; truth by closest vertex.

    The true image of A's vertex ``i`` is the vertex of the decimated mesh closest to where
    ``i`` was on the original B.
    """
    import open3d as o3d   # here: open3d takes 0.7 s to import, for ray casting only

    tm = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(mesh_b.vertices)),
                                   o3d.utility.Vector3iVector(mesh_b.faces.astype(np.int32)))
    small = tm.simplify_quadric_decimation(int(n_faces))
    new = from_arrays(np.asarray(small.vertices), np.asarray(small.triangles),
                      name=f"{mesh_b.name}-remeshed")
    closest = cKDTree(new.vertices).query(mesh_b.vertices)[1]
    truth = np.where(truth_ab >= 0, closest[np.maximum(truth_ab, 0)], -1)
    return new, truth


def with_holes(mesh_b: Mesh, truth_ab: np.ndarray, n_holes: int = 3, radius: float = 0.05,
               seed: int = 0) -> tuple[Mesh, np.ndarray]:
    """``mesh_b`` with ``n_holes`` discs cut out (radius in units of ``sqrt(area)``).

    Faces with a vertex within ``radius`` of a random centre are removed, then clean-up
    drops the orphaned vertices; A's vertices whose counterpart went get truth -1.
    """
    rng = np.random.default_rng(seed)
    v = mesh_b.vertices
    r = radius * np.sqrt(mesh_b.area)
    centres = v[rng.choice(len(v), n_holes, replace=False)]
    cut = np.zeros(len(v), dtype=bool)
    for c in centres:
        cut |= np.linalg.norm(v - c, axis=1) < r
    keep = ~cut[mesh_b.faces].any(axis=1)
    new = from_arrays(v, mesh_b.faces[keep], name=f"{mesh_b.name}-holes")
    old_to_new = new.file_to_mesh                    # file order here is mesh_b's order
    truth = np.where(truth_ab >= 0, old_to_new[np.maximum(truth_ab, 0)], -1)
    return new, truth
