"""A template study's skull -> face model: ``prediction.json``, its arrays, figures and words.

Takes the cohort positions of a template study (each subject's matched vertices rigidly
aligned onto its modality's template, and the rigid motions that did it: in memory from
:func:`~hwks_lab.studies.runner.run_study`, :func:`study_prediction`, or from a study folder's
``fields/<modality>_positions.npy`` and ``fields/motion_<modality>.npy``,
:func:`write_prediction`), one row per subject (its neutral row, as the covariation takes it:
:func:`~hwks_lab.studies.covariation_study.neutral_rows`), and fits
:mod:`hwks_lab.stats.prediction` with nested cross-validation.

**Frame.** When the skull and the face of a row come from one scan (the manifest's ``frame``
column says ``shared`` on every row: ``hwks-lab samples`` and ``hwks-lab ct-cohort`` write it),
each subject is aligned by its skull and its face carried along (the skull's motion applied
to the face), so the face is predicted in the skull's frame (``frame: "skull"``) and a
predicted face sits on its skull. Otherwise the faces are in the aligned face space (each face
rigidly aligned onto the face template, ``frame: "face"``). ``frame=`` (the study's
:attr:`~hwks_lab.stats.options.StatsOptions.frame`) overrides the manifest.
Positions keep their size and are in the cohort's units (the manifest's ``units`` column,
else its folder's ``cohort.json``, else "mesh units").

Outputs (strict JSON, each file written atomically, ``prediction.json`` last)::

    DIR/prediction.json            model, frame, units, cv, per_subject, identification
    DIR/prediction/face_error.npy  (v,) cross-validated mean error per face-template vertex
    DIR/prediction/face_sd.npy     (v,) RMS of the cross-validated residual distance per vertex
    DIR/prediction/model.npz       the model fitted on the whole cohort (hwks-lab predict)
    DIR/figures/prediction_error.png, DIR/figures/prediction_examples.png
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .._atomic import write_bytes, write_text
from .._json import dumps
from ..geometry import view_frame
from ..manifest import MODALITIES
from ..render import CMAP
from ..stats import covariation as cv
from ..stats import prediction as pr
from ..stats.options import check_frame
from .covariation_study import neutral_rows, template_mesh

MIN_SUBJECTS = 6
FOLDER = "prediction"
MODEL = "prediction/model.npz"
FIGURES = ("figures/prediction_error.png", "figures/prediction_examples.png")
#: the colour map of the error figures and the panel: the one of every picture
ERROR_CMAP = CMAP


def cohort_frame(manifest, frame: str | None = None) -> str:
    """``"skull"`` when every row's ``frame`` column says ``shared`` (or ``frame="skull"``),
    else ``"face"``; never a shared frame the manifest does not state."""
    if check_frame(frame) is not None:
        return frame
    column = (getattr(manifest, "extra", None) or {}).get("frame")
    shared = bool(column) and all(str(v).strip().lower() == "shared" for v in column)
    return "skull" if shared else "face"


def cohort_units(manifest) -> str:
    """The manifest's ``units`` column (one value), else ``cohort.json``'s, else "mesh units"."""
    column = sorted(set((getattr(manifest, "extra", None) or {}).get("units") or []) - {""})
    if len(column) == 1:
        return column[0]
    meta = Path(manifest.path).parent / "cohort.json"
    if meta.is_file():
        units = json.loads(meta.read_text()).get("units")
        if isinstance(units, str) and units:
            return units
    return "mesh units"


def carry_face(faces, skull_motions, face_motions) -> np.ndarray:
    """(n, v, 3) aligned faces moved into their skulls' frames: ``M_skull M_face^-1``."""
    T = skull_motions @ np.linalg.inv(face_motions)                     # (n, 4, 4)
    return np.einsum("nvk,njk->nvj", faces, T[:, :3, :3]) + T[:, None, :3, 3]


def blocks_in_frame(positions: dict, motions: dict | None, rows,
                    frame: str) -> tuple[np.ndarray, np.ndarray]:
    """Skull and face positions (n, u, 3), (n, v, 3) of ``rows`` in ``frame``, from
    ``{modality: (rows, vertices, 3) positions}`` and ``{modality: (rows, 4, 4) motions}``."""
    S = np.asarray(positions["skull"][rows], np.float64)
    F = np.asarray(positions["face"][rows], np.float64)
    if frame == "skull":
        F = carry_face(F, *(np.asarray(motions[m])[rows] for m in MODALITIES))
    return S, F


def _folder_arrays(out: Path, frame: str) -> tuple[dict, dict | None]:
    folder = out / "fields"
    positions = {m: np.load(folder / f"{m}_positions.npy", mmap_mode="r") for m in MODALITIES}
    motions = ({m: np.load(folder / f"motion_{m}.npy") for m in MODALITIES}
               if frame == "skull" else None)
    return positions, motions


def cohort_blocks(out: Path, rows, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """Skull and face positions (n, u, 3), (n, v, 3) of ``rows`` in ``frame``, from the
    study folder ``out``."""
    return blocks_in_frame(*_folder_arrays(out, frame), rows, frame)


def why_not(out: Path, manifest, frame: str) -> str | None:
    """Why the study folder cannot have a prediction (one sentence), or None."""
    folder = out / "fields"
    missing = [f"fields/{m}_positions.npy" for m in MODALITIES
               if not (folder / f"{m}_positions.npy").is_file()]
    if missing:
        return f"no prediction: it needs a template study of skulls and faces ({missing[0]} missing)"
    if frame == "skull" and not all((folder / f"motion_{m}.npy").is_file() for m in MODALITIES):
        return "no prediction in the skull's frame: the study has no fields/motion_*.npy"
    return too_few(manifest)


def too_few(manifest) -> str | None:
    """Why the cohort has too few subjects for a prediction (one sentence), or None."""
    n = len(neutral_rows(list(manifest.subjects), list(manifest.expressions)))
    if n < MIN_SUBJECTS:
        return (f"no prediction: the cross-validated model needs at least {MIN_SUBJECTS} "
                f"subjects (each enters once, with its neutral row), the study has {n}")
    return None


def fit_cohort(S, F, method="pls", seed=0, permutations=pr.PERMUTATIONS) -> dict:
    """Cross-validation, errors, identification and the whole-cohort model of blocks."""
    n = len(S)
    X, Y = S.reshape(n, -1), F.reshape(n, -1)
    sx, sy = cv.subject_space(X, "skull block"), cv.subject_space(Y, "face block")
    res = pr.cross_validate(sx.K, sy.K, method, seed=seed)

    def full(K):  # subject-space face rows -> (n, v, 3) positions
        return (Y.mean(axis=0) + sy.vectors(Y, K.T).T).reshape(F.shape)

    pred, base = full(res["predictions"]), full(res["baseline"])
    E, Eb = pr.vertex_errors(pred, F), pr.vertex_errors(base, F)
    ident = pr.identify(sx.K, sy.K, res, permutations, seed)
    c = pr.choose(sx.K, sy.K, method, seed=seed)
    m = pr.fit(method, sx.K, sy.K, c)
    model = {"x_mean": X.mean(axis=0) + sx.vectors(X, m.x_mean[:, None])[:, 0],
             "A": sx.vectors(X, m.A), "B": sy.vectors(Y, m.B),
             "y_mean": Y.mean(axis=0) + sy.vectors(Y, m.y_mean[:, None])[:, 0]}
    return {"cv": res, "predicted": pred, "E": E, "Eb": Eb, "identification": ident,
            "complexity": c, "model": model}


def document(fit: dict, subjects, method, frame, units, seed) -> dict:
    """``prediction.json`` of :func:`fit_cohort`'s result."""
    res, E, Eb = fit["cv"], fit["E"], fit["Eb"]
    what = "PLS components" if method == "pls" else "relative ridge"
    ident = {k: fit["identification"][k] for k in ("rank1", "mean_rank", "cmc", "chance", "p",
                                                     "permutations")}
    return {
        "model": {"method": method, "complexity": fit["complexity"], "complexity_is": what,
                  "chosen_by": f"{pr.INNER_FOLDS}-fold cross-validation (least squared error) "
                               "on the whole cohort; in the cross-validation, inside each "
                               "outer fold's training subjects only",
                  "fold_complexity": res["complexity"]},
        "frame": frame, "units": units, "subjects": len(subjects), "seed": int(seed),
        "rows": "neutral row of each subject",
        "cv": {"folds": res["folds"], "kind": "k-fold, seeded, balanced",
               "face_error": pr.error_summary(E), "baseline_error": pr.error_summary(Eb),
               "baseline": "the training folds' mean face",
               "improvement": pr.improvement(E, Eb)},
        "per_subject": [{"subject": s, "error_mean": float(E[i].mean()),
                         "baseline_error_mean": float(Eb[i].mean())}
                        for i, s in enumerate(subjects)],
        "identification": {**ident, "gallery": "the held-out fold's faces"},
        "files": [f"{FOLDER}/face_error.npy", f"{FOLDER}/face_sd.npy", MODEL, *FIGURES]}


def _save_npy(path: Path, a) -> None:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a))
    write_bytes(path, buf.getvalue())


def predict_cohort(manifest, positions: dict, motions: dict | None, frame: str,
                   method: str = "pls", seed: int = 0,
                   permutations: int = pr.PERMUTATIONS) -> dict:
    """The cross-validated model of a cohort's blocks: ``{"doc": prediction.json, "fit":
    fit_cohort(...), "faces": (n, v, 3) actual faces in ``frame``, "subjects", "skull_vertices"}``."""
    rows = neutral_rows(list(manifest.subjects), list(manifest.expressions))
    S, F = blocks_in_frame(positions, motions, rows, frame)
    fit = fit_cohort(S, F, method, seed, permutations)
    subjects = [manifest.subjects[i] for i in rows]
    doc = document(fit, subjects, method, frame, cohort_units(manifest), seed)
    return {"doc": doc, "fit": fit, "faces": F, "subjects": subjects,
            "skull_vertices": S.shape[1]}


def study_prediction(manifest, templates: dict, stats) -> dict | None:
    """:func:`predict_cohort` of a template study's own cohort fields (``templates``, as
    :func:`hwks_lab.studies.template_maps.collect_fields` gives them) in the frame of
    ``stats`` (:class:`~hwks_lab.stats.options.StatsOptions`) or the manifest's; None, with
    one warning line saying why, when the cohort has too few subjects (never an error)."""
    if any(m not in templates for m in MODALITIES):
        return None
    why = too_few(manifest)
    if why:
        warnings.warn(f"{getattr(manifest, 'path', 'study')}: {why}", stacklevel=2)
        return None
    frame = cohort_frame(manifest, stats.frame)
    return predict_cohort(manifest, {m: templates[m]["positions"] for m in MODALITIES},
                          {m: templates[m]["motions"] for m in MODALITIES}, frame,
                          seed=stats.seed)


def write_prediction_files(out, predicted: dict, face_template) -> list[str]:
    """``prediction.json`` (last), its arrays and figures (on ``face_template``, a Mesh or
    None) from :func:`predict_cohort`'s result into the study folder ``out``."""
    out = Path(out)
    doc, fit = predicted["doc"], predicted["fit"]
    E = fit["E"]
    face_sd = np.sqrt((E ** 2).mean(axis=0))
    _save_npy(out / FOLDER / "face_error.npy", E.mean(axis=0))
    _save_npy(out / FOLDER / "face_sd.npy", face_sd)
    buf = io.BytesIO()
    model = doc["model"]
    np.savez(buf, **fit["model"], face_sd=face_sd,
             skull_vertices=np.int64(predicted["skull_vertices"]), frame=np.str_(doc["frame"]),
             units=np.str_(doc["units"]), method=np.str_(model["method"]),
             complexity=np.float64(fit["complexity"]))
    write_bytes(out / MODEL, buf.getvalue())
    doc["figures"] = _figures(out, fit, predicted["faces"], predicted["subjects"], doc["units"],
                              face_template)
    write_text(out / "prediction.json", dumps(doc, indent=1) + "\n")
    return ["prediction.json", f"{FOLDER}/face_error.npy", f"{FOLDER}/face_sd.npy", MODEL,
            *doc["figures"]]


def write_prediction(out, manifest, frame: str | None = None, method: str = "pls",
                     seed: int = 0, permutations: int = pr.PERMUTATIONS) -> tuple[list, dict | None]:
    """``prediction.json`` and its arrays and figures into the study folder ``out``, from
    its ``fields/``.

    Returns ``(files written, document)``; ``([], None)`` with one warning line saying why
    when the folder cannot have one (:func:`why_not`): never an error.
    """
    out = Path(out)
    frame = cohort_frame(manifest, frame)
    why = why_not(out, manifest, frame)
    if why:
        warnings.warn(f"{out}: {why}", stacklevel=2)
        return [], None
    predicted = predict_cohort(manifest, *_folder_arrays(out, frame), frame, method, seed,
                               permutations)
    files = write_prediction_files(out, predicted, template_mesh(out / "fields", "face"))
    return files, predicted["doc"]


def _label_colorbars(fig, label: str) -> None:
    for ax in fig.axes:
        if ax.get_label() == "<colorbar>":
            ax.set_ylabel(label)


def _figures(out: Path, fit: dict, F, subjects, units, template) -> list[str]:
    from ..render import render_grid
    from .covariation_report import _save

    if template is None:
        return []
    err = fit["E"].mean(axis=0)
    # the rule of every picture: the face template's front, its up on top
    toward, up = view_frame(template.vertices, template.faces)
    front, side = {"toward": toward, "up": up}, {"toward": np.cross(up, toward), "up": up}
    fig = render_grid([(template, err, "front", front), (template, err, "side", side)],
                      cmap=ERROR_CMAP, clip=None, vmin=0.0,
                      suptitle="face: cross-validated prediction error from the skull")
    _label_colorbars(fig, f"mean error ({units})")
    _save(fig, out / FIGURES[0])
    order = np.argsort(fit["E"].mean(axis=1))
    show = order[np.linspace(0, len(order) - 1, 3).round().astype(int)]  # best, median, worst
    hi = float(np.percentile(fit["E"][show], 99))
    panels = []
    for i in show:
        for title, pos in ((f"{subjects[i]}: predicted", fit["predicted"][i]),
                           (f"{subjects[i]}: actual", F[i])):
            panels.append((SimpleNamespace(vertices=pos, faces=template.faces), fit["E"][i],
                           title, front))
    fig = render_grid(panels, ncols=2, cmap=ERROR_CMAP, clip=None, vmin=0.0, vmax=hi,
                      suptitle="predicted beside actual (best, median, worst), coloured by error")
    _label_colorbars(fig, f"error ({units})")
    _save(fig, out / FIGURES[1])
    return list(FIGURES)


def html_section(doc: dict | None) -> str:
    """What the prediction found, in words with its numbers and its baseline ('' without)."""
    import html

    if not doc:
        return ""
    c, i, u = doc["cv"], doc["identification"], html.escape(doc["units"])
    m = doc["model"]
    frame = ("in the skull's frame (skull and face from one scan; a predicted face sits on "
             "its skull)" if doc["frame"] == "skull" else "in the aligned face space")
    per_fold = ", ".join(f"{x:g}" for x in m["fold_complexity"])
    what = (f"PLS regression, its components chosen inside each fold's training subjects "
            f"({per_fold}; 0 is the mean face); the model fitted on the whole cohort has "
            f"{m['complexity']:g}" if m["method"] == "pls" else
            f"ridge regression, its ridge chosen inside each fold's training subjects "
            f"({per_fold}); the whole cohort's {m['complexity']:g}")
    figs = "".join(f"<p><img src='{html.escape(f)}' style='max-width:100%'></p>"
                   for f in doc.get("figures", []))
    return (
        "<h2>From a skull, its face</h2>"
        f"<p>Each subject's face was predicted from its skull by a model that never saw it "
        f"({c['folds']}-fold cross-validation; {html.escape(what)}), {frame}. The predicted "
        f"faces miss the actual ones by "
        f"{c['face_error']['mean']:.3g} {u} per vertex on average (median "
        f"{c['face_error']['median']:.3g}, 90th percentile {c['face_error']['p90']:.3g}), "
        f"against {c['baseline_error']['mean']:.3g} {u} for the mean face of the training "
        f"folds: <b>{100 * c['improvement']:.0f}% better than the mean face</b>"
        f"{' (no better: the skulls do not tell these faces apart)' if c['improvement'] <= 0.05 else ''}. "
        f"Among the faces of its fold, the face nearest to the prediction was the subject's "
        f"own for {100 * i['rank1']:.0f}% of them (chance {100 * i['chance']:.0f}%, "
        f"permutation p = {i['p']:.3g}; mean rank {i['mean_rank']:.2g}).</p>"
        f"{figs}<p><a href='prediction.json'>prediction.json</a></p>")

