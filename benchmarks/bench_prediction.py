"""Skull -> face prediction at 140 subjects: 50k-vertex skulls, 20k-vertex faces (issue 25).

    python benchmarks/bench_prediction.py [--subjects 140] [--skull 50000] [--face 20000] \
        [--permutations 99] [--baseline 2000] [--study DIR --skull-mesh PATH]

Position blocks (3 values per template vertex) with a planted low-rank coupling, as
``bench_covariation.py`` builds them. Timed: the reduction of both blocks to subject space,
the nested cross-validation (:func:`hwks_lab.stats.prediction.cross_validate`: 10 outer
folds, 5 inner, PLS components 0-10), the held-out faces back in vertex space with their
per-vertex errors, the identification with ``--permutations``, the whole-cohort fit with its
full-size factors (``prediction/model.npz``), and applying that model to one new skull.

Baseline, in the same run: scikit-learn's ``PLSRegression`` on the full blocks of
``--baseline`` vertices each, one fit at the chosen complexity, against ours on the same
blocks. ``--study DIR --skull-mesh PATH`` also times :func:`hwks_lab.predict_face` (map +
model) for one skull of a real study folder.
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


def _blocks(n, p, q, seed=0):
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n, 4))
    X = z @ rng.normal(size=(4, p)) + 3.0 * rng.normal(size=(n, p))
    Y = 0.5 * z @ rng.normal(size=(4, q)) + 3.0 * rng.normal(size=(n, q))
    return X, Y


def _timed(rows, label, fn):
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    rows.append((label, time.perf_counter() - t, time.process_time() - c))
    print(f"  {label}: {rows[-1][1]:.2f} s wall, {rows[-1][2]:.2f} s CPU", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=140)
    ap.add_argument("--skull", type=int, default=50000)
    ap.add_argument("--face", type=int, default=20000)
    ap.add_argument("--permutations", type=int, default=99)
    ap.add_argument("--baseline", type=int, default=2000)
    ap.add_argument("--study")
    ap.add_argument("--skull-mesh")
    args = ap.parse_args(argv)

    from hwks_lab.stats import prediction as pr
    from hwks_lab.stats import covariation as cv

    n = args.subjects
    X, Y = _blocks(n, 3 * args.skull, 3 * args.face)
    rows = []
    sx = _timed(rows, "subject space of the skull block (Gram matrix)",
                lambda: cv.subject_space(X, "skull"))
    sy = _timed(rows, "subject space of the face block", lambda: cv.subject_space(Y, "face"))
    res = _timed(rows, "nested cross-validation (10 outer x 5 inner folds, PLS 0-10)",
                 lambda: pr.cross_validate(sx.K, sy.K))

    def errors():
        full = lambda K: Y.mean(axis=0) + sy.vectors(Y, K.T).T  # noqa: E731
        E = pr.vertex_errors(full(res["predictions"]), Y)
        Eb = pr.vertex_errors(full(res["baseline"]), Y)
        return pr.improvement(E, Eb)

    imp = _timed(rows, "held-out faces in vertex space, per-vertex errors", errors)
    ident = _timed(rows, f"identification ({args.permutations} permutations)",
                   lambda: pr.identify(sx.K, sy.K, res, args.permutations))

    def whole():
        c = pr.choose(sx.K, sy.K)
        m = pr.fit("pls", sx.K, sy.K, c)
        return c, sx.vectors(X, m.A), sy.vectors(Y, m.B), m

    c, A, B, m = _timed(rows, "whole-cohort fit and its full-size factors", whole)
    x_new = X[0] + np.random.default_rng(9).normal(size=X.shape[1])
    _timed(rows, "apply the model to one new skull", lambda: Y.mean(0) + ((x_new - X.mean(0)) @ A) @ B.T)
    total = sum(t for _, t, _ in rows)
    cpu = sum(c for _, _, c in rows)

    from sklearn.cross_decomposition import PLSRegression

    b = args.baseline
    Xb, Yb = X[:, :3 * b], Y[:, :3 * b]
    t = time.perf_counter()
    PLSRegression(c, scale=False).fit(Xb, Yb)
    t_sk = time.perf_counter() - t
    t = time.perf_counter()
    pr.fit_pls(Xb, Yb, c)
    t_ours = time.perf_counter() - t

    print(f"# {n} subjects, skull {args.skull} x 3, face {args.face} x 3; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f}")
    print("| stage | wall s | CPU s |\n|---|---:|---:|")
    for label, wall, cpu_s in rows:
        print(f"| {label} | {wall:.2f} | {cpu_s:.2f} |")
    print(f"| **total** | **{total:.2f}** | **{cpu:.2f}** |")
    print(f"\nchosen components {c}; improvement {imp:.3f}; rank-1 {ident['rank1']:.2f} "
          f"(chance {ident['chance']:.2f}, p {ident['p']:.3g})")
    print(f"baseline, {b} vertices per block, one fit of {c} components: scikit-learn "
          f"PLSRegression {t_sk:.2f} s, ours (NIPALS in the row spaces, full blocks) {t_ours:.2f} s "
          f"({t_sk / max(t_ours, 1e-9):.1f}x)")
    if args.study and args.skull_mesh:
        from hwks_lab.studies.predict_face import FacePredictor

        t = time.perf_counter()
        fp = FacePredictor(args.study, cache=False)
        t_load = time.perf_counter() - t
        t = time.perf_counter()
        fp(args.skull_mesh)
        print(f"predict_face on {args.study}: read the study and its template's spectrum "
              f"{t_load:.1f} s, one skull (spectrum, map, model) {time.perf_counter() - t:.1f} s")


if __name__ == "__main__":
    main()
