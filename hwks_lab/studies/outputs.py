"""What a study writes, all in one place: the folder check, every file, and ``study.json``.

:func:`write_outputs` writes a finished :class:`~hwks_lab.studies.runner.StudyResult`:
the template meshes and cohort fields of a template study (:func:`write_template_outputs`),
``covariation.json`` and its figures (:mod:`.covariation_report`), ``prediction.json``, its
arrays and figures and the tissue depths (:mod:`hwks_lab.studies.prediction`,
:mod:`hwks_lab.studies.tissue_depth`), one descriptor's files or every descriptor's and
their comparison, and ``skipped.csv`` (``on_error="skip"``); :func:`write_marker` writes
``study.json`` (first pending, then complete).

With one descriptor the folder holds ``skull_similarity.csv``, ``face_similarity.csv``,
``relationship.json`` (both modalities), ``rankings.csv``, ``figures/`` and ``index.html``.
With several, ``DIR/<descriptor>/`` holds exactly that for each descriptor, and ``DIR``
holds ``descriptors.csv`` (one row per descriptor: ``descriptor``, ``mantel_r``,
``mantel_p``, ``face_top1``, ``skull_top1``, ``seconds``) and an ``index.html`` that
compares them side by side (the table and one row of heatmaps per descriptor).
"""

from __future__ import annotations

import csv
import html
import io
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from .. import _json as strict_json
from .._atomic import atomic_path, write_text
from ..mesh.io import write_ply
from ..outdir import owned_files, prepare_out, remove_stale, run_record
from .covariation_report import write_covariation, write_covariation_files
from .prediction import write_prediction_files
from .report import SKIPPED, skipped_html, write_report
from .tissue_depth import write_tissue_depth

DESCRIPTOR_TABLE = "descriptors.csv"
#: the study's own record (parameters, cache use, timings, files); it marks the folder as a study's
MARKER = "study.json"
#: the columns of ``skipped.csv``, one row per manifest row a study left out (``on_error="skip"``
#: or ``leave_out_suspect``)
SKIPPED_COLUMNS = ("line", "subject", "modality", "file", "reason")
# with several descriptors, each one's files are in a folder named after it
STUDY_NAMES = (r"([A-Za-z0-9_.-]+/)?((skull|face)_similarity\.csv|relationship\.json|"
               r"rankings\.csv|covariation\.json|covariation_loadings\.npz|index\.html|"
               r"figures/[^/]+\.png)|descriptors\.csv|"
               r"study\.json|skipped\.csv|"
               r"template_(skull|face)\.ply|fields/(skull|face)_[A-Za-z0-9_.-]+\.npy|"
               r"fields/motion_(skull|face)\.npy|prediction\.json|prediction/[a-z_]+\.npy|"
               r"prediction/model\.npz|tissue_depth\.npz|tissue_depth_landmarks\.csv")  # issue 25


def check_out_folder(out: Path, force: bool = False) -> set:
    """Refuse, before any work, an ``out`` a study cannot or must not write
    (:mod:`hwks_lab.outdir`); returns the files an earlier study wrote there (those this
    study does not write again go at the end: :func:`finish_outputs`)."""
    prepare_out(out, "study", MARKER, STUDY_NAMES, force=force)
    return (owned_files(out, "study", MARKER) or (set(), False))[0]


def finish_outputs(result, earlier: set) -> None:
    """The final ``study.json``, then the earlier study's files this one did not write
    (a stale figure of another run is not left beside the new ones)."""
    write_marker(result)
    remove_stale(result.out, earlier, set(result.files) | {MARKER}, STUDY_NAMES)


def write_outputs(result, top: int = 5) -> list[str]:
    """Every output file into ``result.out``; returns them, relative to it."""
    result.out.mkdir(parents=True, exist_ok=True)
    template_files = (write_template_outputs(result.out, result.templates)
                      if result.templates else [])
    covariation_files = template_files + _write_covariation(result)  # before the report
    covariation_files += _write_prediction(result)  # issue 25: prediction.json, before the report
    files = write_several(result, top) if result.descriptors else write_single(result, top)
    files += covariation_files
    if result.params.get("on_error") == "skip" or result.skipped:
        # rows left out by --on-error skip or by the cohort step (--leave-out-suspect)
        files.append(write_skipped(result.out, result.skipped))
    result.files = files
    return files


def _write_covariation(result) -> list[str]:
    """covariation.json and its figures: from the study's own cohort fields (computed in
    :func:`~hwks_lab.studies.runner.run_study`), else from a folder's ``fields/``."""
    if result.relationship is None:
        return []
    if result.templates:  # the study's own fields (too few subjects: None, warned once)
        if result.covariation is None:
            return []
        meshes = {m: t["template"] for m, t in result.templates.items()}
        return write_covariation_files(result.out, result.covariation, result.loadings, meshes)
    files, result.covariation = write_covariation(
        result.out, result.manifest, result.matrices,
        descriptor=next(iter(result.descriptors), None),  # several: the first one's fields
        permutations=result.params["permutations"], seed=result.params["seed"])
    return files


def _write_prediction(result) -> list[str]:
    """prediction.json, its arrays and figures, from the study's own model (computed in
    :func:`~hwks_lab.studies.runner.run_study`), and the tissue depths where skull and face
    share a frame (issue 25)."""
    if not result.predicted:
        return []
    face = result.templates["face"]["template"]
    files = write_prediction_files(result.out, result.predicted, face)
    if result.prediction["frame"] == "skull":
        files += write_tissue_depth(result.out, result.manifest, frame="skull")
    return files


def write_template_outputs(out, collected) -> list[str]:
    """``template_<modality>.ply`` and ``fields/*.npy`` into ``out`` from
    ``{modality: collect_fields(...)}``; returns the files written, relative to ``out``."""
    files = []
    for m, c in collected.items():
        t = c["template"]
        write_ply(out / f"template_{m}.ply", t.vertices, t.faces)
        files.append(f"template_{m}.ply")
        arrays = {**{f"{m}_{name}": a for name, a in c["fields"].items()},
                  f"{m}_positions": c["positions"]}
        if "motions" in c:  # issue 25: the rigid motions of the positions (prediction frame)
            arrays[f"motion_{m}"] = c["motions"]
        for stem, a in arrays.items():
            with atomic_path(out / "fields" / f"{stem}.npy") as tmp:
                np.save(tmp, np.ascontiguousarray(a))
            files.append(f"fields/{stem}.npy")
    return files


def write_skipped(out, skipped: list[dict]) -> str:
    """``out/skipped.csv`` (header only when nothing was left out); returns its name."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SKIPPED_COLUMNS, extrasaction="ignore",
                       lineterminator="\n")
    w.writeheader()
    w.writerows(skipped)
    write_text(out / SKIPPED, buf.getvalue())
    return SKIPPED


def write_marker(result) -> None:
    """``study.json``: the run record, the parameters, cache use, timings and rows."""
    data = {**run_record("study", set(result.files) | {MARKER}, pending=not result.files),
            "params": result.params, "cache": result.cache, "seconds": result.seconds,
            "rows": len(result.manifest), "labels": list(result.manifest.labels),
            "pid": os.getpid()}
    write_text(result.out / MARKER, strict_json.dumps(data) + "\n")


def write_single(result, top: int = 5) -> list[str]:
    """Matrices, relationship, rankings, figures and index.html of one descriptor into
    ``result.out``; returns the files written, relative to it."""
    out = result.out
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for m, S in result.matrices.items():
        write_text(out / f"{m}_similarity.csv", S.to_csv(float_format="%.17g"))
        files.append(f"{m}_similarity.csv")
    if result.relationship is not None:
        write_text(out / "relationship.json", strict_json.dumps(result.relationship) + "\n")
        files.append("relationship.json")
    files += write_report(result, top=top)
    return files


def descriptor_table(result):
    """The ``descriptors.csv`` table (pandas DataFrame), one row per descriptor."""
    import pandas as pd  # heavy: loaded when a study of several descriptors writes its table

    rows = []
    for name, r in result.descriptors.items():
        rel = r["relationship"] or {}
        row = {"descriptor": name, "mantel_r": rel.get("mantel_r"), "mantel_p": rel.get("mantel_p")}
        for m in ("face", "skull"):
            row[f"{m}_top1"] = r["top1"].get(m)
        row["seconds"] = r["seconds"]
        row["params"] = "; ".join(f"{m}: {p}" for m, p in result.params["descriptors"][name].items())
        rows.append(row)
    return pd.DataFrame(rows)


def write_several(result, top: int = 5) -> list[str]:
    """Every descriptor into ``out/<descriptor>/``, then ``descriptors.csv`` and the
    comparing ``index.html`` into ``out``; returns the files written, relative to ``out``."""
    out = result.out
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for name, r in result.descriptors.items():
        params = {**result.params, "descriptor": result.params["descriptors"][name]}
        sub = replace(result, matrices=r["matrices"], relationship=r["relationship"],
                      cache=r["cache"], out=out / name, params=params, descriptors={})
        files += [f"{name}/{f}" for f in write_single(sub, top)]
    table = descriptor_table(result)
    write_text(out / DESCRIPTOR_TABLE, table.to_csv(index=False, float_format="%.17g"))
    files.append(DESCRIPTOR_TABLE)
    write_text(out / "index.html", render_comparison(result, table, files))
    files.append("index.html")
    return files


def render_comparison(result, table, files) -> str:
    """``index.html`` of a study of several descriptors: the table, then one row of
    heatmaps per descriptor, each linking to that descriptor's own report."""
    e = html.escape
    m = result.manifest
    shown = table.drop(columns=["params"])
    parts = [f"<h1>Study of {len(m)} rows: {e(', '.join(result.matrices))}, "
             f"{len(result.descriptors)} descriptors</h1>",
             f"<p>Manifest <code>{e(str(m.path.name))}</code>; correspondence "
             f"{e(result.params['correspondence'])}; k = {result.params['k']}. Each spectrum "
             "and each point map was computed once and every descriptor compared over it.</p>",
             skipped_html(result.skipped),
             "<h2>Descriptors side by side</h2>",
             "<p>Mantel test of skull against face similarity; top-1: identity retrieval "
             "across expressions (is the most similar other row the same subject); seconds: "
             "descriptor fields, field distances and statistics.</p>",
             shown.to_html(index=False, border=0, classes="t", na_rep="",
                           float_format="{:.4g}".format),
             "<h2>Similarity matrices</h2>"]
    for name in result.descriptors:
        imgs = [f for f in files if f.startswith(f"{name}/figures/heatmap_")]
        cells = "".join(f'<a href="{e(f)}"><img src="{e(f)}" alt="{e(f)}"></a>' for f in imgs)
        parts.append(f'<h3><a href="{e(name)}/index.html">{e(name)}</a></h3>'
                     f'<div class="row">{cells}</div>')
    parts.append("<h2>Data</h2><ul>" + "".join(
        f'<li><a href="{e(f)}">{e(f)}</a></li>' for f in files
        if f.endswith((".csv", ".json")) or f.endswith("/index.html")) + "</ul>")
    style = ("body{font-family:sans-serif;max-width:1300px;margin:2em auto;padding:0 1em}"
             ".row{display:flex;gap:8px}.row img{width:100%}.row a{flex:1}"
             "table.t{border-collapse:collapse}"
             "table.t td,table.t th{padding:2px 8px;border-bottom:1px solid #ddd;text-align:right}")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>hwks-lab study: descriptors</title><style>{style}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")
