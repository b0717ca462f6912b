"""Skull -> face regression on arrays: scikit-learn and numpy side by side, planted and null
relationships, and a planted leak that the null check must catch."""

from __future__ import annotations

import numpy as np
import pytest

from hwks_lab.errors import HwksError
from hwks_lab.stats import prediction as pr
from hwks_lab.stats.covariation import subject_space


def _blocks(n=24, p=45, q=30, seed=0, strength=1.0, rank=3):
    """X random; Y = X through a rank-``rank`` map times ``strength``, plus unit noise."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, p))
    M = rng.normal(size=(p, rank)) @ rng.normal(size=(rank, q)) / np.sqrt(p * rank)
    Y = strength * X @ M + rng.normal(size=(n, q))
    return X, Y


@pytest.mark.parametrize("components", [1, 3, 6])
def test_pls_equals_scikit_learn(components):
    from sklearn.cross_decomposition import PLSRegression

    X, Y = _blocks()
    Xn = np.random.default_rng(5).normal(size=(4, X.shape[1]))
    ref = PLSRegression(components, scale=False, tol=1e-28, max_iter=20000).fit(X, Y)
    ours = pr.fit_pls(X, Y, components)
    assert np.allclose(ours.predict(Xn), ref.predict(Xn), atol=1e-8, rtol=0)
    assert np.allclose(ours.coef(), ref.coef_.T, atol=1e-8, rtol=0)


def test_subject_space_fit_equals_scikit_learn_on_the_full_training_rows():
    """Fitting the training rows of K (the whole cohort's subject space) predicts the held-out
    rows exactly as scikit-learn fitted on the training rows of the full blocks."""
    from sklearn.cross_decomposition import PLSRegression

    X, Y = _blocks(n=20, p=300, q=120, seed=2)
    sx, sy = subject_space(X), subject_space(Y)
    tr, te = np.arange(15), np.arange(15, 20)
    ours_K = pr.fit_pls(sx.K[tr], sy.K[tr], 4).predict(sx.K[te])        # (5, r_y)
    ours = Y.mean(axis=0) + sy.vectors(Y, ours_K.T).T                 # back to vertex space
    ref = PLSRegression(4, scale=False, tol=1e-28, max_iter=20000).fit(X[tr], Y[tr])
    assert np.allclose(ours, ref.predict(X[te]), atol=1e-8, rtol=0)


def test_ridge_equals_numpy_normal_equations():
    X, Y = _blocks(n=18, p=25, q=7, seed=3)
    Xc, Yc = X - X.mean(0), Y - Y.mean(0)
    s = np.linalg.svd(Xc, compute_uv=False)
    lam = 0.1 * np.mean(s[s > 1e-12 * s[0]] ** 2)
    B = np.linalg.solve(Xc.T @ Xc + lam * np.eye(X.shape[1]), Xc.T @ Yc)
    Xn = np.random.default_rng(1).normal(size=(3, X.shape[1]))
    ref = Y.mean(0) + (Xn - X.mean(0)) @ B
    assert np.allclose(pr.fit_ridge(X, Y, 0.1).predict(Xn), ref, atol=1e-8, rtol=0)


def _improvement(X, Y, method="pls", split=pr.kfold, seed=0):
    r = pr.cross_validate(X, Y, method, seed=seed, split=split)
    return pr.improvement(np.abs(r["predictions"] - Y), np.abs(r["baseline"] - Y))


@pytest.mark.parametrize("method", pr.METHODS)
def test_planted_linear_relationship_improves_clearly(method):
    X, Y = _blocks(n=40, p=30, q=60, seed=4, strength=4.0)
    assert _improvement(X, Y, method) > 0.4


def check_null_stays_near_zero(split) -> None:
    """The held-out error of independent blocks is no better than the mean face's."""
    for seed in range(2):
        X, Y = _blocks(n=30, p=80, q=60, seed=10 + seed, strength=0.0)
        assert abs(_improvement(X, Y, "pls", split, seed)) < 0.1


def _leaky(n, folds, seed):
    """A planted leak: every held-out subject is also in its own training fold."""
    return [(np.arange(n), te) for _, te in pr.kfold(n, folds, seed)]


def test_null_relationship_improvement_near_zero():
    check_null_stays_near_zero(pr.kfold)


def test_a_planted_leak_is_caught():
    with pytest.raises(AssertionError):
        check_null_stays_near_zero(_leaky)


def test_identification_finds_planted_faces_and_not_null_ones():
    X, Y = _blocks(n=30, p=20, q=40, seed=6, strength=6.0)
    r = pr.cross_validate(X, Y)
    ident = pr.identify(X, Y, r, permutations=19)
    assert ident["rank1"] > 0.6 and ident["p"] <= 0.05
    assert ident["chance"] == pytest.approx(np.mean(1 / np.bincount(r["fold"])[r["fold"]]))
    Xn, Yn = _blocks(n=30, p=20, q=40, seed=7, strength=0.0)
    null = pr.identify(Xn, Yn, pr.cross_validate(Xn, Yn), permutations=19)
    assert null["rank1"] < 0.6 and null["mean_rank"] > 1.5


def test_vertex_errors_are_distances():
    a = np.zeros((1, 2, 3))
    b = np.array([[[3.0, 4.0, 0.0], [0.0, 0.0, -2.0]]])
    assert pr.vertex_errors(a, b).tolist() == [[5.0, 2.0]]


def test_too_few_subjects_is_a_clear_error():
    X, Y = _blocks(n=4)
    with pytest.raises(HwksError, match="too few"):
        pr.cross_validate(X, Y)
