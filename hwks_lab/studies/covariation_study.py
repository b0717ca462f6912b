"""A study folder's covariation: blocks from its cohort fields, ``covariation.json``, figures.

Reads the cohort fields that a study with template maps writes (one row per manifest row, in
the order of the similarity CSVs):

- ``DIR/fields/<modality>_<descriptor>.npy`` (rows, template vertices[, d]): descriptor fields,
  each row z-scored per column over the template vertices (:func:`hwks_lab.measure.zscore`,
  eq. 16, as the similarity does) to make the ``fields`` block;
- ``DIR/fields/<modality>_positions.npy`` (rows, template vertices, 3): template-vertex
  positions, superimposed by :func:`~hwks_lab.stats.covariation.gpa` to make the ``shape``
  block;
- ``DIR/template_<modality>.ply`` (or ``DIR/fields/<modality>_template.{ply,obj,off}``;
  optional): the template mesh, on which the
  first-axis loadings are drawn.

A subject with several rows (expressions) enters once, with its *neutral row*: the row whose
expression is empty or ``neutral`` (any case), else its first row. The skull of a subject is
the same mesh on every row, so the rule only chooses which face.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import HwksError
from ..manifest import MODALITIES
from ..measure import zscore
from ..mesh import load_mesh
from ..stats import covariation as cv
from ..stats import identification as idf
from ..stats import mantel as stats
AXES = 5
FIGURES = ("pls_skull.png", "pls_face.png", "cmc.png")


def neutral_rows(subjects, expressions=None) -> list[int]:
    """One row index per subject (in order of first appearance): its neutral row.

    Examples
    --------
    >>> neutral_rows(["a", "a", "b"], ["smile", "neutral", "smile"])
    [1, 2]
    """
    expressions = expressions or [""] * len(subjects)
    chosen: dict = {}
    for i, (s, e) in enumerate(zip(subjects, expressions)):
        neutral = str(e).strip().lower() in ("", "neutral")
        if s not in chosen or (neutral and not chosen[s][1]):
            chosen[s] = (i, neutral)
    return [i for i, _ in chosen.values()]


def field_block(F, name: str = "field") -> np.ndarray:
    """Rows (n, v[, d]) z-scored per subject and column, flattened to (n, v * d)."""
    F = np.asarray(F, dtype=np.float64)
    return np.stack([zscore(row, source=f"{name} row {i}").ravel() for i, row in enumerate(F)])


def shape_block(P) -> np.ndarray:
    """Template-vertex positions (n, v, 3) after GPA, flattened to (n, 3 v)."""
    return cv.gpa(P).reshape(len(P), -1)


def block_statistics(X, Y, permutations: int = cv.PERMUTATIONS, seed: int = 0,
                     axes: int = AXES, components: int = idf.COMPONENTS,
                     identification_permutations: int = idf.PERMUTATIONS) -> tuple[dict, dict]:
    """PLS, RV, CCA and identification of a skull block X and a face block Y (n, ...).

    Returns
    -------
    (dict, dict)
        The JSON entry of the block kind, and the loading vectors of its reported PLS axes
        (``skull``, ``face``: (p, m) arrays, column k the unit vector of axis k + 1 in the
        block's columns; :func:`hwks_lab.studies.covariation_report.vertex_loadings` turns
        one into a value per vertex).
    """
    X = np.asarray(X).reshape(len(X), -1)
    Y = np.asarray(Y).reshape(len(Y), -1)
    sx, sy = cv.subject_space(X, "skull block"), cv.subject_space(Y, "face block")
    res = cv.pls(sx.K, sy.K, axes, permutations, seed)
    c = cv.cca(sx.K, sy.K, components=axes, seed=seed) if len(X) >= 10 else \
        cv.cca(sx.K, sy.K, components=axes, ridge=1.0)
    ident = idf.identify_blocks(sx.K, sy.K, components, identification_permutations, seed)
    entry = {"pls": res["axes"], "rv": {k: v for k, v in cv.rv(sx.K, sy.K, permutations, seed).items()
                                        if k in ("value", "p")},
             "cca": {"r": c["r"], "ridge": c["ridge"], "r_cv": c["r_cv"]},
             "identification": {k: ident[k] for k in ("rank1", "cmc", "chance", "p", "components",
                                                                "folds")}}
    loadings = {"skull": sx.vectors(X, res["a"]), "face": sy.vectors(Y, res["b"])}  # (p, m)
    return entry, loadings


def _per_vertex(vector, vertices: int) -> np.ndarray:
    return np.linalg.norm(np.asarray(vector).reshape(vertices, -1), axis=1)


def _strict(obj):
    """NaN and inf become null, numpy scalars plain numbers (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def fields_of(folder: Path, descriptor: str | None) -> dict:
    """{kind: {modality: path}} of the cohort fields present for both modalities."""
    found = {}
    for m in MODALITIES:
        for path in sorted(folder.glob(f"{m}_*.npy")):
            kind = path.stem[len(m) + 1:]
            if kind == "positions" or descriptor is None or kind == descriptor:
                found.setdefault("shape" if kind == "positions" else f"fields:{kind}", {})[m] = path
    both = {k: v for k, v in found.items() if len(v) == 2}
    fields = sorted(k for k in both if k.startswith("fields:"))
    if len(fields) > 1:
        raise HwksError(f"{folder}: cohort fields of several descriptors ({', '.join(f[7:] for f in fields)});"
                        " say which one (descriptor=)")
    return {("fields" if k.startswith("fields:") else k): v for k, v in both.items()}


def template_mesh(folder: Path, modality: str):
    """The template mesh of ``modality`` beside a study's cohort fields ``folder``, or None."""
    # the study writes DIR/template_<modality>.ply beside DIR/fields/ (issue 13's contract)
    candidates = [folder.parent / f"template_{modality}.ply"]
    candidates += [folder / f"{modality}_template.{ext}" for ext in ("ply", "obj", "off")]
    for path in candidates:
        if path.exists():
            return load_mesh(path, cleanup=False)
    return None


def covariation(blocks: dict, subjects, groups=None, S_skull=None, S_face=None,
                permutations: int = cv.PERMUTATIONS, seed: int = 0, **options) -> tuple[dict, dict]:
    """Every statistic of ``covariation.json`` from blocks with one row per subject.

    Parameters
    ----------
    blocks : dict
        ``{kind: (X_skull, Y_face)}``, kind ``fields`` or ``shape``.
    subjects : list of str
        One per row of the blocks (and of the similarity matrices).
    groups : list of str or None
        One per row; with two groups or more, the partial Mantel test of the similarity
        matrices controls for group, and PLS and RV are also given within each group.
    S_skull, S_face : (n, n) arrays or None
        The similarity matrices of the same rows, for the partial Mantel test and the
        identification from similarity alone.
    **options
        Passed to :func:`block_statistics`.
    """
    doc, loadings = {"subjects": len(subjects), "permutations": int(permutations),
                     "seed": int(seed), "rows": "neutral row of each subject"}, {}
    for kind, (X, Y) in blocks.items():
        doc[kind], loadings[kind] = block_statistics(X, Y, permutations, seed, **options)
    if S_skull is not None and S_face is not None:
        doc["similarity_identification"] = {k: v for k, v in idf.identify_similarity(
            S_skull, S_face, options.get("identification_permutations", idf.PERMUTATIONS),
            seed).items() if k in ("rank1", "cmc", "chance", "p")}
    labels = sorted(set(groups or []) - {""})
    if len(labels) >= 2:
        if S_skull is not None and S_face is not None:
            pm = stats.partial_mantel(S_skull, S_face, stats.group_matrix(groups), subjects,
                                      permutations, seed)
            doc["partial_mantel"] = {"r": pm["r"], "p": pm["p"], "control": "group"}
        doc["per_group"] = _per_group(blocks, groups, labels, permutations, seed)
    return _strict(doc), loadings


def _per_group(blocks, groups, labels, permutations, seed) -> dict:
    out = {}
    g = np.asarray(groups)
    for label in labels:
        rows = np.flatnonzero(g == label)
        if len(rows) < 5:
            continue  # too few subjects for a permutation test worth reporting
        entry = {"subjects": int(len(rows))}
        for kind, (X, Y) in blocks.items():
            sx = cv.subject_space(np.asarray(X)[rows], f"skull block of group {label}")
            sy = cv.subject_space(np.asarray(Y)[rows], f"face block of group {label}")
            first = cv.pls(sx.K, sy.K, 1, permutations, seed)["axes"][0]
            entry[kind] = {"pls": first, "rv": {k: v for k, v in cv.rv(sx.K, sy.K, permutations, seed).items()
                                                if k in ("value", "p")}}
        out[label] = entry
    return out
