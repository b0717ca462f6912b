"""Synthetic craniofacial cohorts with a known skull-face relationship (``data_samples/``).

Every subject has a skull and a face, each in one topology shared by the whole cohort
(vertex ``i`` is the same anatomical point in every subject: ground-truth correspondence).

Model
-----
Units: millimetres; axes: ``x`` to the subject's side, ``y`` up, ``z`` to the front; the
origin is the skull's centre (:data:`hwks_lab.cohorts.samples_head.CENTRE` of the head
basis, inside the cranium behind the eyes).

- **Heads** come from a compact basis derived from the ICT FaceKit morphable model (MIT
  licence, "Copyright (c) 2020 USC Institute for Creative Technologies"; see
  :mod:`.samples_derive` and :mod:`.samples_head`): the mean head plus identity modes with
  normal coefficients of standard deviation :data:`IDENTITY_SD` (a fraction of the model's
  own spread: individual detail, a small part of the descriptor distances).
- **Faces** are the face part of a head without the neck (one component; outline, eyes and
  mouth: four boundary loops), with the shape modes below applied to it, and ICT expression
  blendshapes (``smile``, ``jaw_open``) for the first ``expression_subjects`` subjects, as
  extra manifest rows.
- **Skulls** lie under a head: every head point moved inward along its normal by a
  soft-tissue depth field that varies by region as forensic tissue-depth tables do (the
  figures and their sources: :mod:`.samples_head`), resampled as a radial surface over the
  directions from the centre, with four openings (orbits, nasal aperture, foramen magnum).
- **Shape modes** (:data:`SKULL_MODES`: size, width, height, length, forehead slope,
  midface, jaw, cheek bones, occiput, asymmetry) multiply the radius from the centre by
  ``exp(sum_k sd_k c_k B_k(d))`` (smooth, non-rigid), on the skull and on the face alike.
  Their standard deviations are chosen so that each mode moves the two modalities'
  descriptor distances in a similar proportion (see :data:`SKULL_MODES`).
- **Relationship**: the face's identity and shape-mode coefficients are
  ``rho * skull + sqrt(1 - rho^2) * e`` with ``e`` independent standard normal (the head
  the skull is cut from has the skull's coefficients). ``rho = 0.9`` for ``"strong"``,
  ``0`` for ``"none"`` (skull and face independent, group effect included), any float in
  ``[0, 1]``. Soft-tissue variation (:data:`TISSUE_MODES`) never depends on the skull.
- **Groups**: sex ``F``/``M`` (balanced, in random order). The group effect shifts the skull
  shape-mode coefficients by ``+-GROUP_EFFECT/2`` standard deviations (size, brow, jaw);
  the face inherits it through ``rho`` only.
- **Planted coupling** (``coupling=REGION``, one of
  :data:`hwks_lab.cohorts.sample_regions.REGIONS`): the coefficients (shape and identity)
  become per vertex, ``c(d) = m(d) c_shared + (1 - m(d)) c_own`` on the skull and on the
  face, with ``m`` the region's smooth mask over the directions from the centre (a 5-degree
  fade) and ``c_own`` drawn independently for skull (with the group effect) and face:
  inside the region the face follows the skull with ``rho``, outside the two are
  independent. ``coupling.json`` lists the region's vertices.
- **Sizes** (``face_vertices``, ``skull_vertices``): about that many vertices (within
  :data:`SIZE_TOLERANCE`); the skull over a Fibonacci sphere instead of the icosphere, the
  face resampled on the basis surface (:mod:`.samples_remesh`). Defaults: the basis' own.
- **Limits**: skull and face are separate draws, so with ``rho < 1`` a face may cross its
  skull (an unrelated face of a ``none`` cohort by up to 30 mm: a null model, not anatomy);
  even at ``rho = 1`` the inner rims of the lips, which curl into the mouth, lie up to 13 mm
  inside the skull's surface (elsewhere the face is outside the skull by at least 0.5 mm).

Output of :func:`write_samples` (every file written atomically; the folder is complete once
``cohort.json`` exists)::

    manifest.csv          subject,group,skull,face,expression,frame (paths relative to it;
                          frame 'shared': skull and face of a row are in one frame)
    cohort.json           generator parameters, per-subject coefficients, file list
    coupling.json         with ``coupling`` only: the planted region and its vertices
    README.md             what the data is and the command that regenerates it
    skulls/S01.ply ...    binary PLY, coordinates rounded to 1e-4 mm
    faces/S01.ply, faces/S01_smile.ply, faces/S01_jaw_open.ply ...

On one machine the same arguments give the same bytes. Across machines they need not: the
skull's ray casting (float32) and the sparse solves differ in their last bits between CPUs, and
rounding the coordinates to 1e-4 mm before they are stored as float32 hides most of that but
not a value close to a rounding boundary (another machine of this kind was measured one
rounding step, 1.07e-4 mm, off on 3-7 % of each skull's vertices). A tolerance, not a byte
comparison, is what holds a regenerated cohort against a committed one.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from .. import _json as strict_json
from .._atomic import write_text
from ..mesh.ct import make_readable
from ..mesh.io import write_ply
from ..mesh.topology import topology_summary
from ..outdir import prepare_out, releasing, run_record
from . import samples_head as sh
from .sample_regions import FADE, REGIONS
from .samples_head import TISSUE_MODES
from .samples_model import (EXPRESSIONS, GROUP_EFFECT, GROUPS, IDENTITY_SD,  # noqa: F401
                            RELATIONSHIPS, ROUND_MM, SIZE_TOLERANCE, SKULL_MODES, Cohort,
                            check_options, make_cohort, relationship_rho, rms_distances,
                            subject_ids)

#: the ``generator`` of ``cohort.json``: the name of this generator's format, written since it
#: lived in ``hwks_lab.studies`` and kept so that earlier sample folders stay ours to rewrite
GENERATOR = "hwks_lab.studies.samples"
FORMAT = 2


# ---------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------
def _is_ours(out: Path) -> dict | None:
    try:
        meta = json.loads((out / "cohort.json").read_text())
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) and meta.get("generator") == GENERATOR else None


SAMPLE_NAMES = (r"(skulls|faces)/[^/]+\.ply|manifest\.csv|README\.md|cohort\.json"
                r"|coupling\.json")


@releasing
def write_samples(out, *, subjects: int = 8, seed: int = 0, relationship="strong",
                  expression_subjects: int = 2, coupling: str | None = None,
                  face_vertices: int | None = None, skull_vertices: int | None = None,
                  force: bool = False, command: str | None = None,
                  progress: bool = False) -> dict:
    """Generate a cohort and write it to the folder ``out``; returns ``cohort.json``'s content.

    A non-empty folder is written only when this generator wrote it (its ``cohort.json``
    says so; files of the earlier cohort that the new one lacks are removed), or with
    ``force=True`` beside files it did not write, which are never replaced nor removed
    (:func:`hwks_lab.outdir.prepare_out`). ``coupling``, ``face_vertices`` and
    ``skull_vertices`` are those of :func:`make_cohort`; with ``coupling`` the folder also
    holds ``coupling.json`` (:func:`coupling_record`). ``progress``: a bar over the subjects.
    """
    options = dict(subjects=subjects, seed=seed, relationship=relationship,
                   expression_subjects=expression_subjects, coupling=coupling,
                   face_vertices=face_vertices, skull_vertices=skull_vertices)
    check_options(**options)   # before anything is made or written

    out = prepare_out(out, "samples", "cohort.json", SAMPLE_NAMES, force=force,
                      legacy=("generator", GENERATOR))
    previous = _is_ours(out) if out.is_dir() else None
    cohort = make_cohort(**options, progress=progress)
    if command is None:
        command = _command(out, cohort.params)
    # first, so that a run killed while writing can write the folder again
    pending = {"generator": GENERATOR, **run_record("samples", (previous or {}).get("files", []),
                                                     pending=True)}
    write_text(out / "cohort.json", strict_json.dumps(pending, indent=1) + "\n")

    files, rows = [], []
    for i, sid in enumerate(cohort.subjects):
        skull = f"skulls/{sid}.ply"
        write_ply(out / skull, cohort.skulls[i], cohort.skull_faces)
        face = f"faces/{sid}.ply"
        write_ply(out / face, cohort.faces[i], cohort.face_faces)
        files += [skull, face]
        rows.append((sid, cohort.groups[i], skull, face, "neutral", "shared"))
        for name in EXPRESSIONS:
            if (i, name) in cohort.expressions:
                fe = f"faces/{sid}_{name}.ply"
                write_ply(out / fe, cohort.expressions[(i, name)], cohort.face_faces)
                files.append(fe)
                rows.append((sid, cohort.groups[i], skull, fe, name, "shared"))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    # frame: skull and face come from one head (issue 25: a prediction in the skull's frame)
    w.writerow(["subject", "group", "skull", "face", "expression", "frame"])
    w.writerows(rows)
    write_text(out / "manifest.csv", buf.getvalue())
    files += ["manifest.csv", "README.md", "cohort.json"]
    if cohort.coupling is not None:
        write_text(out / "coupling.json", strict_json.dumps(coupling_record(cohort), indent=1) + "\n")
        files.append("coupling.json")

    meta = {**_metadata(cohort, command, sorted(files)), "written_by": "hwks-lab samples",
            "pending": False}
    write_text(out / "README.md", _readme(meta))
    if previous:
        for rel in previous.get("files", []):
            p = out / rel
            if rel not in files and ".." not in Path(rel).parts and p.is_file():
                p.unlink()
    write_text(out / "cohort.json", strict_json.dumps(meta, indent=1) + "\n")
    make_readable(*(out / f for f in files))
    return meta


def _command(out: Path, params: dict) -> str:
    # the folder's own name (run from the folder above it): the files do not depend on
    # where the folder lives
    return (f"hwks-lab samples --out {out.resolve().name} --subjects {params['subjects']} "
            f"--seed {params['seed']} --relationship {params['relationship']}"
            + (f" --expression-subjects {params['expression_subjects']}"
               if params["expression_subjects"] != 2 else "")
            + "".join(f" --{k.replace('_', '-')} {params[k]}"
                      for k in ("coupling", "face_vertices", "skull_vertices") if k in params))


def coupling_record(cohort: Cohort) -> dict:
    """The content of ``coupling.json``: the planted region and its vertices (mask >= 0.5)."""
    region = cohort.params["coupling"]
    return {
        "region": region,
        "caps": [{"centre": list(c), "semi_axes_rad": list(a)} for c, a in REGIONS[region]],
        "fade_degrees": round(float(np.rad2deg(FADE)), 6),
        "rho": cohort.params["rho"],
        "skull_vertices": np.flatnonzero(cohort.coupling["skull_mask"] >= 0.5).tolist(),
        "face_vertices": np.flatnonzero(cohort.coupling["face_mask"] >= 0.5).tolist(),
        "meaning": (f"Only in the {region} region does the face follow the skull (its mode "
                    f"coefficients are rho * skull + sqrt(1 - rho^2) * independent, rho = "
                    f"{cohort.params['rho']}); elsewhere skull and face take independent "
                    "coefficients of their own, blended per vertex through a smooth mask. "
                    "The vertex lists (indices into every skull and every face: one topology "
                    "per modality) are where the mask is at least 0.5."),
    }


def _r(x, nd=6):
    return [round(float(v), nd) for v in np.ravel(x)]


def _metadata(cohort: Cohort, command: str, files: list[str]) -> dict:
    def topo(v, f):
        t = topology_summary(v, f)
        return {k: t[k] for k in ("vertices", "faces", "components", "boundary_loops")}

    basis = sh.load_basis()
    return {
        "generator": GENERATOR,
        "format": FORMAT,
        **cohort.params,
        "command": command,
        "units": "mm",
        "axes": {"x": "side", "y": "up", "z": "front"},
        "origin": "the skull's centre (inside the cranium, behind the eyes)",
        "coordinates_rounded_to_mm": 10.0 ** -ROUND_MM,
        "skull_topology": topo(cohort.skulls[0], cohort.skull_faces),
        "face_topology": topo(cohort.faces[0], cohort.face_faces),
        "skull_openings": [name for name, _, _ in sh.openings(basis)],
        "basis": {"source": "ICT FaceKit morphable model (USC ICT Vision and Graphics Lab), "
                            "MIT licence", "attribution": basis.attribution,
                  "identity_modes": basis.n_identity, "identity_sd": IDENTITY_SD,
                  "expression_weights": dict(sh.EXPRESSION_WEIGHTS)},
        "tissue_depth_table_mm": {n: d for n, _, _, d in sh.TISSUE_DEPTHS},
        "face_landmarks": cohort.face_landmarks,
        "skull_modes": [{"name": n, "sd_log_radius": s} for n, s in SKULL_MODES],
        "tissue_modes": [{"name": n, "sd": s} for n, s in TISSUE_MODES],
        "group_effect_sd": GROUP_EFFECT,
        "face_coefficients": "rho * skull + sqrt(1 - rho^2) * independent normal (identity "
                             "and shape modes)",
        "expressions": list(EXPRESSIONS),
        "subject_rows": [
            {"subject": s, "group": g, "skull_coefficients": _r(cs), "face_coefficients": _r(cf),
             "skull_identity": _r(ai), "face_identity": _r(af), "tissue_coefficients": _r(ct),
             "tissue_depths_mm": {k: round(float(v[i]), 3) for k, v in cohort.tissue_depths.items()}}
            for i, (s, g, cs, cf, ai, af, ct) in enumerate(zip(
                cohort.subjects, cohort.groups, cohort.skull_coefficients,
                cohort.face_coefficients, cohort.skull_identity, cohort.face_identity,
                cohort.tissue_coefficients))
        ],
        "files": files,
    }


def _effects(effects: dict) -> str:
    return ", ".join(f"{k} {v:+g}" for k, v in effects.items())


def _readme(meta: dict) -> str:
    st, ft = meta["skull_topology"], meta["face_topology"]
    n_expr = meta["expression_subjects"]
    depths = ", ".join(f"{k.replace('_', ' ')} {v:g}" for k, v in meta["tissue_depth_table_mm"].items())
    return f"""# Synthetic craniofacial sample cohort

Written by the project's own generator ({meta['generator']}) from a compact head basis
derived from the ICT FaceKit morphable model (MIT licence, {meta['basis']['attribution']};
the licence text is `hwks_lab/cohorts/data/LICENSE-ICT-FaceKit.txt`); no person's scan is in
it. Regenerate it from the folder above this one with (the same bytes on one machine; on
another, vertex positions may differ by one step of their 1e-4 mm rounding):

```bash
{meta['command']}
```

- {meta['subjects']} subjects (groups F/M), seed {meta['seed']}, skull-face relationship
  `{meta['relationship']}` (rho = {meta['rho']}: the face's identity and shape coefficients are
  `rho * skull + sqrt(1 - rho^2) * independent`; 0 means independent skulls and faces).
- Faces: the face of an ICT head ({meta['basis']['identity_modes']} identity modes) with the
  shape modes: {ft['vertices']} vertices, {ft['faces']} faces, {ft['components']} component,
  {ft['boundary_loops']} boundary loops (outline, eyes, mouth).
- Skulls: the head moved inward by a soft-tissue depth field that varies by region (mean
  depths in mm at landmarks: {depths}; see hwks_lab.cohorts.samples_head for the sources),
  with the shape modes: {st['vertices']} vertices, {st['faces']} faces,
  {st['components']} component, {st['boundary_loops']} boundary loops (orbits, nasal aperture,
  foramen magnum).
- All skulls share one topology, and so do all faces: vertex i is the same point in every
  subject (ground-truth correspondence).
- Groups: M skulls are larger, with a more sloping forehead and a stronger jaw (shifts of
  the skull coefficients, in standard deviations: {_effects(meta['group_effect_sd'])}); the
  faces inherit the group effect only through rho.
- Expressions {', '.join(meta['expressions'])} (ICT blendshapes) for the first {n_expr}
  subjects, as extra rows of `manifest.csv` (column `expression`; the other rows say
  `neutral`).
- Units: mm; axes x = side, y = up, z = front; the origin is the skull's centre.

`manifest.csv` columns: `subject, group, skull, face, expression, frame` (paths relative to
it; `frame` is `shared`: each skull and face come from one head, in one frame).
`cohort.json` holds every parameter, each subject's coefficients and tissue depths.
{_coupling_readme(meta)}"""


def _coupling_readme(meta: dict) -> str:
    if "coupling" not in meta:
        return ""
    return (f"`coupling.json`: planted coupling: only the `{meta['coupling']}` region of the "
            "face follows the skull; elsewhere skull and face are independent. It lists the\n"
            "region's skull and face vertex indices.\n")
