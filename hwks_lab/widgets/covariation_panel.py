"""CovariationPanel: where skull and face covary, as a study's covariation.json says, in 3D.

The panel of the cohort dashboard for template studies (issue 14). It reads what the study
wrote and recomputes nothing: the words and tables of the report's covariation section
(:func:`~hwks_lab.studies.covariation_report.html_section`), the CMC curve
(:func:`~hwks_lab.studies.covariation_report.cmc_figure`), and the loadings of
``covariation_loadings.npz`` drawn on ``template_skull.ply`` and ``template_face.ply`` side by
side (linked cameras, one colour bar per mesh: the two blocks' loadings are unit vectors of
different lengths, so their sizes are not on one scale). A block kind (``fields``: the
descriptor fields; ``shape``: the superimposed positions) and a PLS axis are chosen above the
views. A folder without ``covariation.json`` shows one line saying why
(:func:`~hwks_lab.studies.covariation_report.why_no_covariation`), never an error.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np
import ipywidgets as W

from ..manifest import MODALITIES
from .filters import figure_png


class CovariationPanel(W.VBox):
    """The covariation of a study folder: its numbers in words, loadings on the templates, CMC.

    Parameters
    ----------
    study : path of a study folder, or None
        Loaded at once when given.
    width, height : int
        Size of each 3D view in pixels.

    Attributes
    ----------
    doc : dict or None
        ``covariation.json`` as read.
    loadings : dict or None
        The arrays of ``covariation_loadings.npz`` (``fields_skull`` ... (axes, vertices, c)).
    kind, axis : Dropdown
        The block kind and the PLS axis (0-based value) drawn.
    summary, axis_info, message : HTML
        The report's words and tables; the chosen axis in words; why something is missing.
    views : LinkedViews or None
        The skull and face templates, coloured by the size of each vertex's loading.
    cmc : Image
        The cumulative match characteristic (PNG).

    Examples
    --------
    >>> panel = CovariationPanel("no/such/study")   # nothing there yet: it says so
    >>> "no/such/study is not a folder" in panel.message.value
    True

    On a template study's folder, ``panel.kind.value = "shape"`` and ``panel.axis.value = 1``
    draw the second PLS axis of the shape blocks.
    """

    def __init__(self, study=None, *, width: int = 360, height: int = 320):
        self.width, self.height = int(width), int(height)
        self.doc = self.loadings = self.views = None
        self.message = W.HTML()
        self.summary = W.HTML(layout=W.Layout(overflow="auto"))
        self.kind = W.Dropdown(description="block", options=[])
        self.axis = W.Dropdown(description="PLS axis", options=[])
        self.kind.observe(lambda _: self._kind_changed(), names="value")
        self.axis.observe(lambda _: self._show(), names="value")
        self.axis_info = W.HTML()
        self.views_box = W.Box()
        self.cmc = W.Image(format="png", layout=W.Layout(width="400px"))
        self._updating = False
        self.controls = W.HBox([self.kind, self.axis])
        super().__init__([self.message, self.summary, self.controls, self.axis_info,
                          W.HBox([self.views_box, self.cmc],
                                 layout=W.Layout(flex_flow="row wrap", align_items="flex-start"))])
        self.add_class("hwks-covariation-panel")
        self._clear()
        if study is not None:
            self.load(study)

    # -- loading -------------------------------------------------------------------------
    def load(self, study) -> None:
        """Show the covariation of the study folder ``study`` (or say why there is none)."""
        from ..studies.covariation_report import block_kinds, html_section, why_no_covariation

        self._clear()
        study = Path(study)
        path = study / "covariation.json"
        try:
            if not path.is_file():
                self._note(f"not in this study: {why_no_covariation(study)}.")
                return
            doc = json.loads(path.read_text())
            kinds = block_kinds(doc) if isinstance(doc, dict) else []
            if not kinds:
                raise ValueError(f"{path}: no block statistics (neither 'fields' nor 'shape')")
            self.doc = doc
            self.summary.value = html_section(doc, links=False)
            self._show_cmc()
            self._load_loadings(study)
        except Exception as exc:  # a damaged file is shown, the dashboard goes on
            self._error(exc)
            return
        self._updating = True
        self.kind.options = [(self._kind_label(k), k) for k in kinds]
        self.kind.value = kinds[0]
        self._updating = False
        self._kind_changed()
        self.controls.layout.display = None

    def _load_loadings(self, study: Path) -> None:
        from ..studies.covariation_report import LOADINGS
        from ..studies.covariation_study import template_mesh

        if not (study / LOADINGS).is_file():
            self._note(f"{LOADINGS} is not in this folder (a study written before the "
                       "loadings were saved): the numbers are shown, the 3D loadings are not; "
                       "run the study again to draw them.")
            return
        with np.load(study / LOADINGS, allow_pickle=False) as z:
            loadings = {k: z[k] for k in z.files}
        templates = {m: template_mesh(study / "fields", m) for m in MODALITIES}
        missing = [f"template_{m}.ply" for m, t in templates.items() if t is None]
        if missing:
            self._note(f"{' and '.join(missing)} not in this folder: the 3D loadings cannot "
                       "be drawn.")
            return
        self.loadings = loadings
        self._build_views(templates)

    def _build_views(self, templates: dict) -> None:
        from ..studies.covariation_report import LOADINGS_CMAP
        from .linked import LinkedViews
        from .viewer import MeshViewer

        viewers = [MeshViewer(templates[m], width=self.width, height=self.height)
                   for m in MODALITIES]
        self.views = LinkedViews(viewers, cmap=LOADINGS_CMAP, shared_scale=False,
                                 titles=[f"{m} template" for m in MODALITIES])
        self.views_box.children = [self.views]

    # -- showing -------------------------------------------------------------------------
    def _kind_changed(self) -> None:
        if self._updating or self.doc is None or self.kind.value is None:
            return
        axes = len(self.doc[self.kind.value]["pls"])
        self._updating = True
        self.axis.options = [(str(k + 1), k) for k in range(axes)]
        self.axis.value = 0
        self._updating = False
        self._show()

    def _show(self) -> None:
        """Colour the templates by the chosen kind's and axis's loadings; say the axis."""
        from ..studies.covariation_report import axis_words, vertex_loadings

        if self._updating or self.doc is None or self.axis.value is None:
            return
        kind, axis = self.kind.value, int(self.axis.value)
        self.axis_info.value = (f"<p class='hwks-axis-info'>PLS axis {axis + 1} of the "
                                f"{html.escape(self._kind_label(kind))} blocks "
                                f"{axis_words(self.doc, kind, axis)}. Colour: the size of each "
                                "template vertex's loading (0: no part in the axis).</p>")
        if self.views is None:
            return
        try:
            values = [vertex_loadings(self.loadings[f"{kind}_{m}"], axis) for m in MODALITIES]
            self.views.set_values(values, vmin=0.0, label=f"loading size, axis {axis + 1}")
        except Exception as exc:
            self._error(exc)

    def _show_cmc(self) -> None:
        from ..studies.covariation_report import cmc_figure

        fig = cmc_figure(self.doc)
        self.cmc.value = figure_png(fig) if fig is not None else b""
        self.cmc.layout.display = None if fig is not None else "none"

    def values(self) -> dict:
        """``{modality: (v,) values}`` that the views are coloured by now (None: no views)."""
        if self.views is None:
            return {m: None for m in MODALITIES}
        return {m: v.values for m, v in zip(MODALITIES, self.views.viewers)}

    def _kind_label(self, kind: str) -> str:
        descriptor = (self.doc or {}).get("descriptor")
        return f"{kind} ({descriptor})" if kind == "fields" and descriptor else kind

    # -- states --------------------------------------------------------------------------
    def _clear(self) -> None:
        self.doc = self.loadings = self.views = None
        self.message.value = self.summary.value = self.axis_info.value = ""
        self.views_box.children = []
        self._updating = True
        self.kind.options, self.axis.options = [], []
        self._updating = False
        self.controls.layout.display = "none"
        self.cmc.layout.display = "none"

    def _note(self, text: str) -> None:
        self.message.value = (f"<p class='hwks-no-covariation'><b>Skull-face covariation</b>: "
                              f"{html.escape(text)}</p>")

    def _error(self, exc) -> None:
        self.message.value = (f"<p><span class='hwks-error' style='color:#b00'>covariation: "
                              f"{type(exc).__name__}: {html.escape(str(exc))}</span></p>")
