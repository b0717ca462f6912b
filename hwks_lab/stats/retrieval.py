"""Scores of one similarity matrix: identity retrieval, separation, morph monotonicity.

Pure functions of a matrix and its rows' subjects (no disk): what :mod:`hwks_lab.tuning`
chooses descriptor parameters by, and the top-1 retrieval a study reports per descriptor.
"""

from __future__ import annotations

import numpy as np


def retrieval(S: np.ndarray, subjects, queries=None) -> dict:
    """Top-1 accuracy and mean rank of identity retrieval.

    Each query row is compared with every *other* row (the gallery); a query counts when its
    subject has at least one other row. ``queries`` restricts which rows are queries.
    """
    S = np.asarray(S, dtype=float)
    subjects = np.asarray(subjects)
    n = len(subjects)
    rows = range(n) if queries is None else queries
    hits, ranks = [], []
    for i in rows:
        others = np.array([j for j in range(n) if j != i])
        same = subjects[others] == subjects[i]
        if not same.any():
            continue
        order = np.argsort(-S[i, others], kind="stable")
        first = int(np.flatnonzero(same[order])[0])
        hits.append(first == 0)
        ranks.append(first + 1)
    if not hits:
        return {"top1": np.nan, "mean_rank": np.nan, "queries": 0}
    return {"top1": float(np.mean(hits)), "mean_rank": float(np.mean(ranks)), "queries": len(hits)}


def separation(S: np.ndarray, subjects, rows=None) -> dict:
    """ROC AUC and d' of same-subject vs different-subject similarities (pairs touching ``rows``)."""
    S = np.asarray(S, dtype=float)
    subjects = np.asarray(subjects)
    n = len(subjects)
    keep = np.zeros(n, bool)
    keep[list(range(n)) if rows is None else list(rows)] = True
    iu, ju = np.triu_indices(n, 1)
    sel = keep[iu] | keep[ju]
    vals = S[iu[sel], ju[sel]]
    same = subjects[iu[sel]] == subjects[ju[sel]]
    if same.sum() == 0 or (~same).sum() == 0:
        return {"separation_auc": np.nan, "separation_d": np.nan}
    a, b = vals[same], vals[~same]
    # Mann-Whitney U / (n_a n_b), ties counted half
    greater = (a[:, None] > b[None, :]).sum() + 0.5 * (a[:, None] == b[None, :]).sum()
    auc = float(greater / (len(a) * len(b)))
    pooled = np.sqrt(0.5 * (a.var() + b.var()))
    d = float((a.mean() - b.mean()) / pooled) if pooled > 0 else np.inf
    return {"separation_auc": auc, "separation_d": d}


def morph_monotonicity(S: np.ndarray, sequence, step, rows=None) -> dict:
    """Mean Kendall tau of similarity-to-step-0 against step over the morph sequences."""
    from scipy.stats import kendalltau

    S = np.asarray(S, dtype=float)
    sequence = np.asarray(sequence)
    step = np.asarray(step)
    taus = []
    for seq in np.unique(sequence[~_isnan(sequence)]):
        idx = np.flatnonzero(sequence == seq)
        if rows is not None and not set(idx) & set(rows):
            continue
        order = idx[np.argsort(step[idx])]
        if len(order) < 3:
            continue
        sims = S[order[0], order]
        taus.append(kendalltau(step[order], sims).statistic)
    return {"morph_tau": float(np.mean(taus)) if taus else np.nan}


def _isnan(a):
    try:
        return np.isnan(a.astype(float))
    except (TypeError, ValueError):
        return np.array([x is None or x == "" for x in a])


def score(S, subjects, rows=None, sequence=None, step=None) -> dict:
    """Every criterion that applies, on the queries ``rows`` (all rows by default)."""
    out = {}
    out.update({k: v for k, v in retrieval(S, subjects, rows).items() if k != "queries"})
    out.update(separation(S, subjects, rows))
    if sequence is not None and step is not None:
        out.update(morph_monotonicity(S, sequence, step, rows))
    return out
