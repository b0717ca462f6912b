"""Does the README's main job find the sample cohort's planted skull-face relationship?

    python benchmarks/sample_relationship.py [--seeds 0 1 2] [--relationship strong none] \
        [--subjects 8] [--jobs 1] [-- STUDY OPTIONS]

For every seed and relationship it writes ``hwks-lab samples --seed S --relationship R
--subjects N`` to a temporary folder and runs the README's main job on it, ``hwks-lab study
MANIFEST --out DIR`` (its defaults: HWKS, pairwise ZoomOut, k = 300, 999 permutations),
followed by any STUDY OPTIONS given after ``--`` (``--correspondence identity`` uses the
samples' ground-truth correspondence). One table row per cohort: the skull-face Mantel r and
p of ``relationship.json`` and the job's wall seconds; then, per relationship, how many
seeds gave p < 0.05.

``strong`` is planted (rho = 0.9): p < 0.05 is a hit. ``none`` is independent: p < 0.05 is
a false positive, expected on about 5 % of seeds. ``--jobs J`` runs J cohorts at once (each
study then with ``--scheduler serial``; the numbers do not depend on the scheduler).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one(seed: int, relationship: str, subjects: int, extra: list[str], serial: bool) -> dict:
    with tempfile.TemporaryDirectory(prefix="hwks-sample-rel-") as tmp:
        tmp = Path(tmp)
        run = [sys.executable, "-m", "hwks_lab.cli"]
        subprocess.run(run + ["samples", "--out", str(tmp / "s"), "--seed", str(seed),
                              "--relationship", relationship, "--subjects", str(subjects)],
                       check=True, capture_output=True, cwd=ROOT)
        t = time.perf_counter()
        cmd = run + ["study", str(tmp / "s" / "manifest.csv"), "--out", str(tmp / "o"),
                     "--cache", str(tmp / "c")] + (["--scheduler", "serial"] if serial else []) + extra
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        seconds = time.perf_counter() - t
        if r.returncode != 0:
            raise SystemExit(f"seed {seed} {relationship}: the study failed:\n{r.stderr[-2000:]}")
        rel = json.loads((tmp / "o" / "relationship.json").read_text())
    return {"seed": seed, "relationship": relationship, "r": rel["mantel_r"],
            "p": rel["mantel_p"], "seconds": seconds}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--relationship", nargs="+", default=["strong", "none"])
    ap.add_argument("--subjects", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args(argv)
    if a.jobs < 1:
        ap.error("--jobs must be at least 1")
    cases = [(s, r) for r in a.relationship for s in a.seeds]
    with ThreadPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(lambda c: one(c[0], c[1], a.subjects, extra, a.jobs > 1), cases))
    print(f"main job on `hwks-lab samples --subjects {a.subjects}`"
          + (f", study options: {' '.join(extra)}" if extra else ""))
    print(f"{'relationship':<13}{'seed':>5}{'Mantel r':>10}{'p':>8}{'wall s':>9}")
    for row in rows:
        print(f"{row['relationship']:<13}{row['seed']:>5}{row['r']:>10.3f}{row['p']:>8.3f}"
              f"{row['seconds']:>9.1f}")
    for rel in a.relationship:
        ps = [row["p"] for row in rows if row["relationship"] == rel]
        print(f"{rel}: p < 0.05 on {sum(p < 0.05 for p in ps)} of {len(ps)} seeds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
