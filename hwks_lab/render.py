"""Offscreen pictures of meshes coloured by per-vertex values (matplotlib Agg, no display).

Triangles are projected orthographically and painted back to front as a 2-D
``PolyCollection`` (much faster than matplotlib's 3-D axes for 10^5 faces), shaded by a
headlight. Matplotlib is imported here only, never by ``import hwks_lab``.

Examples
--------
>>> from hwks_lab.mesh import shapes
>>> from hwks_lab.render import render_grid
>>> s = shapes.icosphere(2)
>>> fig = render_grid([(s, s.vertices[:, 2], "z")])
>>> fig.savefig("z.png")                                          # doctest: +SKIP
"""

from __future__ import annotations

import numpy as np

from .geometry import FRAMES, face_normals, view_frame

#: the colour map of every picture of a per-vertex field: perceptually uniform, readable in
#: grey and by colour-blind readers (signed differences use a diverging map instead)
CMAP = "viridis"
#: named views as (elevation, azimuth) in degrees, matplotlib's convention
VIEWS = {"front": (0.0, -90.0), "back": (0.0, 90.0), "left": (0.0, 180.0), "right": (0.0, 0.0),
         "top": (90.0, -90.0), "bottom": (-90.0, -90.0)}


def _frame(vertices: np.ndarray, faces: np.ndarray, view) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """(right, up, toward-viewer) unit vectors of the camera."""
    if isinstance(view, str) and view == "auto":
        view = "y-up"
    if isinstance(view, str) and view in FRAMES:
        # the one rule of every picture: the mesh seen from its front, its frame's up on top
        toward, up = view_frame(vertices, faces, view)
        return np.cross(up, toward), up, toward
    if isinstance(view, dict):
        # a camera given by the direction towards the viewer and a rough up direction
        toward = np.asarray(view["toward"], dtype=np.float64)
        toward = toward / np.linalg.norm(toward)
        up = np.asarray(view.get("up", (0.0, 1.0, 0.0)), dtype=np.float64)
        if abs(up @ toward) > 0.95 * np.linalg.norm(up):
            up = np.array([0.0, 0.0, 1.0]) if abs(toward[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
        up = up - (up @ toward) * toward
        up /= np.linalg.norm(up)
        return np.cross(up, toward), up, toward
    elev, azim = VIEWS[view] if isinstance(view, str) else view
    e, a = np.radians(elev), np.radians(azim)
    toward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    zup = np.array([0.0, 0.0, 1.0]) if abs(np.sin(e)) < 0.999 else np.array([0.0, 1.0, 0.0])
    right = np.cross(zup, toward)
    right /= np.linalg.norm(right)
    up = np.cross(toward, right)
    return right, up, toward


def colour_range(values: np.ndarray, clip) -> tuple[float, float]:
    """``(lo, hi)`` of the finite ``values``: the ``clip`` (low, high) percentiles, or the full
    range when ``clip`` is None; widened when all values are equal."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return 0.0, 1.0
    lo, hi = (np.percentile(finite, clip) if clip else (finite.min(), finite.max()))
    if not hi > lo:
        lo, hi = lo - 0.5 * (abs(lo) or 1.0), hi + 0.5 * (abs(hi) or 1.0)
    return float(lo), float(hi)


def check_cmap(name: str, option: str = "--cmap") -> str:
    """``name`` if it is a matplotlib colormap, else a clear error listing the valid ones."""
    from matplotlib import colormaps   # here: matplotlib is heavy, for pictures only

    if name not in colormaps:
        names = sorted((c for c in colormaps if not c.endswith("_r")), key=str.lower)
        raise ValueError(f"{option} {name!r} is not a colormap; valid names (each also with "
                         f"'_r' for reversed): {', '.join(names)}")
    return name


def render_mesh(mesh, values, ax=None, *, view="auto", cmap: str = CMAP,
                title: str | None = None, clip=(1, 99), colorbar: bool = True,
                vmin: float | None = None, vmax: float | None = None, shading: float = 0.6):
    """Draw ``mesh`` coloured by per-vertex ``values`` on a matplotlib axes.

    Parameters
    ----------
    mesh : Mesh (or anything with ``vertices`` (n,3) and ``faces`` (m,3))
    values : (n,) array
        One value per vertex; NaN vertices are drawn grey.
    ax : matplotlib Axes or None
        None: a new figure (Agg canvas, no display) with one axes.
    view : "auto", a frame of :data:`hwks_lab.geometry.FRAMES`, a name of :data:`VIEWS`,
        (elevation, azimuth) in degrees, or a dict ``{"toward": (3,), "up": (3,)}`` (the
        direction towards the viewer; ``up``, default +y, is made orthogonal to it).
        "auto" (``"y-up"``) and the frames look at the mesh's front with its up on top
        (:func:`hwks_lab.geometry.view_frame`, the rule of every picture).
    cmap : str
    title : str or None
    clip : (low, high) percentiles or None
        Colour range from these percentiles of the values (robust to a few extreme vertices),
        unless ``vmin``/``vmax`` are given. None: the full range.
    colorbar : bool
    shading : float in [0, 1]
        How much the headlight darkens faces turned away from the viewer.

    Returns
    -------
    matplotlib Axes
    """
    # here: matplotlib is heavy, for pictures only (never loaded by import hwks_lab)
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    if ax is None:
        fig = agg_figure((4.0, 4.0))
        ax = fig.add_subplot(1, 1, 1)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.shape[0] != v.shape[0]:
        raise ValueError(f"render_mesh: {values.shape[0]} values for {v.shape[0]} vertices")
    right, up, toward = _frame(v, f, view)
    xy = np.stack([v @ right, v @ up], axis=1)  # (n, 2)
    depth = (v @ toward)[f].mean(axis=1)  # (m,)
    normals = face_normals(v, f, unit=True)
    light = np.abs(normals @ toward)  # both sides lit: face orientation may be inconsistent
    lo, hi = colour_range(values, clip)
    norm = Normalize(vmin if vmin is not None else lo, vmax if vmax is not None else hi)
    cm = colormaps[cmap]
    face_values = values[f].mean(axis=1)  # (m,)
    rgba = cm(norm(np.nan_to_num(face_values, nan=lo)))
    rgba[~np.isfinite(face_values), :3] = 0.6
    rgba[:, :3] *= (1.0 - shading + shading * light)[:, None]
    order = np.argsort(depth)  # far faces first
    coll = PolyCollection(xy[f[order]], facecolors=rgba[order], edgecolors="none",
                          antialiased=False)
    ax.add_collection(coll)
    ax.set_xlim(xy[:, 0].min(), xy[:, 0].max())
    ax.set_ylim(xy[:, 1].min(), xy[:, 1].max())
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    if colorbar:
        sm = ScalarMappable(norm=norm, cmap=cm)
        # "%.3g" ticks: no separate offset/exponent label to collide with the title
        ax.figure.colorbar(sm, ax=ax, shrink=0.7, pad=0.02, format="%.3g")
    return ax


def render_grid(panels, ncols: int | None = None, *, panel_size=(3.6, 3.4),
                suptitle: str | None = None, **kwargs):
    """A figure of several :func:`render_mesh` panels, each with its own colour bar.

    Parameters
    ----------
    panels : sequence of (mesh, values, title) or (mesh, values, title, view) tuples
        (title may be None; a panel's own view overrides ``view`` in ``kwargs``)
    ncols : int or None
        Panels per row (default: all in one row).
    panel_size : (width, height) in inches of one panel
    suptitle : str or None
    **kwargs
        Passed to :func:`render_mesh` (``view``, ``cmap``, ``clip``...).

    Returns
    -------
    matplotlib Figure (Agg canvas; ``fig.savefig(path)`` writes it)
    """
    panels = list(panels)
    if not panels:
        raise ValueError("render_grid: no panels")
    ncols = ncols or len(panels)
    nrows = -(-len(panels) // ncols)
    fig = agg_figure((panel_size[0] * ncols, panel_size[1] * nrows + (0.4 if suptitle else 0)))
    for i, (mesh, values, title, *view) in enumerate(panels):
        opts = {**kwargs, "view": view[0]} if view else kwargs
        render_mesh(mesh, values, fig.add_subplot(nrows, ncols, i + 1), title=title, **opts)
    if suptitle:
        fig.suptitle(suptitle)
    return fig


def agg_figure(size):
    """A matplotlib Figure of ``size`` inches at the renders' 110 dpi, on its own Agg canvas
    (no pyplot state: safe in tasks and threads); every still of this module is drawn on one."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg   # here: see render_mesh
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=110)
    FigureCanvasAgg(fig)
    return fig
