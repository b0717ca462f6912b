"""CohortDashboard: a craniofacial study at a glance (paper Fig. 16-21 and our Mantel test).

Reads a study folder written by :func:`hwks_lab.studies.run_study` (``skull_similarity.csv``
and ``face_similarity.csv``: square matrices with the row labels in the first column, and
``relationship.json``: ``pearson``, ``spearman``, ``mantel_r``, ``mantel_p``, ...), or runs
the study first. Shows seaborn heatmaps of the skull, face and skull - face matrices, a
ranking table for one reference subject (the others by face similarity, the skull similarity
and rank beside it, paper Fig. 16-17), and the relationship statistics. Below them, for a
template study, where and how strongly skull and face covary
(:class:`~hwks_lab.widgets.covariation_panel.CovariationPanel`: the report's numbers in words,
the PLS loadings on the 3D templates, the CMC curve); other studies get a line saying why
there is none. Last, for a study with a face model, the skull to face panel
(:class:`~hwks_lab.widgets.prediction_panel.PredictionPanel`: each subject's face predicted
from its skull beside the actual one, coloured by the error; a new skull's face).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import ipywidgets as W

from ..render import CMAP

from .covariation_panel import CovariationPanel
from .filters import figure_png
from .prediction_panel import PredictionPanel

MATRIX_FILES = {"skull": "skull_similarity.csv", "face": "face_similarity.csv"}
RELATIONSHIP_FILE = "relationship.json"


def load_study(folder) -> dict:
    """``{"skull": DataFrame, "face": DataFrame, "relationship": dict}`` of a study folder."""
    import pandas as pd

    folder = Path(folder)
    out = {}
    for modality, name in MATRIX_FILES.items():
        path = folder / name
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not found (is {folder} a study folder written by "
                                    "hwks_lab.studies.run_study?)")
        df = pd.read_csv(path, index_col=0)
        df.index = df.index.astype(str)
        df.columns = df.columns.astype(str)
        out[modality] = df
    rel = folder / RELATIONSHIP_FILE
    out["relationship"] = json.loads(rel.read_text()) if rel.is_file() else {}
    return out


def _subject(label: str) -> str:
    return str(label).split("/", 1)[0]  # "S01/smile" -> "S01" (manifest labels)


def ranking_table(skull, face, reference: str, same_subject: bool = False):
    """The other subjects ranked by face similarity to ``reference``, skull similarity beside.

    Rows of the reference's own subject (its other expressions, which share its skull) are
    left out unless ``same_subject``.
    """
    import pandas as pd

    others = [s for s in face.columns if s != reference
              and (same_subject or _subject(s) != _subject(reference))]
    t = pd.DataFrame({"face_similarity": face.loc[reference, others].astype(float),
                      "skull_similarity": skull.loc[reference, others].astype(float)})
    t["face_rank"] = t["face_similarity"].rank(ascending=False, method="min").astype(int)
    t["skull_rank"] = t["skull_similarity"].rank(ascending=False, method="min").astype(int)
    return t.sort_values("face_similarity", ascending=False).rename_axis("subject")


def heatmaps_figure(skull, face, size=(13.5, 4.2)):
    """Three seaborn heatmaps: skull, face, skull - face (diverging, centred at 0)."""
    # here: seaborn and matplotlib are heavy, for the heat maps only
    import seaborn as sns
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=80, layout="constrained")
    axes = fig.subplots(1, 3)
    lo = float(np.nanmin([np.nanmin(skull.values[~np.eye(len(skull), dtype=bool)]),
                          np.nanmin(face.values[~np.eye(len(face), dtype=bool)])]))
    for ax, (title, m) in zip(axes[:2], (("skull similarity", skull), ("face similarity", face))):
        sns.heatmap(m, ax=ax, vmin=lo, vmax=1.0, cmap=CMAP, square=True,
                    cbar_kws={"shrink": 0.8}, xticklabels=True, yticklabels=True)
        ax.set_title(title)
    diff = skull - face
    lim = float(np.nanmax(np.abs(diff.values))) or 1.0
    sns.heatmap(diff, ax=axes[2], cmap="RdBu_r", center=0.0, vmin=-lim, vmax=lim, square=True,
                cbar_kws={"shrink": 0.8}, xticklabels=True, yticklabels=True)
    axes[2].set_title("skull - face")
    for ax in axes:
        ax.tick_params(labelsize=7)
    return fig


def relationship_html(rel: dict) -> str:
    if not rel:
        return "<i>no relationship.json in this study</i>"
    first = ["pearson", "spearman", "mantel_r", "mantel_p"]
    keys = [k for k in first if k in rel] + [k for k in rel if k not in first
                                            and isinstance(rel[k], (int, float, str))]
    rows = "".join(f"<tr><td>{k}</td><td>{rel[k]:.4g}</td></tr>" if isinstance(rel[k], float)
                   else f"<tr><td>{k}</td><td>{rel[k]}</td></tr>" for k in keys)
    verdict = ""
    if all(isinstance(rel.get(k), (int, float)) and np.isfinite(rel[k]) for k in ("mantel_p", "mantel_r")):
        verdict = (f"<p>Mantel test: r = {rel['mantel_r']:.3f}, p = {rel['mantel_p']:.3g} "
                   f"({'significant' if rel['mantel_p'] < 0.05 else 'not significant'} at 5%)</p>")
    return f"{verdict}<table class='hwks-relationship'>{rows}</table>"


class CohortDashboard(W.VBox):
    """Heatmaps, ranking, the Mantel result and the covariation of a study folder (loaded or run).

    Parameters
    ----------
    study : path of a study folder, or None
        Loaded at once when given and complete.
    manifest : path of a manifest CSV, or None
        With ``run=True`` (or the "run" button), the study is run into ``study`` first.
    reference : str or None
        Reference subject of the ranking table (default: the first).
    run_kwargs : dict
        Passed to :func:`hwks_lab.studies.run_study` (e.g. ``descriptor``, or option groups
        such as ``spectrum=SpectrumOptions(k=100)``; flat options through
        :func:`hwks_lab.studies.options.options_from_keywords`).

    Attributes
    ----------
    covariation : CovariationPanel
        Skull-face covariation of the study (``covariation.json``), or why it has none.
    prediction : PredictionPanel
        The study's skull -> face prediction (``prediction.json``), or why it has none.
    """

    def __init__(self, study=None, manifest=None, *, reference=None, run: bool = False,
                 run_kwargs: dict | None = None):
        self.study_path = W.Text(value=str(study or ""), description="study",
                                 layout=W.Layout(width="420px"))
        self.manifest_path = W.Text(value=str(manifest or ""), description="manifest",
                                    layout=W.Layout(width="420px"))
        self.run_kwargs = dict(run_kwargs or {})
        self.load_button = W.Button(description="load")
        self.run_button = W.Button(description="run study", button_style="primary")
        self.load_button.on_click(lambda _: self.load())
        self.run_button.on_click(lambda _: self.run())
        self.reference = W.Dropdown(description="reference", options=[])
        self.reference.observe(lambda _: self._show_ranking(), names="value")
        self.status = W.HTML()
        self.heatmaps = W.Image(format="png", layout=W.Layout(width="100%"))
        self.ranking = W.HTML(layout=W.Layout(overflow="auto"))
        self.relationship = W.HTML(layout=W.Layout(margin="0 0 0 24px"))
        self.data = None
        self._initial_reference = reference
        self.covariation = CovariationPanel()
        self.prediction = PredictionPanel()
        super().__init__([
            W.HBox([self.study_path, self.load_button]),
            W.HBox([self.manifest_path, self.run_button]),
            self.status, self.heatmaps,
            W.HBox([W.VBox([self.reference, self.ranking], layout=W.Layout(min_width="560px")),
                    self.relationship]),
            self.covariation, self.prediction,
        ])
        self.add_class("hwks-cohort-dashboard")
        if run and manifest is not None:
            self.run()
        elif study is not None and (Path(study) / MATRIX_FILES["face"]).is_file():
            self.load()

    def run(self) -> None:
        """Run the study of the manifest into the study folder, then show it."""
        try:
            from ..studies import run_study

            out = Path(self.study_path.value)
            self.status.value = "<i>running the study ...</i>"
            run_study(self.manifest_path.value, out, **self.run_kwargs)
        except Exception as exc:
            self._error(exc)
            return
        self.load()

    def load(self) -> None:
        try:
            self.data = load_study(self.study_path.value)
            skull, face = self.data["skull"], self.data["face"]
            self.heatmaps.value = figure_png(heatmaps_figure(skull, face))
        except Exception as exc:
            self._error(exc)
            return
        labels = list(self.data["face"].index)
        ref = self._initial_reference if self._initial_reference in labels else labels[0]
        self.reference.options = labels
        self.reference.value = ref
        self._show_ranking()
        self.relationship.value = relationship_html(self.data["relationship"])
        self.covariation.load(self.study_path.value)
        self.prediction.load(self.study_path.value)
        self.status.value = f"{len(labels)} subjects from {self.study_path.value}"

    def ranking_frame(self):
        return ranking_table(self.data["skull"], self.data["face"], self.reference.value)

    def _show_ranking(self) -> None:
        if self.data is None or self.reference.value is None:
            return
        self.ranking.value = self.ranking_frame().to_html(float_format=lambda x: f"{x:.4f}")

    def _error(self, exc) -> None:
        self.status.value = (f"<span class='hwks-error' style='color:#b00'>"
                             f"{type(exc).__name__}: {exc}</span>")
