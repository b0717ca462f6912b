"""Similarity (SPEC section 5) against a reference written with scipy, on maps that are not
inverse bijections (for which both directions of eq. 17 differ) and with area weights.

Every test here can tell the symmetrised distance from one direction, the weighted z-score
from the plain one, and a map from its inverse.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.distance import cosine
from scipy.stats import zscore as scipy_zscore

from hwks_lab import descriptors
from hwks_lab.correspondence.base import Correspondence, PointMap
from hwks_lab.measure import field_distance, similarity, zscore
from hwks_lab.mesh.shapes import ellipsoid
from hwks_lab.spectral import compute_spectrum

K = 40


def _weighted_z(F, w):
    """Reference weighted z-score: ``np.average`` with the weights as given (not normalised)."""
    F = np.asarray(F, dtype=np.float64).reshape(len(F), -1)
    mu = np.average(F, axis=0, weights=w)
    sd = np.sqrt(np.average((F - mu) ** 2, axis=0, weights=w))
    return (F - mu) / sd


def _z(F, w=None):
    F = np.asarray(F, dtype=np.float64).reshape(len(F), -1)
    return scipy_zscore(F, axis=0) if w is None else _weighted_z(F, w)


def _reference_distance(Fp, Fq, pq, qp, wp=None, wq=None):
    Zp, Zq = _z(Fp, wp), _z(Fq, wq)
    d_pq = cosine(Zp.ravel(order="F"), Zq[pq].ravel(order="F"))
    d_qp = cosine(Zq.ravel(order="F"), Zp[qp].ravel(order="F"))
    return (d_pq + d_qp) / 2, d_pq, d_qp


def test_weighted_zscore_matches_numpy_average(rng):
    F = rng.standard_normal((40, 3)) * [1.0, 5.0, 0.1] + [0.0, 3.0, -2.0]
    w = rng.uniform(0.1, 7.0, 40)  # not normalised: the z-score must not depend on their sum
    assert np.allclose(zscore(F, w), _weighted_z(F, w), atol=1e-12)
    assert np.allclose(zscore(F, 3.0 * w), _weighted_z(F, w), atol=1e-12)
    assert np.allclose(zscore(F), scipy_zscore(F, axis=0), atol=1e-12)
    assert not np.allclose(zscore(F, w), zscore(F), atol=1e-3)
    # a constant column carries nothing: zeros, the others unchanged
    G = np.column_stack([F[:, 0], np.full(40, 2.5)])
    assert np.array_equal(zscore(G)[:, 1], np.zeros(40))
    assert np.allclose(zscore(G)[:, 0], scipy_zscore(F[:, 0]), atol=1e-12)


def test_field_distance_averages_two_different_directions(rng):
    """Many-to-one maps in both directions (not inverse bijections): d_pq != d_qp."""
    Fp = rng.standard_normal((60, 2))
    Fq = rng.standard_normal((45, 2)) + 0.5 * Fp[rng.integers(0, 60, 45)]
    pq = rng.integers(0, 45, 60)
    qp = rng.integers(0, 60, 45)
    d, d_pq, d_qp = field_distance(Fp, Fq, pq, qp)
    ref = _reference_distance(Fp, Fq, pq, qp)
    assert abs(ref[1] - ref[2]) > 0.05  # the two directions really differ
    assert (d, d_pq, d_qp) == pytest.approx(ref, abs=1e-12)
    # the map, not its index order: swapping P and Q swaps the directions exactly
    d2, a2, b2 = field_distance(Fq, Fp, qp, pq)
    assert (d2, a2, b2) == (d, d_qp, d_pq)
    wp, wq = rng.uniform(0.2, 3.0, 60), rng.uniform(0.2, 3.0, 45)
    got = field_distance(Fp, Fq, pq, qp, wp, wq)
    assert got == pytest.approx(_reference_distance(Fp, Fq, pq, qp, wp, wq), abs=1e-12)
    assert abs(got[0] - d) > 1e-3


class _GivenMaps(Correspondence):
    """A correspondence that returns fixed vertex maps, to test what similarity does with them."""

    name = "given"
    needs_spectra = False

    def __init__(self, pq=None, qp=None):
        self.pq, self.qp = pq, qp

    def match(self, mesh_a, spectrum_a, mesh_b, spectrum_b):
        # similarity may call it with the meshes in either order (its canonical order)
        ab = (self.pq, self.qp) if len(self.pq) == mesh_a.n_vertices else (self.qp, self.pq)
        return PointMap(np.asarray(ab[0]), np.asarray(ab[1]), info={"method": self.name})


@pytest.fixture(scope="module")
def meshes():
    # not shared topology, not uniform: the stretched ellipsoid's vertex areas vary by 4x
    a = ellipsoid(1.0, 0.8, 0.6, subdivisions=3)
    b = ellipsoid(1.6, 0.7, 0.4, subdivisions=2)
    return a, b


def _nearest_maps(a, b):
    pq = cKDTree(b.vertices).query(a.vertices)[1]
    qp = cKDTree(a.vertices).query(b.vertices)[1]
    return pq, qp


@pytest.mark.parametrize("weighted", [False, True])
def test_similarity_is_the_symmetrised_distance_over_the_map(meshes, weighted):
    a, b = meshes
    sa, sb = compute_spectrum(a, K, cache=False), compute_spectrum(b, K, cache=False)
    plugin = descriptors.get("hks", times=8)
    Fa, Fb = plugin.compute(sa), plugin.compute(sb)
    pq, qp = _nearest_maps(a, b)
    ref = _reference_distance(Fa, Fb, pq, qp, sa.mass if weighted else None,
                              sb.mass if weighted else None)
    assert abs(ref[1] - ref[2]) > 0.01
    for corr in ("nearest", _GivenMaps(pq, qp)):
        r = similarity(a, b, plugin, corr, k=K, weighted=weighted, cache=False)
        assert (r.distance, r.distance_pq, r.distance_qp) == pytest.approx(ref, abs=1e-9)
        assert r.similarity == pytest.approx(1 / (1 + ref[0]), abs=1e-12)
        assert r.weighted is weighted and r.points == a.n_vertices + b.n_vertices
        back = similarity(b, a, plugin, corr, k=K, weighted=weighted, cache=False)
        assert back.similarity == r.similarity
        assert (back.distance_pq, back.distance_qp) == (r.distance_qp, r.distance_pq)


def test_weighted_changes_the_similarity(meshes):
    a, b = meshes
    plain = similarity(a, b, "hks", "nearest", k=K, descriptor_params={"times": 8}, cache=False)
    area = similarity(a, b, "hks", "nearest", k=K, descriptor_params={"times": 8}, cache=False,
                      weighted=True)
    assert abs(plain.distance - area.distance) > 1e-3
    assert similarity(a, a, "hks", "nearest", k=K, weighted=True, cache=False).similarity == 1.0


def test_a_wrong_map_is_worse_than_the_right_one(meshes):
    a, b = meshes
    pq, qp = _nearest_maps(a, b)
    rng = np.random.default_rng(0)
    right = similarity(a, b, "hks", _GivenMaps(pq, qp), k=K, cache=False)
    wrong = similarity(a, b, "hks", _GivenMaps(rng.permutation(pq), rng.permutation(qp)), k=K,
                       cache=False)
    assert right.similarity > wrong.similarity + 0.05
