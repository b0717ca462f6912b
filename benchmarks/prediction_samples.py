"""Cross-validated skull -> face improvement on head sample cohorts, strong against none.

    python benchmarks/prediction_samples.py [--subjects 8 20] [--seeds 0 1 2 3 4]

For each size, seed and relationship (``hwks-lab samples --relationship strong|none``), the
cohort is generated in memory; its meshes share one topology per modality, so the true
correspondence is the identity: each subject's skull is rigidly aligned onto the first
subject's (Kabsch) and its face carried along (the skull's frame, as a template study with the
manifest's ``frame`` column ``shared`` does), and
:func:`hwks_lab.studies.prediction.fit_cohort` gives the cross-validated improvement over the
training folds' mean face and the identification rank-1 (19 permutations). This isolates the
model from the template maps; a whole template study on ``data_samples`` is in
``benchmarks/README.md`` beside it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _skull_frame(skulls, faces):
    from hwks_lab.geometry import kabsch as _kabsch

    S, F = [], []
    for s, f in zip(skulls, faces):
        T = _kabsch(s, skulls[0])
        S.append(s @ T[:3, :3].T + T[:3, 3])
        F.append(f @ T[:3, :3].T + T[:3, 3])
    return np.array(S), np.array(F)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, nargs="+", default=[8, 20])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = ap.parse_args(argv)

    from hwks_lab.studies.prediction import fit_cohort
    from hwks_lab.cohorts.samples_model import make_cohort
    from hwks_lab.stats.prediction import improvement

    t0 = time.perf_counter()
    print(f"# load {os.getloadavg()[0]:.1f}")
    print("| subjects | relationship | seed | improvement | error mm | baseline mm | rank-1 | chance |")
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    for n in args.subjects:
        for rel in ("strong", "none"):
            imps = []
            for seed in args.seeds:
                c = make_cohort(n, seed, rel, expression_subjects=0)
                S, F = _skull_frame(c.skulls.astype(np.float64), c.faces.astype(np.float64))
                fit = fit_cohort(S, F, permutations=19, seed=seed)
                imp = improvement(fit["E"], fit["Eb"])
                imps.append(imp)
                i = fit["identification"]
                print(f"| {n} | {rel} | {seed} | {imp:.3f} | {fit['E'].mean():.2f} | "
                      f"{fit['Eb'].mean():.2f} | {i['rank1']:.2f} | {i['chance']:.2f} |")
            print(f"| {n} | {rel} | mean | **{np.mean(imps):.3f}** (min {min(imps):.3f}, max "
                  f"{max(imps):.3f}) | | | | |")
    print(f"\n{time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
