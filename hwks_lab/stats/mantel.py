"""Statistics of a study: how strongly skull similarity goes with face similarity.

The paper shows the relationship only as curves and heatmaps (Sec. 4.5); SPEC section 6 asks
for a test. The entries of two similarity matrices are not independent observations (every
subject enters N-1 pairs), so the p-value of a plain correlation is wrong; the Mantel test
permutes subjects instead, and the bootstrap interval resamples subjects.

Pairs of two rows of the same subject (several expressions of one face) are left out of every
statistic: they say how a subject varies, not how subjects relate.
"""

from __future__ import annotations

import numpy as np

from .options import PERMUTATIONS, RESAMPLES, SEED


def pair_index(subjects) -> tuple[np.ndarray, np.ndarray]:
    """``(iu, ju)``: the upper-triangle pairs ``i < j`` of rows of different subjects.

    Examples
    --------
    >>> iu, ju = pair_index(["a", "a", "b"])  # two rows of subject a: (0, 1) is left out
    >>> list(zip(iu.tolist(), ju.tolist()))
    [(0, 2), (1, 2)]
    """
    s = np.asarray(subjects)
    iu, ju = np.triu_indices(len(s), k=1)
    keep = s[iu] != s[ju]
    return iu[keep], ju[keep]


def _pearson(x, y) -> float:
    """Pearson r; NaN where x or y does not vary (the mean of equal values, subtracted, can
    leave rounding noise that would give a meaningless finite r)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if len(x) == 0 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    x, y = x - np.mean(x), y - np.mean(y)
    den = np.sqrt((x @ x) * (y @ y))
    return float(x @ y / den) if den > 0 else float("nan")


def pearson(A, B, subjects) -> float:
    """Pearson correlation of the between-subject entries of two square matrices."""
    iu, ju = pair_index(subjects)
    return _pearson(np.asarray(A)[iu, ju], np.asarray(B)[iu, ju])


def spearman(A, B, subjects) -> float:
    """Spearman rank correlation of the between-subject entries of two square matrices."""
    from scipy.stats import rankdata

    iu, ju = pair_index(subjects)
    return _pearson(rankdata(np.asarray(A)[iu, ju]), rankdata(np.asarray(B)[iu, ju]))


def subject_permutation(subjects, rng) -> np.ndarray:
    """A permutation of rows that moves whole subjects.

    Subjects with the same number of rows are exchanged among themselves and each keeps its
    rows in order, so that a permuted matrix has the same within-subject structure.
    """
    s = list(subjects)
    order: dict = {}
    for i, x in enumerate(s):
        order.setdefault(x, []).append(i)
    perm = np.arange(len(s))
    by_size: dict[int, list] = {}
    for x, rows in order.items():
        by_size.setdefault(len(rows), []).append(x)
    for group in by_size.values():
        targets = [group[i] for i in rng.permutation(len(group))]
        for src, dst in zip(group, targets):
            perm[order[src]] = order[dst]
    return perm


def permutation_p(observed, null) -> np.ndarray:
    """One-sided p ``(1 + #{null >= observed}) / (1 + len(null))``, per column of ``null``.

    The observed statistic counts as one of the permutations, so p is never 0; ties count
    against the observed value (a small tolerance absorbs rounding). An undefined statistic
    (NaN: e.g. a correlation of values that do not vary) has an undefined p (NaN, written as
    null): ``1 / (1 + len(null))`` beside it would read as the smallest possible p.

    Examples
    --------
    >>> float(permutation_p(0.5, [0.1, 0.5, 0.9]))
    0.75
    >>> float(permutation_p(float("nan"), [0.1, 0.5, 0.9]))
    nan
    """
    null = np.asarray(null, dtype=np.float64)
    obs = np.asarray(observed, dtype=np.float64)
    p = (1 + np.sum(null >= obs - 1e-12, axis=0)) / (1 + len(null))
    return np.where(np.isfinite(obs), p, np.nan)


def mantel(A, B, subjects, permutations: int = PERMUTATIONS, seed: int = SEED, method: str = "pearson") -> dict:
    """Mantel test of the association of two similarity matrices.

    The statistic is the correlation (``method``: pearson or spearman) of the between-subject
    entries; its null distribution comes from ``permutations`` random permutations of the
    subjects of ``B``. The p-value is one-sided (a positive association, as the paper expects):
    ``(1 + #{r_perm >= r}) / (1 + permutations)``.

    Returns
    -------
    dict
        ``r``, ``p``, ``permutations``, ``method``, ``alternative``.
    """
    from scipy.stats import rankdata

    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    iu, ju = pair_index(subjects)
    if len(iu) < 3:
        return {"r": float("nan"), "p": float("nan"), "permutations": 0, "method": method,
                "alternative": "greater"}
    rank = rankdata if method == "spearman" else (lambda x: x)
    x = rank(A[iu, ju])
    r = _pearson(x, rank(B[iu, ju]))
    rng = np.random.default_rng(seed)
    null = np.empty(permutations)
    for t in range(permutations):
        p = subject_permutation(subjects, rng)
        null[t] = _pearson(x, rank(B[p[iu], p[ju]]))
    p_value = permutation_p(r, null)
    return {"r": r, "p": float(p_value), "permutations": int(permutations), "method": method,
            "alternative": "greater"}


def min_distinct_resamples(level: float) -> int:
    """Distinct resamples a percentile interval at ``level`` needs: at least 20, and enough
    that each tail, ``(1 - level) / 2`` of the values, holds one (40 at 95%).

    Fewer distinct resamples (3 or 4 subjects have only 1 or 13 usable ones) give an
    interval whose ends are a few repeated values, a point interval at worst: a certainty
    the data cannot give.
    """
    return max(20, int(np.ceil(2 / (1 - level) - 1e-9)))


def bootstrap(A, B, subjects, resamples: int = RESAMPLES, level: float = 0.95, seed: int = SEED) -> dict:
    """Percentile bootstrap interval of the Pearson correlation, resampling subjects.

    Each resample draws subjects with replacement and takes all their rows; pairs of two
    copies of the same subject are left out. A resample is usable when it has at least 3
    such pairs and a finite r; two resamples are the same when they draw the same subjects
    (in any order). The interval is reported only where at least
    :func:`min_distinct_resamples` distinct usable resamples exist; otherwise ``low`` and
    ``high`` are NaN (null in JSON) and ``reason`` says why.

    Returns
    -------
    dict
        ``low``, ``high``, ``level``, ``resamples`` (usable), ``distinct`` (distinct usable),
        ``reason`` (None where the interval is reported).
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    s = np.asarray(subjects)
    names, inverse = np.unique(s, return_inverse=True)
    rows = [np.flatnonzero(inverse == k) for k in range(len(names))]
    rng = np.random.default_rng(seed)
    values, draws = [], set()
    for _ in range(resamples):
        pick = rng.integers(0, len(names), len(names))
        idx = np.concatenate([rows[k] for k in pick])
        draw = np.concatenate([np.full(len(rows[k]), t) for t, k in enumerate(pick)])
        subj = s[idx]
        iu, ju = np.triu_indices(len(idx), k=1)
        keep = (subj[iu] != subj[ju]) & (draw[iu] != draw[ju])
        if keep.sum() < 3:
            continue
        r = _pearson(A[idx[iu[keep]], idx[ju[keep]]], B[idx[iu[keep]], idx[ju[keep]]])
        if np.isfinite(r):
            values.append(r)
            draws.add(tuple(np.sort(pick)))
    need = min_distinct_resamples(level)
    out = {"low": float("nan"), "high": float("nan"), "level": level, "resamples": len(values),
           "distinct": len(draws), "reason": None}
    if len(draws) < need:
        out["reason"] = (f"{len(draws)} distinct usable resamples of {len(names)} subjects "
                         f"({len(values)} of {resamples} usable); a {100 * level:g}% interval "
                         f"needs at least {need}")
        return out
    lo, hi = np.quantile(values, [(1 - level) / 2, (1 + level) / 2])
    return {**out, "low": float(lo), "high": float(hi)}


def undefined_reason(a, b, pairs: int) -> str | None:
    """Why a correlation of the pair values ``a`` and ``b`` is undefined, or None."""
    if pairs < 3:
        return f"{pairs} between-subject pair(s): a correlation needs at least 3"
    flat = [name for name, v in (("skull", a), ("face", b)) if np.ptp(v) == 0]
    if flat:
        return (f"every between-subject pair has the same {' and '.join(flat)} similarity "
                "(do the rows point at one mesh?): a correlation of values that do not vary "
                "is undefined, and so is its p-value")
    return None


def relationship(S_skull, S_face, subjects, permutations: int = PERMUTATIONS, seed: int = SEED,
                 resamples: int = RESAMPLES) -> dict:
    """Everything ``relationship.json`` holds for two similarity matrices (same row order)."""
    A = np.asarray(S_skull, dtype=np.float64)
    B = np.asarray(S_face, dtype=np.float64)
    iu, _ = pair_index(subjects)
    m = mantel(A, B, subjects, permutations, seed)
    ms = mantel(A, B, subjects, permutations, seed, method="spearman")
    boot = bootstrap(A, B, subjects, resamples, seed=seed)
    ju = pair_index(subjects)[1]
    why = undefined_reason(A[iu, ju], B[iu, ju], len(iu))
    undefined = {"correlation": why} if why else {}
    if boot["reason"] and not why:
        undefined["bootstrap"] = boot["reason"]
    elif why:
        undefined["bootstrap"] = why
    return {
        "pearson": pearson(A, B, subjects),
        "spearman": spearman(A, B, subjects),
        "mantel_r": m["r"], "mantel_p": m["p"], "permutations": m["permutations"],
        "mantel_alternative": m["alternative"],
        "mantel_spearman_r": ms["r"], "mantel_spearman_p": ms["p"],
        "bootstrap_low": boot["low"], "bootstrap_high": boot["high"],
        "bootstrap_level": boot["level"], "bootstrap_resamples": boot["resamples"],
        "bootstrap_distinct": boot["distinct"], "undefined": undefined,
        "pairs": int(len(iu)), "subjects": int(len(set(subjects))), "rows": int(len(A)),
        "seed": int(seed),
        "note": "between-subject pairs only; Mantel permutes subjects, one-sided (greater); "
                "bootstrap percentile interval of the Pearson r, resampling subjects",
    }


# ---------------------------------------------------------------------------------------
# partial Mantel (issue 14): skull and face similarity, a third matrix held fixed
# ---------------------------------------------------------------------------------------
def group_matrix(groups) -> np.ndarray:
    """``C_ij = 1`` where rows i and j belong to different groups, 0 where to the same."""
    g = np.asarray(groups)
    return (g[:, None] != g[None, :]).astype(np.float64)


def _partial(ab, ac, bc) -> float:
    den = np.sqrt((1 - ac ** 2) * (1 - bc ** 2))
    return float((ab - ac * bc) / den) if den > 0 else float("nan")


def partial_mantel(A, B, C, subjects, permutations: int = PERMUTATIONS, seed: int = SEED) -> dict:
    """Partial Mantel test of A and B with C held fixed (Smouse, Long & Sokal 1986).

    The statistic is the partial Pearson correlation of the between-subject entries,
    ``(r_AB - r_AC r_BC) / sqrt((1 - r_AC^2)(1 - r_BC^2))``: the correlation of the residuals
    of A and of B after a linear regression on C. Its null distribution permutes the subjects
    of B (as :func:`mantel` does), A and C staying together; the p-value is one-sided
    (greater), ``(1 + #{r_perm >= r}) / (1 + permutations)``.

    Returns
    -------
    dict
        ``r``, ``p``, ``permutations``, ``alternative``.
    """
    A, B, C = (np.asarray(M, dtype=np.float64) for M in (A, B, C))
    iu, ju = pair_index(subjects)
    a, b, c = A[iu, ju], B[iu, ju], C[iu, ju]
    out = {"r": float("nan"), "p": float("nan"), "permutations": 0, "alternative": "greater"}
    if len(iu) < 4 or np.ptp(c) == 0:
        return out  # too few pairs, or a control that does not vary: nothing to hold fixed
    ac = _pearson(a, c)
    r = _partial(_pearson(a, b), ac, _pearson(b, c))
    null = np.empty(permutations)
    rng = np.random.default_rng(seed)
    for t in range(permutations):
        p = subject_permutation(subjects, rng)
        bp = B[p[iu], p[ju]]
        null[t] = _partial(_pearson(a, bp), ac, _pearson(bp, c))
    return {**out, "r": r, "p": float(permutation_p(r, null)), "permutations": int(permutations)}
