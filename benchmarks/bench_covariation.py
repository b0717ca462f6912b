"""Covariation of a 140-subject cohort: 50k-vertex skulls, 20k-vertex faces (issue 14).

    python benchmarks/bench_covariation.py [--subjects 140] [--skull 50000] [--face 20000] \
        [--dims 1] [--permutations 999] [--id-permutations 199] [--baseline 2000]

Blocks of ``--dims`` values per template vertex (1: a one-column descriptor field; 3:
positions), with a planted low-rank coupling between the skull and a fifth of the face, and
two similarity matrices (the blocks' correlation matrices). Each stage of
:func:`hwks_lab.studies.covariation_study.covariation` is timed: the reduction of both blocks
to subject space (Gram matrices, in column chunks), two-block PLS with ``--permutations``,
RV with as many, ridge CCA with its cross-validated ridge, identification from the blocks
and from the similarity matrices (``--id-permutations`` each) and the partial Mantel test.

Baseline, in the same run: scikit-learn's ``PLSSVD`` (which forms the (p, q)
cross-covariance) against our PLS without permutations, on ``--baseline`` vertices per block.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _cohort(n, p, q, seed=0):
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n, 4))
    X = 0.05 * z @ rng.normal(size=(4, p)) + rng.normal(size=(n, p))
    Y = rng.normal(size=(n, q))
    part = q // 5
    Y[:, :part] += 0.05 * z @ rng.normal(size=(4, part))
    return X, Y


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=140)
    ap.add_argument("--skull", type=int, default=50000)
    ap.add_argument("--face", type=int, default=20000)
    ap.add_argument("--dims", type=int, default=1)
    ap.add_argument("--permutations", type=int, default=999)
    ap.add_argument("--id-permutations", type=int, default=199)
    ap.add_argument("--baseline", type=int, default=2000)
    args = ap.parse_args(argv)

    from hwks_lab.stats import covariation as cv
    from hwks_lab.stats import identification as idf
    from hwks_lab.stats import mantel as stats

    n = args.subjects
    X, Y = _cohort(n, args.skull * args.dims, args.face * args.dims)
    S_x, S_y = np.corrcoef(X), np.corrcoef(Y)
    groups = np.array(["f", "m"] * n)[:n]
    rows, seconds = [], {}

    def timed(name, f):
        t0 = time.perf_counter()
        out = f()
        seconds[name] = time.perf_counter() - t0
        return out

    sx = timed("subject space (both blocks)", lambda: (cv.subject_space(X), cv.subject_space(Y)))
    (sx, sy) = sx
    res = timed(f"PLS, {args.permutations} permutations",
                lambda: cv.pls(sx.K, sy.K, 5, args.permutations, 0))
    rv = timed(f"RV, {args.permutations} permutations", lambda: cv.rv(sx.K, sy.K, args.permutations, 0))
    c = timed("ridge CCA (5-fold choice of the ridge)", lambda: cv.cca(sx.K, sy.K))
    ib = timed(f"identification from blocks, {args.id_permutations} permutations",
               lambda: idf.identify_blocks(sx.K, sy.K, permutations=args.id_permutations))
    isim = timed(f"identification from similarity, {args.id_permutations} permutations",
                 lambda: idf.identify_similarity(S_x, S_y, args.id_permutations))
    pm = timed(f"partial Mantel, {args.permutations} permutations",
               lambda: stats.partial_mantel(S_x, S_y, stats.group_matrix(groups), list(range(n)),
                                            args.permutations))
    timed("loadings of the first axis", lambda: (sx.vectors(X, res["a"][:, :1]),
                                                 sy.vectors(Y, res["b"][:, :1])))
    total = sum(seconds.values())

    # baseline: sklearn's PLSSVD forms the cross-covariance; ours on the same small blocks
    from sklearn.cross_decomposition import PLSSVD

    b = args.baseline
    Xb, Yb = X[:, :b * args.dims], Y[:, :b * args.dims]
    t0 = time.perf_counter()
    PLSSVD(n_components=5, scale=False).fit(Xb, Yb)
    t_sk = time.perf_counter() - t0
    t0 = time.perf_counter()
    cv.pls(cv.subject_space(Xb).K, cv.subject_space(Yb).K, 5, 0)
    t_ours = time.perf_counter() - t0

    load = open("/proc/loadavg").read().split()[:3] if os.path.exists("/proc/loadavg") else ["?"]
    print(f"# hwks_lab covariation benchmark: {n} subjects, skull {args.skull} x {args.dims}, "
          f"face {args.face} x {args.dims}, python {platform.python_version()}, "
          f"{os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M')}, load {' '.join(load)}")
    print("| stage | seconds |")
    print("|---|---|")
    for name, s in seconds.items():
        print(f"| {name} | {s:.2f} |")
    print(f"| **total** | **{total:.2f}** |")
    print()
    print(f"first axis: r-PLS {res['axes'][0]['r']:.3f}, p {res['axes'][0]['p']:.3g}, "
          f"Z {res['axes'][0]['z']:.2f}; RV {rv['value']:.3f} (p {rv['p']:.3g}); CCA r "
          f"{c['r'][0]:.3f} (ridge {c['ridge']:g}, out of sample {c['r_cv']:.3f}); "
          f"rank-1 {ib['rank1']:.2f} (chance {ib['chance']:.2f}, p {ib['p']:.3g}); "
          f"similarity rank-1 {isim['rank1']:.2f} (p {isim['p']:.3g}); partial Mantel r "
          f"{pm['r']:.3f} (p {pm['p']:.3g})")
    print(f"baseline at {b} vertices per block: sklearn PLSSVD {t_sk:.3f} s, ours (no "
          f"permutations) {t_ours:.3f} s, ratio {t_sk / t_ours:.1f}")


if __name__ == "__main__":
    main()
