"""Covariation statistics against truths: reference implementations, enumeration, calibration.

References do not come from the code under test: scikit-learn's PLSSVD, CCA and PLSRegression,
numpy on the full (p, q) cross-covariance, p-values by enumerating every permutation of a few
subjects, and blocks with a planted coupling.
"""

import itertools
import math

import numpy as np
import pytest

from hwks_lab.errors import HwksError
from hwks_lab.stats import covariation as cv
from hwks_lab.stats import identification as idf
from hwks_lab.stats import mantel as stats


def _blocks(n=12, p=7, q=5, coupling=1.0, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, p)) + 3.0
    Y = rng.normal(size=(n, q)) - 1.0
    Y[:, :2] += coupling * X[:, :2] @ np.array([[1.0, 0.5], [-0.3, 1.0]])
    return X, Y


def _centre(X):
    return X - X.mean(axis=0)


def test_subject_space_keeps_every_inner_product():
    X, _ = _blocks(n=9, p=40)
    s = cv.subject_space(X)
    Xc = _centre(X)
    assert np.allclose(s.K @ s.K.T, Xc @ Xc.T, atol=1e-10)
    assert np.allclose(s.U.T @ s.U, np.eye(len(s.s)), atol=1e-10)
    V = s.vectors(X, np.eye(len(s.s)))
    assert np.allclose(s.K @ V.T, Xc, atol=1e-9)  # X_c = K V^T
    assert len(s.s) == 8  # rank n - 1 after centring


def test_subject_space_keeps_small_but_real_directions():
    rng = np.random.default_rng(1)
    U = np.linalg.qr(rng.normal(size=(9, 9)))[0]
    U = U - U.mean(axis=0)  # rows centred: the block is its own centred block
    U = np.linalg.qr(U)[0][:, :6]
    V = np.linalg.qr(rng.normal(size=(50, 6)))[0]
    s_true = 10.0 ** -np.arange(6.0)  # 1 .. 1e-5: a spread of five decades
    X = (U * s_true) @ V.T + 7.0
    s = cv.subject_space(X)
    assert len(s.s) == 6
    assert np.allclose(s.s, s_true, rtol=1e-6)


def test_subject_space_reads_in_chunks(monkeypatch):
    X, _ = _blocks(n=8, p=301)
    whole = cv.subject_space(X).K
    monkeypatch.setattr(cv, "_CHUNK", 8 * 7)  # 7 columns at a time, last chunk partial
    part = cv.subject_space(X).K
    assert np.allclose(np.abs(whole), np.abs(part), atol=1e-10)


def test_pls_equals_the_full_cross_covariance_and_sklearn():
    from sklearn.cross_decomposition import PLSSVD

    X, Y = _blocks(n=15, p=9, q=6)
    n = len(X)
    sx, sy = cv.subject_space(X), cv.subject_space(Y)
    res = cv.pls(sx.K, sy.K, axes=4, permutations=0)
    U, d, Vt = np.linalg.svd(_centre(X).T @ _centre(Y) / (n - 1))
    got = [a["singular_value"] for a in res["axes"]]
    assert np.allclose(got, d[:4], rtol=1e-8, atol=1e-12)
    assert np.allclose([a["covariance_fraction"] for a in res["axes"]], d[:4] ** 2 / (d ** 2).sum(),
                       rtol=1e-8)
    ref = PLSSVD(n_components=4, scale=False).fit(X, Y)
    tx, ty = ref.transform(X, Y)
    r_ref = [np.corrcoef(tx[:, k], ty[:, k])[0, 1] for k in range(4)]
    assert np.allclose([a["r"] for a in res["axes"]], r_ref, atol=1e-8)
    u = sx.vectors(X, res["a"])  # loadings in vertex space
    v = sy.vectors(Y, res["b"])
    for k in range(4):
        assert abs(abs(u[:, k] @ ref.x_weights_[:, k]) - 1) < 1e-8
        assert abs(abs(v[:, k] @ ref.y_weights_[:, k]) - 1) < 1e-8
        assert np.sign(u[:, k] @ U[:, k]) == np.sign(v[:, k] @ Vt[k])  # pairs keep one sign


def test_rv_equals_its_definition_on_the_full_matrices():
    X, Y = _blocks(n=11, p=8, q=13)
    Xc, Yc = _centre(X), _centre(Y)
    Sxy, Sxx, Syy = Xc.T @ Yc, Xc.T @ Xc, Yc.T @ Yc
    ref = np.trace(Sxy @ Sxy.T) / np.sqrt(np.trace(Sxx @ Sxx) * np.trace(Syy @ Syy))
    got = cv.rv(cv.subject_space(X).K, cv.subject_space(Y).K, permutations=0)["value"]
    assert abs(got - ref) < 1e-10


def test_cca_without_ridge_equals_sklearn():
    from sklearn.cross_decomposition import CCA

    X, Y = _blocks(n=40, p=4, q=3, coupling=0.7, seed=3)
    res = cv.cca(cv.subject_space(X).K, cv.subject_space(Y).K, components=2, ridge=0.0)
    ref = CCA(n_components=2, scale=False, max_iter=100000, tol=1e-15).fit(X, Y)
    tx, ty = ref.transform(X, Y)
    r_ref = [np.corrcoef(tx[:, k], ty[:, k])[0, 1] for k in range(2)]
    assert np.allclose(res["r"], r_ref, atol=1e-8)
    # and the textbook definition: singular values of Sxx^-1/2 Sxy Syy^-1/2
    Xc, Yc = _centre(X), _centre(Y)

    def inv_sqrt(S):
        w, E = np.linalg.eigh(S)
        return E @ np.diag(w ** -0.5) @ E.T

    rho = np.linalg.svd(inv_sqrt(Xc.T @ Xc) @ Xc.T @ Yc @ inv_sqrt(Yc.T @ Yc), compute_uv=False)
    assert np.allclose(res["r"], rho[:2], atol=1e-8)


def test_ridge_cca_equals_the_full_dimensional_computation():
    X, Y = _blocks(n=10, p=30, q=25, seed=5)  # p, q > n: plain CCA would give r = 1
    ridge = 0.3
    res = cv.cca(cv.subject_space(X).K, cv.subject_space(Y).K, components=3, ridge=ridge)
    Xc, Yc = _centre(X), _centre(Y)

    def reg_inv_sqrt(Z):
        s = np.linalg.svd(Z, compute_uv=False)
        lam = ridge * np.mean(s[s > 1e-10 * s[0]] ** 2)
        w, E = np.linalg.eigh(Z.T @ Z + lam * np.eye(Z.shape[1]))
        return E @ np.diag(w ** -0.5) @ E.T

    Wx, Wy = reg_inv_sqrt(Xc), reg_inv_sqrt(Yc)
    P, rho, Qt = np.linalg.svd(Wx @ Xc.T @ Yc @ Wy)
    tx, ty = Xc @ Wx @ P[:, :3], Yc @ Wy @ Qt[:3].T
    r_ref = [np.corrcoef(tx[:, k], ty[:, k])[0, 1] for k in range(3)]
    assert np.allclose(res["r"], r_ref, atol=1e-8)
    assert max(res["r"]) < 1 - 1e-6


def test_cca_chooses_a_ridge_by_cross_validation_and_checks_it():
    X, Y = _planted(n=40)
    Kx, Ky = cv.subject_space(X).K, cv.subject_space(Y).K
    res = cv.cca(Kx, Ky)
    assert res["ridge"] in cv.RIDGE_GRID
    scores = [cv._cca_cv(Kx, Ky, c, 5, 0) for c in cv.RIDGE_GRID]
    assert res["r_cv"] == pytest.approx(max(scores))
    assert res["r_cv"] > 0.7  # the planted coupling is found out of sample
    Kz = cv.subject_space(np.random.default_rng(9).normal(size=Y.shape)).K
    assert cv.cca(Kx, Kz)["r_cv"] < 0.5  # and not where there is none
    with pytest.raises(HwksError, match="ridge"):
        cv.cca(Kx, Ky, ridge=-1.0)


def test_cca_cross_validation_equals_a_full_space_reference():
    X, Y = _planted(n=30, skull_v=40, face_v=30, region=slice(10, 20), seed=4)
    X = X + 5.0  # an offset that must not matter
    n, folds, ridge = len(X), 5, 0.5
    fold = np.random.default_rng(0).permutation(n) % folds  # the documented split
    tx, ty = np.empty(n), np.empty(n)

    def weights(Z):
        Zc = Z - Z.mean(0)
        s = np.linalg.svd(Zc, compute_uv=False)
        lam = ridge * np.mean(s[s > 1e-12 * s[0]] ** 2)
        w, E = np.linalg.eigh(Zc.T @ Zc + lam * np.eye(Z.shape[1]))
        return Zc, E @ np.diag(w ** -0.5) @ E.T

    for f in range(folds):
        tr, te = fold != f, fold == f
        (Xc, Wx), (Yc, Wy) = weights(X[tr]), weights(Y[tr])
        P, _, Qt = np.linalg.svd(Wx @ Xc.T @ Yc @ Wy)
        tx[te] = X[te] @ Wx @ P[:, 0]
        ty[te] = Y[te] @ Wy @ Qt[0]
        tx[te] -= tx[te].mean()  # within-fold correlation, pooled (sign-free)
        ty[te] -= ty[te].mean()
    ref = tx @ ty / np.sqrt((tx @ tx) * (ty @ ty))
    got = cv._cca_cv(cv.subject_space(X).K, cv.subject_space(Y).K, ridge, folds, 0)
    assert got == pytest.approx(ref, abs=1e-8)


def _exact_p(stat, Kx, Ky):
    n = len(Kx)
    obs = stat(Kx, Ky)
    values = [stat(Kx, Ky[list(p)]) for p in itertools.permutations(range(n))]
    return sum(v >= obs - 1e-12 for v in values) / math.factorial(n)


@pytest.mark.parametrize("which", ["pls", "rv"])
def test_permutation_p_matches_enumeration(which):
    X, Y = _blocks(n=6, p=5, q=4, coupling=0.4, seed=11)
    Kx, Ky = cv.subject_space(X).K, cv.subject_space(Y).K
    if which == "pls":
        def stat(a, b):
            t = np.linalg.svd(_centre(a).T @ _centre(b))
            return np.corrcoef(a @ t[0][:, 0], b @ t[2][0])[0, 1]
        got = cv.pls(Kx, Ky, axes=1, permutations=6000, seed=1)["axes"][0]["p"]
    else:
        def stat(a, b):
            Ga, Gb = a @ a.T, b @ b.T
            return (Ga * Gb).sum() / np.sqrt((Ga * Ga).sum() * (Gb * Gb).sum())
        got = cv.rv(Kx, Ky, permutations=6000, seed=1)["p"]
    exact = _exact_p(stat, Kx, Ky)
    assert 0.02 < exact < 0.9
    assert abs(got - exact) < 4 * np.sqrt(exact * (1 - exact) / 6000) + 1e-3


def test_effect_size_is_standardised_against_the_permutations():
    null = np.array([[0.0], [1.0], [2.0]])
    allv = np.array([4.0, 0.0, 1.0, 2.0])
    assert cv.effect_size(4.0, null)[0] == pytest.approx((4 - allv.mean()) / allv.std())


def test_p_values_are_calibrated_under_independence():
    ps_pls, ps_rv, rank1 = [], [], []
    for seed in range(60):
        X, Y = _blocks(n=14, p=6, q=5, coupling=0.0, seed=100 + seed)
        Kx, Ky = cv.subject_space(X).K, cv.subject_space(Y).K
        ps_pls.append(cv.pls(Kx, Ky, axes=1, permutations=99, seed=seed)["axes"][0]["p"])
        ps_rv.append(cv.rv(Kx, Ky, permutations=99, seed=seed)["p"])
        ranks, gallery = idf.block_ranks(Kx, Ky, components=1, seed=seed)
        rank1.append(np.mean(ranks == 1) - np.mean(1 / gallery))
    for ps in (ps_pls, ps_rv):
        ps = np.array(ps)
        assert 0.2 < np.mean(ps) < 0.8  # uniform on (0, 1]: mean 1/2
        assert np.mean(ps <= 0.05) < 0.15
        assert np.mean(ps <= 0.5) > 0.3
    assert abs(np.mean(rank1)) < 0.06  # rank-1 minus chance


def _planted(n=40, skull_v=300, face_v=200, region=slice(120, 150), seed=0, strength=1.0):
    """Face vertices in ``region`` follow the skull's latent variables; the rest do not."""
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n, 3))
    X = z @ rng.normal(size=(3, skull_v)) + 0.5 * rng.normal(size=(n, skull_v))
    Y = rng.normal(size=(n, face_v))
    Y[:, region] = strength * z @ rng.normal(size=(3, region.stop - region.start)) \
        + 0.3 * rng.normal(size=(n, region.stop - region.start))
    return X, Y


def test_planted_coupling_is_found_where_it_was_planted():
    region = slice(120, 150)
    X, Y = _planted(region=region)
    sx, sy = cv.subject_space(X), cv.subject_space(Y)
    res = cv.pls(sx.K, sy.K, axes=2, permutations=199, seed=0)
    assert res["axes"][0]["p"] < 0.01
    assert res["axes"][0]["z"] > 2
    load = np.abs(sy.vectors(Y, res["b"])[:, 0])
    top = np.argsort(load)[::-1][:len(load) // 10]  # the top decile: 20 vertices
    inside = np.mean((top >= region.start) & (top < region.stop))
    assert inside > 0.8
    assert cv.rv(sx.K, sy.K, permutations=199)["p"] < 0.01
    ident = idf.identify_blocks(sx.K, sy.K, components=3, permutations=49)
    assert ident["rank1"] > 5 * ident["chance"]
    assert ident["p"] == pytest.approx(1 / 50)
    assert ident["cmc"][-1] == 1.0 and np.all(np.diff(ident["cmc"]) >= 0)


def test_identification_prediction_equals_sklearn_pls_regression():
    from sklearn.cross_decomposition import PLSRegression

    X, Y = _blocks(n=20, p=8, q=6, coupling=1.0, seed=4)
    sx, sy = cv.subject_space(X), cv.subject_space(Y)
    keep = np.arange(20) != 3
    ref = PLSRegression(n_components=1, scale=False, tol=1e-15, max_iter=10000)
    y_ref = ref.fit(X[keep], Y[keep]).predict(X[3:4])[0]
    y = idf.pls_predict(sx.K[keep], sy.K[keep], sx.K[3], components=1)[0]
    # back to face space: Y = mean + K V^T
    V = sy.vectors(Y, np.eye(len(sy.s)))
    assert np.allclose(Y.mean(axis=0) + y @ V.T, y_ref, atol=1e-8)


def test_block_ranks_equal_a_full_space_cross_validation():
    X, Y = _blocks(n=12, p=9, q=7, coupling=0.6, seed=8)
    n, c = len(X), 2
    fold = np.random.default_rng(5).permutation(n) % 3  # the split the code is asked for
    ranks = np.empty(n, int)
    for f in range(3):  # written out on the raw blocks, no subject space
        tr, te = np.flatnonzero(fold != f), np.flatnonzero(fold == f)
        Xc, Yc = X[tr] - X[tr].mean(0), Y[tr] - Y[tr].mean(0)
        W = np.linalg.svd(Xc.T @ Yc)[0][:, :c]
        T = Xc @ W
        B = np.linalg.solve(T.T @ T, T.T @ Yc)
        for i in te:
            y = Y[tr].mean(0) + (X[i] - X[tr].mean(0)) @ W @ B
            d = {j: np.linalg.norm(Y[j] - y) for j in te}
            ranks[i] = 1 + sum(d[j] <= d[i] for j in te if j != i)
    got, gallery = idf.block_ranks(cv.subject_space(X).K, cv.subject_space(Y).K, components=c,
                                   folds=3, seed=5)
    assert got.tolist() == ranks.tolist()
    assert gallery.tolist() == [4] * n
    with pytest.raises(HwksError, match="components"):
        idf.block_ranks(cv.subject_space(X).K, cv.subject_space(Y).K, components=7, folds=3)
    with pytest.raises(HwksError, match="folds"):
        idf.block_ranks(cv.subject_space(X).K, cv.subject_space(Y).K, folds=1)


def test_identification_is_at_chance_for_independent_high_dimensional_blocks():
    # many more vertices than subjects: a gallery of training faces would rank the own face
    # last (or, with the model refitted per face, first) without any coupling
    mean_rank, rank1 = [], []
    for seed in range(12):
        rng = np.random.default_rng(seed)
        Kx = cv.subject_space(rng.normal(size=(20, 400))).K
        Ky = cv.subject_space(rng.normal(size=(20, 600))).K
        ranks, gallery = idf.block_ranks(Kx, Ky, components=2, folds=2, seed=seed)
        assert gallery.tolist() == [10] * 20
        mean_rank.append(ranks.mean())
        rank1.append(np.mean(ranks == 1))
    assert abs(np.mean(mean_rank) - 5.5) < 0.8  # uniform ranks 1..10
    assert abs(np.mean(rank1) - 0.1) < 0.07


def test_similarity_ranks_equal_a_plain_loop():
    rng = np.random.default_rng(1)
    n = 7
    A = rng.random((n, n)); A = (A + A.T) / 2
    B = 0.3 * A + rng.random((n, n)); B = (B + B.T) / 2
    ranks = []
    for i in range(n):
        score = []
        for j in range(n):
            k = [t for t in range(n) if t not in (i, j)]
            score.append(1 - np.corrcoef(A[i, k], B[j, k])[0, 1])
        ranks.append(1 + sum(score[j] <= score[i] for j in range(n) if j != i))
    assert idf.similarity_ranks(A, B).tolist() == ranks
    assert len(set(ranks)) > 2  # a ranking with something to get wrong
    assert idf.similarity_ranks(A, A).tolist() == [1] * n


def test_ties_count_against_the_own_face():
    D = np.array([[1.0, 1.0, 3.0], [2.0, 1.0, 0.5], [4.0, 5.0, 0.0]])
    assert idf._rank_of_truth(D).tolist() == [2, 2, 1]


def test_identification_p_and_chance_on_a_perfect_ranking():
    res = idf.identification(lambda perm: (np.arange(1, 6) if perm is not None else np.ones(5, int),
                                           np.full(5, 5)), permutations=9)
    assert res["rank1"] == 1.0 and res["chance"] == 0.2 and res["p"] == pytest.approx(0.1)
    assert res["cmc"] == [1.0] * 5
    assert idf.cmc([1, 3, 2, 5, 1]).tolist() == [0.4, 0.6, 0.8, 0.8, 1.0]


# --- GPA ------------------------------------------------------------------------------------
def _rotation(rng):
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def test_gpa_removes_location_scale_and_rotation():
    rng = np.random.default_rng(0)
    base = rng.normal(size=(50, 3))
    shapes = [base + 0.05 * rng.normal(size=base.shape) for _ in range(6)]
    moved = np.stack([3.0 * (k + 1) * s @ _rotation(rng).T + rng.normal(size=3) * 10
                      for k, s in enumerate(shapes)])
    a = cv.gpa(np.stack(shapes))
    b = cv.gpa(moved)
    assert np.allclose(a.mean(axis=1), 0, atol=1e-12)
    assert np.allclose((b ** 2).sum(axis=(1, 2)), 1.0)
    # Procrustes distances between aligned shapes do not depend on how they were placed
    da = np.linalg.norm(a[:, None] - a[None], axis=(2, 3))
    db = np.linalg.norm(b[:, None] - b[None], axis=(2, 3))
    assert np.allclose(da, db, atol=1e-7)
    # copies of one shape become one configuration
    same = cv.gpa(np.stack([2 * base @ _rotation(rng).T + 1 for _ in range(4)]))
    assert np.allclose(same, same[0], atol=1e-9)


def test_gpa_converges_to_a_fixed_point():
    rng = np.random.default_rng(5)
    base = rng.normal(size=(40, 3))
    P = np.stack([(base + 0.3 * rng.normal(size=base.shape)) @ _rotation(rng).T for _ in range(7)])
    out = cv.gpa(P)
    mean = out.mean(axis=0)
    for x in out:  # each configuration is already best rotated onto the mean (Kabsch)
        U, _, Vt = np.linalg.svd(x.T @ mean)
        assert np.allclose(U @ Vt, np.eye(3), atol=1e-6)


def test_gpa_does_not_reflect():
    rng = np.random.default_rng(2)
    base = rng.normal(size=(30, 3))
    mirrored = base * np.array([-1.0, 1.0, 1.0])
    out = cv.gpa(np.stack([base, mirrored]))
    assert np.linalg.norm(out[0] - out[1]) > 0.1  # a mirror image is a different shape


def test_bad_blocks_are_refused():
    with pytest.raises(HwksError, match="subjects"):
        cv.subject_space(np.ones((2, 5)))
    with pytest.raises(HwksError, match="same block"):
        cv.subject_space(np.ones((5, 4)))
    with pytest.raises(HwksError, match="NaN"):
        cv.subject_space(np.full((5, 4), np.nan))
    with pytest.raises(HwksError, match="different numbers"):
        cv.rv(np.ones((4, 2)), np.ones((5, 2)))
    with pytest.raises(HwksError, match="positions"):
        cv.gpa(np.ones((4, 5, 2)))


# --- partial Mantel -------------------------------------------------------------------------
def _residual_partial(A, B, C, subjects):
    """Independent: correlation of the residuals of A and B regressed on C (least squares)."""
    iu, ju = stats.pair_index(subjects)
    a, b, c = A[iu, ju], B[iu, ju], C[iu, ju]
    D = np.column_stack([np.ones_like(c), c])
    ra = a - D @ np.linalg.lstsq(D, a, rcond=None)[0]
    rb = b - D @ np.linalg.lstsq(D, b, rcond=None)[0]
    return float(ra @ rb / np.sqrt((ra @ ra) * (rb @ rb)))


def _sym(rng, n):
    M = rng.random((n, n))
    return (M + M.T) / 2


def test_partial_mantel_equals_a_residual_regression():
    rng = np.random.default_rng(3)
    n = 12
    groups = ["f", "m"] * 6
    C = stats.group_matrix(groups)
    A = _sym(rng, n) + C
    B = 0.5 * A + _sym(rng, n) + 2 * C
    subjects = [f"s{i}" for i in range(n)]
    res = stats.partial_mantel(A, B, C, subjects, permutations=99)
    assert res["r"] == pytest.approx(_residual_partial(A, B, C, subjects), abs=1e-10)
    assert res["r"] < stats.pearson(A, B, subjects)  # group explained part of the association


def test_partial_mantel_p_matches_enumeration():
    rng = np.random.default_rng(7)
    n = 6
    C = stats.group_matrix(list("aabbab"))
    A = _sym(rng, n) + C
    B = 0.2 * A + _sym(rng, n)
    subjects = list("uvwxyz")
    obs = _residual_partial(A, B, C, subjects)
    values = []
    for p in itertools.permutations(range(n)):
        p = np.array(p)
        values.append(_residual_partial(A, B[np.ix_(p, p)], C, subjects))
    exact = np.mean(np.array(values) >= obs - 1e-12)
    got = stats.partial_mantel(A, B, C, subjects, permutations=6000, seed=2)["p"]
    assert 0.02 < exact < 0.95
    assert abs(got - exact) < 4 * np.sqrt(exact * (1 - exact) / 6000) + 1e-3


def test_partial_mantel_without_variation_in_the_control_is_nan():
    A = _sym(np.random.default_rng(0), 6)
    res = stats.partial_mantel(A, A, np.zeros((6, 6)), list("abcdef"), permutations=9)
    assert np.isnan(res["r"]) and np.isnan(res["p"])
