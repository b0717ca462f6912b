"""Documented properties of spectra and GPS that invariance tests cannot see.

A rule that flips every sign, or a GPS scaled per column by the wrong power of lambda, is
still invariant to rigid motion and vertex order; these tests assert the documented rule and
the identity ``GPS^T M GPS = diag(1 / lambda)`` that follows from ``Phi^T M Phi = I``.
"""

from __future__ import annotations

import numpy as np
import pytest

from hwks_lab import descriptors
from hwks_lab.mesh.shapes import ellipsoid, torus
from hwks_lab.spectral import compute_spectrum

K = 30


@pytest.fixture(scope="module")
def dented():
    """An ellipsoid with a dent that breaks its mirror symmetries: every third moment is
    clearly non-zero, so the sign of each eigenvector is set by the moment rule."""
    e = ellipsoid(1.0, 0.8, 0.6, subdivisions=3)
    x, y, z = e.vertices.T
    return e.with_vertices(e.vertices * (1 + 0.15 * (x * y + 0.5 * z ** 3 + 0.3 * x))[:, None])


@pytest.fixture(scope="module")
def spec(dented):
    return compute_spectrum(dented, K, cache=False)


def _moments(spectrum):
    Phi, M = np.asarray(spectrum.eigenvectors), np.asarray(spectrum.mass)
    third = M @ Phi ** 3
    scale = M @ np.abs(Phi) ** 3
    return third, scale


def test_third_moment_of_every_eigenvector_is_positive(spec):
    third, scale = _moments(spec)
    strong = np.abs(third) > 1e-6 * scale
    assert strong[1:].sum() >= K - 3  # the rule decides nearly every sign here
    assert np.all(third[strong] > 0)


@pytest.mark.parametrize("solver", ["dense", "lanczos", "eigsh"])
def test_sign_rule_holds_for_every_solver_and_where_the_moment_vanishes(solver):
    """On a symmetric ellipsoid many third moments vanish: there the entry of largest
    magnitude is positive (the documented fallback)."""
    mesh = ellipsoid(1.0, 0.8, 0.6, subdivisions=3)
    s = compute_spectrum(mesh, 16, solver=solver, cache=False)
    third, scale = _moments(s)
    Phi = np.asarray(s.eigenvectors)
    weak = np.abs(third) <= 1e-6 * scale
    assert weak.sum() >= 3 and (~weak).sum() >= 3  # both branches of the rule are exercised
    assert np.all(third[~weak] > 0)
    peak = Phi[np.argmax(np.abs(Phi), axis=0), np.arange(Phi.shape[1])]
    assert np.all(peak[weak] > 0)


def test_gps_gram_matrix_is_the_inverse_eigenvalues(spec):
    evals, _ = spec.nonzero()
    G = descriptors.compute(spec, "gps")
    gram = G.T @ (np.asarray(spec.mass)[:, None] * G)
    assert np.allclose(gram, np.diag(1.0 / evals), rtol=1e-8, atol=1e-10 / evals.min())
    # n_eigen keeps the first pairs, not any others
    G5 = descriptors.compute(spec, "gps", n_eigen=5)
    assert np.array_equal(G5, G[:, :5])


def test_gps_distance_is_the_commute_time_like_sum(spec):
    """|GPS(x) - GPS(y)|^2 = sum_k (phi_k(x) - phi_k(y))^2 / lambda_k over the pairs used."""
    evals, Phi = spec.nonzero()
    G = descriptors.compute(spec, "gps")
    x, y = 3, 77
    assert np.sum((G[x] - G[y]) ** 2) == pytest.approx(np.sum((Phi[x] - Phi[y]) ** 2 / evals), rel=1e-12)


def test_eigenvectors_are_m_orthonormal_and_ascending_on_a_torus():
    s = compute_spectrum(torus(24, 12, bumps=0.4, seed=1), 20, cache=False)
    Phi, M = np.asarray(s.eigenvectors), np.asarray(s.mass)
    assert np.allclose(Phi.T @ (M[:, None] * Phi), np.eye(20), atol=1e-9)
    assert np.all(np.diff(s.eigenvalues) >= -1e-12) and s.n_zero == 1
