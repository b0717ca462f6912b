"""MeshViewer: a triangle mesh in pythreejs with per-vertex colours, colour bar, orbit controls.

The geometry is one indexed ``BufferGeometry`` (float32 positions and normals, uint32 faces)
whose colours are an 8-bit normalized ``BufferAttribute``: a recolour sends 3 bytes per vertex
(300 kB for 100k vertices) and the browser swaps the array in place (``setArray``), without
rebuilding the mesh. Lights: an ambient and a hemisphere light, children of the scene. A light
attached to the camera breaks pythreejs 2.4 with "t.on is not a function", and so does any
``DirectionalLight`` or ``PointLight`` here (their shadow objects fail to sync: one
"Error setting state" per light in JupyterLab 4.6), so neither is used; the hemisphere light
shades by how far a normal turns from the first view and lights every side of the mesh.

Measured in JupyterLab 4.6, headless Chromium with software WebGL, 2 shared cores (see
``tests/test_browser.py`` and ``notebooks/README.md`` for the numbers and how to reproduce).
"""

from __future__ import annotations

import math

import numpy as np
import ipywidgets as W
import pythreejs as p3

from .colors import colorbar_html, scalar_to_rgb, value_range


#: above this many vertices the view is not antialiased: multisampling costs the software
#: rasteriser of a headless browser several times the frame time, and triangles are small
ANTIALIAS_MAX_VERTICES = 50_000


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) float32 unit vertex normals, area-weighted from the faces."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (m, 3), |fn| = 2 area
    vn = np.zeros_like(v)
    for j in range(3):
        np.add.at(vn, f[:, j], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    vn /= np.where(norm > 0, norm, 1.0)
    return vn.astype(np.float32)


def _mesh_arrays(mesh):
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        return np.asarray(mesh.vertices), np.asarray(mesh.faces), getattr(mesh, "name", "")
    vertices, faces = mesh
    return np.asarray(vertices), np.asarray(faces), ""


class MeshViewer(W.VBox):
    """A mesh coloured by a per-vertex field, with a colour bar.

    Parameters
    ----------
    mesh : Mesh or (vertices (n, 3), faces (m, 3))
    values : (n,) array or None
        The field to colour by (one value per mesh vertex); None shows a plain grey mesh.
    cmap : str
        A matplotlib colour map name.
    vmin, vmax : float or None
        Colour range; None takes the 1st and 99th percentiles of ``values``.
    width, height : int
        Size of the 3D view in pixels.
    label : str
        Title of the colour bar.

    Attributes
    ----------
    renderer, scene, camera, controls : the pythreejs objects
    geometry : pythreejs.BufferGeometry
    mesh_object : pythreejs.Mesh
    colors : (n, 3) uint8, the colour buffer as sent to the browser

    Examples
    --------
    >>> from hwks_lab.mesh.shapes import icosphere
    >>> s = icosphere(3)
    >>> v = MeshViewer(s, s.vertices[:, 2])
    >>> v.set_values(s.vertices[:, 0])   # recolour: only the colour buffer is sent
    """

    def __init__(self, mesh, values=None, *, cmap: str = "viridis", vmin=None, vmax=None,
                 width: int = 480, height: int = 400, label: str = "", background: str = "white",
                 morph_targets: bool = False):
        vertices, faces, name = _mesh_arrays(mesh)
        self.n_vertices = len(vertices)
        self.cmap = cmap
        self.label = label
        self.vmin, self.vmax = 0.0, 1.0
        self.values = None
        pos = np.ascontiguousarray(vertices, dtype=np.float32)  # (n, 3)
        self.geometry = p3.BufferGeometry(attributes={
            "position": p3.BufferAttribute(pos, normalized=False),
            "normal": p3.BufferAttribute(vertex_normals(vertices, faces), normalized=False),
            "color": p3.BufferAttribute(np.full((len(pos), 3), 200, np.uint8), normalized=True),
            "index": p3.BufferAttribute(np.ascontiguousarray(faces, dtype=np.uint32).ravel(),
                                        normalized=False),
        })
        self.material = p3.MeshLambertMaterial(vertexColors="VertexColors", side="DoubleSide",
                                               morphTargets=morph_targets)
        self.mesh_object = p3.Mesh(self.geometry, self.material, name=name or "mesh")
        self.camera = p3.PerspectiveCamera(fov=35, aspect=width / height, position=[0, 0, 3],
                                           up=[0, 1, 0])
        self.lights = [p3.AmbientLight(color="white", intensity=0.4),
                       # its "up" points at the first view, from above: lit where it faces you
                       p3.HemisphereLight(color="white", groundColor="#505050", intensity=0.75,
                                          position=[0.3, 0.6, 1.0])]
        self.scene = p3.Scene(children=[self.mesh_object, self.camera, *self.lights],
                              background=background)
        self.controls = p3.OrbitControls(controlling=self.camera)
        self.renderer = p3.Renderer(camera=self.camera, scene=self.scene, controls=[self.controls],
                                    width=width, height=height,
                                    antialias=self.n_vertices <= ANTIALIAS_MAX_VERTICES)
        self.colorbar = W.HTML(layout=W.Layout(width=f"{width}px"))
        self.fit_button = W.Button(description="fit view", tooltip="frame the whole mesh",
                                   layout=W.Layout(width="90px"))
        self.fit_button.on_click(lambda _: self.fit_view())
        super().__init__([self.renderer, W.HBox([self.colorbar, self.fit_button])])
        self.add_class("hwks-mesh-viewer")
        self._vertices = pos
        self._bounds = (pos.min(axis=0).astype(float), pos.max(axis=0).astype(float))
        self.fit_view()
        if values is not None:
            self.set_values(values, vmin=vmin, vmax=vmax)
        else:
            self.colorbar.value = ""

    # -- colours -------------------------------------------------------------------------
    @property
    def colors(self) -> np.ndarray:
        """(n, 3) uint8: the colour buffer as the browser has it."""
        return self.geometry.attributes["color"].array

    def set_values(self, values, *, vmin=None, vmax=None, cmap: str | None = None,
                   label: str | None = None) -> None:
        """Recolour by ``values`` (n,): one array is sent, the mesh is not rebuilt."""
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape[0] != self.n_vertices:
            raise ValueError(f"got {values.shape[0]} values for a mesh of {self.n_vertices} "
                             "vertices (one value per vertex is needed)")
        if cmap is not None:
            self.cmap = cmap
        if label is not None:
            self.label = label
        self.values = values
        self.vmin, self.vmax = value_range(values, vmin, vmax)
        self.set_colors(scalar_to_rgb(values, self.vmin, self.vmax, self.cmap))
        self.colorbar.value = colorbar_html(self.vmin, self.vmax, self.cmap, self.label,
                                            width=max(120, int(self.renderer.width) - 110))

    def set_colors(self, rgb) -> None:
        """Set the colour buffer directly: (n, 3) uint8, or floats in [0, 1]."""
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8:
            rgb = np.round(np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)
        if rgb.shape != (self.n_vertices, 3):
            raise ValueError(f"colours must have shape ({self.n_vertices}, 3), got {rgb.shape}")
        self.geometry.attributes["color"].array = np.ascontiguousarray(rgb)

    # -- camera --------------------------------------------------------------------------
    def fit_view(self, direction=(0.0, 0.0, 1.0)) -> None:
        """Frame the whole mesh, looking at its centre from ``direction``."""
        lo, hi = self._bounds
        center = 0.5 * (lo + hi)
        radius = max(float(np.linalg.norm(self._vertices - center, axis=1).max()), 1e-9)
        d = np.asarray(direction, dtype=float)
        d /= np.linalg.norm(d)
        fov = math.radians(self.camera.fov)
        dist = 1.05 * radius / math.sin(fov / 2)  # the bounding sphere just fits
        self.camera.near = dist / 100
        self.camera.far = dist * 100
        self.camera.position = tuple(float(x) for x in center + d * dist)
        self.controls.target = tuple(float(x) for x in center)
        self.camera.lookAt(tuple(float(x) for x in center))
