"""CorrespondenceView: two meshes side by side, colours carried from A to B through a map.

Every vertex ``j`` of B takes the colour of its vertex ``p2p_ba[j]`` on A, so a good map shows
the same pattern on both meshes and a bad one shows it torn. A is coloured by its own
coordinates (x, y, z -> red, green, blue) by default, or by any per-vertex field (one colour
bar: B's values are A's, pulled through the map). The cameras are linked; double-click a
vertex on either mesh and its match is marked on the other (B -> A by ``p2p_ba``, A -> B by
``p2p_ab``).
"""

from __future__ import annotations

import numpy as np
import ipywidgets as W

from ..correspondence import match
from ..render import CMAP
from .linked import LinkedViews
from .viewer import MeshViewer


def position_colors(vertices) -> np.ndarray:
    """(n, 3) uint8: each coordinate rescaled to 0..255 over the mesh's bounding box."""
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    t = (v - lo) / np.where(hi > lo, hi - lo, 1.0)
    return np.round(40 + 215 * t).astype(np.uint8)  # (n, 3); 40: no black corners


def transfer_colors(colors_a: np.ndarray, p2p_ba: np.ndarray) -> np.ndarray:
    """(n_b, 3) colours of B: vertex j of B takes the colour of vertex p2p_ba[j] of A."""
    return np.asarray(colors_a)[np.asarray(p2p_ba, dtype=np.int64)]


class CorrespondenceView(W.VBox):
    """Meshes A and B side by side; B shows A's colours pulled through the map B -> A.

    Parameters
    ----------
    mesh_a, mesh_b : Mesh
    point_map : PointMap or None
        None computes one with :func:`hwks_lab.correspondence.match` (``method``, ``k``).
    values_a : (n_a,) array or None
        A field on A to transfer instead of the coordinate colours.
    """

    def __init__(self, mesh_a, mesh_b, point_map=None, *, method: str = "zoomout",
                 k: int | None = None, values_a=None, cmap: str = CMAP,
                 width: int = 400, height: int = 340, **match_params):
        if point_map is None:
            point_map = match(mesh_a, mesh_b, method=method, k=k, **match_params)
        p2p_ba = np.asarray(point_map.p2p_ba)
        if p2p_ba.shape != (mesh_b.n_vertices,):
            raise ValueError(f"p2p_ba must give one vertex of A for each of the "
                             f"{mesh_b.n_vertices} vertices of B, got shape {p2p_ba.shape}")
        self.point_map = point_map
        self.mesh_a, self.mesh_b = mesh_a, mesh_b
        self.cmap = cmap
        self.viewer_a = MeshViewer(mesh_a, width=width, height=height, label=mesh_a.name)
        self.viewer_b = MeshViewer(mesh_b, width=width, height=height, label=mesh_b.name)
        self.views = LinkedViews([self.viewer_a, self.viewer_b], cmap=cmap,
                                 titles=[f"A: {mesh_a.name}", f"B: {mesh_b.name}"])
        self.viewer_a.on_pick(lambda _, i: self.viewer_b.mark(
            int(point_map.p2p_ab[i]), note=f"(the match of vertex {i} of A)"))
        self.viewer_b.on_pick(lambda _, j: self.viewer_a.mark(
            int(p2p_ba[j]), note=f"(the match of vertex {j} of B)"))
        options = ["coordinates"] + (["field"] if values_a is not None else [])
        self.values_a = None if values_a is None else np.asarray(values_a, dtype=np.float64)
        self.mode = W.ToggleButtons(options=options, value=options[-1], description="colour by")
        self.mode.observe(lambda _: self.recolor(), names="value")
        info = point_map.info or {}
        self.caption = W.HTML(
            f"<b>{mesh_a.name}</b> ({mesh_a.n_vertices} vertices) &rarr; <b>{mesh_b.name}</b> "
            f"({mesh_b.n_vertices}); map: {info.get('method', 'given')}"
            + (f", {info['seconds']:.2f} s" if isinstance(info.get("seconds"), float) else "")
            + "; double-click a vertex to mark its match")
        super().__init__([self.caption, self.mode, self.views])
        self.add_class("hwks-correspondence-view")
        self.recolor()

    def recolor(self) -> None:
        p2p_ba = np.asarray(self.point_map.p2p_ba, dtype=np.int64)
        if self.mode.value == "field" and self.values_a is not None:
            self.views.set_values([self.values_a, self.values_a[p2p_ba]], label="field of A")
            return
        for v in (self.viewer_a, self.viewer_b):
            v.values = None
        colors_a = position_colors(self.mesh_a.vertices)
        self.viewer_a.set_colors(colors_a)
        self.viewer_b.set_colors(transfer_colors(colors_a, p2p_ba))
        self.views.colorbar.layout.display = "none"
