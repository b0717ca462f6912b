"""The discrete Laplace-Beltrami operator: cotangent stiffness W and lumped mass M.

SPEC section 2: ``W`` symmetric positive semi-definite with ``W_ij = -(cot a_ij + cot b_ij)/2``
and ``W_ii = -sum_j W_ij``; ``M`` diagonal (barycentric areas by default, or the mixed
Voronoi areas of Meyer et al. 2003). The eigenproblem is ``W phi = lambda M phi``; open
boundaries get the natural Neumann condition by construction.

``kind="robust"`` uses the intrinsic-Delaunay "tufted" Laplacian of Sharp & Crane 2020
(package ``robust-laplacian``), which stays well-behaved on non-manifold and badly shaped
meshes.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import SpectrumError
from .options import LAPLACIAN_KINDS as LAPLACIANS  # their one home
from .options import MASS_KINDS as MASSES


def _corner_geometry(V: np.ndarray, F: np.ndarray):
    """Per-face cotangents at the three corners (m, 3) and the double areas (m,)."""
    v0, v1, v2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    # edge vectors opposite each corner
    e0 = v2 - v1
    e1 = v0 - v2
    e2 = v1 - v0
    double_area = np.linalg.norm(np.cross(e2, -e1), axis=1)  # (m,)
    cot = np.empty((len(F), 3))
    cot[:, 0] = np.einsum("ij,ij->i", e2, -e1)  # corner 0: between v1-v0 and v2-v0
    cot[:, 1] = np.einsum("ij,ij->i", e0, -e2)  # corner 1: between v2-v1 and v0-v1
    cot[:, 2] = np.einsum("ij,ij->i", e1, -e0)  # corner 2: between v0-v2 and v1-v2
    with np.errstate(divide="ignore", invalid="ignore"):
        cot /= double_area[:, None]
    return cot, double_area, (e0, e1, e2)


def cotangent_stiffness(V: np.ndarray, F: np.ndarray) -> sp.csc_matrix:
    """(n, n) cotangent stiffness matrix W (positive semi-definite)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    cot, _, _ = _corner_geometry(V, F)
    # the weight of edge (j, k) opposite corner i is cot_i / 2
    I = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    J = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    w = 0.5 * np.concatenate([cot[:, 0], cot[:, 1], cot[:, 2]])
    off = sp.coo_matrix((-w, (I, J)), shape=(n, n))
    off = (off + off.T).tocsc()
    diag = -np.asarray(off.sum(axis=1)).ravel()
    return (off + sp.diags(diag)).tocsc()


def lumped_mass(V: np.ndarray, F: np.ndarray, kind: str = "barycentric") -> np.ndarray:
    """(n,) diagonal of the lumped mass matrix."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    cot, double_area, (e0, e1, e2) = _corner_geometry(V, F)
    area = 0.5 * double_area
    if kind == "barycentric":
        per_corner = np.repeat(area[:, None] / 3.0, 3, axis=1)
    elif kind == "voronoi":
        # Meyer et al. 2003, mixed areas
        l2 = np.stack([(e0 * e0).sum(1), (e1 * e1).sum(1), (e2 * e2).sum(1)], axis=1)  # opposite corner i
        per_corner = np.empty((len(F), 3))
        # Voronoi area at corner i: (|e_j|^2 cot_j + |e_k|^2 cot_k) / 8, e_j opposite corner j
        per_corner[:, 0] = (l2[:, 1] * cot[:, 1] + l2[:, 2] * cot[:, 2]) / 8.0
        per_corner[:, 1] = (l2[:, 2] * cot[:, 2] + l2[:, 0] * cot[:, 0]) / 8.0
        per_corner[:, 2] = (l2[:, 0] * cot[:, 0] + l2[:, 1] * cot[:, 1]) / 8.0
        obtuse = cot < 0  # an obtuse corner has a negative cotangent
        any_obtuse = obtuse.any(axis=1)
        per_corner[any_obtuse] = np.where(obtuse[any_obtuse], area[any_obtuse, None] / 2.0,
                                          area[any_obtuse, None] / 4.0)
    else:
        raise ValueError(f"mass must be one of {MASSES}, got {kind!r}")
    return np.bincount(F.ravel(), weights=per_corner.ravel(), minlength=n)


def laplacian(V: np.ndarray, F: np.ndarray, kind: str = "cotangent", mass: str = "barycentric",
              source=None) -> tuple[sp.csc_matrix, np.ndarray]:
    """(W, M diagonal) for ``kind`` in :data:`LAPLACIANS`, checked before any eigensolve.

    Raises :class:`SpectrumError` when W holds NaN/inf or a vertex has zero mass (an
    unreferenced vertex, a zero-area face), so that such operators never reach a solver.
    """
    if kind == "cotangent":
        W = cotangent_stiffness(V, F)
        M = lumped_mass(V, F, mass)
    elif kind == "robust":
        try:
            import robust_laplacian
        except ImportError as exc:  # pragma: no cover - it is a dependency
            raise SpectrumError("laplacian='robust' needs the package robust-laplacian") from exc
        W, Mm = robust_laplacian.mesh_laplacian(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64))
        W = sp.csc_matrix(W)
        M = np.asarray(Mm.diagonal(), dtype=np.float64)
    else:
        raise ValueError(f"laplacian must be one of {LAPLACIANS}, got {kind!r}")
    where = f"{source}: " if source else ""
    if not np.all(np.isfinite(W.data)):
        raise SpectrumError(f"{where}the {kind} Laplacian holds NaN or inf values "
                            "(zero-area faces? clean the mesh first)")
    bad = ~(M > 0)
    if bad.any():
        raise SpectrumError(f"{where}{int(bad.sum())} vertices have zero mass (unreferenced vertices "
                            f"or zero-area faces, first: {np.flatnonzero(bad)[:5].tolist()}); clean the mesh first")
    return W, M
