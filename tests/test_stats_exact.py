"""The study statistics against truths that do not come from the code.

On a few subjects every relabelling can be enumerated, which gives the exact permutation
p-value of the Mantel test (the random-permutation p must converge to it); Spearman is checked
against scipy on data where it differs from Pearson; the bootstrap interval against a plain
reference written from its docstring, and against properties any percentile interval has.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import pearsonr, rankdata, spearmanr

from hwks_lab.stats import mantel as stats

PERMUTATIONS = 3000
# the Monte Carlo p of PERMUTATIONS random relabellings has a standard error below 0.01
TOL = 0.03


def _similarity(n, rng):
    X = rng.normal(size=(n, 3))
    return 1 / (1 + np.linalg.norm(X[:, None] - X[None], axis=-1))


def _upper_between(A, subjects):
    s = np.asarray(subjects)
    iu, ju = np.triu_indices(len(s), 1)
    keep = s[iu] != s[ju]
    return A[iu[keep], ju[keep]]


def _relabellings(subjects):
    """Every row permutation that exchanges whole subjects of the same number of rows."""
    rows: dict = {}
    for i, x in enumerate(subjects):
        rows.setdefault(x, []).append(i)
    groups: dict = {}
    for x, r in rows.items():
        groups.setdefault(len(r), []).append(x)
    per_group = [list(itertools.permutations(g)) for g in groups.values()]
    for choice in itertools.product(*per_group):
        perm = np.arange(len(subjects))
        for group, image in zip(groups.values(), choice):
            for src, dst in zip(group, image):
                perm[rows[src]] = rows[dst]
        yield perm


def _exact(A, B, subjects, method="pearson", scheme="both", alternative="greater"):
    """Exact Mantel p over every relabelling (identity included); ``scheme='rows'`` permutes
    the rows of B only, ``alternative='two-sided'`` counts |r_perm| >= |r|."""
    rank = rankdata if method == "spearman" else (lambda v: v)
    x = rank(_upper_between(A, subjects))
    r = np.corrcoef(x, rank(_upper_between(B, subjects)))[0, 1]
    null = []
    for p in _relabellings(subjects):
        Bp = B[p][:, p] if scheme == "both" else B[p]
        null.append(np.corrcoef(x, rank(_upper_between(Bp, subjects)))[0, 1])
    null = np.asarray(null)
    if alternative == "greater":
        return r, float(np.mean(null >= r - 1e-12))
    return r, float(np.mean(np.abs(null) >= abs(r) - 1e-12))


@pytest.fixture(scope="module")
def five():
    """Five subjects (120 relabellings) whose Pearson r is negative and Spearman r positive."""
    rng = np.random.default_rng(0)
    A, B = _similarity(5, rng), _similarity(5, rng)
    return A, B, [f"s{i}" for i in range(5)]


@pytest.mark.parametrize("method", ["pearson", "spearman"])
def test_mantel_p_converges_to_the_exact_permutation_p(five, method):
    A, B, subjects = five
    r, exact = _exact(A, B, subjects, method)
    # the other schemes give other p-values on these data, so the comparison discriminates
    assert abs(_exact(A, B, subjects, method, scheme="rows")[1] - exact) > 2 * TOL or method == "spearman"
    assert abs(_exact(A, B, subjects, method, alternative="two-sided")[1] - exact) > 2 * TOL
    m = stats.mantel(A, B, subjects, permutations=PERMUTATIONS, seed=3, method=method)
    assert m["r"] == pytest.approx(r, abs=1e-12)
    assert m["p"] == pytest.approx(exact, abs=TOL)
    assert m["alternative"] == "greater" and m["method"] == method
    assert m["permutations"] == PERMUTATIONS
    # the seed fixes the relabellings: the same p again
    again = stats.mantel(A, B, subjects, permutations=300, seed=3, method=method)["p"]
    assert stats.mantel(A, B, subjects, permutations=300, seed=3, method=method)["p"] == again


def test_mantel_counts_ties_and_the_identity():
    """A matrix with itself on four subjects: only the identity of the 24 relabellings reaches
    r = 1, so the exact p is 1/24 (ties count, as ``r_perm >= r`` says)."""
    rng = np.random.default_rng(101)  # its own draws, whatever ran before
    A = _similarity(4, rng)
    subjects = list("abcd")
    assert _exact(A, A, subjects)[1] == pytest.approx(1 / 24)
    m = stats.mantel(A, A, subjects, permutations=PERMUTATIONS, seed=0)
    assert m["p"] == pytest.approx(1 / 24, abs=TOL / 2)
    # few permutations: the formula (1 + #{r_perm >= r}) / (1 + N) exactly, no subject moved
    # by chance to itself in 10 subjects' 3.6 million relabellings
    B = _similarity(10, rng)
    assert stats.mantel(B, B, list(range(10)), permutations=9, seed=0)["p"] == pytest.approx(0.1)


def test_mantel_with_repeated_rows_permutes_whole_subjects():
    """Subject a has two rows (two expressions): it can only map onto itself, the four
    one-row subjects are exchanged among themselves (24 relabellings)."""
    subjects = ["a", "a", "b", "c", "d", "e"]
    rng = np.random.default_rng(2)
    A, B = _similarity(6, rng), _similarity(6, rng)
    B[0, 1] = B[1, 0] = 0.01  # a within-subject pair: must not enter any statistic
    r, exact = _exact(A, B, subjects)
    m = stats.mantel(A, B, subjects, permutations=PERMUTATIONS, seed=5)
    assert m["r"] == pytest.approx(pearsonr(_upper_between(A, subjects),
                                            _upper_between(B, subjects))[0], abs=1e-12)
    assert m["p"] == pytest.approx(exact, abs=TOL)
    rel = stats.relationship(A, B, subjects, permutations=99, resamples=19)
    # 15 pairs of 6 rows, less the one pair of a's two rows; 5 subjects
    assert (rel["pairs"], rel["subjects"], rel["rows"]) == (14, 5, 6)


def test_relationship_reports_spearman_where_it_differs_from_pearson(five):
    A, B, subjects = five
    x, y = _upper_between(A, subjects), _upper_between(B, subjects)
    assert pearsonr(x, y)[0] < 0 < spearmanr(x, y)[0]  # the data discriminate the two
    rel = stats.relationship(A, B, subjects, permutations=PERMUTATIONS, resamples=199, seed=1)
    assert rel["pearson"] == pytest.approx(pearsonr(x, y)[0], abs=1e-12)
    assert rel["mantel_r"] == pytest.approx(pearsonr(x, y)[0], abs=1e-12)
    assert rel["spearman"] == pytest.approx(spearmanr(x, y)[0], abs=1e-12)
    assert rel["mantel_spearman_r"] == pytest.approx(spearmanr(x, y)[0], abs=1e-12)
    assert rel["mantel_p"] == pytest.approx(_exact(A, B, subjects)[1], abs=TOL)
    assert rel["mantel_spearman_p"] == pytest.approx(_exact(A, B, subjects, "spearman")[1], abs=TOL)
    assert (rel["pairs"], rel["subjects"], rel["rows"], rel["seed"]) == (10, 5, 5, 1)
    assert rel["permutations"] == PERMUTATIONS and rel["mantel_alternative"] == "greater"


def test_spearman_is_invariant_to_a_monotone_transform_and_pearson_is_not():
    rng = np.random.default_rng(103)  # its own draws, whatever ran before
    A = _similarity(8, rng)
    B = np.exp(12 * A)  # the same order of entries, far from linear
    subjects = list(range(8))
    assert stats.spearman(A, B, subjects) == pytest.approx(1.0)
    assert stats.pearson(A, B, subjects) < 0.99
    assert stats.mantel(A, B, subjects, 99, method="spearman")["r"] == pytest.approx(1.0)
    assert stats.mantel(A, B, subjects, 99)["r"] < 0.99


# ---------------------------------------------------------------------------------------
# bootstrap
# ---------------------------------------------------------------------------------------
def _reference_bootstrap(A, B, subjects, resamples, level, seed):
    """The docstring's procedure written plainly: draw subjects with replacement (the
    documented stream: ``rng.integers(0, n, n)`` over the sorted subject names), keep pairs
    of rows of different subjects, take the percentile interval of the Pearson r."""
    names = sorted(set(subjects))
    rows = {x: [i for i, s in enumerate(subjects) if s == x] for x in names}
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(resamples):
        pick = [names[k] for k in rng.integers(0, len(names), len(names))]
        idx = [(i, t, x) for t, x in enumerate(pick) for i in rows[x]]
        a, b = [], []
        for (i, _, x), (j, _, y) in itertools.combinations(idx, 2):
            if x != y:
                a.append(A[i, j])
                b.append(B[i, j])
        if len(a) >= 3 and np.std(a) > 0 and np.std(b) > 0:
            values.append(pearsonr(a, b)[0])
    return np.quantile(values, [(1 - level) / 2, (1 + level) / 2]), len(values)


@pytest.fixture(scope="module")
def cohort30():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(30, 3))
    Y = X + 0.8 * rng.normal(size=(30, 3))  # related, r about 0.5
    sim = lambda Z: 1 / (1 + np.linalg.norm(Z[:, None] - Z[None], axis=-1))  # noqa: E731
    return sim(X), sim(Y), [f"s{i:02d}" for i in range(30)]


def test_bootstrap_matches_the_reference_percentile_interval():
    rng = np.random.default_rng(9)
    A, B = _similarity(7, rng), _similarity(7, rng)
    subjects = ["a", "a", "b", "c", "d", "e", "f"]  # a repeated subject: copies never pair
    (lo, hi), n = _reference_bootstrap(A, B, subjects, 300, 0.9, seed=11)
    got = stats.bootstrap(A, B, subjects, resamples=300, level=0.9, seed=11)
    assert got["resamples"] == n
    assert got["low"] == pytest.approx(lo, abs=1e-12) and got["high"] == pytest.approx(hi, abs=1e-12)
    assert got["level"] == 0.9


def test_bootstrap_interval_is_ordered_nested_and_holds_the_estimate(cohort30):
    A, B, subjects = cohort30
    r = stats.pearson(A, B, subjects)
    iv = {lv: stats.bootstrap(A, B, subjects, resamples=400, level=lv, seed=2) for lv in (0.5, 0.9, 0.99)}
    for lv, b in iv.items():
        assert b["low"] < r < b["high"], lv
        assert b["resamples"] == 400
    # the same draws at every level: a wider level gives a wider interval around the same values
    assert iv[0.99]["low"] < iv[0.9]["low"] < iv[0.5]["low"] < iv[0.5]["high"] < iv[0.9]["high"] < iv[0.99]["high"]
    # a 50% interval holds about half the resampled values: well inside the 90% one
    assert iv[0.5]["high"] - iv[0.5]["low"] < 0.6 * (iv[0.9]["high"] - iv[0.9]["low"])
    rel = stats.relationship(A, B, subjects, permutations=9, resamples=400, seed=2)
    b95 = stats.bootstrap(A, B, subjects, resamples=400, level=0.95, seed=2)
    assert (rel["bootstrap_low"], rel["bootstrap_high"]) == (b95["low"], b95["high"])
    assert rel["bootstrap_level"] == 0.95 and rel["bootstrap_resamples"] == 400


def test_three_pairs_are_enough_and_two_are_not():
    """The smallest inputs: three subjects give three pairs and a statistic; two give none."""
    rng = np.random.default_rng(104)  # its own draws, whatever ran before
    A, B = _similarity(3, rng), _similarity(3, rng)
    m = stats.mantel(A, B, list("abc"), permutations=50)
    assert np.isfinite(m["r"]) and m["permutations"] == 50
    assert m["r"] == pytest.approx(pearsonr(_upper_between(A, list("abc")), _upper_between(B, list("abc")))[0])
    two = stats.mantel(A[:2, :2], B[:2, :2], list("ab"), permutations=50)
    assert np.isnan(two["r"]) and np.isnan(two["p"]) and two["permutations"] == 0
    # a bootstrap resample of three distinct subjects (6 of 27 draws) has three pairs and counts,
    # but all of them are the cohort itself: one distinct resample, no interval (issue 27)
    (lo, hi), n = _reference_bootstrap(A, B, list("abc"), 200, 0.9, seed=4)
    got = stats.bootstrap(A, B, list("abc"), resamples=200, level=0.9, seed=4)
    assert got["resamples"] == n > 20 and lo == pytest.approx(hi) and got["distinct"] == 1
    assert np.isnan(got["low"]) and np.isnan(got["high"]) and "1 distinct" in got["reason"]
    none = stats.bootstrap(A[:2, :2], B[:2, :2], list("ab"), resamples=20)
    assert none["resamples"] == 0 and np.isnan(none["low"]) and np.isnan(none["high"])
