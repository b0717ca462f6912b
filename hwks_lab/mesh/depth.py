"""Soft-tissue depth of a face over its skull: skin-to-bone distances per face vertex.

Two readings, both per face vertex, with face and skull in one frame (one scan):

- **along the inward normal**: the distance from the skin vertex to the first bone surface a
  ray meets going inward (open3d's ``RaycastingScene``); NaN where the ray meets no bone
  (the nose tip over the nasal aperture, the ears), and NaN where the hit lies more than
  ``max_ratio`` (default 2) times farther than the nearest bone point: such a ray has gone
  through an opening (orbit, nasal aperture) to the far side of the skull. This is how
  forensic tables measure depth at a landmark, perpendicular to the skin.
- **to the nearest bone point**: the unsigned distance to the closest point of the skull's
  surface (always defined).

The skin's normals are the area-weighted vertex normals
(:func:`hwks_lab.geometry.vertex_normals`), turned (all together) to point
away from the skull: a face mesh is open, so its triangles' winding says nothing of outside;
the skull's centroid is inside the head, and the normals are flipped when most of them point
towards it.
"""

from __future__ import annotations

import numpy as np

from ..errors import HwksError
from ..geometry import vertex_normals


def outward_normals(face, skull_vertices) -> np.ndarray:
    """(v, 3) unit vertex normals of ``face`` pointing away from the skull (see the module)."""
    n = vertex_normals(face.vertices, face.faces, unit=True)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    away = np.asarray(face.vertices) - np.asarray(skull_vertices).mean(axis=0)
    dots = np.sum(n * away, axis=1)[length[:, 0] > 0]  # vertices of no triangle do not vote
    return -n if np.mean(dots > 0) < 0.5 else n


MAX_RATIO = 2.0


def tissue_depth(face, skull, max_ratio: float = MAX_RATIO) -> tuple[np.ndarray, np.ndarray]:
    """Skin-to-bone depth per vertex of ``face`` over ``skull`` (both with ``vertices`` and
    ``faces``, in one frame and one unit).

    Returns
    -------
    (along_normal, nearest) : (v,) float64 arrays
        The distance along the inward normal to the first bone hit (NaN: no hit, or one
        more than ``max_ratio`` times the nearest distance) and the distance to the nearest
        bone point.

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> from hwks_lab.mesh.shapes import icosphere
    >>> s = icosphere(3)
    >>> head = SimpleNamespace(vertices=12.0 * s.vertices, faces=s.faces)
    >>> bone = SimpleNamespace(vertices=10.0 * s.vertices, faces=s.faces)
    >>> along, near = tissue_depth(head, bone)
    >>> bool(abs(np.nanmedian(along) - 2.0) < 0.05)
    True
    """
    import open3d as o3d  # heavy optional library: only where depth is measured

    fv = np.asarray(face.vertices, dtype=np.float64)
    sv = np.asarray(skull.vertices, dtype=np.float64)
    if fv.ndim != 2 or fv.shape[1] != 3 or sv.ndim != 2 or sv.shape[1] != 3:
        raise HwksError(f"tissue_depth: vertices must be (n, 3), got {fv.shape} and {sv.shape}")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(sv.astype(np.float32)),
                        o3d.core.Tensor(np.asarray(skull.faces).astype(np.uint32)))
    inward = -outward_normals(face, sv)
    rays = np.concatenate([fv, inward], axis=1).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy().astype(np.float64)
    nearest = scene.compute_distance(o3d.core.Tensor(fv.astype(np.float32)),
                                     nthreads=1).numpy().astype(np.float64)
    along = np.where(np.isfinite(t) & (t <= max_ratio * nearest + 1e-6), t, np.nan)
    return along, nearest
