"""Side-by-side 3D views with linked cameras and one colour bar (or one per view: ``shared_scale``).

Turn one view and the others turn with it: the cameras' ``position`` and ``quaternion`` and
the orbit controls' ``target`` are ``jslink``-ed, so the link lives in the browser (no kernel
round trip). pythreejs syncs a camera to its model when an orbit drag ends, so the other
views follow at the end of each drag, not during it. Every viewer draws its mesh centred at
the origin (:class:`~hwks_lab.widgets.viewer.MeshViewer`), and all are framed by the largest
of their bounding spheres, so one camera pose suits them all.
"""

from __future__ import annotations

import numpy as np
import ipywidgets as W

from ..render import CMAP
from .colors import colorbar_html, value_range
from .screenshot import ScreenshotButton


def link_cameras(viewers) -> list:
    """Give ``viewers`` one frame and link their cameras; return the ``jslink`` objects."""
    viewers = list(viewers)
    radius = max(v.radius for v in viewers)
    for v in viewers:
        v.set_view_radius(radius)
    links = []
    for a, b in zip(viewers, viewers[1:]):
        links += [W.jslink((a.camera, "position"), (b.camera, "position")),
                  W.jslink((a.camera, "quaternion"), (b.camera, "quaternion")),
                  W.jslink((a.controls, "target"), (b.controls, "target"))]
    return links


class LinkedViews(W.VBox):
    """Viewers in a row with linked cameras, one colour bar and one screenshot button.

    Parameters
    ----------
    viewers : list of MeshViewer
    values : list of (n_i,) arrays, or None
        One field per viewer, coloured over one common range (``vmin``, ``vmax``, else the
        robust range of all values together) with one colour bar. None keeps the viewers'
        colours and hides the colour bar (colours that are not a scale, say).
    titles : list of str or None
        A caption above each view (default: the mesh names).
    shared_scale : bool
        True (default): one colour range and one colour bar for all. False: each viewer
        colours its field over its own range, under its own colour bar (fields that are not
        comparable across meshes, such as loadings of two blocks of different sizes).

    Attributes
    ----------
    viewers, links, colorbar, screenshot, vmin, vmax
    """

    def __init__(self, viewers, values=None, *, cmap: str = CMAP, vmin=None, vmax=None,
                 label: str = "", titles=None, shared_scale: bool = True):
        self.viewers = list(viewers)
        if len(self.viewers) < 2:
            raise ValueError(f"linked views need at least two viewers, got {len(self.viewers)}")
        titles = titles if titles is not None else [v.name for v in self.viewers]
        if len(titles) != len(self.viewers):
            raise ValueError(f"{len(titles)} titles for {len(self.viewers)} viewers")
        self.links = link_cameras(self.viewers)
        self.cmap, self.label, self.shared_scale = cmap, label, bool(shared_scale)
        self.vmin = self.vmax = None
        width = sum(int(v.renderer.width) for v in self.viewers)
        self.colorbar = W.HTML(layout=W.Layout(width=f"{width}px"))
        self.fit_button = W.Button(description="fit views", layout=W.Layout(width="90px"))
        self.fit_button.on_click(lambda _: [v.fit_view() for v in self.viewers])
        self.screenshot = ScreenshotButton(stem="-".join(v.screenshot.stem for v in self.viewers))
        for v in self.viewers:
            v.remove_class("hwks-screenshot-root")  # the group's button captures them all
            v.screenshot.layout.display = "none"
            v.fit_button.layout.display = "none"  # one fit for all: the views are linked
            if self.shared_scale:
                v.colorbar.layout.display = "none"
        columns = [W.VBox([W.HTML(f"<b>{t}</b>"), v]) for t, v in zip(titles, self.viewers)]
        super().__init__([W.HBox(columns), self.colorbar,
                          W.HBox([self.fit_button, self.screenshot])])
        self.add_class("hwks-linked-views")
        self.add_class("hwks-screenshot-root")
        if values is not None:
            self.set_values(values, vmin=vmin, vmax=vmax)
        else:
            self.colorbar.layout.display = "none"

    def set_values(self, values, *, vmin=None, vmax=None, label: str | None = None) -> None:
        """Colour every viewer by its field: over one common range with one colour bar, or
        (``shared_scale=False``) each over its own range (``vmin``, ``vmax`` where given)."""
        values = [np.asarray(x, dtype=np.float64).reshape(-1) for x in values]
        if len(values) != len(self.viewers):
            raise ValueError(f"{len(values)} fields for {len(self.viewers)} viewers")
        if label is not None:
            self.label = label
        if not self.shared_scale:
            for v, x in zip(self.viewers, values):
                v.set_values(x, vmin=vmin, vmax=vmax, cmap=self.cmap, label=self.label)
            self.colorbar.layout.display = "none"
            return
        self.vmin, self.vmax = value_range(np.concatenate(values), vmin, vmax)
        for v, x in zip(self.viewers, values):
            v.set_values(x, vmin=self.vmin, vmax=self.vmax, cmap=self.cmap, label=self.label)
        width = sum(int(v.renderer.width) for v in self.viewers)
        self.colorbar.value = colorbar_html(self.vmin, self.vmax, self.cmap, self.label,
                                            width=min(width - 20, 640))
        self.colorbar.layout.display = None
