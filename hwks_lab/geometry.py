"""Triangle-mesh geometry on plain arrays (numpy only): normals, areas, which way is out,
rigid alignment (Kabsch / Procrustes), principal axes, and the one rule for a mesh's front.

Every other module calls these; none writes its own cross products, SVD alignment or
orientation vote. Arrays: ``vertices`` (n, 3) float, ``faces`` (m, 3) int. Nothing here
casts its inputs, so results keep the caller's dtype and arithmetic.

Examples
--------
>>> import numpy as np
>>> from hwks_lab import geometry
>>> v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
>>> f = np.array([[0, 1, 2]])
>>> geometry.face_areas(v, f)
array([0.5])
>>> geometry.face_normals(v, f, unit=True)
array([[0., 0., 1.]])
"""

from __future__ import annotations

import numpy as np

# ---------------------------------------------------------------------------------------
# normals and areas
# ---------------------------------------------------------------------------------------


def face_normals(vertices, faces, unit: bool = False) -> np.ndarray:
    """(m, 3) triangle normals ``(v1 - v0) x (v2 - v0)``, by the winding of each face.

    ``unit=False`` keeps their length, twice the triangle's area (area-weighted sums need
    no further factor); ``unit=True`` divides by it (degenerate triangles stay zero).
    """
    v, f = np.asarray(vertices), np.asarray(faces)
    if len(f) == 0:
        return np.zeros((0, 3), dtype=v.dtype if v.dtype.kind == "f" else np.float64)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])   # (m, 3), 2 area
    if not unit:
        return cross
    return cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)


def face_areas(vertices, faces) -> np.ndarray:
    """(m,) triangle areas (0 for no faces)."""
    return 0.5 * np.linalg.norm(face_normals(vertices, faces), axis=1)


def vertex_normals(vertices, faces, unit: bool = False) -> np.ndarray:
    """(n, 3) area-weighted vertex normals: the sum of the :func:`face_normals` (length twice
    the area) of the triangles around each vertex; ``unit=True`` normalises them (a vertex
    in no triangle keeps a zero normal)."""
    v, f = np.asarray(vertices), np.asarray(faces)
    fn = face_normals(v, f)
    normals = np.zeros_like(v)
    for c in range(3):
        np.add.at(normals, f[:, c], fn)
    if unit:
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return normals


# ---------------------------------------------------------------------------------------
# which way is out
# ---------------------------------------------------------------------------------------


def outward_vote(vertices, faces, centre=None) -> float:
    """``sum_f n_f . (c_f - centre)``: positive when the faces point away from ``centre``
    (default: the vertices' centroid) on the whole.

    ``n_f`` is the face normal of length twice the area and ``c_f`` the face's centre, so
    the vote is area-weighted; for a closed mesh about any centre it is 6 times the signed
    volume. An open shell (a face mask) votes by the side its concave side faces.
    """
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    fn = face_normals(v, f)
    c = v.mean(axis=0) if centre is None else np.asarray(centre, dtype=np.float64)
    vote = sum(float(np.einsum("ij,ij->", v[f[:, j]], fn)) for j in range(3)) / 3.0
    return vote - float(c @ fn.sum(axis=0))


def is_outward(vertices, faces, centre=None) -> bool:
    """Whether the faces point away from ``centre`` on the whole (:func:`outward_vote`
    non-negative)."""
    return outward_vote(vertices, faces, centre) >= 0


def orient_outward(vertices, faces, centre=None, each_face: bool = False) -> np.ndarray:
    """(m, 3) faces wound to point away from ``centre`` (default: the centroid).

    ``each_face=False`` flips all faces when the mesh as a whole points inwards
    (:func:`outward_vote`) and keeps a consistent winding otherwise; ``each_face=True``
    turns every face on its own (for a triangle soup such as a convex hull around
    ``centre``). Returns the faces given when nothing turns, else a new array.
    """
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    if not each_face:
        return f if is_outward(v, f, centre) else f[:, [0, 2, 1]]
    c = np.zeros(3) if centre is None else np.asarray(centre, dtype=np.float64)
    p = v[f] - c                                                          # (m, 3, 3)
    out = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p.sum(1)) > 0
    if out.all():
        return f
    f = f.copy()
    f[~out] = f[~out][:, [0, 2, 1]]
    return f


def outward_vertex_normals(vertices, faces, centre=None) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals pointing away from ``centre`` (default: the
    centroid) on the whole, whatever the faces' winding."""
    n = vertex_normals(vertices, faces, unit=True)
    return n if is_outward(vertices, faces, centre) else -n


# ---------------------------------------------------------------------------------------
# alignment and principal axes
# ---------------------------------------------------------------------------------------


def _rotation(X: np.ndarray, Y: np.ndarray):
    """Kabsch: the proper rotation R minimising ``|X R^T - Y|`` for centred X, Y (n, 3),
    with the singular values and the reflection fix of the solution."""
    U, sig, Vt = np.linalg.svd(X.T @ Y)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    D = np.diag([1.0, 1.0, d])
    return (U @ D @ Vt).T, sig, D


def procrustes(source, target, scale: bool = False):
    """Rigid (optionally similarity) motion that best maps ``source`` onto ``target``.

    Kabsch's least-squares solution over corresponding rows (n, 3); returns ``(R, s, t)``
    with ``target ~ s * source @ R.T + t`` and ``det(R) = +1`` (never a reflection); ``s``
    is 1 unless ``scale``.
    """
    source, target = np.asarray(source), np.asarray(target)
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    X, Y = source - mu_s, target - mu_t
    R, sig, D = _rotation(X, Y)
    s = float((sig * np.diag(D)).sum() / (X * X).sum()) if scale else 1.0
    return R, s, mu_t - s * mu_s @ R.T


def kabsch(source, target) -> np.ndarray:
    """(4, 4) homogeneous rotation + translation minimising ``sum |R source + t - target|^2``
    (the rotation of :func:`procrustes`), for composing rigid transforms (ICP)."""
    source, target = np.asarray(source), np.asarray(target)
    cs, cd = source.mean(axis=0), target.mean(axis=0)
    # a C-ordered copy, and ``cd - rot @ cs`` rather than procrustes's ``mu_s @ R.T``: the
    # matrix-vector product then sums in the order ICP and the template positions always had
    rot = np.ascontiguousarray(_rotation(source - cs, target - cd)[0])
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = cd - rot @ cs
    return out


def apply(transform: np.ndarray, points) -> np.ndarray:
    """``points`` (n, 3) moved by a (4, 4) rigid transform (:func:`kabsch`)."""
    return np.asarray(points) @ transform[:3, :3].T + transform[:3, 3]


def rotation_angle(R: np.ndarray) -> float:
    """The angle of the rotation ``R`` (3, 3), in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def pca_frame(points) -> np.ndarray:
    """(3, 3) right-handed principal axes of ``points`` (columns, by decreasing variance)."""
    points = np.asarray(points)
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt.T
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return axes


# ---------------------------------------------------------------------------------------
# the front and up of a mesh: the one rule of every picture
# ---------------------------------------------------------------------------------------

#: coordinate conventions as (up, front) unit vectors: ``"y-up"`` is that of mesh models
#: (the ICT FaceKit head, the oded skull, the sample cohort: +y up, +z out of the face);
#: ``"lps"`` the DICOM patient axes of CT meshes (+z superior, -y anterior).
FRAMES = {"y-up": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
          "lps": ((0.0, 0.0, 1.0), (0.0, -1.0, 0.0))}
#: an open mask's outward mean normal decides the front when, across the up direction, it
#: holds at least this share of the summed normal lengths (a sample-cohort face 0.44, the
#: GOAST face scan 0.55); a closed skull's (0) or a head open only at the neck, eyes and
#: mouth (the ICT FaceKit head, 0.05) does not, and the frame's front is taken
OPEN_FRONT_SHARE = 0.2


def front_direction(vertices, faces, frame: str = "y-up") -> np.ndarray:
    """(3,) unit direction a mesh looks to, across the frame's up direction.

    For an open surface (a face mask, a head open at the neck), the area-weighted mean of
    its outward-oriented triangle normals (:func:`orient_outward`): a mask's normals add up
    to its front. A closed surface's add up to about nothing; it gets the front of the
    coordinate convention ``frame`` (:data:`FRAMES`).
    """
    up, front = (np.asarray(x) for x in _frame(frame))
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces)
    fn = face_normals(v, f)
    n = fn.sum(axis=0) * (1.0 if is_outward(v, f) else -1.0)
    n = n - (n @ up) * up
    if not np.linalg.norm(n) > OPEN_FRONT_SHARE * np.linalg.norm(fn, axis=1).sum():
        return front.copy()
    return n / np.linalg.norm(n)


def view_frame(vertices, faces, frame: str = "y-up") -> tuple[np.ndarray, np.ndarray]:
    """``(toward, up)``: the camera of every picture of a mesh, looking at its front
    (:func:`front_direction`: ``toward`` points from the mesh to the viewer) with the
    frame's up direction vertical."""
    up = np.asarray(_frame(frame)[0])
    return front_direction(vertices, faces, frame), up.copy()


def _frame(frame: str):
    if frame not in FRAMES:
        raise ValueError(f"frame {frame!r}: expected one of {', '.join(FRAMES)}")
    return FRAMES[frame]
