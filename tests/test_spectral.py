"""Laplace-Beltrami operator and eigenpairs against truths that do not come from the code.

Analytic spectra (unit sphere, flat rectangle with Neumann boundary), identities of the
operator of one triangle written out by hand, invariances, and agreement of three
independent solvers (LAPACK, ARPACK, ours).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from hwks_lab.errors import SpectrumError
from hwks_lab.mesh import from_arrays
from hwks_lab.mesh.shapes import ellipsoid, icosphere, rectangle, torus
from hwks_lab.spectral import compute_spectrum, cotangent_stiffness, eigenpairs, laplacian, lumped_mass
from hwks_lab.spectral import factor as factor_module

L_MAX = 8
K_SPHERE = (L_MAX + 1) ** 2  # 81: every l <= 8 with its 2l + 1 copies


def residuals_by_hand(W, M, evals, evecs):
    """|W phi - lambda M phi| / (max(lambda, lambda_1) |M phi|), written here, not imported."""
    Mphi = M[:, None] * evecs
    R = W @ evecs - Mphi * evals
    lam1 = evals[evals > 1e-8 * evals.max()].min()
    return np.linalg.norm(R, axis=0) / (np.maximum(evals, lam1) * np.linalg.norm(Mphi, axis=0))


# ---------------------------------------------------------------------------------------
# the unit sphere: l(l+1) with multiplicity 2l+1
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def sphere():
    return icosphere(6)  # 40962 vertices


@pytest.fixture(scope="session")
def sphere_spectrum(sphere):
    """The k = 81 spectrum of the 40k-vertex unit icosphere, computed once per session."""
    return compute_spectrum(sphere, K_SPHERE, cache=False)


def assert_sphere_spectrum(evals, rel_tol):
    assert abs(evals[0]) < 1e-8
    for l in range(1, L_MAX + 1):
        group = evals[l * l:(l + 1) * (l + 1)]  # the 2l + 1 eigenvalues of degree l
        exact = l * (l + 1)
        assert len(group) == 2 * l + 1
        err = np.abs(group - exact) / exact
        assert err.max() < rel_tol, f"l={l}: {group} vs {exact} (max rel. error {err.max():.2e})"


def test_sphere_has_40k_vertices(sphere):
    assert sphere.n_vertices == 40962
    assert np.allclose(np.linalg.norm(sphere.vertices, axis=1), 1.0)


def test_unit_sphere_eigenvalues_l_l_plus_1(sphere_spectrum):
    assert_sphere_spectrum(sphere_spectrum.eigenvalues, 0.01)


def test_sphere_multiplicities_are_separated(sphere_spectrum):
    """Each degree's 2l+1 copies sit closer to each other than to the next degree."""
    ev = sphere_spectrum.eigenvalues
    for l in range(1, L_MAX):
        group = ev[l * l:(l + 1) ** 2]
        nxt = ev[(l + 1) ** 2]
        assert group.max() - group.min() < 0.1 * (nxt - group.max())


def test_sphere_m_orthonormal_and_small_residuals(sphere, sphere_spectrum):
    phi, M = sphere_spectrum.eigenvectors, sphere_spectrum.mass
    gram = phi.T @ (M[:, None] * phi)
    assert np.abs(gram - np.eye(K_SPHERE)).max() < 1e-8
    W, M2 = laplacian(sphere.vertices, sphere.faces)
    assert np.array_equal(M, M2)
    res = residuals_by_hand(W, M, sphere_spectrum.eigenvalues, phi)
    assert res.max() < 1e-8
    assert sphere_spectrum.info["max_residual"] < 1e-8


def test_sphere_total_mass_is_its_area(sphere_spectrum):
    # the inscribed polyhedron is a little smaller than the sphere (4 pi)
    assert 4 * np.pi * 0.999 < sphere_spectrum.mass.sum() < 4 * np.pi


@pytest.mark.parametrize("laplacian_type, mass", [("cotangent", "voronoi"), ("robust", "barycentric")])
def test_sphere_other_operators(laplacian_type, mass):
    """Mixed Voronoi areas (Meyer et al.) and the intrinsic-Delaunay robust Laplacian pass
    the same 1% test, no looser tolerance needed. They run on the 10k-vertex icosphere
    (subdivision 5) to keep the suite fast: its largest error for l <= 8 is 0.67% with
    each of the three operators (about 0.17% at 40k)."""
    spec = compute_spectrum(icosphere(5), K_SPHERE, laplacian_type=laplacian_type, mass=mass,
                            cache=False)
    assert_sphere_spectrum(spec.eigenvalues, 0.01)
    assert spec.info["max_residual"] < 1e-8


# ---------------------------------------------------------------------------------------
# a flat rectangle: Neumann eigenvalues pi^2 (m^2/a^2 + n^2/b^2)
# ---------------------------------------------------------------------------------------
def neumann_rectangle(a, b, count):
    vals = sorted(np.pi ** 2 * (m * m / a ** 2 + n * n / b ** 2) for m in range(12) for n in range(12))
    return np.array(vals[:count])


@pytest.mark.parametrize("jitter", [0.0, 0.3])
def test_rectangle_neumann_spectrum(jitter):
    a, b = 2.0, 1.0
    mesh = rectangle(a, b, nx=80, ny=40, jitter=jitter, seed=1)
    spec = compute_spectrum(mesh, 16, cache=False)
    exact = neumann_rectangle(a, b, 16)
    assert abs(spec.eigenvalues[0]) < 1e-8
    rel = np.abs(spec.eigenvalues[1:] - exact[1:]) / exact[1:]
    assert rel.max() < 0.01, rel


# ---------------------------------------------------------------------------------------
# one triangle, by hand
# ---------------------------------------------------------------------------------------
def test_right_triangle_cotangent_operator():
    # right angle at vertex 0: cot = 0 there, cot(45 deg) = 1 at vertices 1 and 2
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2]])
    W = cotangent_stiffness(V, F).toarray()
    expected = np.array([[1.0, -0.5, -0.5],
                         [-0.5, 0.5, 0.0],
                         [-0.5, 0.0, 0.5]])
    assert np.allclose(W, expected, atol=1e-15)
    # Dirichlet energy of f = x equals area * |grad f|^2 = 1/2
    f = V[:, 0]
    assert np.isclose(f @ W @ f, 0.5)
    assert np.allclose(lumped_mass(V, F, "barycentric"), [1 / 6, 1 / 6, 1 / 6])
    # Voronoi areas: circumcentre at the middle of the hypotenuse
    assert np.allclose(lumped_mass(V, F, "voronoi"), [1 / 4, 1 / 8, 1 / 8])


def test_equilateral_triangle_cotangent_operator():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]])
    W = cotangent_stiffness(V, np.array([[0, 1, 2]])).toarray()
    w = 1 / (2 * np.sqrt(3))  # cot(60 deg) / 2
    assert np.allclose(W, [[2 * w, -w, -w], [-w, 2 * w, -w], [-w, -w, 2 * w]])
    area = np.sqrt(3) / 4
    assert np.allclose(lumped_mass(V, np.array([[0, 1, 2]]), "voronoi"), area / 3)


def test_obtuse_triangle_voronoi_mass():
    # obtuse at vertex 2: Meyer's mixed area gives it half the area, the others a quarter
    V = np.array([[0.0, 0, 0], [4, 0, 0], [2, 0.5, 0]])
    area = 1.0
    assert np.allclose(lumped_mass(V, np.array([[0, 1, 2]]), "voronoi"), [area / 4, area / 4, area / 2])


def test_stiffness_is_symmetric_psd_with_constant_kernel():
    mesh = torus(24, 12, bumps=0.5)
    W = cotangent_stiffness(mesh.vertices, mesh.faces)
    assert abs(W - W.T).max() < 1e-12
    assert np.abs(W @ np.ones(mesh.n_vertices)).max() < 1e-10
    x = np.random.default_rng(0).standard_normal(mesh.n_vertices)
    assert x @ (W @ x) > 0


# ---------------------------------------------------------------------------------------
# invariances, components, solvers
# ---------------------------------------------------------------------------------------
def random_rotation(rng):
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def test_invariance_to_rotation_translation_and_vertex_permutation(rng):
    # an ellipsoid with a smooth dent that breaks its mirror symmetries (under a symmetry
    # some eigenfunctions have no sign a rule could fix); 2562 vertices, lanczos solver
    e = ellipsoid(1.0, 0.8, 0.6, subdivisions=4)
    x, y, z = e.vertices.T
    mesh = e.with_vertices(e.vertices * (1 + 0.15 * (x * y + 0.5 * z ** 3 + 0.3 * x))[:, None])
    k = 30
    base = compute_spectrum(mesh, k, cache=False)
    Rm = random_rotation(rng)
    perm = rng.permutation(mesh.n_vertices)  # new vertex i is old vertex perm[i]
    inv = np.argsort(perm)
    moved_v = (mesh.vertices @ Rm.T + np.array([3.0, -7.0, 11.0]))[perm]
    moved_f = inv[mesh.faces]
    moved = compute_spectrum(from_arrays(moved_v, moved_f, cleanup=False), k, cache=False)
    assert base.info["solver"] == "lanczos"
    assert np.allclose(moved.eigenvalues, base.eigenvalues, rtol=1e-8, atol=1e-10)
    # eigenvectors of simple eigenvalues follow the vertices, signs included
    ev = base.eigenvalues
    gaps = np.minimum(np.diff(ev, prepend=-np.inf), np.diff(ev, append=np.inf))
    simple = np.flatnonzero(gaps > 1e-3 * ev.max())
    assert len(simple) > 10
    diff = moved.eigenvectors[inv][:, simple] - base.eigenvectors[:, simple]
    assert np.abs(diff).max() < 1e-6


@pytest.mark.parametrize("n_copies", [2, 3])
def test_zero_eigenvalues_count_components(n_copies):
    s = icosphere(3)
    v = np.vstack([s.vertices * (1 + 0.3 * i) + [4.0 * i, 0, 0] for i in range(n_copies)])
    f = np.vstack([s.faces + i * s.n_vertices for i in range(n_copies)])
    mesh = from_arrays(v, f, components="all")
    spec = compute_spectrum(mesh, 20, solver="lanczos", cache=False)
    assert spec.n_zero == n_copies
    assert spec.eigenvalues[n_copies] > 1e3 * spec.zero_tol
    _, nz = spec.nonzero()
    assert nz.shape[1] == 20 - n_copies


def test_largest_component_kept_by_default():
    """Largest by area, not by vertex count: the kept sphere has a quarter of the vertices of
    the dropped one and 6 times its area."""
    big, dense = icosphere(2), icosphere(3)
    small = dense.vertices * 0.4 + [4.0, 0, 0]
    for order in ((big.vertices, big.faces, small, dense.faces), (small, dense.faces, big.vertices, big.faces)):
        v1, f1, v2, f2 = order
        v = np.vstack([v1, v2])
        f = np.vstack([f1, f2 + len(v1)])
        with pytest.warns(UserWarning, match="dropped 1 component"):
            mesh = from_arrays(v, f)
        assert mesh.n_vertices == big.n_vertices
        assert mesh.area == pytest.approx(big.area)
        assert np.allclose(np.sort(mesh.vertices, axis=0), np.sort(big.vertices, axis=0))
        assert compute_spectrum(mesh, 10, cache=False).n_zero == 1


def test_dense_lanczos_eigsh_agree():
    mesh = torus(48, 24, bumps=0.5)  # 1152 vertices
    W, M = laplacian(mesh.vertices, mesh.faces)
    k = 60
    out = {s: eigenpairs(W, M, k, solver=s) for s in ("dense", "lanczos", "eigsh")}
    ref = out["dense"][0]
    scale = max(ref[1], 1.0)
    for s in ("lanczos", "eigsh"):
        assert np.abs(out[s][0] - ref).max() / scale < 1e-9, s
        assert out[s][2]["max_residual"] < 1e-8
    # the same eigenspaces: |<phi_dense, M phi_solver>| = 1 on simple eigenvalues
    gaps = np.minimum(np.diff(ref, prepend=-np.inf), np.diff(ref, append=np.inf))
    simple = np.flatnonzero(gaps > 1e-3 * ref.max())
    for s in ("lanczos", "eigsh"):
        overlap = np.abs(np.einsum("ik,i,ik->k", out["dense"][1][:, simple], M, out[s][1][:, simple]))
        assert np.allclose(overlap, 1.0, atol=1e-6), s
    # deterministic signs: all three agree, not only up to sign
    for s in ("lanczos", "eigsh"):
        assert np.abs(out[s][1][:, simple] - out["dense"][1][:, simple]).max() < 1e-5, s


def test_lanczos_residuals_on_a_bumpy_torus():
    mesh = torus(80, 40, bumps=0.6)  # 3200 vertices
    W, M = laplacian(mesh.vertices, mesh.faces)
    evals, evecs, info = eigenpairs(W, M, 60, solver="lanczos")
    assert info["factor"] in ("cholmod", "cholespy")
    assert residuals_by_hand(W, M, evals, evecs).max() < 1e-8
    assert np.all(np.diff(evals) >= 0)
    assert np.abs(evecs.T @ (M[:, None] * evecs) - np.eye(60)).max() < 1e-8


def test_superlu_fallback_has_a_message(monkeypatch):
    mesh = torus(48, 24)
    W, M = laplacian(mesh.vertices, mesh.faces)
    monkeypatch.setattr(factor_module, "available_backends", lambda: ["superlu"])
    with pytest.warns(RuntimeWarning, match="no CHOLMOD"):
        evals, _, info = eigenpairs(W, M, 20, solver="lanczos")
    assert info["factor"] == "superlu"
    ref = eigenpairs(W, M, 20, solver="dense")[0]
    assert np.allclose(evals, ref, rtol=1e-9, atol=1e-10)


# ---------------------------------------------------------------------------------------
# degenerate input never reaches a solver
# ---------------------------------------------------------------------------------------
def test_zero_area_face_makes_laplacian_refuse():
    s = icosphere(2)
    v = np.vstack([s.vertices, [[2.0, 0, 0], [3.0, 0, 0], [4.0, 0, 0]]])  # collinear
    f = np.vstack([s.faces, [[s.n_vertices, s.n_vertices + 1, s.n_vertices + 2]]])
    with pytest.raises(SpectrumError, match="NaN"):
        laplacian(v, f, source="collinear.obj")


def test_unreferenced_vertex_makes_laplacian_refuse():
    s = icosphere(2)
    v = np.vstack([s.vertices, [[5.0, 5.0, 5.0]]])
    with pytest.raises(SpectrumError, match="zero mass.*unreferenced"):
        laplacian(v, s.faces, source="lonely.obj")


def test_cleanup_removes_zero_area_face_and_unreferenced_vertex():
    s = icosphere(3)
    n = s.n_vertices
    # a zero-area face sharing an edge with the sphere, and a vertex no face uses
    mid = 0.5 * (s.vertices[s.faces[0, 0]] + s.vertices[s.faces[0, 1]])
    v = np.vstack([s.vertices, [mid], [[9.0, 9.0, 9.0]]])
    f = np.vstack([s.faces, [[s.faces[0, 0], s.faces[0, 1], n]]])
    with pytest.raises(SpectrumError):
        laplacian(v, f)  # the raw arrays would reach the solver with NaN / zero mass
    mesh = from_arrays(v, f)
    actions = {a["action"] for a in mesh.report.actions}
    assert {"removed_zero_area_faces", "removed_unreferenced_vertices"} <= actions
    assert mesh.n_vertices == n
    spec = compute_spectrum(mesh, 10, cache=False)
    assert np.all(np.isfinite(spec.eigenvalues)) and spec.n_zero == 1


def test_fewer_vertices_than_k():
    mesh = icosphere(1)  # 42 vertices
    with pytest.raises(SpectrumError, match="42 vertices.*50 eigenpairs"):
        compute_spectrum(mesh, 50, cache=False)
    with pytest.raises(SpectrumError, match="positive integer"):
        compute_spectrum(mesh, 0, cache=False)


def test_no_warning_on_a_clean_mesh():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        compute_spectrum(icosphere(3), 10, cache=False)


def test_spectrum_arrays_are_read_only():
    spec = compute_spectrum(icosphere(2), 10, cache=False)
    with pytest.raises(ValueError):
        spec.eigenvalues[0] = 1.0
    assert isinstance(spec.mass, np.ndarray) and not sp.issparse(spec.mass)
