"""A template study's soft-tissue depth map: skin-to-bone depth per face-template vertex.

Only for cohorts whose skull and face share a frame (``frame: "skull"``, see
:mod:`hwks_lab.studies.prediction`): each subject's face, carried into its skull's frame, is
measured over its own skull (both on their templates' vertices and triangles) by
:func:`hwks_lab.mesh.depth.tissue_depth`, along the inward normal and to the nearest bone
point; the cohort's mean, SD (n - 1) and count (subjects whose ray met bone) per vertex go to
``DIR/tissue_depth.npz`` with a figure. Where landmarks are known on the face template
(the sample cohort's ``cohort.json`` ``face_landmarks`` when the template has the cohort's
topology, or a CSV ``landmark,vertex`` given as ``landmarks=``), ``tissue_depth_landmarks.csv``
puts the cohort's depth at each beside the published adult mean and SD of a T-table CSV
(``landmark,mean_mm,sd_mm``: ``t_table=``, default
``$HWKS_LAB_REAL_DATA/tissue-depth/t-table-2023.csv`` when present; Hona & Stephan 2024).
"""

from __future__ import annotations

import csv
import io
import json
import os
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .._atomic import write_bytes, write_text
from ..errors import HwksError
from .covariation_study import neutral_rows, template_mesh
from .prediction import cohort_blocks, cohort_frame, cohort_units

FILES = ("tissue_depth.npz", "figures/tissue_depth.png", "tissue_depth_landmarks.csv")
#: the sample generator's landmark names -> the T-table's (closest published landmark)
SAMPLE_TO_TTABLE = {
    "glabella": "glabella", "nasion": "nasion", "rhinion": "rhinion",
    "supraorbital_r": "mid-supraorbital", "supraorbital_l": "mid-supraorbital",
    "infraorbital_r": "mid-infraorbital", "infraorbital_l": "mid-infraorbital",
    "zygomatic_r": "zygion", "zygomatic_l": "zygion", "mid_philtrum": "mid-philtrum",
    "labrale_superius": "labrale superius", "labrale_inferius": "labrale inferius",
    "mentolabial_sulcus": "supramentale", "pogonion": "pogonion", "menton": "menton",
    "supra_m2_r": "supra-M2", "supra_m2_l": "supra-M2", "mid_masseter_r": "mid-ramus",
    "mid_masseter_l": "mid-ramus", "gonion_r": "gonion", "gonion_l": "gonion",
    "mid_mandible_r": "mid-mandibular border", "mid_mandible_l": "mid-mandibular border"}


def read_t_table(path) -> dict:
    """``{landmark: (mean_mm, sd_mm)}`` of a T-table CSV (``landmark,mean_mm,sd_mm``)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or not {"landmark", "mean_mm", "sd_mm"} <= set(rows[0]):
        raise HwksError(f"{path}: a T-table needs the columns landmark, mean_mm, sd_mm")
    return {r["landmark"]: (float(r["mean_mm"]), float(r["sd_mm"])) for r in rows}


def default_t_table() -> Path | None:
    root = os.environ.get("HWKS_LAB_REAL_DATA")
    p = Path(root) / "tissue-depth" / "t-table-2023.csv" if root else None
    return p if p is not None and p.is_file() else None


def cohort_depth(S, F, skull_faces, face_faces) -> dict:
    """Per face-template vertex over subjects: ``mean``, ``sd``, ``count`` along the normal,
    ``nearest_mean``, ``nearest_sd`` (S (n, u, 3), F (n, v, 3) in each subject's skull frame)."""
    from tqdm.auto import tqdm

    from ..mesh.depth import tissue_depth

    along, near = [], []
    for s, f in tqdm(list(zip(S, F)), desc="tissue depth", leave=False):
        a, b = tissue_depth(SimpleNamespace(vertices=f, faces=face_faces),
                            SimpleNamespace(vertices=s, faces=skull_faces))
        along.append(a), near.append(b)
    A, N = np.array(along), np.array(near)
    count = np.isfinite(A).sum(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a vertex no ray of any subject met
        return {"mean": np.nanmean(A, axis=0), "sd": np.nanstd(A, axis=0, ddof=1),
                "count": count, "nearest_mean": N.mean(axis=0), "nearest_sd": N.std(axis=0, ddof=1)}


def template_landmarks(manifest, face_vertices: int, landmarks=None) -> dict:
    """``{landmark: face-template vertex}`` from ``landmarks`` (CSV) or the sample cohort."""
    if landmarks is not None:
        with open(landmarks, newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows or not {"landmark", "vertex"} <= set(rows[0]):
            raise HwksError(f"{landmarks}: landmarks need the columns landmark, vertex")
        out = {r["landmark"]: int(r["vertex"]) for r in rows}
    else:
        meta = Path(manifest.path).parent / "cohort.json"
        if not meta.is_file():
            return {}
        doc = json.loads(meta.read_text())
        if (doc.get("face_topology") or {}).get("vertices") != face_vertices:
            return {}  # the template is not in the cohort's topology: its indices do not apply
        out = {k: int(v) for k, v in (doc.get("face_landmarks") or {}).items()}
    bad = [k for k, v in out.items() if not 0 <= v < face_vertices]
    if bad:
        raise HwksError(f"landmarks: {bad[0]} is not a vertex of the face template "
                        f"({face_vertices} vertices)")
    return out


def _num(x) -> str:
    return f"{x:.3f}" if np.isfinite(x) else ""  # empty: no ray of any subject met bone


def landmark_table(depth: dict, marks: dict, table: dict | None) -> str:
    """``tissue_depth_landmarks.csv`` text: the cohort beside the T-table's adult means."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["landmark", "vertex", "depth_mean", "depth_sd", "count", "nearest_mean",
                "t_table_landmark", "t_table_mean_mm", "t_table_sd_mm"])
    for name, v in marks.items():
        ref = SAMPLE_TO_TTABLE.get(name, name)
        mean, sd = (table or {}).get(ref, (None, None))
        w.writerow([name, v, _num(depth["mean"][v]), _num(depth["sd"][v]),
                    int(depth["count"][v]), _num(depth["nearest_mean"][v]),
                    ref if mean is not None else "", "" if mean is None else mean,
                    "" if sd is None else sd])
    return buf.getvalue()


def write_tissue_depth(out, manifest, frame=None, landmarks=None, t_table=None) -> list[str]:
    """The module's outputs into the study folder ``out`` (none, one line saying why, when
    skull and face do not share a frame or the folder lacks what it needs)."""
    out = Path(out)
    if cohort_frame(manifest, frame) != "skull":
        warnings.warn(f"{out}: no tissue depth: skull and face do not share a frame (the "
                      "manifest's frame column is not 'shared' on every row)", stacklevel=2)
        return []
    templates = {m: template_mesh(out / "fields", m) for m in ("skull", "face")}
    if any(t is None for t in templates.values()) or \
            not (out / "fields" / "motion_face.npy").is_file():
        warnings.warn(f"{out}: no tissue depth: it needs a template study's templates and "
                      "fields/motion_*.npy", stacklevel=2)
        return []
    rows = neutral_rows(list(manifest.subjects), list(manifest.expressions))
    S, F = cohort_blocks(out, rows, "skull")
    depth = cohort_depth(S, F, templates["skull"].faces, templates["face"].faces)
    buf = io.BytesIO()
    np.savez(buf, **depth, units=np.str_(cohort_units(manifest)))
    write_bytes(out / FILES[0], buf.getvalue())
    files = [FILES[0], _figure(out, templates["face"], depth, cohort_units(manifest))]
    marks = template_landmarks(manifest, templates["face"].n_vertices, landmarks)
    if marks:
        path = t_table if t_table is not None else default_t_table()
        write_text(out / FILES[2], landmark_table(depth, marks, read_t_table(path) if path else None))
        files.append(FILES[2])
    return files


def _figure(out: Path, template, depth: dict, units: str) -> str:
    from ..render import render_grid
    from .covariation_report import _save
    from .prediction import _label_colorbars

    v = depth["mean"]
    fig = render_grid([(template, v, "front", "front"), (template, v, "side", "left")],
                      cmap="viridis", suptitle="soft-tissue depth along the inward normal "
                                               "(cohort mean; grey: no bone met)")
    _label_colorbars(fig, f"depth ({units})")
    _save(fig, out / FILES[1])
    return FILES[1]
