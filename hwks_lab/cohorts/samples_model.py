"""The model of the synthetic sample cohorts (:func:`make_cohort`): shape modes over the
directions from the skull's centre, the topologies every subject shares, and the subjects.

The model is described in :mod:`hwks_lab.cohorts.samples`, which writes a cohort to a folder.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .._checks import check_int
from ..mesh.shapes import icosphere
from . import samples_head as sh
from .sample_regions import check_region, fibonacci_sphere, region_mask
from .sample_regions import unit as _unit
from .samples_head import TISSUE_MODES
from .samples_remesh import resample_operator

RELATIONSHIPS = {"strong": 0.9, "none": 0.0}
EXPRESSIONS = ("smile", "jaw_open")
ROUND_MM = 4  # decimals kept in the written coordinates

#: (name, standard deviation of the log-radius change) of the shape modes, on skull and face.
#: Width is small: one mode at a time (300 eigenpairs, ground-truth maps, 8 subjects, seed 0, at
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
        A region of :data:`hwks_lab.cohorts.sample_regions.REGIONS`: only there does the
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
