"""MorphStudio: morph one subject into another, play it in the browser, plot its similarity curves.

Playback runs in the browser, with no Python loop per frame: the mesh of S_1 carries every
later step ``M_1 .. M_steps, S_2`` as a morph target (``geometry.morphAttributes["position"]``)
and a three.js ``AnimationClip`` of ``NumberKeyframeTrack`` s drives
``mesh.morphTargetInfluences`` (target ``i`` has influence 1 at time ``i`` and 0 at the other
whole times, so the shape between two steps is their linear blend). The pythreejs
``AnimationAction`` widget shows the play / pause / stop buttons. The step slider jumps to
one step from Python (one message per move, not per frame). S1 stands beside the morph, the
two cameras linked, both coloured on one scale.

The curves are :func:`hwks_lab.morph.morph_curves` of each chosen descriptor, with the
theoretical similarity (paper eq. 19) as a thick dashed line.
"""

from __future__ import annotations

import numpy as np
import ipywidgets as W
import pythreejs as p3

from .. import descriptors
from ..manifest import Manifest, read_manifest
from ..mesh import load_mesh
from ..morph import DEFAULT_METHODS, morph_curves, morph_sequence, plot_curves

from .filters import figure_png
from .linked import LinkedViews
from .viewer import MeshViewer

#: morph targets a WebGL 1 vertex shader takes without morph normals (three.js r97)
MAX_MORPH_TARGETS = 8


def morph_viewer(meshes, *, values=None, label: str = "", seconds_per_step: float = 1.0,
                 width: int = 480, height: int = 400):
    """A MeshViewer of ``meshes[0]`` with the others as morph targets, and its animation.

    Parameters
    ----------
    meshes : list of Mesh sharing one connectivity, [S_1, M_1, ..., S_2]
    values : (n,) array or None
        Colour field (default: how far each vertex moves from the first mesh to the last).

    Returns
    -------
    viewer : MeshViewer
    action : pythreejs.AnimationAction (a widget with play / pause / stop)
    """
    first = meshes[0]
    targets = meshes[1:]
    if not 1 <= len(targets) <= MAX_MORPH_TARGETS:
        raise ValueError(f"a morph needs 1 to {MAX_MORPH_TARGETS} steps after the first "
                         f"mesh, got {len(targets)}")
    for m in targets:
        if m.n_vertices != first.n_vertices:
            raise ValueError("morph steps must share the first mesh's vertices "
                             f"({first.n_vertices}); {m.name} has {m.n_vertices}")
    if values is None:
        values = np.linalg.norm(np.asarray(targets[-1].vertices) - first.vertices, axis=1)
        label = label or "displacement, first to last step"
    viewer = MeshViewer(first, values, label=label, width=width, height=height,
                        morph_targets=True)
    viewer.geometry.morphAttributes = {"position": tuple(
        p3.BufferAttribute(np.ascontiguousarray(m.vertices, dtype=np.float32), normalized=False)
        for m in targets)}
    T = len(targets)
    viewer.mesh_object.morphTargetInfluences = [0.0] * T
    times = np.arange(T + 1, dtype=np.float32) * seconds_per_step  # (T+1,)
    tracks = []
    for i in range(T):
        hat = np.zeros(T + 1, dtype=np.float32)
        hat[i + 1] = 1.0
        tracks.append(p3.NumberKeyframeTrack(name=f".morphTargetInfluences[{i}]",
                                             times=times, values=hat))
    clip = p3.AnimationClip(tracks=tracks, duration=float(times[-1]))
    action = p3.AnimationAction(p3.AnimationMixer(viewer.mesh_object), clip, viewer.mesh_object,
                                loop="LoopPingPong")
    viewer.add_class("hwks-morph-viewer")
    return viewer, action


def set_step(viewer, step: int) -> None:
    """Show step ``step`` (0 = the first mesh) by setting the morph influences from Python."""
    n = len(viewer.mesh_object.morphTargetInfluences)
    viewer.mesh_object.morphTargetInfluences = [1.0 if j == step - 1 else 0.0 for j in range(n)]


def curves_figure(curves, title: str = "", size=(5.2, 3.4)):
    """Similarity against morph step (:func:`hwks_lab.morph.plot_curves` at widget size)."""
    return plot_curves(curves, title=title, size=size, dpi=90)


class MorphStudio(W.VBox):
    """Pick two subjects of a cohort, generate their morph, play it, compare descriptors.

    Parameters
    ----------
    manifest : path of a manifest CSV, or a :class:`~hwks_lab.manifest.Manifest`
    subject_a, subject_b : str or None
        Labels to start with (default: the first two).
    modality : "skull" or "face"
    methods : descriptors whose curves are drawn (default: those of
        ``hwks_lab.morph.DEFAULT_METHODS`` installed)
    steps : int
        Morphs between the two subjects (the paper: 4).
    k : int
        Eigenpairs per mesh for the curves (the paper: 300; small values are quicker).
    autorun : bool
        Generate the first morph at once.

    Attributes
    ----------
    sequence : MorphSequence, curves : DataFrame, viewer : MeshViewer (the morph),
    first_viewer : MeshViewer (S1), views : LinkedViews of the two,
    action : pythreejs.AnimationAction
    """

    def __init__(self, manifest, subject_a=None, subject_b=None, *, modality: str = "face",
                 methods=None, steps: int = 4, k: int = 100, correspondence: str = "zoomout",
                 autorun: bool = True, width: int = 380, height: int = 340, cache="default"):

        self.manifest = manifest if isinstance(manifest, Manifest) else read_manifest(manifest)
        labels = list(self.manifest.labels)
        if len(labels) < 2:
            raise ValueError("a morph needs a manifest with at least two rows")
        installed = descriptors.available()
        if methods is None:
            methods = [m for m in DEFAULT_METHODS if m in installed]
        self.cache = cache
        self.correspondence = correspondence
        self._size = (width, height)
        self.subject_a = W.Dropdown(options=labels, value=self._label(subject_a or labels[0]),
                                    description="S1")
        self.subject_b = W.Dropdown(options=labels, value=self._label(subject_b or labels[1]),
                                    description="S2")
        mods = self.manifest.modalities
        self.modality = W.ToggleButtons(options=mods, value=modality if modality in mods else mods[0],
                                        description="modality")
        self.methods = W.SelectMultiple(options=installed, value=tuple(methods),
                                        description="descriptors", rows=min(5, len(installed)))
        self.steps = W.IntSlider(value=steps, min=1, max=MAX_MORPH_TARGETS - 1, description="steps")
        self.k = W.BoundedIntText(value=k, min=10, max=1000, description="k")
        self.generate_button = W.Button(description="generate", button_style="primary")
        self.generate_button.on_click(lambda _: self.generate())
        self.step = W.IntSlider(value=0, min=0, max=steps + 1, description="show step")
        self.step.observe(self._on_step, names="value")
        self.status = W.HTML()
        self.stage = W.VBox()
        self.curves_plot = W.Image(format="png", layout=W.Layout(width="460px"))
        self.table = W.HTML()
        self.sequence = self.curves = self.viewer = self.action = None
        self.first_viewer = self.views = None
        form = W.VBox([W.HBox([self.subject_a, self.subject_b]), self.modality,
                       W.HBox([self.methods, W.VBox([self.steps, self.k, self.generate_button])]),
                       self.status])
        super().__init__([form, W.HBox([self.stage, W.VBox([self.curves_plot, self.table])])])
        self.add_class("hwks-morph-studio")
        if autorun:
            self.generate()

    def _label(self, name: str) -> str:
        """The manifest label of ``name``: itself, or a subject's first row ("S01/neutral")."""
        labels = list(self.manifest.labels)
        if name in labels:
            return name
        rows = [lab for lab, s in zip(labels, self.manifest.subjects) if s == name]
        if not rows:
            raise ValueError(f"no subject {name!r} in {self.manifest.path}; rows: {', '.join(labels)}")
        return rows[0]

    def _mesh(self, label):
        i = self.manifest.labels.index(label)
        return load_mesh(self.manifest.meshes[self.modality.value][i])

    def generate(self) -> None:
        """Morph S1 into S2, show it and draw the curves (errors go to the status line)."""
        self.status.value = "<i>generating ...</i>"
        try:
            a, b = self._mesh(self.subject_a.value), self._mesh(self.subject_b.value)
            self.sequence = morph_sequence(a, b, steps=self.steps.value, k=self.k.value,
                                           correspondence=self.correspondence, cache=self.cache)
            meshes = self.sequence.meshes()
            self.viewer, self.action = morph_viewer(meshes, width=self._size[0],
                                                    height=self._size[1])
            self.first_viewer = MeshViewer(meshes[0], width=self._size[0], height=self._size[1])
            shown = self.viewer.values
            self.views = LinkedViews([self.first_viewer, self.viewer], [shown, shown],
                                     label=self.viewer.label,
                                     titles=[f"S1: {meshes[0].name}",
                                             f"morph to S2: {meshes[-1].name}"])
            self.step.max = len(meshes) - 1
            self.step.value = 0
            self.stage.children = (self.views, W.HBox([W.Label("play"), self.action]), self.step)
            self.curves = morph_curves(self.sequence, methods=list(self.methods.value),
                                       modality=self.modality.value, k=self.k.value,
                                       cache=self.cache)
        except Exception as exc:
            self.status.value = (f"<span class='hwks-error' style='color:#b00'>"
                                 f"{type(exc).__name__}: {exc}</span>")
            return
        title = f"{self.modality.value}: {self.subject_a.value} -> {self.subject_b.value}"
        self.curves_plot.value = figure_png(curves_figure(self.curves, title))
        wide = self.curves.pivot_table(index="method", columns="step", values="similarity",
                                       sort=False)
        self.table.value = wide.to_html(float_format=lambda x: f"{x:.4f}")
        self.status.value = (f"{self.sequence.mode}, {len(meshes)} meshes of "
                             f"{meshes[0].n_vertices} vertices, k = {self.k.value}")

    def _on_step(self, change) -> None:
        if self.viewer is not None:
            set_step(self.viewer, change["new"])
