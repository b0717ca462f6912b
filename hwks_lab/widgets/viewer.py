"""MeshViewer: a triangle mesh in pythreejs, shaded by a headlight, coloured per vertex.

The geometry is one indexed ``BufferGeometry`` (float32 positions and normals, uint32 faces)
whose colours are an 8-bit normalized ``BufferAttribute``: a recolour sends 3 bytes per vertex
(300 kB for 100k vertices) and the browser swaps the array in place (``setArray``), without
rebuilding the mesh. Shading is a headlight computed in a ShaderMaterial
(:mod:`hwks_lab.widgets.shading`): no light objects, which fail to sync in pythreejs 2.4 with
ipywidgets 8. Under the view: the colour bar, "fit view", a wireframe toggle, a screenshot
button, and the value of the picked vertex (double-click a vertex: a plain click also ends
every orbit drag, so it would pick on each turn).

Measured in JupyterLab 4.6, headless Chromium with software WebGL, 2 shared cores (see
``tests/test_browser.py`` and ``notebooks/README.md`` for the numbers and how to reproduce).
"""

from __future__ import annotations

import math
import re

import numpy as np
import ipywidgets as W
import pythreejs as p3

from .. import geometry
from ..render import CMAP
from .colors import colorbar_html, scalar_to_rgb, value_range
from .screenshot import ScreenshotButton
from .shading import headlight_material


#: above this many vertices the view is not antialiased: multisampling costs the software
#: rasteriser of a headless browser several times the frame time, and triangles are small
ANTIALIAS_MAX_VERTICES = 50_000
#: radius of the picked-vertex marker, as a share of the mesh's bounding radius
MARKER_RADIUS = 0.025


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) float32 unit vertex normals, area-weighted from the faces
    (:func:`hwks_lab.geometry.vertex_normals`), as the browser takes them."""
    return geometry.vertex_normals(vertices, faces, unit=True).astype(np.float32)


def display_geometry(vertices: np.ndarray, faces: np.ndarray):
    """Faces wound so that their normals point away from the centroid on the whole
    (:func:`hwks_lab.geometry.orient_outward`), and the float32 unit vertex normals of that
    winding: ``(faces (m, 3), normals (n, 3))``.

    The shader tells front faces from back faces by winding; a mesh wound inwards (a face
    surface whose normals point into the head, say) would show its outside as "inside".
    A mesh with no consistent orientation keeps its faces.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = geometry.orient_outward(v, np.asarray(faces, dtype=np.int64))
    return f, vertex_normals(v, f)


def _mesh_arrays(mesh):
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        return np.asarray(mesh.vertices), np.asarray(mesh.faces), getattr(mesh, "name", "")
    vertices, faces = mesh
    return np.asarray(vertices), np.asarray(faces), ""


def nearest_face_vertex(vertices: np.ndarray, face, point) -> int:
    """The vertex of triangle ``face`` (3 indices) nearest to ``point`` (a hit on it)."""
    face = np.asarray(face, dtype=np.int64)
    d = np.linalg.norm(vertices[face] - np.asarray(point, dtype=np.float64), axis=1)  # (3,)
    return int(face[int(np.argmin(d))])


class MeshViewer(W.VBox):
    """A mesh coloured by a per-vertex field and shaded by a headlight, with a colour bar.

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
    morph_targets : bool
        Let ``geometry.morphAttributes`` drive the shape (see ``morph_viewer``).
    pick_event : str
        The DOM event that picks a vertex ("dblclick"; "click" also fires after each drag).
    screenshot_folder : path or None
        Where the screenshot button saves (None: the notebook's folder).

    Attributes
    ----------
    renderer, scene, camera, controls, picker : the pythreejs objects
    geometry : pythreejs.BufferGeometry
    mesh_object : pythreejs.Mesh
    material : pythreejs.ShaderMaterial (headlight shading)
    colors : (n, 3) uint8, the colour buffer as sent to the browser
    picked : int or None, the vertex picked last; ``pick_info`` shows it with its value
    wireframe : ToggleButton; screenshot : ScreenshotButton

    Examples
    --------
    >>> from hwks_lab.mesh.shapes import icosphere
    >>> s = icosphere(3)
    >>> v = MeshViewer(s, s.vertices[:, 2])
    >>> v.set_values(s.vertices[:, 0])   # recolour: only the colour buffer is sent
    >>> v.pick(7)                        # what a double-click on vertex 7 does
    """

    def __init__(self, mesh, values=None, *, cmap: str = CMAP, vmin=None, vmax=None,
                 width: int = 480, height: int = 400, label: str = "", background: str = "white",
                 morph_targets: bool = False, pick_event: str = "dblclick",
                 screenshot_folder=None):
        if pick_event not in ("click", "dblclick", "mousemove"):
            raise ValueError(f"pick_event={pick_event!r}: use 'click', 'dblclick' or 'mousemove'")
        vertices, faces, name = _mesh_arrays(mesh)
        faces, normals = display_geometry(vertices, faces)  # front faces are the outside
        self.n_vertices = len(vertices)
        self.name = name
        self.cmap = cmap
        self.label = label
        self.vmin, self.vmax = 0.0, 1.0
        self.values = None
        self.picked = None
        self._pick_callbacks = []
        pos = np.ascontiguousarray(vertices, dtype=np.float32)  # (n, 3)
        self._vertices = pos
        self.geometry = p3.BufferGeometry(attributes={
            "position": p3.BufferAttribute(pos, normalized=False),
            "normal": p3.BufferAttribute(normals, normalized=False),
            "color": p3.BufferAttribute(np.full((len(pos), 3), 200, np.uint8), normalized=True),
            "index": p3.BufferAttribute(np.ascontiguousarray(faces, dtype=np.uint32).ravel(),
                                        normalized=False),
        })
        self.material = headlight_material(morph_targets=morph_targets)
        self.mesh_object = p3.Mesh(self.geometry, self.material, name=name or "mesh")
        # the mesh is drawn with its bounding-box centre at the origin, where the camera
        # looks: linked views then share one camera pose whatever their coordinates
        lo, hi = pos.min(axis=0).astype(float), pos.max(axis=0).astype(float)
        self.center = 0.5 * (lo + hi)
        self.radius = max(float(np.linalg.norm(pos - self.center, axis=1).max()), 1e-9)
        self._view_radius = self.radius
        self.mesh_object.position = tuple(float(-x) for x in self.center)
        self.marker = p3.Mesh(p3.SphereBufferGeometry(MARKER_RADIUS * self.radius, 12, 8),
                              p3.MeshBasicMaterial(color="#ff1493"), visible=False, name="picked")
        # the first view: the mesh's front, its up on top (the rule of every picture)
        self.front, up = geometry.view_frame(vertices, faces)
        self.camera = p3.PerspectiveCamera(fov=35, aspect=width / height,
                                           position=tuple(float(x) for x in 3 * self.front),
                                           up=tuple(float(x) for x in up))
        self.scene = p3.Scene(children=[self.mesh_object, self.marker, self.camera],
                              background=background)
        self.controls = p3.OrbitControls(controlling=self.camera)
        self.picker = p3.Picker(controlling=self.mesh_object, event=pick_event)
        self.picker.observe(self._on_pick, names="point")
        self.renderer = p3.Renderer(camera=self.camera, scene=self.scene,
                                    controls=[self.controls, self.picker],
                                    width=width, height=height,
                                    antialias=self.n_vertices <= ANTIALIAS_MAX_VERTICES)
        self.colorbar = W.HTML(layout=W.Layout(width=f"{max(120, width - 110)}px"))
        self._build_toolbar(screenshot_folder)
        super().__init__([self.renderer, self.colorbar, self.toolbar, self.pick_info])
        self.add_class("hwks-mesh-viewer")
        self.add_class("hwks-screenshot-root")
        self.fit_view()
        if values is not None:
            self.set_values(values, vmin=vmin, vmax=vmax)
        else:
            self.colorbar.value = ""

    def _build_toolbar(self, screenshot_folder) -> None:
        self.fit_button = W.Button(description="fit view", tooltip="frame the whole mesh",
                                   layout=W.Layout(width="90px"))
        self.fit_button.on_click(lambda _: self.fit_view())
        self.wireframe = W.ToggleButton(value=False, description="wireframe",
                                        tooltip="show the triangle edges",
                                        layout=W.Layout(width="100px"))
        W.link((self.wireframe, "value"), (self.material, "wireframe"))
        self.screenshot = ScreenshotButton(folder=screenshot_folder,
                                           stem=_file_stem(self.name or "view"))
        self.pick_info = W.HTML("<span style='color:#777;font-size:11px'>double-click a vertex "
                                "to see its value</span>")
        self.pick_info.add_class("hwks-pick-info")
        self.toolbar = W.HBox([self.fit_button, self.wireframe, self.screenshot])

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
        if self.picked is not None:
            self._show_pick()

    def set_colors(self, rgb) -> None:
        """Set the colour buffer directly: (n, 3) uint8, or floats in [0, 1]."""
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8:
            rgb = np.round(np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)
        if rgb.shape != (self.n_vertices, 3):
            raise ValueError(f"colours must have shape ({self.n_vertices}, 3), got {rgb.shape}")
        self.geometry.attributes["color"].array = np.ascontiguousarray(rgb)

    # -- picking -------------------------------------------------------------------------
    def on_pick(self, callback) -> None:
        """Call ``callback(viewer, vertex)`` after each pick (a double-click or :meth:`pick`)."""
        self._pick_callbacks.append(callback)

    def _on_pick(self, change) -> None:
        if self.picker.distance is None:
            return  # a click beside the mesh
        hit = np.asarray(change["new"], dtype=float) + self.center  # world -> mesh coordinates
        self.pick(nearest_face_vertex(self._vertices, self.picker.face, hit))

    def pick(self, vertex: int) -> None:
        """Mark ``vertex``, show its value under the view and tell the ``on_pick`` callbacks."""
        self.mark(vertex)
        for callback in self._pick_callbacks:
            callback(self, self.picked)

    def mark(self, vertex: int | None, note: str = "") -> None:
        """Put the marker on ``vertex`` (None hides it) and show its value; no callbacks."""
        if vertex is None:
            self.picked = None
            self.marker.visible = False
            self.pick_info.value = ""
            return
        vertex = int(vertex)
        if not 0 <= vertex < self.n_vertices:
            raise ValueError(f"vertex {vertex} is not on this mesh of {self.n_vertices} vertices")
        self.picked = vertex
        self.marker.position = tuple(float(x) for x in self._vertices[vertex] - self.center)
        self.marker.visible = True
        self._show_pick(note)

    def _show_pick(self, note: str = "") -> None:
        i = self.picked
        text = f"vertex <b>{i}</b>"
        if self.values is not None:
            text += f": {self.label or 'value'} = <b>{self.values[i]:.5g}</b>"
        self.pick_info.value = (f"<span class='hwks-picked' data-vertex='{i}'>{text}"
                                f"{' ' + note if note else ''}</span>")

    # -- camera --------------------------------------------------------------------------
    def set_view_radius(self, radius: float) -> None:
        """Frame a sphere of ``radius`` about the mesh centre (linked views share the largest
        of their radii, so that one camera pose frames all) and fit the view to it."""
        if not radius > 0:
            raise ValueError(f"view radius must be positive, got {radius}")
        self._view_radius = float(radius)
        self.fit_view()

    def fit_view(self, direction=None) -> None:
        """Frame the whole mesh, looking at its centre from ``direction`` (default: the
        mesh's front, :func:`hwks_lab.geometry.view_frame`).

        The mesh is drawn moved by ``-center`` (``mesh_object.position``), so the camera
        looks at the origin.
        """
        center, radius = np.zeros(3), self._view_radius
        d = np.array(self.front if direction is None else direction, dtype=float)
        d /= np.linalg.norm(d)
        fov = math.radians(self.camera.fov)
        dist = 1.05 * radius / math.sin(fov / 2)  # the bounding sphere just fits
        self.camera.near = dist / 100
        self.camera.far = dist * 100
        self.camera.position = tuple(float(x) for x in center + d * dist)
        self.controls.target = tuple(float(x) for x in center)
        self.camera.lookAt(tuple(float(x) for x in center))


def _file_stem(name: str) -> str:
    """A file-name-safe form of a mesh name ("S01/neutral" -> "S01-neutral")."""
    return re.sub(r"[^\w.-]+", "-", str(name)).strip("-.") or "view"
