"""The covariation part of a study's outputs: ``covariation.json``, its loadings, figures, words.

:func:`study_covariation` is what ``run_study`` computes once both similarity matrices are
known, from the cohort fields its own tasks gave (no disk); :func:`write_covariation_files`
writes it. :func:`write_covariation` does both for a folder that holds cohort fields
(``DIR/fields/``, see :mod:`hwks_lab.studies.covariation_study`) and does nothing without. :func:`html_section` is the paragraphs and tables
of ``index.html``; the cohort dashboard (:mod:`hwks_lab.widgets.covariation_panel`) shows the
same words, :func:`cmc_figure` and :func:`vertex_loadings` of :data:`LOADINGS`, and says why
with :func:`why_no_covariation` when a folder has none.
"""

from __future__ import annotations

import csv
import html
import io
import json
import warnings
from pathlib import Path

import numpy as np

from .._atomic import write_bytes, write_text
from ..correspondence.options import TEMPLATE, MapOptions
from ..errors import HwksError
from ..manifest import MODALITIES
from ..render import CMAP, agg_figure, render_grid
from ..stats import covariation as cv
from .covariation_study import covariation, field_block, fields_of, neutral_rows, shape_block, \
    template_mesh

FIGURES = "figures"
#: the loading vectors of every reported PLS axis, beside covariation.json
LOADINGS = "covariation_loadings.npz"
#: colour map of the loadings, in the figures and in the dashboard
LOADINGS_CMAP = CMAP
#: the statistics need at least this many subjects (each enters once)
MIN_SUBJECTS = 5


def _blocks(arrays: dict, rows: list[int], n_rows: int) -> dict:
    """``{kind: (X_skull, Y_face)}`` of the neutral ``rows`` from ``{kind: {modality: (name,
    array)}}`` (rows of the study's manifest)."""
    blocks = {}
    for kind, per in sorted(arrays.items()):
        pair = []
        for m in MODALITIES:
            name, A = per[m]
            if A.shape[0] != n_rows:
                raise HwksError(f"{name}: {A.shape[0]} rows, but the study has {n_rows}")
            A = np.asarray(A[rows], dtype=np.float64)
            pair.append(shape_block(A) if kind == "shape" else field_block(A, Path(name).name))
        blocks[kind] = tuple(pair)
    return blocks


def covariation_of(manifest, matrices: dict, arrays: dict, descriptor: str | None,
                   permutations: int = cv.PERMUTATIONS, seed: int = 0, where="study",
                   **options) -> tuple[dict | None, dict]:
    """``covariation.json`` (without its figures) and the loading arrays of :data:`LOADINGS`.

    ``arrays``: ``{"fields": {modality: (name, (rows, v[, d]))}, "shape": {modality: (name,
    (rows, v, 3))}}``, one row per manifest row. ``(None, {})`` (and a warning naming
    ``where``) when the study has fewer than :data:`MIN_SUBJECTS` subjects.
    """
    rows = neutral_rows(list(manifest.subjects), list(manifest.expressions))
    if len(rows) < MIN_SUBJECTS:
        warnings.warn(f"{where}: covariation.json not written: {_too_few(len(rows))}",
                      stacklevel=3)
        return None, {}
    blocks = _blocks(arrays, rows, len(manifest.subjects))
    S = {m: np.asarray(matrices[m], dtype=np.float64)[np.ix_(rows, rows)] for m in MODALITIES}
    subjects = [manifest.subjects[i] for i in rows]
    groups = [manifest.groups[i] for i in rows] if getattr(manifest, "groups", None) else None
    doc, loadings = covariation(blocks, subjects, groups, S["skull"], S["face"], permutations,
                                seed, **options)
    doc["descriptor"] = descriptor if "fields" in arrays else None
    return doc, _loading_arrays(arrays, loadings)


def study_covariation(manifest, matrices: dict, templates: dict, descriptor: str,
                      stats) -> tuple[dict | None, dict]:
    """:func:`covariation_of` a template study's own cohort fields (``templates``, as
    :func:`hwks_lab.studies.template_maps.collect_fields` gives them), ``descriptor``'s fields
    and the positions; ``stats``: the study's :class:`~hwks_lab.stats.options.StatsOptions`."""
    if any(m not in templates or m not in matrices for m in MODALITIES):
        return None, {}
    arrays = {"fields": {m: (f"{m}_{descriptor}.npy", templates[m]["fields"][descriptor])
                         for m in MODALITIES},
              "shape": {m: (f"{m}_positions.npy", templates[m]["positions"])
                        for m in MODALITIES}}
    return covariation_of(manifest, matrices, arrays, descriptor, stats.permutations,
                          stats.seed, where=str(getattr(manifest, "path", "study")))


def write_covariation_files(out, doc: dict, arrays: dict, templates: dict) -> list[str]:
    """``covariation.json``, :data:`LOADINGS` and the figures (on ``templates``, ``{modality:
    Mesh or None}``) into ``out``; returns them, relative to ``out``."""
    out = Path(out)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes(out / LOADINGS, buf.getvalue())
    files = _figures(out, templates, doc, arrays)
    doc["figures"] = files
    # last: a reader that finds covariation.json finds its loadings and figures
    write_text(out / "covariation.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return ["covariation.json", LOADINGS] + files


def write_covariation(out, manifest, matrices: dict, descriptor: str | None = None,
                      permutations: int = cv.PERMUTATIONS, seed: int = 0, **options) -> tuple[list, dict | None]:
    """``covariation.json`` and its figures into ``out`` when its cohort fields exist.

    Parameters
    ----------
    out : path
        The study folder.
    manifest : Manifest
        Its rows (subjects, expressions, groups) in the order of the matrices and fields.
    matrices : dict
        ``{"skull": DataFrame, "face": DataFrame}`` similarity matrices (or arrays).
    descriptor : str or None
        Which ``<modality>_<descriptor>.npy`` to use when there are several.

    Returns
    -------
    (list of str, dict or None)
        The files written (relative to ``out``) and the document (None: no cohort fields).
    """
    out = Path(out)
    folder = out / "fields"
    if not folder.is_dir() or any(m not in matrices for m in MODALITIES):
        return [], None
    kinds = fields_of(folder, descriptor)
    if not kinds:
        return [], None
    arrays = {kind: {m: (str(p), np.load(p, mmap_mode="r")) for m, p in per.items()}
              for kind, per in kinds.items()}
    name = next((p["skull"].stem[6:] for k, p in kinds.items() if k == "fields"), None)
    doc, loadings = covariation_of(manifest, matrices, arrays, name, permutations, seed,
                                   where=str(out), **options)
    if doc is None:
        return [], None
    files = write_covariation_files(out, doc, loadings,
                                    {m: template_mesh(folder, m) for m in MODALITIES})
    return files, doc


def _loading_arrays(arrays: dict, loadings: dict) -> dict:
    """``{KIND_MODALITY: (axes, template vertices, c)}`` of the (p, axes) loading vectors."""
    out = {}
    for kind, per in loadings.items():
        for m in MODALITIES:
            vertices = arrays[kind][m][1].shape[1]
            vec = np.asarray(per[m], dtype=np.float64)  # (p, axes), p = vertices * c
            out[f"{kind}_{m}"] = vec.T.reshape(vec.shape[1], vertices, -1)
    return out


def vertex_loadings(array, axis: int = 0) -> np.ndarray:
    """(v,) the size of a PLS axis's loading at each template vertex.

    ``array`` is one entry of :data:`LOADINGS` (axes, v, c): the loading vector of each axis
    split into its c components per vertex (c descriptor columns, or x, y, z for the shape
    block). The size is the norm over a vertex's components, so it is free of the sign of the
    axis (which the SVD leaves arbitrary): how much that vertex takes part in the axis.
    """
    A = np.asarray(array, dtype=np.float64)
    if A.ndim != 3:
        raise HwksError(f"loadings: expected (axes, vertices, components), got shape {A.shape}")
    if not 0 <= axis < len(A):
        raise HwksError(f"loadings: PLS axis {axis + 1} asked for, {len(A)} saved")
    return np.linalg.norm(A[axis], axis=1)


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_bytes(path, buf.getvalue())


def block_kinds(doc: dict) -> list[str]:
    """The block kinds of a covariation document, the one the figures draw first."""
    return [k for k in ("fields", "shape") if k in doc]


def _figures(out: Path, templates: dict, doc: dict, arrays: dict) -> list[str]:
    files = []
    kind = block_kinds(doc)[0] if block_kinds(doc) else None
    for m in MODALITIES:
        template = templates.get(m)
        if template is None or f"{kind}_{m}" not in arrays:
            continue
        values = vertex_loadings(arrays[f"{kind}_{m}"])
        if len(values) != len(template.vertices):
            raise HwksError(f"{m} template: {len(template.vertices)} vertices, but the cohort "
                            f"fields have {len(values)}")
        fig = render_grid([(template, values, "front", "front"), (template, values, "side", "left")],
                          cmap=LOADINGS_CMAP, suptitle=f"{m}: first PLS axis loadings ({kind} block)")
        _save(fig, out / FIGURES / f"pls_{m}.png")
        files.append(f"{FIGURES}/pls_{m}.png")
    fig = cmc_figure(doc)
    if fig is not None:
        _save(fig, out / FIGURES / "cmc.png")
        files.append(f"{FIGURES}/cmc.png")
    return files


def cmc_figure(doc: dict, size=(5.0, 3.8)):
    """The CMC curves of a covariation document against chance (None: no identification)."""
    curves = [(k, doc[k]["identification"]) for k in block_kinds(doc)]
    if "similarity_identification" in doc:
        curves.append(("similarity matrices", doc["similarity_identification"]))
    if not curves:
        return None
    fig = agg_figure(size)
    ax = fig.add_subplot(1, 1, 1)
    for label, ident in curves:
        ax.step(np.arange(1, len(ident["cmc"]) + 1), ident["cmc"], where="post",
                label=f"{label}: rank-1 {ident['rank1']:.2f}, p = {_num(ident['p'])}")
    n = len(curves[0][1]["cmc"])
    ax.plot([1, n], [1 / n, 1], "k:", label="chance")
    ax.set(xlabel="rank", ylabel="fraction of subjects identified",
           title="Which face belongs to this skull? (leave one out)", ylim=(0, 1.02))
    ax.legend(fontsize=7, loc="lower right")
    return fig


def html_section(doc: dict | None, links: bool = True) -> str:
    """What the covariation found, in words and tables (empty without a document).

    ``links=False`` leaves out the figures and the link to ``covariation.json`` (relative to
    the study folder): for the dashboard, which draws its own.
    """
    if not doc:
        return ""
    e = html.escape
    parts = ["<h2>Where and how strongly skull and face covary</h2>"]
    for kind in block_kinds(doc):
        d = doc[kind]
        a = d["pls"][0]
        ident = d["identification"]
        strong = a["p"] is not None and a["p"] < 0.05
        parts.append(
            f"<p><b>{e(kind)} blocks</b> ({doc['subjects']} subjects): the first PLS axis "
            f"{axis_words(doc, kind, 0)}: the skull and face "
            f"{'covary more than by chance' if strong else 'show no covariation beyond chance'}. "
            f"RV = {d['rv']['value']:.3f} (p = {_num(d['rv']['p'])}); first canonical correlation "
            f"{_num(d['cca']['r'][0] if d['cca']['r'] else None)} (ridge {d['cca']['ridge']:g}, "
            f"out of sample {_num(d['cca']['r_cv'])}). A skull picks out its own face first for "
            f"{100 * ident['rank1']:.0f}% of the subjects (chance {100 * ident['chance']:.0f}%, "
            f"p = {_num(ident['p'])}).</p>")
        parts.append(pls_table(doc, kind))
    if "similarity_identification" in doc:
        s = doc["similarity_identification"]
        parts.append(f"<p>From the similarity matrices alone, rank-1 identification is "
                     f"{100 * s['rank1']:.0f}% (p = {_num(s['p'])}).</p>")
    if "partial_mantel" in doc:
        pm = doc["partial_mantel"]
        parts.append(f"<p>Partial Mantel of skull and face similarity, controlling for "
                     f"{e(pm['control'])}: r = {_num(pm['r'])}, p = {_num(pm['p'])}.</p>")
    if links:
        for f in doc.get("figures", []):
            parts.append(f'<figure><a href="{e(f)}"><img src="{e(f)}" alt="{e(f)}"></a></figure>')
        parts.append('<p>Numbers in <a href="covariation.json">covariation.json</a>.</p>')
    return "\n".join(parts)


def axis_words(doc: dict, kind: str, axis: int = 0) -> str:
    """How much of the cross-covariance PLS axis ``axis`` (0-based) holds, and its test."""
    a = doc[kind]["pls"][axis]
    return (f"holds {100 * a['covariance_fraction']:.1f}% of the squared skull-face "
            f"cross-covariance, with r-PLS = {a['r']:.3f} (p = {_num(a['p'])}, Z = {_num(a['z'])}, "
            f"{doc['permutations']} permutations)")


def pls_table(doc: dict, kind: str) -> str:
    """Every reported PLS axis of one block kind, one row each (full precision in the JSON)."""
    head = ("<tr><th>PLS axis</th><th>singular value</th><th>covariance fraction</th>"
            "<th>r-PLS</th><th>p</th><th>Z</th></tr>")
    rows = "".join(
        f"<tr><td>{k + 1}</td><td>{_num(a['singular_value'], 4)}</td>"
        f"<td>{_num(a['covariance_fraction'], 4)}</td><td>{_num(a['r'], 4)}</td>"
        f"<td>{_num(a['p'], 4)}</td><td>{_num(a['z'], 4)}</td></tr>"
        for k, a in enumerate(doc[kind]["pls"]))
    return f"<table class='hwks-pls-axes' data-kind='{html.escape(kind)}'>{head}{rows}</table>"


def _num(x, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}g}"


def _too_few(n: int) -> str:
    return (f"the statistics need at least {MIN_SUBJECTS} subjects (each enters once, with its "
            f"neutral row), the study has {n}")


def why_no_covariation(out) -> str:
    """Why the study folder ``out`` has no ``covariation.json``, in one sentence.

    The conditions of :func:`write_covariation`, read back from the folder: both similarity
    matrices, the cohort fields of a template study, at least :data:`MIN_SUBJECTS` subjects.
    """
    out = Path(out)
    if not out.is_dir():
        return f"{out} is not a folder"
    missing = [m for m in MODALITIES if not (out / f"{m}_similarity.csv").is_file()]
    if missing:
        return (f"this study has no {' and no '.join(missing)} similarity matrix: the "
                "covariation relates skulls to faces, so the manifest needs both")
    fields = out / "fields"
    if not all(fields.is_dir() and any(fields.glob(f"{m}_*.npy")) for m in MODALITIES):
        params = _study_params(out)
        corr = params.get("correspondence")
        if corr is not None and not MapOptions(corr).through_template:
            return (f"a pairwise study (correspondence {corr}) has no cohort fields: the "
                    "covariation needs every subject mapped onto one template; run the study "
                    f"with --correspondence {TEMPLATE}")
        return ("no cohort fields (fields/*.npy) in this folder: they are written by template "
                "studies (--correspondence template)")
    with open(out / "face_similarity.csv", newline="") as fh:
        labels = next(csv.reader(fh), [])[1:]
    n = len({label.split("/", 1)[0] for label in labels})  # "S01/smile" -> subject S01
    if n < MIN_SUBJECTS:
        return _too_few(n)
    return ("no covariation.json, although the folder has what it needs: the study was written "
            "by an earlier version or stopped before its statistics; run it again (its cache "
            "makes that quick)")


def _study_params(out: Path) -> dict:
    try:
        return json.loads((out / "study.json").read_text()).get("params", {}) or {}
    except (OSError, ValueError, AttributeError):
        return {}
