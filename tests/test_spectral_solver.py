"""The block Lanczos solver against SciPy's ARPACK (the reference) and its Krylov basis
pieces against plain numpy: eigenvalues to 1e-10 relative, residuals below 1e-8, on a
real scan and on a surface with a known spectrum."""

import numpy as np
import pytest
from conftest import requires_real

from hwks_lab.mesh import load_mesh
from hwks_lab.mesh.shapes import icosphere
from hwks_lab.spectral import eigenpairs, laplacian, relative_residuals
from hwks_lab.spectral.krylov import ChunkedBasis, m_orthonormalize, reorthogonalize


def _agree_with_eigsh(mesh, k):
    W, M = laplacian(mesh.vertices, mesh.faces)
    ours = eigenpairs(W, M, k, solver="lanczos")
    ref = eigenpairs(W, M, k, solver="eigsh")
    scale = np.maximum(np.abs(ref[0]), ref[0][1])
    assert np.abs(ours[0] - ref[0]).max() / scale.max() < 1e-10
    assert np.max(np.abs(ours[0] - ref[0]) / scale) < 1e-10
    # residuals recomputed here, not taken from the solver's report
    assert relative_residuals(W, M, ours[0], ours[1]).max() < 1e-8
    return ours, ref


@pytest.mark.filterwarnings("ignore:.*kept the largest")
def test_lanczos_matches_eigsh_on_a_real_skull():
    mesh = load_mesh(requires_real("skulls", "openforge", "skull.c.stl"), components="largest")
    assert mesh.n_vertices > 2000
    _agree_with_eigsh(mesh, 100)


def test_lanczos_matches_eigsh_and_the_sphere_harmonics():
    mesh = icosphere(4)  # 2562 vertices, unit sphere: lambda = l (l + 1), multiplicity 2l + 1
    ours, _ = _agree_with_eigsh(mesh, 36)  # l = 0..5, then a gap to l = 6
    truth = np.repeat([l * (l + 1) for l in range(6)], [2 * l + 1 for l in range(6)])
    # the discretisation error of icosphere(4): 3e-7 at l = 1, 1.2% at l = 5
    assert np.max(np.abs(ours[0][1:] - truth[1:]) / truth[1:]) < 0.015


def test_m_orthonormalize_against_numpy_qr(rng):
    n, b = 5000, 8
    Mc = rng.uniform(0.1, 2.0, (n, 1))
    Y = np.asfortranarray(rng.standard_normal((n, b)) @ np.diag(10.0 ** (-0.5 * np.arange(b))))  # graded, cond 3e3
    Q, R = m_orthonormalize(Y, Mc, ChunkedBasis(n, b, 2 * b), 0, rng)
    assert np.abs(Q.T @ (Mc * Q) - np.eye(b)).max() < 1e-12
    assert np.abs(Q @ R - Y).max() < 1e-12 * np.abs(Y).max()
    assert np.allclose(np.tril(R, -1), 0.0)
    # the same factorisation as numpy's QR of D^1/2 Y, up to the signs of the columns
    Qn, Rn = np.linalg.qr(np.sqrt(Mc) * Y)
    s = np.sign(np.diag(Rn))
    assert np.allclose(R, s[:, None] * Rn, rtol=1e-8, atol=1e-12)


def test_m_orthonormalize_fills_a_rank_deficient_block(rng):
    n, b = 3000, 6
    Mc = rng.uniform(0.5, 1.5, (n, 1))
    basis = ChunkedBasis(n, b, 4 * b)
    V0, _ = m_orthonormalize(np.asfortranarray(rng.standard_normal((n, b))), Mc, basis, 0, rng)
    basis.set_block(0, V0)
    Y = np.asfortranarray(rng.standard_normal((n, 2)) @ rng.standard_normal((2, b)))  # rank 2
    reorthogonalize(basis, b, Y, Mc, np.zeros((b, b)))
    Q, R = m_orthonormalize(Y, Mc, basis, b, rng)
    assert np.abs(Q.T @ (Mc * Q) - np.eye(b)).max() < 1e-10
    assert np.abs(V0.T @ (Mc * Q)).max() < 1e-10   # the fill is orthogonal to the basis
    assert np.abs(Q @ R - Y).max() < 1e-10 * np.abs(Y).max()
