"""Documented properties of spectra and descriptors that invariance tests cannot see.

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


def _paper_grid(evals, n=100, c=7.0):
    """SPEC section 3 / eq. 12 by hand: delta = (b - a)/(N + 4c), sigma = c delta, energies
    from a + 2 sigma to b - 2 sigma; index i (1-based) is a + 2 sigma + (i - 1) step."""
    a, b = np.log(evals.min()), np.log(evals.max())
    sigma = c * (b - a) / (n + 4 * c)
    step = (b - a - 4 * sigma) / (n - 1)
    return (lambda i: a + 2 * sigma + (i - 1) * step), sigma


def test_wks_and_hwks_use_the_paper_grid_with_c_7_and_1_based_levels(spec):
    evals, Phi = spec.nonzero()
    energy, sigma = _paper_grid(evals)
    w = descriptors.get("wks").resolve(spec)
    assert w["sigma"] == pytest.approx(sigma, rel=1e-12)
    assert w["energies"][[0, 49, 99]] == pytest.approx([energy(1), energy(50), energy(100)], rel=1e-12)
    for preset, (H, L) in {"face": (80, 30), "skull": (60, 10)}.items():
        plugin = descriptors.get("hwks", preset=preset)
        r = plugin.resolve(spec)
        assert (r["e_high"], r["e_low"], r["sigma"]) == pytest.approx((energy(H), energy(L), sigma), rel=1e-12)
        # eq. 14 by hand: H_e WKS(x, e_H) / WKS(x, e_L), WKS normalised by sum_k g_k (eq. 11)
        g = lambda e: np.exp(-(e - np.log(evals)) ** 2 / (2 * sigma ** 2))  # noqa: E731
        wks = lambda e: (Phi ** 2 @ g(e)) / g(e).sum()  # noqa: E731
        eh, el = energy(H), energy(L)
        H_e = np.sum(np.exp((eh - el) * (2 * np.log(evals) - eh - el) / (2 * sigma ** 2)))
        assert plugin.compute(spec)[:, 0] == pytest.approx(H_e * wks(eh) / wks(el), rel=1e-9)
