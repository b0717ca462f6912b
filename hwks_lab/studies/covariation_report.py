"""The covariation part of a study's outputs: ``covariation.json``, its figures, its words.

:func:`write_covariation` is what ``hwks-lab study`` calls once both similarity matrices are
known; it does nothing when the study folder has no cohort fields (``DIR/fields/``, see
:mod:`hwks_lab.studies.covariation_study`). :func:`html_section` is the paragraph and table of
``index.html``.
"""

from __future__ import annotations

import html
import io
import json
from pathlib import Path

import numpy as np

from .._atomic import write_bytes, write_text
from ..errors import HwksError
from . import covariation as cv
from .covariation_study import MODALITIES, _fields_of, _per_vertex, _template, covariation, \
    field_block, neutral_rows, shape_block

FIGURES = "figures"


def _blocks(kinds: dict, rows: list[int], n_rows: int) -> dict:
    blocks = {}
    for kind, paths in sorted(kinds.items()):
        pair = []
        for m in MODALITIES:
            A = np.load(paths[m], mmap_mode="r")
            if A.shape[0] != n_rows:
                raise HwksError(f"{paths[m]}: {A.shape[0]} rows, but the study has {n_rows}")
            A = np.asarray(A[rows], dtype=np.float64)
            if kind == "shape":
                pair.append(shape_block(A))
            else:
                pair.append(field_block(A, paths[m].name))
        blocks[kind] = tuple(pair)
    return blocks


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
    kinds = _fields_of(folder, descriptor)
    if not kinds:
        return [], None
    rows = neutral_rows(list(manifest.subjects), list(manifest.expressions))
    if len(rows) < 5:
        import warnings

        warnings.warn(f"{out}: covariation.json not written: the statistics need at least 5 "
                      f"subjects, the study has {len(rows)}", stacklevel=2)
        return [], None
    blocks = _blocks(kinds, rows, len(manifest.subjects))
    S = {m: np.asarray(matrices[m], dtype=np.float64)[np.ix_(rows, rows)] for m in MODALITIES}
    subjects = [manifest.subjects[i] for i in rows]
    groups = [manifest.groups[i] for i in rows] if getattr(manifest, "groups", None) else None
    doc, loadings = covariation(blocks, subjects, groups, S["skull"], S["face"], permutations,
                                seed, **options)
    doc["descriptor"] = next((p["skull"].stem[6:] for k, p in kinds.items() if k == "fields"), None)
    files = _figures(out, folder, doc, loadings)
    doc["figures"] = files
    write_text(out / "covariation.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return ["covariation.json"] + files, doc


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_bytes(path, buf.getvalue())


def _figures(out: Path, folder: Path, doc: dict, loadings: dict) -> list[str]:
    from ..render import render_grid

    files = []
    kind = "fields" if "fields" in loadings else "shape"
    for m in MODALITIES:
        template = _template(folder, m)
        if template is None or kind not in loadings:
            continue
        values = _per_vertex(loadings[kind][m], len(template.vertices))
        fig = render_grid([(template, values, "front", "front"), (template, values, "side", "left")],
                          cmap="magma", suptitle=f"{m}: first PLS axis loadings ({kind} block)")
        _save(fig, out / FIGURES / f"pls_{m}.png")
        files.append(f"{FIGURES}/pls_{m}.png")
    curves = [(k, doc[k]["identification"]) for k in ("fields", "shape") if k in doc]
    if "similarity_identification" in doc:
        curves.append(("similarity matrices", doc["similarity_identification"]))
    if curves:
        from ..render import _figure

        fig = _figure((5.0, 3.8))
        ax = fig.add_subplot(1, 1, 1)
        for label, ident in curves:
            ax.step(np.arange(1, len(ident["cmc"]) + 1), ident["cmc"], where="post",
                    label=f"{label}: rank-1 {ident['rank1']:.2f}, p = {ident['p']:.3g}")
        n = len(curves[0][1]["cmc"])
        ax.plot([1, n], [1 / n, 1], "k:", label="chance")
        ax.set(xlabel="rank", ylabel="fraction of subjects identified",
               title="Which face belongs to this skull? (leave one out)", ylim=(0, 1.02))
        ax.legend(fontsize=7, loc="lower right")
        _save(fig, out / FIGURES / "cmc.png")
        files.append(f"{FIGURES}/cmc.png")
    return files


def html_section(doc: dict | None) -> str:
    """What the covariation found, in words and a table (empty without a document)."""
    if not doc:
        return ""
    e = html.escape
    parts = ["<h2>Where and how strongly skull and face covary</h2>"]
    for kind in ("fields", "shape"):
        if kind not in doc:
            continue
        d = doc[kind]
        a = d["pls"][0]
        ident = d["identification"]
        strong = a["p"] is not None and a["p"] < 0.05
        parts.append(
            f"<p><b>{e(kind)} blocks</b> ({doc['subjects']} subjects): the first PLS axis holds "
            f"{100 * a['covariance_fraction']:.1f}% of the squared skull-face cross-covariance, "
            f"with r-PLS = {a['r']:.3f} (p = {a['p']:.3g}, Z = {_num(a['z'])}, "
            f"{doc['permutations']} permutations): the skull and face "
            f"{'covary more than by chance' if strong else 'show no covariation beyond chance'}. "
            f"RV = {d['rv']['value']:.3f} (p = {d['rv']['p']:.3g}); first canonical correlation "
            f"{_num(d['cca']['r'][0] if d['cca']['r'] else None)} (ridge {d['cca']['ridge']:g}, "
            f"out of sample {_num(d['cca']['r_cv'])}). A skull picks out its own face first for "
            f"{100 * ident['rank1']:.0f}% of the subjects (chance {100 * ident['chance']:.0f}%, "
            f"p = {ident['p']:.3g}).</p>")
    if "similarity_identification" in doc:
        s = doc["similarity_identification"]
        parts.append(f"<p>From the similarity matrices alone, rank-1 identification is "
                     f"{100 * s['rank1']:.0f}% (p = {s['p']:.3g}).</p>")
    if "partial_mantel" in doc:
        pm = doc["partial_mantel"]
        parts.append(f"<p>Partial Mantel of skull and face similarity, controlling for "
                     f"{e(pm['control'])}: r = {_num(pm['r'])}, p = {_num(pm['p'])}.</p>")
    for f in doc.get("figures", []):
        parts.append(f'<figure><a href="{e(f)}"><img src="{e(f)}" alt="{e(f)}"></a></figure>')
    parts.append('<p>Numbers in <a href="covariation.json">covariation.json</a>.</p>')
    return "\n".join(parts)


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.3g}"
