"""The template-space distance against the paper's measure: agreement and whole-study speed.

For each cohort, two template studies (``run_study(correspondence="template")``, serial
scheduler, each with its own empty cache, in a fresh process each) run one after the other:

- ``maps``: the paper's symmetric cosine distance over each pair's composed, refined map
  (the default, ``--distance maps``);
- ``template``: the fields pulled back onto the template and compared by one matrix
  product (``--distance template``, :mod:`hwks_lab.studies.template_space`).

Agreement of the two matrices over the off-diagonal pairs of distinct files: Spearman rho and
mean abs(dD) (``D = 1 / S - 1``). On the ICT faces (shared topology, so identity maps are
the truth) a third, identity-map study gives each method's agreement with the truth too.
Speed: wall and CPU seconds of each whole study, their ratio, and the pair phase (summed
pair seconds: maps and distances) of the ``maps`` study.

Usage (the numbers of benchmarks/README.md)::

    python benchmarks/bench_template_distance.py --samples 8 --ict 20

``--samples N``: ``hwks-lab samples --subjects N`` (both modalities); ``--ict N``: the first
N ICT faces of the shared data (``../shared/data`` or ``$HWKS_LAB_REAL_DATA``), faces only;
0 leaves a cohort out.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def ict_manifest(root: Path, n: int) -> Path:
    from hwks_lab.manifest import write_manifest

    data = Path(os.environ.get("HWKS_LAB_REAL_DATA", HERE.parent.parent / "shared" / "data"))
    files = sorted((data / "faces" / "ict").glob("ict_id*_*.ply"))[:n]
    if len(files) < n:
        raise SystemExit(f"{data}/faces/ict: {len(files)} ICT faces, asked for {n}")
    rows = [{"subject": f.stem.split("_")[1], "face": str(f), "expression": f.stem.split("_")[2]}
            for f in files]
    return write_manifest(root / "manifest.csv", rows)


def run_one(cohort: str, n: int, distance: str, k: int) -> dict:
    """One study in this process (called in a fresh process by :func:`measure`)."""
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.studies.runner import run_study

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        if cohort == "samples":
            from hwks_lab.cohorts.samples import write_samples

            write_samples(root / "cohort", subjects=n)
            manifest = root / "cohort" / "manifest.csv"
        else:
            (root / "cohort").mkdir()
            manifest = ict_manifest(root / "cohort", n)
        corr = {"correspondence": "identity"} if distance == "identity" else \
            {"correspondence": "template", "distance": distance}
        t0, cpu0 = time.perf_counter(), _cpu()
        res = run_study(manifest, root / "out", **options_from_keywords(
            k=k, scheduler="serial", progress=False, permutations=999, resamples=999,
            cache=root / "cache", **corr))
        wall, cpu = time.perf_counter() - t0, _cpu() - cpu0
    return {"cohort": cohort, "n": n, "distance": distance, "wall": wall, "cpu": cpu,
            "pair_seconds": sum(v["pair_seconds"] for v in res.cache.values()),
            "pairs_computed": sum(v["pairs_computed"] for v in res.cache.values()),
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "matrices": {m: S.to_numpy().tolist() for m, S in res.matrices.items()},
            "same_file": {m: _same_file(res.manifest, m) for m in res.matrices}}


def _same_file(manifest, m):
    h = manifest.file_hashes(m)
    return [[a == b for b in h] for a in h]


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def measure(cohort, n, distance, k) -> dict:
    cmd = [sys.executable, __file__, "--one", cohort, str(n), distance, "--k", str(k)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"{cohort} N={n} {distance} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def agreement(a: dict, b: dict, m: str) -> tuple[float, float]:
    """Spearman rho and mean abs(dD) over the off-diagonal pairs of distinct files."""
    from scipy.stats import spearmanr

    Sa, Sb = np.asarray(a["matrices"][m]), np.asarray(b["matrices"][m])
    keep = ~np.asarray(a["same_file"][m])
    keep &= np.triu(np.ones_like(keep), 1)
    Da, Db = 1 / Sa[keep] - 1, 1 / Sb[keep] - 1
    return float(spearmanr(Da, Db).statistic), float(np.mean(np.abs(Da - Db)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--samples", type=int, default=8, help="sample cohort subjects (0: none)")
    p.add_argument("--ict", type=int, default=20, help="ICT faces (0: none)")
    p.add_argument("--k", type=int, default=100, help="eigenpairs (default 100)")
    p.add_argument("--json", help="also write the rows to this file")
    p.add_argument("--one", nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(args.one[0], int(args.one[1]), args.one[2], args.k)))
        return 0
    print(f"# load average at the start: {open('/proc/loadavg').read().strip()}", flush=True)
    rows = []
    for cohort, n in (("samples", args.samples), ("ict", args.ict)):
        if not n:
            continue
        runs = {}
        for d in ("maps", "template", "identity") if cohort == "ict" else ("maps", "template"):
            runs[d] = measure(cohort, n, d, args.k)
            if args.json:  # every finished study kept, should a later one fail
                Path(args.json + f".{cohort}-{d}.json").write_text(json.dumps(runs[d]))
        for m in runs["maps"]["matrices"]:
            row = {"cohort": cohort, "n": n, "modality": m}
            row["rho"], row["mean_abs_dD"] = agreement(runs["maps"], runs["template"], m)
            if "identity" in runs:
                for d in ("maps", "template"):
                    row[f"rho_{d}_truth"], row[f"dD_{d}_truth"] = agreement(runs[d],
                                                                            runs["identity"], m)
            rows.append(row)
            print(row, flush=True)
        t = {d: (runs[d]["wall"], runs[d]["cpu"]) for d in runs}
        print(f"{cohort} N={n}: whole study wall maps {t['maps'][0]:.1f} s, template "
              f"{t['template'][0]:.1f} s (x{t['maps'][0] / t['template'][0]:.2f}); CPU "
              f"{t['maps'][1]:.1f} s / {t['template'][1]:.1f} s "
              f"(x{t['maps'][1] / t['template'][1]:.2f}); pair phase of maps "
              f"{runs['maps']['pair_seconds']:.1f} s over {runs['maps']['pairs_computed']} "
              f"pairs, of template {runs['template']['pair_seconds']:.1f} s", flush=True)
        rows.append({"cohort": cohort, "n": n, "times": {d: {k: runs[d][k] for k in (
            "wall", "cpu", "pair_seconds", "pairs_computed", "peak_mb")} for d in runs}})
    print(f"# load average at the end: {open('/proc/loadavg').read().strip()}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
