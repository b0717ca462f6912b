"""PredictionPanel: from a skull, its face; a template study's prediction, subject by subject.

The "skull to face" panel of the cohort dashboard (issue 25). For a study folder with a face
model (``prediction.json``, :mod:`hwks_lab.studies.prediction`) it shows the report's words
(:func:`~hwks_lab.studies.prediction.html_section`) and, for the subject chosen above the
views, the face predicted from its skull beside its actual face, cameras linked, both
coloured by the per-vertex distance between them (in the cohort's units, with the report's
colour map ``ERROR_CMAP`` of :mod:`hwks_lab.studies.prediction`). The predicted face is the
*held-out* one: the study's cross-validation is run again with its frame, method and seed
(:func:`~hwks_lab.studies.prediction.fit_cohort`, no permutations), so the model that
predicted a subject never saw it, and each subject's mean error is the one of
``prediction.json``'s ``per_subject``. Where the study wrote ``tissue_depth.npz``, **colour**
also offers the cohort's mean soft-tissue depth on the faces. A new skull (a mesh file) goes
through :func:`~hwks_lab.studies.predict_face.predict_face`: the skull beside its predicted
face, coloured by the study's per-vertex uncertainty. A folder without ``prediction.json``
shows one line saying why, never an error.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import ipywidgets as W
import numpy as np

from .. import predict_face
from ..mesh import load_mesh
from ..studies.covariation_study import neutral_rows, template_mesh
from ..studies.prediction import ERROR_CMAP, cohort_blocks, fit_cohort, html_section
from .linked import LinkedViews
from .viewer import MeshViewer

#: the tissue-depth colour map (the one of the study's ``figures/tissue_depth.png``)
DEPTH_CMAP = "viridis"
COLOURINGS = {"error": "prediction error", "depth": "tissue depth (cohort mean)"}


def study_rows(study) -> tuple[list, list]:
    """``(subjects, rows)``: one row of the study's ``fields/`` arrays per subject (its neutral
    row, as the prediction takes it), read from the row labels of ``face_similarity.csv``
    (``subject`` or ``subject/expression``, in the order of the study's rows)."""
    path = Path(study) / "face_similarity.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (the study's row labels)")
    with path.open() as f:
        labels = [line.split(",", 1)[0].strip().strip('"') for line in f][1:]
    labels = [x for x in labels if x]
    subjects = [x.split("/", 1)[0] for x in labels]
    expressions = [x.split("/", 1)[1] if "/" in x else "" for x in labels]
    rows = neutral_rows(subjects, expressions)
    return [subjects[i] for i in rows], rows


def held_out_faces(study, doc: dict) -> dict:
    """The study's cross-validation run again (its frame, method and seed; no permutations):
    ``subjects``, ``predicted`` and ``actual`` (n, v, 3) faces, ``error`` (n, v) distances."""
    subjects, rows = study_rows(study)
    said = [r["subject"] for r in doc["per_subject"]]
    if subjects != said:
        raise ValueError(f"{study}: the study's rows ({', '.join(subjects)}) are not the "
                         f"subjects of prediction.json ({', '.join(said)})")
    S, F = cohort_blocks(Path(study), rows, doc["frame"])
    fit = fit_cohort(S, F, doc["model"]["method"], seed=doc.get("seed", 0), permutations=0)
    return {"subjects": subjects, "predicted": fit["predicted"], "actual": F,
            "error": np.linalg.norm(fit["predicted"] - F, axis=2)}


class PredictionPanel(W.VBox):
    """A study's skull -> face prediction: its numbers in words, predicted beside actual in 3D.

    Parameters
    ----------
    study : path of a study folder, or None
        Loaded at once when given.
    width, height : int
        Size of each 3D view in pixels.

    Attributes
    ----------
    doc : dict or None
        ``prediction.json`` as read.
    faces : dict or None
        :func:`held_out_faces` of the study.
    depth : (v,) array or None
        The cohort's mean tissue depth per face-template vertex (``tissue_depth.npz``).
    subject, colour : Dropdown
        The subject shown; what colours the faces (``"error"`` or ``"depth"``).
    skull_path : Text; predict_button : Button
        A new skull's mesh file and the button that predicts its face.
    new : dict or None
        What :func:`~hwks_lab.studies.predict_face.predict_face` returned for the new skull
        shown last.
    summary, info, message : HTML
        The report's words; the shown subject in numbers; why something is missing.
    views : LinkedViews or None
        Predicted and actual face (a new skull: the skull and its predicted face).

    Examples
    --------
    >>> panel = PredictionPanel("no/such/study")   # nothing there yet: it says so
    >>> "no prediction.json" in panel.message.value
    True
    """

    def __init__(self, study=None, *, width: int = 360, height: int = 320):
        self.width, self.height = int(width), int(height)
        self.study = None
        self.doc = self.faces = self.depth = self.views = self.new = self.template = None
        self.message, self.info = W.HTML(), W.HTML()
        self.summary = W.HTML(layout=W.Layout(overflow="auto"))
        self.subject = W.Dropdown(description="subject", options=[])
        self.colour = W.Dropdown(description="colour", options=[])
        self.subject.observe(lambda _: self._show(), names="value")
        self.colour.observe(lambda _: self._show(), names="value")
        self.skull_path = W.Text(description="new skull", placeholder="a skull mesh file",
                                 layout=W.Layout(width="420px"))
        self.predict_button = W.Button(description="predict its face")
        self.predict_button.on_click(lambda _: self.predict(self.skull_path.value))
        self.views_box = W.Box()
        self._updating = False
        self.controls = W.VBox([W.HBox([self.subject, self.colour]),
                                W.HBox([self.skull_path, self.predict_button])])
        super().__init__([W.HTML("<h3>From a skull, its face</h3>"), self.message, self.summary,
                          self.controls, self.info, self.views_box])
        self.add_class("hwks-prediction-panel")
        self._clear()
        if study is not None:
            self.load(study)

    # -- loading -------------------------------------------------------------------------
    def load(self, study) -> None:
        """Show the prediction of the study folder ``study`` (or say why there is none)."""

        self._clear()
        study = Path(study)
        path = study / "prediction.json"
        try:
            if not path.is_file():
                self._note(f"no prediction.json in {study}: a template study of skulls and "
                           "faces with at least 6 subjects writes one (hwks-lab study "
                           "--correspondence template).")
                return
            self.doc = json.loads(path.read_text())
            self.summary.value = html_section({**self.doc, "figures": []})
            self.template = template_mesh(study / "fields", "face")
            if self.template is None:
                raise FileNotFoundError(f"{study / 'template_face.ply'}: not found")
            self.message.value = ("<i>running the study's cross-validation again for its "
                                  "held-out faces ...</i>")
            self.faces = held_out_faces(study, self.doc)
            self.message.value = ""
            self.depth = self._load_depth(study)
        except Exception as exc:  # a damaged folder is shown, the dashboard goes on
            self._error(exc)
            return
        self.study = study
        self._updating = True
        self.subject.options = self.faces["subjects"]
        self.subject.value = self.faces["subjects"][0]
        self.colour.options = [(COLOURINGS[k], k) for k in
                               (("error", "depth") if self.depth is not None else ("error",))]
        self.colour.value = "error"
        self._updating = False
        self.controls.layout.display = None
        self._show()

    def _load_depth(self, study: Path):
        path = study / "tissue_depth.npz"
        if not path.is_file():
            return None
        with np.load(path, allow_pickle=False) as z:
            mean = np.asarray(z["mean"], np.float64)
        if mean.shape != (self.template.n_vertices,):
            raise ValueError(f"{path}: {mean.shape[0]} depths for a face template of "
                             f"{self.template.n_vertices} vertices")
        return mean

    # -- showing -------------------------------------------------------------------------
    def _show(self) -> None:
        """Predicted beside actual face of the chosen subject, coloured as chosen."""

        if self._updating or self.faces is None or self.subject.value is None:
            return
        i = self.faces["subjects"].index(self.subject.value)
        units = self.doc["units"]
        err = self.faces["error"][i]
        base = self.doc["per_subject"][i]["baseline_error_mean"]
        self.info.value = (f"<p class='hwks-prediction-info'>{html.escape(self.subject.value)}: "
                           f"the face predicted from its skull by a model that never saw it "
                           f"misses the actual face by <b>{err.mean():.3g} {html.escape(units)}"
                           f"</b> per vertex on average (90th percentile "
                           f"{np.percentile(err, 90):.3g}; the mean face: {base:.3g}).</p>")
        if self.colour.value == "depth":
            values, cmap, label = self.depth, DEPTH_CMAP, f"tissue depth, cohort mean ({units})"
        else:
            values, cmap, label = err, ERROR_CMAP, f"distance predicted - actual ({units})"
        tri = self.template.faces
        self._views([(self.faces["predicted"][i], tri), (self.faces["actual"][i], tri)],
                    ["predicted from the skull", "actual face"], cmap)
        self.views.set_values([values, values], vmin=0.0, label=label)

    def _views(self, meshes, titles, cmap, shared_scale=True) -> None:

        viewers = [MeshViewer(m, width=self.width, height=self.height) for m in meshes]
        self.views = LinkedViews(viewers, cmap=cmap, titles=titles, shared_scale=shared_scale)
        self.views_box.children = [self.views]

    def predict(self, skull) -> None:
        """Predict the face of a new skull (a mesh file) and show it beside the skull."""

        if self.study is None:
            self._note("load a study with a face model first.")
            return
        try:
            mesh = load_mesh(skull, cleanup=False)
            self.new = predict_face(self.study, skull)
        except Exception as exc:
            self._error(exc)
            return
        units = self.new["units"]
        face = (self.new["face"], self.template.faces)
        self._views([(mesh.vertices, mesh.faces), face],
                    [f"new skull {html.escape(Path(str(skull)).name)}", "its predicted face"],
                    ERROR_CMAP, shared_scale=False)
        self.views.viewers[1].set_values(self.new["face_sd"], vmin=0.0, cmap=ERROR_CMAP,
                                         label=f"uncertainty: cross-validated RMS error ({units})")
        suspect = (" <b>The map onto the study's skull template is suspect</b> (residual "
                   f"{self.new['ratio']:.2g} times the study's median): read the face with "
                   "care." if self.new["suspect"] else "")
        self.info.value = (f"<p class='hwks-prediction-info'>The face the study's model "
                           f"predicts for {html.escape(str(skull))} ({self.new['frame']} frame)"
                           f", coloured by the per-vertex uncertainty.{suspect}</p>")

    def values(self) -> dict:
        """``{"predicted": (v,), "actual": (v,)}`` values the views are coloured by now."""
        if self.views is None:
            return {"predicted": None, "actual": None}
        return dict(zip(("predicted", "actual"), (v.values for v in self.views.viewers)))

    # -- states --------------------------------------------------------------------------
    def _clear(self) -> None:
        self.study = self.doc = self.faces = self.depth = self.views = self.new = None
        self.message.value = self.summary.value = self.info.value = ""
        self.views_box.children = []
        self._updating = True
        self.subject.options, self.colour.options = [], []
        self._updating = False
        self.controls.layout.display = "none"

    def _note(self, text: str) -> None:
        self.message.value = (f"<p class='hwks-no-prediction'><b>Skull to face</b>: "
                              f"{html.escape(text)}</p>")

    def _error(self, exc) -> None:
        self.message.value = (f"<p><span class='hwks-error' style='color:#b00'>prediction: "
                              f"{type(exc).__name__}: {html.escape(str(exc))}</span></p>")
