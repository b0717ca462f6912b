"""Heads, soft-tissue depths and skulls of the sample cohort, from the committed ICT basis.

The basis (``data/ict_head_basis.npz``, see :mod:`.samples_derive`) is a decimated ICT
FaceKit head in two parts, the face (the cohort's face meshes) and the rest of the head
(points of the vault), each with identity modes and expression blendshapes. A head is
``mean + sum_k alpha_k identity_k (+ expression)`` in millimetres (x = side, y = up,
z = front).

Soft-tissue depth
-----------------
The skull lies under the head at a depth that varies by region as forensic facial
soft-tissue depth tables report it. :data:`TISSUE_DEPTHS` holds the figures used: adult
means in mm at craniometric landmarks, rounded to 0.5 mm, meant to be of the size reported
in the pooled adult tables of Stephan & Simpson (2008), "Facial soft tissue depths in
craniofacial identification (part I): an analytical review of the published adult data",
J Forensic Sci 53(6):1257-1272, doi:10.1111/j.1556-4029.2008.00852.x (the "T-Table", later
updated in Stephan's "The application of the central limit theorem and the law of large
numbers to facial soft tissue depths: T-Table robustness and trends since 2008", J Forensic
Sci; year and pages not checked), and in the ultrasound series of De Greef et al. (2006),
"Large-scale in-vivo Caucasian facial soft tissue thickness database for craniofacial
reconstruction", Forensic Sci Int 159:S126-S146 (967 adults, 52 landmarks). The references
(authors, titles, journals, the volumes and pages above) were checked against PubMed's
record of the first and KU Leuven's repository record of the last; the figures were not
(glabella ~5.5, nasion ~6.5, rhinion ~3, mid-philtrum ~11.5, labrale superius/inferius
~12-13, pogonion ~11, menton ~7.5, supra-M2 ~22, mid-masseter ~17). **Not verified**: the
figures were written from memory and could not be checked against the tables themselves
(their text was not available; check them landmark by landmark against the tables above).
They serve a synthetic cohort only, never casework; the vault (scalp) takes 5.5 mm and the
temporal region 9 mm, also unverified. The depth field is
Shepard interpolation of these values over the mean head (exact at each landmark), scaled
per subject by the tissue modes (:data:`TISSUE_MODES`), which never depend on the skull.

Skull
-----
Each vertex of the head is moved inward along its normal by the depth; ears, the lower
(cartilaginous) nose and the neck are left out. The skull is a radial surface over the
directions from :data:`CENTRE` (an icosphere, or a Fibonacci sphere for other sizes): its
radius is where a ray towards the centre first meets the offset head
(:func:`skull_radius`), filled harmonically where no ray meets it, capped by a sloping
cranial base and smoothed; then the shape modes (``SKULL_MODES`` of :mod:`.samples`)
multiply it. Openings (two orbits, the nasal aperture,
the foramen magnum) are cut around directions taken from the mean head's landmarks: one
manifold component with four boundary loops, one topology for the whole cohort.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..geometry import outward_vertex_normals

BASIS_PATH = Path(__file__).with_name("data") / "ict_head_basis.npz"
#: the skull's centre in the basis frame (mm): inside the cranium, behind the eyes; the
#: origin of the sample cohort's coordinates
CENTRE = np.array([0.0, 25.0, 5.0])

#: (name, 68-point landmark indices whose mean is the site, offset in mm, depth in mm)
TISSUE_DEPTHS = (
    ("glabella", (21, 22), (0, 6, 0), 5.5),
    ("nasion", (27,), (0, 0, 0), 6.5),
    ("rhinion", (28,), (0, 0, 0), 3.0),
    ("supraorbital_r", (19,), (0, 0, 0), 6.0),
    ("supraorbital_l", (24,), (0, 0, 0), 6.0),
    ("infraorbital_r", (40, 41), (0, -12, 0), 6.0),
    ("infraorbital_l", (46, 47), (0, -12, 0), 6.0),
    ("zygomatic_r", (36,), (-4, -20, 0), 7.5),
    ("zygomatic_l", (45,), (4, -20, 0), 7.5),
    ("mid_philtrum", (33, 51), (0, 0, 0), 11.5),
    ("labrale_superius", (51,), (0, 0, 0), 12.0),
    ("labrale_inferius", (57,), (0, 0, 0), 13.0),
    ("mentolabial_sulcus", (57, 57, 8), (0, 0, 0), 10.5),
    ("pogonion", (57, 8, 8, 8), (0, 0, 0), 11.0),
    ("menton", (8,), (0, 0, 0), 7.5),
    ("supra_m2_r", (48, 3), (0, 0, 0), 22.0),
    ("supra_m2_l", (54, 13), (0, 0, 0), 22.0),
    ("mid_masseter_r", (2,), (0, 0, 0), 17.0),
    ("mid_masseter_l", (14,), (0, 0, 0), 17.0),
    ("gonion_r", (4,), (0, 0, 0), 12.0),
    ("gonion_l", (12,), (0, 0, 0), 12.0),
    ("mid_mandible_r", (6,), (0, 0, 0), 10.0),
    ("mid_mandible_l", (10,), (0, 0, 0), 10.0),
)
VAULT_DEPTH = 5.5       # scalp over the vault
TEMPORAL_DEPTH = 9.0    # temporalis muscle and fascia
# (name, standard deviation): relative change of the whole depth field, added mm on the
# cheeks (supra-M2, masseter), relative change on the lips
TISSUE_MODES = (("overall", 0.12), ("cheeks", 2.5), ("lips", 0.12))

SMOOTHING = 1          # rounds of Laplacian smoothing of the skull's log radius
# ICT blendshape weights of the cohort's expressions (smile: both mouthSmile shapes; jaw_open:
# jawOpen). A mild smile (mouth corners move ~5 mm) and a slightly open mouth (~8 mm at the
# chin): at full weight (15 and 25 mm) an expression row's HWKS distance to its own neutral
# face was 3-6 times the median distance between two subjects' faces, and it hid the
# skull-face relationship of a strong cohort.
EXPRESSION_WEIGHTS = {"smile": 0.3, "jaw_open": 0.18}


@dataclass(frozen=True)
class Basis:
    """The committed head basis (arrays in mm, float64)."""

    face_mean: np.ndarray          # (nf, 3)
    face_faces: np.ndarray         # (mf, 3)
    face_identity: np.ndarray      # (K, nf, 3)
    face_expression: np.ndarray    # (E, nf, 3)
    back_mean: np.ndarray          # (nb, 3)
    back_faces: np.ndarray
    back_identity: np.ndarray
    expression_names: tuple
    landmarks: np.ndarray          # (68,) face vertex indices
    attribution: str

    @property
    def n_identity(self) -> int:
        return len(self.face_identity)

    @functools.cached_property
    def head_mean(self) -> np.ndarray:
        """(nf + nb, 3): the face points, then the back points."""
        return np.concatenate([self.face_mean, self.back_mean])

    @functools.cached_property
    def head_identity(self) -> np.ndarray:
        """(K, nf + nb, 3): the identity modes over :attr:`head_mean`'s points."""
        return np.concatenate([self.face_identity, self.back_identity], axis=1)


@functools.lru_cache(maxsize=1)
def load_basis() -> Basis:
    """Read :data:`BASIS_PATH` (shipped with the package)."""
    z = np.load(BASIS_PATH)
    f64 = {k: z[k].astype(np.float64) for k in ("face_mean", "face_identity", "face_expression",
                                                  "back_mean", "back_identity")}
    return Basis(face_faces=z["face_faces"].astype(np.int64),
                 back_faces=z["back_faces"].astype(np.int64),
                 expression_names=tuple(str(s) for s in z["expression_names"]),
                 landmarks=z["face_landmarks"].astype(np.int64),
                 attribution=str(z["attribution"]), **f64)


def expression_delta(basis: Basis, name: str) -> np.ndarray:
    """(nf, 3) face displacement of one of the cohort's expressions."""
    e = {n: basis.face_expression[i] for i, n in enumerate(basis.expression_names)}
    w = EXPRESSION_WEIGHTS
    if name == "smile":
        return w["smile"] * (e["mouthSmile_L"] + e["mouthSmile_R"])
    if name == "jaw_open":
        return w["jaw_open"] * e["jawOpen"]
    raise ValueError(f"unknown expression {name!r}")


# ---------------------------------------------------------------------------------------
# fixed fields on the mean head
# ---------------------------------------------------------------------------------------
def outward_normals(v, f):
    """Unit area-weighted vertex normals of ``(v, f)``, turned to point away from
    :data:`CENTRE` on the whole."""
    return outward_vertex_normals(v, f, CENTRE)


def landmark_sites(basis: Basis) -> dict:
    """Name -> (3,) site of each :data:`TISSUE_DEPTHS` entry on the mean face."""
    lm = basis.face_mean[basis.landmarks]
    return {name: lm[list(idx)].mean(axis=0) + np.asarray(off, float)
            for name, idx, off, _ in TISSUE_DEPTHS}


def site_vertices(basis: Basis) -> dict:
    """Name -> the face vertex nearest each tissue-depth site."""
    fm = basis.face_mean
    return {k: int(np.argmin(((fm - p) ** 2).sum(1))) for k, p in landmark_sites(basis).items()}


def skull_support(basis: Basis) -> np.ndarray:
    """Mask of the head points that carry the skull: no ears, lower nose, neck."""
    p = basis.head_mean
    lm = basis.face_mean[basis.landmarks]
    z = p[:, 2]
    nose = np.zeros(len(p), bool)
    for i in (30, 31, 32, 33, 34, 35):
        nose |= np.linalg.norm(p - lm[i], axis=1) < 14.0
    nose &= z > lm[[31, 35], 2].mean() - 6.0
    return ~(ear_mask(basis, p) | nose | neck_mask(basis, p))


def ear_mask(basis: Basis, p) -> np.ndarray:
    """Points of ``p`` on the outer ears (beyond the jaw contour's top, at ear height)."""
    lm = basis.face_mean[basis.landmarks]
    x, y, z = p.T
    return (np.abs(x) > 0.92 * np.abs(lm[[0, 16], 0]).mean()) & (y > -40) & (y < 75) & (z < 45)


def neck_mask(basis: Basis, p, below: float = 14.0) -> np.ndarray:
    """Points of ``p`` below the jaw line (``below`` mm under the menton at the front and
    under the gonion behind it; at the back, below the gonion's height)."""
    lm = basis.face_mean[basis.landmarks]
    y, z = p[:, 1], p[:, 2]
    z_me, y_me = lm[8, 2], lm[8, 1]
    t = np.clip((z_me - z) / (z_me - lm[4, 2] + 1e-9), 0.0, 1.0)
    jaw_line = (y_me - below) + t * (lm[4, 1] - y_me)
    back = z < lm[4, 2] - 20.0
    return (y < jaw_line) & ~back | back & (y < lm[4, 1] - 5.0)


def face_crop(basis: Basis) -> tuple[np.ndarray, np.ndarray]:
    """(kept basis face vertices, faces) of the cohort's face: the basis face without the
    neck (the skull has nothing under it, and its shape would dominate the face's descriptor
    distances: with the neck, a strong cohort's skull-face Mantel r fell from 0.45 to 0.25)."""
    p = basis.face_mean
    lm = p[basis.landmarks]
    # behind the jaw angle the face ends at the gonion's height (no strip under the ear)
    behind = (p[:, 2] < lm[4, 2] - 5.0) & (p[:, 1] < lm[3, 1] - 10.0)
    keep = ~(neck_mask(basis, p, below=10.0) | behind)
    return keep_faces(len(basis.face_mean), basis.face_faces, keep)


def tissue_fields(basis: Basis) -> np.ndarray:
    """(3, n_head_points) depth components on the mean head: base depth (mm), cheek mask,
    lip mask (Shepard interpolation of :data:`TISSUE_DEPTHS`, exact at the sites)."""
    p = basis.head_mean
    sites = landmark_sites(basis)
    names = [n for n, *_ in TISSUE_DEPTHS]
    pts = [sites[n] for n in names]
    vals = [d for *_, d in TISSUE_DEPTHS]
    # vault and temporal control points, fixed relative to the mean head
    top = p[np.argmax(p[:, 1])]
    back = p[np.argmin(p[:, 2] + 1e3 * (p[:, 1] < 20))]
    for q in (top, back, 0.5 * (top + back) + [0, 20, 0], top + [0, -25, 75]):
        pts.append(q)
        vals.append(VAULT_DEPTH)
    for s in (-1, 1):
        pts.append(np.array([s * 70.0, 55.0, 40.0]))
        vals.append(TEMPORAL_DEPTH)
    pts, vals = np.array(pts), np.array(vals)
    d2 = ((p[:, None, :] - pts[None]) ** 2).sum(-1)              # (n, sites)
    w = 1.0 / (d2 ** 1.5 + 1e-9)
    base = (w * vals).sum(1) / w.sum(1)

    def near(keys, r):
        m = np.zeros(len(p))
        for k in keys:
            m = np.maximum(m, np.exp(-0.5 * ((p - sites[k]) ** 2).sum(1) / r ** 2))
        return m

    cheeks = near(["supra_m2_r", "supra_m2_l", "mid_masseter_r", "mid_masseter_l"], 15.0)
    lips = near(["labrale_superius", "labrale_inferius", "mid_philtrum"], 9.0)
    return np.stack([base, cheeks, lips])


def tissue_depth(fields: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Depth (mm) per head point for tissue coefficients ``t`` (standard deviations)."""
    sd = np.array([s for _, s in TISSUE_MODES])
    overall, cheeks, lips = t * sd
    base, cheek_m, lip_m = fields
    return np.maximum(base * (1 + overall) + cheeks * cheek_m + base * lips * lip_m, 1.0)


# ---------------------------------------------------------------------------------------
# the skull's directions and openings
# ---------------------------------------------------------------------------------------
def openings(basis: Basis) -> tuple:
    """(name, centre direction, angular semi-axes (across, up) in radians) of the skull's
    openings, from the mean head's landmarks."""
    lm = basis.face_mean[basis.landmarks]

    def ang(p, width, height):
        r = np.linalg.norm(p - CENTRE)
        return (p - CENTRE) / r, (np.arctan(0.5 * width / r), np.arctan(0.5 * height / r))

    eye_r, eye_l = lm[36:42].mean(0), lm[42:48].mean(0)
    aperture = 0.5 * (lm[29] + lm[33]) - [0, 2, 14]
    out = [("orbit_right", *ang(eye_r - [0, 0, 10], 38.0, 33.0)),
           ("orbit_left", *ang(eye_l - [0, 0, 10], 38.0, 33.0)),
           ("nasal_aperture", *ang(aperture, 24.0, 30.0))]
    fm = np.array([0.0, lm[4, 1] - 10.0, -5.0])
    out.append(("foramen_magnum", *ang(fm, 32.0, 36.0)))
    return tuple(out)


def outside_openings(d, holes) -> np.ndarray:
    """Mask of the unit directions ``d`` outside every opening of :func:`openings`."""
    from .sample_regions import cap_radius

    keep = np.ones(len(d), dtype=bool)
    for _, centre, semi in holes:
        q, front = cap_radius(d, centre, semi)
        keep &= ~(front & (q <= 1.0))
    return keep


def keep_faces(n_vertices, faces, keep_vertex):
    """Faces whose three vertices are kept, made vertex-manifold, largest component,
    reindexed: ``(kept vertex indices, new faces)``."""
    from ..mesh.topology import edges_with_counts, face_components

    f = faces[keep_vertex[faces].all(axis=1)]
    while True:
        edges, counts, _ = edges_with_counts(f)
        per_vertex = np.bincount(edges[counts == 1].ravel(), minlength=n_vertices)
        bad = per_vertex > 2  # bow-tie vertices: two boundary fans meet
        if not bad.any():
            break
        f = f[~bad[f].any(axis=1)]
    n_comp, labels = face_components(n_vertices, f)
    if n_comp > 1:
        f = f[labels == np.argmax(np.bincount(labels))]
    used = np.zeros(n_vertices, dtype=bool)
    used[f.ravel()] = True
    new = np.full(n_vertices, -1, dtype=np.int64)
    new[used] = np.arange(int(used.sum()))
    return np.flatnonzero(used), new[f]


def base_radius(basis: Basis, d):
    """Distance from CENTRE along ``d`` to the sloping cranial base (inf where it never
    meets it): a plane through the chin's underside and the back of the skull base."""
    lm = basis.face_mean[basis.landmarks]
    (y1, z1), (y2, z2) = (lm[8, 1] + 2.0, lm[8, 2] - 25.0), (lm[4, 1] + 15.0, -60.0)
    b = (y1 - y2) / (z1 - z2)
    a = y1 - b * z1
    num = a + b * CENTRE[2] - CENTRE[1]            # < 0: the centre lies above the plane
    den = d[:, 1] - b * d[:, 2]
    with np.errstate(divide="ignore"):
        r = np.where(den < -1e-6, num / den, np.inf)
    return r


def sphere_graph(sphere_faces, n: int) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """(graph Laplacian, neighbour-mean operator) over the edges of a sphere of ``n``
    directions: built once per cohort for :func:`skull_radius`."""
    e = np.concatenate([sphere_faces[:, [0, 1]], sphere_faces[:, [1, 2]], sphere_faces[:, [2, 0]]])
    A = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    A = ((A + A.T) > 0).astype(float).tocsr()
    deg = np.asarray(A.sum(1)).ravel()
    return (sp.diags(deg) - A).tocsr(), (sp.diags(1.0 / np.maximum(deg, 1)) @ A).tocsr()


def skull_radius(head_points, head_normals, head_faces, depth, support, directions,
                 graph, base_r) -> np.ndarray:
    """Radius along each of ``directions`` of the skull under one head (see the module
    docstring). Rays towards :data:`CENTRE` meet the offset head (its triangles among the
    ``support`` points) first at its outermost layer: where a convex part (lips, chin) is
    offset by more than its radius of curvature the offset folds inward, and the outer
    envelope is the surface at the right distance;
    directions that meet none take the harmonic interpolation of the hits' log radii over
    the sphere's edges (``graph``: :func:`sphere_graph`; smooth, no seams), capped by the
    cranial base; then
    :data:`SMOOTHING` rounds of Laplacian smoothing."""
    import open3d as o3d

    q = head_points - depth[:, None] * head_normals
    tri = head_faces[support[head_faces].all(axis=1)]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(q.astype(np.float32)),
                        o3d.core.Tensor(tri.astype(np.uint32)))
    far = 500.0   # mm: outside any head; rays come in from there and stop at the outermost layer
    rays = np.concatenate([CENTRE + far * directions, -directions], axis=1)
    t = far - scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)),
                              nthreads=1)["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t) & (t > 0)
    lap, mean = graph
    # harmonic fill of the log radius where no ray met the offset head
    r = np.zeros(len(directions))
    r[hit] = np.log(t[hit])
    miss = np.flatnonzero(~hit)
    if len(miss):
        from scipy.sparse.linalg import spsolve

        r[miss] = spsolve(lap[miss][:, miss].tocsc(), -(lap[miss][:, np.flatnonzero(hit)] @ r[hit]))
    r = np.minimum(r, np.log(base_r))
    for _ in range(SMOOTHING):
        r = 0.75 * r + 0.25 * (mean @ r)
    return np.exp(r)
