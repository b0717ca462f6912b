"""Nearest point in 3D (SPEC section 4's baseline), with an optional rigid alignment first.

The alignment (:func:`rigid_align`) handles meshes in different coordinate frames (two
scanners, a 90 degree rotation): centre, scale to equal area, then try the identity and the
four proper rotations that align the principal axes, refine each by ICP (open3d's
point-to-point registration) and keep the one with the smallest trimmed Chamfer distance.
Only rotations are tried, never reflections, so a chiral shape such as a face can not be
aligned onto its mirror image (the left-right flip of descriptor-based maps).
"""

from __future__ import annotations

import time

import numpy as np

from .base import Correspondence, PointMap
from .fmaps import nearest


def _pca_frame(points: np.ndarray) -> np.ndarray:
    """(3, 3) right-handed principal axes (columns, by decreasing variance)."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt.T
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return axes


def _sample(points: np.ndarray, n: int, seed: int) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def _trimmed_chamfer(pa: np.ndarray, pb: np.ndarray, tree_b, tree_a, keep: float = 0.9) -> float:
    da = np.sort(tree_b.query(pa)[0])[: max(1, int(keep * len(pa)))]
    db = np.sort(tree_a.query(pb)[0])[: max(1, int(keep * len(pb)))]
    return float(0.5 * (np.sqrt(np.mean(da ** 2)) + np.sqrt(np.mean(db ** 2))))


def rigid_align(points_a: np.ndarray, points_b: np.ndarray, *, area_a: float | None = None,
                area_b: float | None = None, max_points: int = 3000, seed: int = 0) -> dict:
    """A similarity transform taking ``points_a`` into the frame of ``points_b``.

    Parameters
    ----------
    points_a, points_b : (n_a, 3), (n_b, 3) arrays
    area_a, area_b : float, optional
        Surface areas: A is scaled by ``sqrt(area_b / area_a)`` (no scaling when omitted).
    max_points : int
        Points sampled from each side for ICP and scoring.

    Returns
    -------
    dict with ``rotation`` (3, 3), ``scale``, ``translation`` (3,) (``x -> s R x + t``),
    ``candidate`` ("identity" or "pca<signs>"), ``chamfer`` (trimmed, in B's units),
    ``angle_degrees`` of the rotation, and ``transform(points)``.
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    reg = o3d.pipelines.registration
    scale = float(np.sqrt(area_b / area_a)) if area_a and area_b else 1.0
    ca, cb = points_a.mean(axis=0), points_b.mean(axis=0)
    sa = _sample((points_a - ca) * scale, max_points, seed)
    sb = _sample(points_b - cb, max_points, seed + 1)
    size = float(np.sqrt(np.sum(np.var(sb, axis=0))))  # RMS radius of B
    cloud_a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sa))
    cloud_b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sb))
    tree_b = cKDTree(sb)
    fa, fb = _pca_frame(sa), _pca_frame(sb)
    candidates = {"identity": np.eye(3)}
    for signs in ([1, 1, 1], [-1, -1, 1], [-1, 1, -1], [1, -1, -1]):
        candidates["pca" + "".join("+" if s > 0 else "-" for s in signs)] = \
            fb @ np.diag(signs) @ fa.T
    best = None
    for label, rot in candidates.items():
        init = np.eye(4)
        init[:3, :3] = rot
        for threshold in (0.5 * size, 0.1 * size):  # coarse, then fine
            init = reg.registration_icp(
                cloud_a, cloud_b, threshold, init, reg.TransformationEstimationPointToPoint(),
                reg.ICPConvergenceCriteria(max_iteration=30)).transformation
        moved = sa @ init[:3, :3].T + init[:3, 3]
        score = _trimmed_chamfer(moved, sb, tree_b, cKDTree(moved))
        if best is None or score < best[0]:
            best = (score, label, init)
    score, label, tf = best
    rot = tf[:3, :3].copy()
    # x -> R (s (x - ca)) + t_icp + cb
    translation = cb + tf[:3, 3] - scale * rot @ ca

    def transform(points):
        return scale * points @ rot.T + translation

    angle = float(np.degrees(np.arccos(np.clip((np.trace(rot) - 1) / 2, -1.0, 1.0))))
    return {"rotation": rot, "scale": scale, "translation": translation, "candidate": label,
            "chamfer": score, "angle_degrees": angle, "transform": transform}


def alignment_info(alignment: dict) -> dict:
    """The JSON-friendly part of :func:`rigid_align`'s result."""
    return {"candidate": alignment["candidate"], "angle_degrees": alignment["angle_degrees"],
            "scale": alignment["scale"], "chamfer": alignment["chamfer"]}


class NearestPoint(Correspondence):
    """Each vertex to the closest vertex of the other mesh in 3D, both directions.

    Parameters
    ----------
    align : bool
        Rigidly align A onto B first (:func:`rigid_align`: PCA candidates + ICP). Off by
        default: the plain baseline assumes that the meshes share a frame.
    scale : bool
        With ``align``, also scale A to B's area.
    n_jobs : int
        KD-tree query workers.
    """

    name = "nearest"
    summary = "closest vertex in 3D (KD-tree), optionally after PCA + ICP rigid alignment"
    needs_spectra = False

    def __init__(self, align: bool = False, scale: bool = True, n_jobs: int = 1):
        self.align = align
        self.scale = scale
        self.n_jobs = n_jobs

    def match(self, mesh_a, spectrum_a, mesh_b, spectrum_b) -> PointMap:
        t0 = time.perf_counter()
        va, vb = mesh_a.vertices, mesh_b.vertices
        info = {"method": self.name, "params": self.get_params()}
        if self.align:
            al = rigid_align(va, vb, area_a=mesh_a.area if self.scale else None,
                             area_b=mesh_b.area if self.scale else None)
            va = al["transform"](va)
            info["alignment"] = alignment_info(al)
        p2p_ab = nearest(vb, va, self.n_jobs)[1]
        p2p_ba = nearest(va, vb, self.n_jobs)[1]
        info["seconds"] = time.perf_counter() - t0
        return PointMap(p2p_ab, p2p_ba, None, None, info)
