"""Nearest point in 3D (SPEC section 4's baseline), with an optional rigid alignment first.

The alignment (:func:`rigid_align`) handles meshes in different coordinate frames (two
scanners, a 90 degree rotation): centre, scale to equal area, then try the identity and the
four proper rotations that align the principal axes, refine each by point-to-point ICP
(:func:`icp`: KD-tree correspondences within a distance, Kabsch; the iteration of open3d's
``registration_icp``, without the 0.7 s import of open3d) and keep the one with the smallest
trimmed Chamfer distance.
Only rotations are tried, never reflections, so a chiral shape such as a face can not be
aligned onto its mirror image (the left-right flip of descriptor-based maps).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import apply, kabsch, pca_frame, rotation_angle
from .base import Correspondence, PointMap
from .fmaps import nearest


def _sample(points: np.ndarray, n: int, seed: int) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.random.default_rng(seed).choice(len(points), n, replace=False)]


def _trimmed_chamfer(pa: np.ndarray, pb: np.ndarray, tree_b, tree_a, keep: float = 0.9) -> float:
    da = np.sort(tree_b.query(pa)[0])[: max(1, int(keep * len(pa)))]
    db = np.sort(tree_a.query(pb)[0])[: max(1, int(keep * len(pb)))]
    return float(0.5 * (np.sqrt(np.mean(da ** 2)) + np.sqrt(np.mean(db ** 2))))


def icp(source: np.ndarray, target: np.ndarray, threshold: float, init: np.ndarray,
        tree_target=None, max_iteration: int = 30, tolerance: float = 1e-6) -> np.ndarray:
    """Point-to-point ICP: the (4, 4) transform taking ``source`` onto ``target``.

    Each iteration pairs every moved source point with its nearest target point closer than
    ``threshold`` and composes the Kabsch fit of the pairs; it stops after ``max_iteration``
    or when the fitness (share of points paired) and the RMS distance of the pairs change by
    less than ``tolerance`` (relative), the convergence test of open3d's ``registration_icp``.
    """
    tree = tree_target if tree_target is not None else cKDTree(target)
    tf = np.array(init, dtype=np.float64)
    previous = None
    for _ in range(max_iteration):
        moved = apply(tf, source)
        dist, idx = tree.query(moved, distance_upper_bound=threshold)
        ok = np.isfinite(dist)
        if ok.sum() < 3:
            break
        fitness, rmse = ok.mean(), float(np.sqrt(np.mean(dist[ok] ** 2)))
        if previous is not None and abs(previous[0] - fitness) <= tolerance * fitness \
                and abs(previous[1] - rmse) <= tolerance * max(rmse, 1e-300):
            break
        previous = (fitness, rmse)
        tf = kabsch(moved[ok], target[idx[ok]]) @ tf
    return tf


def rigid_align(points_a: np.ndarray, points_b: np.ndarray, *, area_a: float | None = None,
                area_b: float | None = None, max_points: int = 3000, seed: int = 0) -> dict:
    """A similarity transform taking ``points_a`` into the frame of ``points_b``.

    Parameters
    ----------
    points_a, points_b : (n_a, 3), (n_b, 3) arrays
    area_a, area_b : float, optional
        Surface areas: A is scaled by ``sqrt(area_b / area_a)`` (no scaling when omitted).
    max_points : int
        Points sampled from each side for ICP and scoring (the candidates are tried on
        ``max(1000, max_points // 3)`` of them, the winner refined on all).

    Returns
    -------
    dict with ``rotation`` (3, 3), ``scale``, ``translation`` (3,) (``x -> s R x + t``),
    ``candidate`` ("identity" or "pca<signs>"), ``chamfer`` (trimmed, in B's units),
    ``angle_degrees`` of the rotation, and ``transform(points)``.
    """
    scale = float(np.sqrt(area_b / area_a)) if area_a and area_b else 1.0
    ca, cb = points_a.mean(axis=0), points_b.mean(axis=0)
    sa = _sample((points_a - ca) * scale, max_points, seed)
    sb = _sample(points_b - cb, max_points, seed + 1)
    size = float(np.sqrt(np.sum(np.var(sb, axis=0))))  # RMS radius of B
    tree_b = cKDTree(sb)
    fa, fb = pca_frame(sa), pca_frame(sb)
    candidates = {"identity": np.eye(3)}
    for signs in ([1, 1, 1], [-1, -1, 1], [-1, 1, -1], [1, -1, -1]):
        candidates["pca" + "".join("+" if s > 0 else "-" for s in signs)] = \
            fb @ np.diag(signs) @ fa.T
    # every candidate on 1000 of the points (a third of max_points; random, so a random
    # sample too), the winner refined and scored on all: a third of the time of ICP on all
    n_try = min(len(sa), len(sb), max(1000, max_points // 3))
    ta, tb = sa[:n_try], sb[:n_try]
    tree_t = cKDTree(tb)
    def chamfer(tf, pa, pb, tree):
        moved = apply(tf, pa)
        return _trimmed_chamfer(moved, pb, tree, cKDTree(moved))

    best = None
    for label, rot in candidates.items():
        start = np.eye(4)
        start[:3, :3] = rot
        init = start
        for threshold in (0.5 * size, 0.1 * size):  # coarse, then fine
            init = icp(ta, tb, threshold, init, tree_t, max_iteration=30)
        # ICP minimises untrimmed nearest-point distances: on open shells (a face mask
        # against a slightly different one) it can slide away from a start that was
        # better by the trimmed score, and a far rotated candidate then wins (measured:
        # two sample faces, identity 5.6 -> 7.0 mm after ICP, a 177 degree turn 6.1).
        # A candidate keeps its start when ICP does not improve it.
        score, tf = min((chamfer(init, ta, tb, tree_t), 1, init),
                        (chamfer(start, ta, tb, tree_t), 0, start), key=lambda x: x[:2])[::2]
        # ties (to rounding: symmetric shapes) go to the earlier candidate, the identity first
        if best is None or score < best[0] - 1e-9 * size:
            best = (score, label, tf)
    _, label, tf = best
    refined = icp(sa, sb, 0.1 * size, tf, tree_b, max_iteration=30)
    score, tf = min((chamfer(refined, sa, sb, tree_b), 1, refined),
                    (chamfer(tf, sa, sb, tree_b), 0, tf), key=lambda x: x[:2])[::2]
    rot = tf[:3, :3].copy()
    # x -> R (s (x - ca)) + t_icp + cb
    translation = cb + tf[:3, 3] - scale * rot @ ca

    def transform(points):
        return scale * points @ rot.T + translation

    angle = rotation_angle(rot)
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
