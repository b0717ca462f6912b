"""Clean-up of real meshes, with a report of every change.

Real meshes arrive as unwelded triangle soups with holes, several components, duplicate and
degenerate faces and non-manifold edges. The cotangent Laplacian breaks on some of these:
one exactly zero-area face makes it NaN, an unreferenced vertex gets zero mass and a
singular factorisation. :func:`clean` removes both kinds of trouble and says what it did.

Steps, in order (each one recorded in :class:`CleanupReport` when it changes something):

1. refuse NaN / infinite coordinates and out-of-range face indices (:class:`MeshError`);
2. merge duplicate vertices (exactly equal coordinates);
3. drop faces that repeat a vertex, faces of (near) zero area (below ``area_tol`` times
   the median face area) and duplicate faces;
4. make edges manifold: where more than two faces share an edge, keep the two largest;
5. keep the largest component by area (``components="largest"``, the default, with a
   warning that names what was dropped) or keep them all (``components="all"``);
6. drop unreferenced vertices;
7. optionally scale to unit total area (``normalize_area=True``), recording the factor.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import MeshError
from ..geometry import face_areas
from .options import COMPONENTS
from .topology import edges_with_counts, face_components, unique_rows


@dataclass
class CleanupReport:
    """What clean-up changed: one entry per action that changed something."""

    actions: list[dict] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    scale: float = 1.0

    def add(self, action: str, count: int, **details) -> None:
        if count:
            self.actions.append({"action": action, "count": int(count), **details})

    def count(self, action: str) -> int:
        return sum(a["count"] for a in self.actions if a["action"] == action)

    @property
    def changed(self) -> bool:
        return bool(self.actions) or self.scale != 1.0

    def as_dict(self) -> dict:
        return {"actions": list(self.actions), "warnings": list(self.warnings), "scale": self.scale}

    def __str__(self) -> str:
        if not self.changed:
            return "clean-up changed nothing"
        parts = [f"{a['action']}: {a['count']}" for a in self.actions]
        if self.scale != 1.0:
            parts.append(f"scaled by {self.scale:.6g}")
        return "; ".join(parts)


#: the largest coordinate magnitude accepted: squared areas (coordinates to the 4th power,
#: 1e240 and a few factors) stay far inside double precision (1.8e308)
MAX_COORDINATE = 1e60


def validate(vertices: np.ndarray, faces: np.ndarray, source=None) -> None:
    """Refuse arrays that no clean-up can mend."""
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(source, f"vertices must be an (n, 3) array, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(source, f"faces must be an (m, 3) array of triangles, got shape {f.shape}")
    if len(v) == 0:
        raise MeshError(source, "the mesh has no vertices")
    if len(f) == 0:
        raise MeshError(source, f"{len(v)} vertices but no faces: a point cloud, not a surface mesh")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        first = np.flatnonzero(bad)[:5].tolist()
        raise MeshError(source, f"{int(bad.sum())} vertices have NaN or infinite coordinates (first: {first})")
    big = float(np.abs(v).max())
    if big > MAX_COORDINATE:
        raise MeshError(source, f"coordinates up to {big:.3g}: beyond {MAX_COORDINATE:.0e} their "
                                "squares and products (areas, distances) overflow double "
                                "precision; rescale the mesh (e.g. to mm)")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or not np.all(f == np.round(f)):
            raise MeshError(source, "face indices must be integers")
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= len(v):
        nbad = int(((f < 0) | (f >= len(v))).any(axis=1).sum())
        raise MeshError(
            source,
            f"{nbad} faces have vertex indices out of range [0, {len(v) - 1}] (min {lo}, max {hi})",
        )


def merge_equal_vertices(vertices: np.ndarray):
    """Merge vertices with exactly equal coordinates, in order of first appearance.

    Returns ``(merged (n', 3), old_to_new (n,))``: vertex ``i`` becomes ``old_to_new[i]``.
    """
    first, inverse, _ = unique_rows(vertices)
    order = np.argsort(first, kind="stable")  # unique rows in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return np.asarray(vertices)[first[order]], rank[inverse]


def clean(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    components: str = "largest",
    normalize_area: bool = False,
    area_tol: float = 1e-10,
    source=None,
    report: CleanupReport | None = None,
):
    """Clean a mesh. Returns ``(vertices, faces, file_to_mesh, report)``.

    ``file_to_mesh[i]`` is the new index of input vertex ``i`` (-1 if removed; merged
    duplicates point to the kept vertex). The steps, in order: validate, merge equal
    vertices, drop degenerate / zero-area / duplicate faces, repair non-manifold edges, keep
    the largest component (``components="largest"``), drop unreferenced vertices, scale to
    unit area (``normalize_area``). Each step that changes the mesh says so in ``report``.
    """
    if components not in COMPONENTS:
        raise ValueError("components must be 'largest' or 'all'")
    validate(vertices, faces, source)
    report = report or CleanupReport()
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    file_to_cur = np.arange(len(v), dtype=np.int64)

    v_merged, old_to_new = merge_equal_vertices(v)
    if len(v_merged) < len(v):
        report.add("merged_duplicate_vertices", len(v) - len(v_merged))
        f = old_to_new[f]
        file_to_cur = old_to_new[file_to_cur]
        v = v_merged
    f = _drop_bad_faces(v, f, area_tol, report)
    f = _repair_non_manifold(v, f, report)
    if len(f) == 0:
        raise MeshError(source, "no faces left after clean-up (all were degenerate)")
    if components == "largest":
        f = _keep_largest_component(v, f, source, report)
    v, f, file_to_cur = _drop_unreferenced(v, f, file_to_cur, report)
    if len(v) < 3 or len(f) == 0:
        raise MeshError(source, "the mesh is empty after clean-up")
    if normalize_area:
        area = face_areas(v, f).sum()
        if not area > 0:
            raise MeshError(source, "total area is zero: cannot normalise the scale")
        s = 1.0 / np.sqrt(area)
        v = v * s
        report.scale = float(s)
    return v, f, file_to_cur, report


def _drop_bad_faces(v, f, area_tol, report):
    """Faces without a repeated vertex, above ``area_tol`` times the median area, and once
    each (the same three vertices in any order)."""
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    report.add("removed_degenerate_faces", int(repeated.sum()))
    f = f[~repeated]
    if len(f):
        areas = face_areas(v, f)
        ref = np.median(areas)
        tiny = areas <= area_tol * ref if ref > 0 else areas <= 0
        report.add("removed_zero_area_faces", int(tiny.sum()))
        f = f[~tiny]
    if len(f):
        first_face = unique_rows(np.sort(f, axis=1))[0]
        if len(first_face) < len(f):
            report.add("removed_duplicate_faces", len(f) - len(first_face))
            f = f[np.sort(first_face)]
    return f


def _repair_non_manifold(v, f, report):
    """At each edge shared by more than two faces, keep the two largest faces."""
    if not len(f):
        return f
    edges, counts, face_edge = edges_with_counts(f)
    bad_edges = np.flatnonzero(counts > 2)
    if not len(bad_edges):
        return f
    areas = face_areas(v, f)
    face_of_half = np.tile(np.arange(len(f)), 3)
    drop = np.zeros(len(f), dtype=bool)
    is_bad = np.zeros(len(edges), dtype=bool)
    is_bad[bad_edges] = True
    halves = np.flatnonzero(is_bad[face_edge])
    # group the half-edges by edge, largest face first
    order = np.lexsort((-areas[face_of_half[halves]], face_edge[halves]))
    halves = halves[order]
    e_sorted = face_edge[halves]
    starts = np.r_[0, np.flatnonzero(np.diff(e_sorted)) + 1]
    rank_in_edge = np.arange(len(halves)) - np.repeat(starts, np.diff(np.r_[starts, len(halves)]))
    drop[face_of_half[halves[rank_in_edge >= 2]]] = True
    report.add("non_manifold_edges_repaired", len(bad_edges), faces_removed=int(drop.sum()))
    report.add("removed_non_manifold_faces", int(drop.sum()))
    return f[~drop]


def _keep_largest_component(v, f, source, report):
    """The faces of the component of largest area; a warning says what was dropped."""
    n_comp, face_labels = face_components(len(v), f)
    if n_comp <= 1:
        return f
    comp_area = np.bincount(face_labels, weights=face_areas(v, f), minlength=n_comp)
    keep = int(np.argmax(comp_area))
    dropped = [c for c in range(n_comp) if c != keep]
    dropped_faces = np.isin(face_labels, dropped)
    n_dropped_verts = len(np.unique(f[dropped_faces]))
    share = comp_area[dropped].sum() / comp_area.sum()
    msg = (
        f"{source or 'mesh'}: kept the largest of {n_comp} components; dropped "
        f"{n_comp - 1} component(s) with {n_dropped_verts} vertices and "
        f"{int(dropped_faces.sum())} faces ({100 * share:.2f}% of the area; the largest "
        f"dropped one has {100 * comp_area[dropped].max() / comp_area.sum():.2f}%). "
        f"Pass components='all' (--components all) to keep them."
    )
    report.add("dropped_components", n_comp - 1, vertices=int(n_dropped_verts),
               faces=int(dropped_faces.sum()), area_fraction=float(share))
    report.warnings.append(msg)
    warnings.warn(msg, stacklevel=4)
    return f[~dropped_faces]


def _drop_unreferenced(v, f, file_to_cur, report):
    """Vertices no face uses, removed; faces and the file-to-mesh map renumbered."""
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    if used.all():
        return v, f, file_to_cur
    report.add("removed_unreferenced_vertices", int((~used).sum()))
    new_index = np.full(len(v), -1, dtype=np.int64)
    new_index[used] = np.arange(int(used.sum()))
    file_to_cur = np.where(file_to_cur >= 0, new_index[np.maximum(file_to_cur, 0)], -1)
    return v[used], new_index[f], file_to_cur
