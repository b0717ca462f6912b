"""Similarity arithmetic (SPEC section 5) against hand-computed values."""

import numpy as np
import pytest

from hwks_lab.errors import HwksError
from hwks_lab.measure import (cosine_distance, d_cosine, field_distance, theoretical_similarity,
                              zscore)


def test_zscore_plain_and_weighted():
    x = np.array([1.0, 2.0, 3.0, 6.0])
    z = zscore(x)[:, 0]
    assert z.mean() == pytest.approx(0.0, abs=1e-15)
    assert z.std() == pytest.approx(1.0)
    # weights that count the last value three times = the plain z-score of the repeated data
    w = np.array([1.0, 1.0, 1.0, 3.0])
    zw = zscore(x, w)[:, 0]
    rep = np.array([1.0, 2.0, 3.0, 6.0, 6.0, 6.0])
    zr = (rep - rep.mean()) / rep.std()
    assert np.allclose(zw, zr[:4])


def test_zscore_refuses_constant_and_nan():
    with pytest.raises(HwksError, match="constant"):
        zscore(np.ones(10), source="flat.ply")
    with pytest.raises(HwksError, match="NaN"):
        zscore(np.array([1.0, np.nan, 2.0]))


def test_cosine_distance_known_values():
    u = np.array([1.0, 0.0])
    assert cosine_distance(u, np.array([0.0, 3.0])) == pytest.approx(1.0)
    assert cosine_distance(u, -2 * u) == pytest.approx(2.0)
    assert cosine_distance(u, 5 * u) == pytest.approx(0.0, abs=1e-15)
    a, b = np.array([1.0, 2.0, 2.0]), np.array([2.0, 1.0, 2.0])
    assert cosine_distance(a, b) == pytest.approx(1 - 8 / 9)
    assert cosine_distance(a, a) == 0.0  # exactly


def test_d_cosine_range():
    assert d_cosine(0.0) == 1.0
    assert d_cosine(2.0) == pytest.approx(1 / 3)
    assert d_cosine(1.0) == 0.5


def test_theoretical_similarity_eq19():
    a = np.zeros((2, 3))
    b = np.array([[3.0, 0, 0], [0, 4.0, 0]])
    assert theoretical_similarity(a, b) == pytest.approx(1 / (1 + 5.0))
    assert theoretical_similarity(a, a) == 1.0


def test_field_distance_is_symmetric_and_uses_the_map(rng):
    Fp = rng.standard_normal((50, 2))
    perm = rng.permutation(50)
    Fq = Fp[perm]  # Q is P with shuffled vertices: vertex i of Q is vertex perm[i] of P
    inv = np.argsort(perm)
    d, d_pq, d_qp = field_distance(Fp, Fq, inv, perm)
    assert d == pytest.approx(0.0, abs=1e-12) and d_pq == pytest.approx(0.0, abs=1e-12)
    # wrong maps that are not inverse bijections (many-to-one) give a positive distance whose
    # two directions differ; swapping the roles swaps the directions and keeps d
    wrong_pq, wrong_qp = rng.integers(0, 50, 50), rng.integers(0, 50, 50)
    d1, a1, b1 = field_distance(Fp, Fq, wrong_pq, wrong_qp)
    d2, a2, b2 = field_distance(Fq, Fp, wrong_qp, wrong_pq)
    assert d1 > 0.5 and abs(a1 - b1) > 1e-3
    assert d1 == pytest.approx((a1 + b1) / 2) and d1 == pytest.approx(d2)
    assert (a1, b1) == pytest.approx((b2, a2))


def test_field_distance_checks_maps(rng):
    F = rng.standard_normal((10, 1))
    with pytest.raises(HwksError, match="out of range"):
        field_distance(F, F, np.arange(10) + 1, np.arange(10))
    with pytest.raises(HwksError, match="shape"):
        field_distance(F, F, np.arange(9), np.arange(10))
