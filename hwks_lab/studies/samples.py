"""Synthetic craniofacial cohorts with a known skull-face relationship (``data_samples/``).

Every subject has a skull and a face, each in one topology shared by the whole cohort
(vertex ``i`` is the same anatomical point in every subject: ground-truth correspondence).

Model
-----
Units: millimetres; axes: ``x`` to the subject's side, ``y`` up, ``z`` to the front; the
origin is the skull's centre (:data:`hwks_lab.studies.samples_head.CENTRE` of the head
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
  :data:`hwks_lab.studies.sample_regions.REGIONS`): the coefficients (shape and identity)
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

The same arguments give the same bytes (coordinates are rounded to 1e-4 mm before they are
stored as float32, so the last-bit differences of math libraries do not show).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from .. import _json as strict_json
from .._atomic import write_text
from ..mesh.ct import make_readable
from ..mesh.io import write_ply
from . import samples_head as sh
from .sample_regions import check_region, region_mask
from .sample_regions import unit as _unit
from .samples_head import TISSUE_MODES

GENERATOR = "hwks_lab.studies.samples"
FORMAT = 2
RELATIONSHIPS = {"strong": 0.9, "none": 0.0}
EXPRESSIONS = ("smile", "jaw_open")
ROUND_MM = 4  # decimals kept in the written coordinates

#: (name, standard deviation of the log-radius change) of the shape modes, on skull and face.
#: Width is small: one mode at a time (k = 300, ground-truth maps, 8 subjects, seed 0, at
#: 0.075) it moved the faces' mean HWKS distance 4 times as much as the skulls' (0.030
#: against 0.007), while midface and jaw move the skulls' twice as much as the faces'
#: (0.045 / 0.023, 0.048 / 0.023). With width 0.075 and cheek bones 0.09, 8-subject strong
#: cohorts (seeds 0-9, the same maps and k) gave a mean skull-face Mantel r of 0.61; with
#: these, 0.67 (p < 0.05 on 9 of 10 seeds either way).
SKULL_MODES = (
    ("size", 0.0525), ("width", 0.0225), ("height", 0.0375), ("length", 0.03),
    ("forehead_slope", 0.042), ("midface", 0.09), ("jaw", 0.105), ("cheekbones", 0.045),
    ("occiput", 0.075), ("asymmetry", 0.018),
)
#: shift of the skull coefficients between the groups, in standard deviations (M - F)
GROUP_EFFECT = {"size": 1.2, "forehead_slope": -0.8, "jaw": 1.0}
GROUPS = ("F", "M")
#: standard deviation of the ICT identity coefficients (the model's own spread is 1)
IDENTITY_SD = 0.3


@dataclass
class Cohort:
    """A generated cohort in memory (coordinates rounded as written)."""

    subjects: list[str]
    groups: list[str]
    skull_faces: np.ndarray
    face_faces: np.ndarray
    skulls: np.ndarray            # (n, n_skull_vertices, 3)
    faces: np.ndarray             # (n, n_face_vertices, 3), neutral expression
    expressions: dict = field(default_factory=dict)   # (subject index, name) -> (V, 3)
    skull_coefficients: np.ndarray | None = None      # (n, modes), in standard deviations
    face_coefficients: np.ndarray | None = None
    tissue_coefficients: np.ndarray | None = None
    skull_identity: np.ndarray | None = None          # (n, identity modes)
    face_identity: np.ndarray | None = None
    tissue_depths: dict = field(default_factory=dict)  # site -> (n,) depth in mm
    face_landmarks: dict = field(default_factory=dict)  # site -> face vertex index
    coupling: dict | None = None   # skull_mask, face_mask, skull_own, face_own
    params: dict = field(default_factory=dict)


def relationship_rho(relationship) -> float:
    """``"strong"`` -> 0.9, ``"none"`` -> 0.0, a number (or numeric string) in [0, 1] -> itself."""
    if isinstance(relationship, str) and relationship.strip().lower() in RELATIONSHIPS:
        return RELATIONSHIPS[relationship.strip().lower()]
    try:
        rho = float(relationship)
    except (TypeError, ValueError):
        raise ValueError(f"relationship must be 'strong', 'none' or a number in [0, 1], "
                         f"got {relationship!r}") from None
    if not 0.0 <= rho <= 1.0:
        raise ValueError(f"relationship strength must lie in [0, 1], got {rho}")
    return rho




# ---------------------------------------------------------------------------------------
# shape modes: smooth fields over the directions from the skull's centre
# ---------------------------------------------------------------------------------------
def _bump(d, centre, width):
    """Gaussian of the angle between the directions ``d`` and ``centre``."""
    c = _unit(centre)
    ang = np.arccos(np.clip(d @ c, -1.0, 1.0))
    return np.exp(-0.5 * (ang / width) ** 2)


def _mode_basis(d) -> np.ndarray:
    """(n, len(SKULL_MODES)) smooth basis functions of the log radius."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    front = np.clip(z, 0, None)
    cols = {
        "size": np.ones(len(d)),
        "width": x ** 2 - 1.0 / 3.0,
        "height": y ** 2 - 1.0 / 3.0,
        "length": z ** 2 - 1.0 / 3.0,
        "forehead_slope": y * z * (y > -0.2),
        "midface": _bump(d, (0, -0.35, 0.94), 0.35),
        "jaw": _bump(d, (0, -0.80, 0.60), 0.35),
        "cheekbones": (_bump(d, (0.62, -0.22, 0.75), 0.25) + _bump(d, (-0.62, -0.22, 0.75), 0.25)),
        "occiput": _bump(d, (0, 0.1, -1.0), 0.5),
        "asymmetry": x * front,
    }
    return np.stack([cols[name] for name, _ in SKULL_MODES], axis=1)


def _scale_radially(points, coefficients):
    """``points`` (head-basis frame) moved along their direction from the centre by the
    shape modes: ``coefficients`` is one vector (modes,) or one per point (n, modes)."""
    rel = points - sh.CENTRE
    sd = np.array([s for _, s in SKULL_MODES])
    c = np.asarray(coefficients, dtype=np.float64)
    basis = _mode_basis(_unit(rel))
    log_r = basis @ (sd * c) if c.ndim == 1 else (basis * (sd * c)).sum(axis=1)
    return sh.CENTRE + rel * np.exp(log_r)[:, None]


def _blend(mask, shared, own):
    """Per-point coefficients (n, k): ``m * shared + (1 - m) * own``; ``shared`` itself
    without a mask."""
    if mask is None:
        return shared
    return mask[:, None] * shared[None, :] + (1.0 - mask[:, None]) * own[None, :]


# ---------------------------------------------------------------------------------------
# what every subject shares: topologies, fixed fields and operators
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Layout:
    basis: object
    support: np.ndarray         # head points that carry the skull
    fields: np.ndarray          # tissue-depth fields over the head points
    directions: np.ndarray      # the skull's sphere of directions (before the openings)
    sphere_graph: tuple         # its Laplacian and neighbour mean (sh.sphere_graph)
    kept: np.ndarray            # directions left once the openings are cut
    skull_faces: np.ndarray
    base_r: np.ndarray          # radius of the cranial base along each direction
    face_op: sp.csr_matrix      # (face vertices, basis face vertices): crop and resampling
    face_faces: np.ndarray
    head_faces: np.ndarray      # face and back triangles, indexing the head points
    head_mask: np.ndarray | None    # coupling mask over the head points
    skull_mask: np.ndarray | None   # over the skull's vertices
    face_mask: np.ndarray | None    # over the basis face vertices


def _skull_template(basis, vertices: int | None):
    """(sphere directions, sphere faces, kept directions, skull faces).

    ``vertices=None``: an icosphere of level 4 (the default cohort); otherwise a Fibonacci
    sphere sized so that about ``vertices`` remain once the openings are cut (two
    corrections of the point count for the fraction the openings remove).
    """
    from ..mesh.shapes import icosphere
    from .sample_regions import fibonacci_sphere

    holes = sh.openings(basis)
    if vertices is None:
        s = icosphere(4)
        d, f = _unit(np.asarray(s.vertices)), np.asarray(s.faces, dtype=np.int64)
        kept, faces = sh.keep_faces(len(d), f, sh.outside_openings(d, holes))
        return d, f, kept, faces
    n = vertices
    for _ in range(3):
        d, f = fibonacci_sphere(n)
        kept, faces = sh.keep_faces(len(d), f, sh.outside_openings(d, holes))
        if abs(len(kept) / vertices - 1) <= SIZE_TOLERANCE / 2:
            break
        n = int(round(n * vertices / len(kept)))
    return d, f, kept, faces


def _face_template(basis, vertices: int | None):
    """(sparse operator from the basis face vertices to the cohort's face vertices, faces)."""
    from .samples_remesh import resample_operator

    on_face, faces = sh.face_crop(basis)
    op = sp.csr_matrix((np.ones(len(on_face)), (np.arange(len(on_face)), on_face)),
                       shape=(len(on_face), len(basis.face_mean)))
    if vertices is None:
        return op, faces
    crop = op @ basis.face_mean
    target = vertices
    for _ in range(3):
        W, new_faces = resample_operator(crop, faces, target)
        if abs(W.shape[0] / vertices - 1) <= SIZE_TOLERANCE / 2:
            break
        target = int(round(target * vertices / W.shape[0]))
    return (W @ op).tocsr(), new_faces


def _layout(face_vertices, skull_vertices, coupling) -> _Layout:
    basis = sh.load_basis()
    head = basis.head_mean
    d, sphere_f, kept, skull_faces = _skull_template(basis, skull_vertices)
    face_op, face_faces = _face_template(basis, face_vertices)
    masks = (None, None, None)
    if coupling is not None:
        head_mask = region_mask(_unit(head - sh.CENTRE), coupling)
        masks = (head_mask, region_mask(d[kept], coupling), head_mask[:len(basis.face_mean)])
    return _Layout(basis, sh.skull_support(basis), sh.tissue_fields(basis), d,
                   sh.sphere_graph(sphere_f, len(d)), kept,
                   skull_faces, sh.base_radius(basis, d), face_op, face_faces,
                   np.concatenate([basis.face_faces, basis.back_faces + len(basis.face_mean)]),
                   *masks)


def _head(basis, alpha):
    """(face points, back points) of the head with identity coefficients ``alpha``: one
    vector (K,) or one per head point (n, K)."""
    nf = len(basis.face_mean)
    a = np.asarray(alpha, dtype=np.float64)
    p = basis.head_mean + (np.tensordot(a, basis.head_identity, axes=1) if a.ndim == 1
                           else np.einsum("nk,knj->nj", a, basis.head_identity))
    return p[:nf], p[nf:]


def _subject(L: _Layout, a_skull, c_skull, a_face, c_face, tissue, expressions):
    """(skull (Vs, 3), face (Vf, 3), {expression: face}, depth per head point), in the
    cohort's frame (origin at the centre); coefficients per point or one vector each."""
    b = L.basis
    fs, bs = _head(b, a_skull)
    normals = np.concatenate([sh.outward_normals(fs, b.face_faces),
                              sh.outward_normals(bs, b.back_faces)])
    depth = sh.tissue_depth(L.fields, tissue)
    r = sh.skull_radius(np.concatenate([fs, bs]), normals, L.head_faces, depth, L.support,
                        L.directions, L.sphere_graph, L.base_r)
    skull = _scale_radially(sh.CENTRE + L.directions[L.kept] * r[L.kept, None], c_skull)
    face = _scale_radially(_head(b, a_face)[0], c_face)
    expr = {name: L.face_op @ (face + sh.expression_delta(b, name)) for name in expressions}
    rnd = lambda x: np.round(x - sh.CENTRE, ROUND_MM)   # noqa: E731
    return rnd(skull), rnd(L.face_op @ face), {k: rnd(v) for k, v in expr.items()}, depth


def subject_ids(n: int) -> list[str]:
    width = max(2, len(str(n)))
    return [f"S{i + 1:0{width}d}" for i in range(n)]


#: limits of ``--skull-vertices`` / ``--face-vertices``; the sizes reached lie within
#: :data:`SIZE_TOLERANCE` (relative) of the number asked for
MIN_VERTICES, MAX_VERTICES = 1200, 500_000
SIZE_TOLERANCE = 0.03


def check_options(subjects=8, seed=0, relationship="strong", expression_subjects=2,
                  coupling=None, face_vertices=None, skull_vertices=None) -> dict:
    """Every option of :func:`make_cohort` checked (an error naming the first bad one).

    Returns the normalised values: ``subjects``, ``seed``, ``rho``, ``expression_subjects``,
    ``coupling`` (a region name or None), ``face_vertices``, ``skull_vertices`` (None: the
    default topology).
    """
    from .._checks import check_int

    subjects = check_int(subjects, "--subjects", minimum=2, hint="a cohort needs two or more")
    check_int(seed, "--seed", minimum=0)
    rho = relationship_rho(relationship)
    # refused, not clamped: a cohort silently unlike the one asked for is a wrong result
    expression_subjects = check_int(expression_subjects, "--expression-subjects", minimum=0,
                                    maximum=subjects, hint=f"of the {subjects} subjects")
    sizes = {}
    for option, v in (("--face-vertices", face_vertices), ("--skull-vertices", skull_vertices)):
        sizes[option] = None if v is None else check_int(v, option, MIN_VERTICES, MAX_VERTICES)
    return {"subjects": subjects, "seed": int(seed), "rho": rho,
            "expression_subjects": expression_subjects,
            "coupling": None if coupling is None else check_region(coupling),
            "face_vertices": sizes["--face-vertices"], "skull_vertices": sizes["--skull-vertices"]}




def make_cohort(subjects: int = 8, seed: int = 0, relationship="strong",
                expression_subjects: int = 2, coupling: str | None = None,
                face_vertices: int | None = None, skull_vertices: int | None = None,
                progress: bool = False) -> Cohort:
    """Generate a cohort in memory (see the module docstring for the model).

    Parameters
    ----------
    coupling : str, optional
        A region of :data:`hwks_lab.studies.sample_regions.REGIONS`: only there does the
        face follow the skull (with the cohort's rho); elsewhere skull and face take their
        own independent coefficients (per-point blend through the region's smooth mask).
    face_vertices, skull_vertices : int, optional
        About this many vertices (within :data:`SIZE_TOLERANCE`) per face / skull; None:
        the default topologies.
    progress : bool
        A progress bar over the subjects.
    """
    from tqdm.auto import tqdm

    o = check_options(subjects, seed, relationship, expression_subjects, coupling,
                      face_vertices, skull_vertices)
    n, rho, n_expr = o["subjects"], o["rho"], o["expression_subjects"]
    L = _layout(o["face_vertices"], o["skull_vertices"], o["coupling"])
    K, M = L.basis.n_identity, len(SKULL_MODES)
    rng = np.random.default_rng(seed)
    groups = np.array(list(GROUPS) * ((n + 1) // 2))[:n]
    groups = groups[rng.permutation(n)]
    z_skull, z_face = rng.standard_normal((2, n, M))
    z_tissue = rng.standard_normal((n, len(TISSUE_MODES)))
    a_skull, a_e = IDENTITY_SD * rng.standard_normal((2, n, K))
    shift = np.array([GROUP_EFFECT.get(m, 0.0) for m, _ in SKULL_MODES])
    sign = np.where(groups == "M", 0.5, -0.5)[:, None]
    q = np.sqrt(1.0 - rho ** 2)
    c_skull = z_skull + sign * shift
    c_face, a_face = rho * c_skull + q * z_face, rho * a_skull + q * a_e
    own = None
    if o["coupling"] is not None:
        # drawn after everything else: the cohort without coupling keeps its numbers
        own = {"skull": rng.standard_normal((n, M)) + sign * shift,
               "face": rng.standard_normal((n, M)),
               "skull_identity": IDENTITY_SD * rng.standard_normal((n, K)),
               "face_identity": IDENTITY_SD * rng.standard_normal((n, K))}
    sites = sh.site_vertices(L.basis)
    skulls, faces, expressions, depths = [], [], {}, []
    for i in tqdm(range(n), desc="samples: subjects", unit="subject", disable=not progress):
        if own is None:
            coefficients = (a_skull[i], c_skull[i], a_face[i], c_face[i])
        else:
            coefficients = (_blend(L.head_mask, a_skull[i], own["skull_identity"][i]),
                            _blend(L.skull_mask, c_skull[i], own["skull"][i]),
                            _blend(L.head_mask, a_face[i], own["face_identity"][i]),
                            _blend(L.face_mask, c_face[i], own["face"][i]))
        s, f, e, depth = _subject(L, *coefficients, z_tissue[i],
                                  EXPRESSIONS if i < n_expr else ())
        skulls.append(s)
        faces.append(f)
        expressions.update({(i, k): v for k, v in e.items()})
        depths.append([depth[v] for v in sites.values()])
    depths = np.array(depths)
    params = {
        "seed": int(seed), "subjects": n, "relationship": _relationship_label(relationship),
        "rho": rho, "expression_subjects": n_expr,
    }
    # only when asked for: the default cohort.json does not name them
    params.update({k: o[k] for k in ("coupling", "face_vertices", "skull_vertices")
                   if o[k] is not None})
    cohort = Cohort(subjects=subject_ids(n), groups=[str(g) for g in groups],
                    skull_faces=L.skull_faces, face_faces=L.face_faces, skulls=np.stack(skulls),
                    faces=np.stack(faces), expressions=expressions,
                    skull_coefficients=c_skull, face_coefficients=c_face,
                    tissue_coefficients=z_tissue, skull_identity=a_skull, face_identity=a_face,
                    tissue_depths={k: depths[:, j] for j, k in enumerate(sites)},
                    face_landmarks=_face_landmarks(L, sites), params=params)
    if own is not None:
        cohort.coupling = {"skull_mask": L.skull_mask, "face_mask": L.face_op @ L.face_mask,
                           "skull_own": own["skull"], "face_own": own["face"]}
    return cohort


def _face_landmarks(L: _Layout, sites: dict) -> dict:
    """Tissue-depth site -> the cohort face's vertex nearest it on the mean face."""
    b = L.basis
    fine = L.face_op @ b.face_mean
    return {k: int(np.argmin(((fine - b.face_mean[v]) ** 2).sum(1))) for k, v in sites.items()}


def _relationship_label(relationship) -> str:
    if isinstance(relationship, str) and relationship.strip().lower() in RELATIONSHIPS:
        return relationship.strip().lower()
    return repr(relationship_rho(relationship))


def rms_distances(shapes: np.ndarray) -> np.ndarray:
    """(n, n) per-vertex RMS distances between shapes of one topology (n, V, 3)."""
    x = np.asarray(shapes, dtype=np.float64).reshape(len(shapes), -1)
    sq = (x ** 2).sum(1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2 * x @ x.T, 0.0)
    np.fill_diagonal(d2, 0.0)
    return np.sqrt(d2 / shapes.shape[1])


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
    from ..outdir import prepare_out, run_record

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
    from .sample_regions import FADE, REGIONS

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
    from ..mesh.topology import topology_summary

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
the licence text is `hwks_lab/studies/data/LICENSE-ICT-FaceKit.txt`); no person's scan is in
it. Regenerate it, byte for byte, from the folder above this one with:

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
  depths in mm at landmarks: {depths}; see hwks_lab.studies.samples_head for the sources),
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
