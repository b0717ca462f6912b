"""hwks_lab.geometry against truths that do not come from the code: a planted rigid motion,
an analytic sphere, a unit cube, an inverted sphere, a face-like cap turned to many
directions."""

import numpy as np
import pytest

from hwks_lab import geometry
from hwks_lab.mesh.shapes import icosphere


def _rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _unit_cube():
    v = np.array([[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return v, f


def _cap(min_z=0.3):
    """A cap of the unit sphere looking along +z (an open, face-like shell), outward wound."""
    s = icosphere(3)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    keep = v[:, 2] > min_z
    tri = f[keep[f].all(axis=1)]
    used = np.unique(tri)
    new = -np.ones(len(v), dtype=int)
    new[used] = np.arange(len(used))
    return v[used], new[tri]


def test_kabsch_and_procrustes_recover_a_planted_motion():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(200, 3))
    R, t = _rotation(rng), rng.normal(size=3) * 10
    y = x @ R.T + t
    tf = geometry.kabsch(x, y)
    np.testing.assert_allclose(tf[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(tf[:3, 3], t, atol=1e-11)
    np.testing.assert_allclose(geometry.apply(tf, x), y, atol=1e-11)
    R2, s, t2 = geometry.procrustes(x, 2.5 * y, scale=True)
    assert s == pytest.approx(2.5, rel=1e-12)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(s * x @ R2.T + t2, 2.5 * y, atol=1e-10)
    # a mirror image is never matched by a reflection: det stays +1
    R3 = geometry.procrustes(x, x * [-1, 1, 1])[0]
    assert np.linalg.det(R3) == pytest.approx(1.0)
    assert geometry.rotation_angle(np.eye(3)) == 0.0
    half_turn = np.diag([-1.0, -1.0, 1.0])
    assert geometry.rotation_angle(half_turn) == pytest.approx(180.0)


def test_pca_frame_is_right_handed_and_finds_the_long_axis():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(3000, 3)) * [5.0, 2.0, 0.5]
    R = _rotation(rng)
    axes = geometry.pca_frame(pts @ R.T)
    assert np.linalg.det(axes) == pytest.approx(1.0)
    assert abs(axes[:, 0] @ R[:, 0]) > 0.999          # most spread first
    assert abs(axes[:, 2] @ R[:, 2]) > 0.999


@pytest.mark.parametrize("radius", [0.01, 1.0, 250.0])
def test_normals_of_a_sphere_point_radially_and_areas_sum_to_its_area(radius):
    s = icosphere(4)
    v, f = np.asarray(s.vertices) * radius, np.asarray(s.faces)
    n = geometry.vertex_normals(v, f, unit=True)
    radial = v / np.linalg.norm(v, axis=1, keepdims=True)
    assert np.min(np.sum(n * radial, axis=1)) > 0.999
    fn = geometry.face_normals(v, f, unit=True)
    centres = v[f].mean(axis=1)
    assert np.min(np.sum(fn * centres / np.linalg.norm(centres, axis=1, keepdims=True),
                         axis=1)) > 0.99
    # the inscribed polyhedron's area approaches 4 pi r^2 from below
    area = geometry.face_areas(v, f).sum()
    assert 0.99 * 4 * np.pi * radius ** 2 < area < 4 * np.pi * radius ** 2
    # un-normalised vertex normals carry twice the area of the triangles around them
    np.testing.assert_allclose(np.linalg.norm(geometry.vertex_normals(v, f), axis=1).sum(),
                               np.linalg.norm(geometry.face_normals(v, f), axis=1).sum() * 3,
                               rtol=1e-3)


def test_unit_cube_areas_sum_to_six_and_its_outward_vote_is_six_volumes():
    v, f = _unit_cube()
    np.testing.assert_allclose(geometry.face_areas(v, f), 0.5)
    assert geometry.face_areas(v, f).sum() == pytest.approx(6.0)
    assert geometry.outward_vote(v, f) == pytest.approx(6.0)     # 6 x volume 1
    assert geometry.outward_vote(v, f[:, ::-1]) == pytest.approx(-6.0)
    assert geometry.face_areas(v, np.zeros((0, 3), int)).shape == (0,)


def test_outward_orientation_turns_an_inverted_sphere_and_keeps_a_right_one():
    s = icosphere(3)
    v, f = np.asarray(s.vertices) + [3.0, -2.0, 7.0], np.asarray(s.faces)
    inverted = f[:, [0, 2, 1]]
    assert not geometry.is_outward(v, inverted)
    fixed = geometry.orient_outward(v, inverted)
    np.testing.assert_array_equal(fixed, f)
    assert geometry.orient_outward(v, f) is f                   # nothing to turn
    n = geometry.outward_vertex_normals(v, inverted)
    radial = v - v.mean(axis=0)
    assert np.min(np.sum(n * radial, axis=1)) > 0
    # a soup with every other face turned: each face is turned on its own
    soup = f.copy()
    soup[::2] = soup[::2, [0, 2, 1]]
    np.testing.assert_array_equal(geometry.orient_outward(v, soup, v.mean(axis=0),
                                                          each_face=True), f)


@pytest.mark.parametrize("azimuth", [0, 40, 90, 135, 180, 250, 300])
@pytest.mark.parametrize("tilt", [0, 25])
def test_the_front_of_a_face_like_cap_is_found_in_any_direction(azimuth, tilt):
    v, f = _cap()
    a, t = np.radians(azimuth), np.radians(tilt)
    # the cap looks along +z; turn it up by ``tilt`` about x, then about the up axis y
    rx = np.array([[1, 0, 0], [0, np.cos(t), np.sin(t)], [0, -np.sin(t), np.cos(t)]])
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    R = ry @ rx
    moved = v @ R.T * 80.0 + [5.0, -3.0, 40.0]
    expected = np.array([np.sin(a), 0.0, np.cos(a)])           # across up (+y)
    for faces in (f, f[:, [0, 2, 1]]):                          # either winding
        np.testing.assert_allclose(geometry.front_direction(moved, faces), expected, atol=1e-6)
    toward, up = geometry.view_frame(moved, f)
    np.testing.assert_allclose(up, (0, 1, 0))
    assert toward @ up == pytest.approx(0.0, abs=1e-12)


def test_a_closed_surface_gets_its_frames_front():
    s = icosphere(3)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    np.testing.assert_allclose(geometry.front_direction(v, f), (0, 0, 1))
    np.testing.assert_allclose(geometry.front_direction(v, f, "lps"), (0, -1, 0))
    toward, up = geometry.view_frame(v, f, "lps")
    np.testing.assert_allclose(up, (0, 0, 1))
    with pytest.raises(ValueError, match="frame 'z-up'"):
        geometry.front_direction(v, f, "z-up")


def test_geometry_needs_only_numpy():
    import subprocess
    import sys

    code = ("import sys, hwks_lab.geometry; "
            "print(sorted(m for m in ('scipy', 'matplotlib', 'pandas', 'hwks_lab.mesh') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
