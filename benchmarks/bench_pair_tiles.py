"""The pair phase of a template study at paper-size meshes: square tiles against wide ones.

    python benchmarks/bench_pair_tiles.py [--subjects 48] [--skull-vertices 50000] [--k 300]
        [--workers 2] [--json FILE]

A skull-only sample cohort (``hwks-lab samples --subjects N --skull-vertices V``, one row per
subject) is solved once: a warm-up study with ``--distance template`` fills a cache with the
spectra, the subject maps and the cohort step, and computes no pair. Then, each from a copy of
that cache (hard links, no pair in it) in a fresh ``hwks-lab study`` process on the
processes scheduler with ``--workers W``, the paper's distance over composed maps:

- ``square``: ``--block B``, B the row rule's rows (:func:`hwks_lab.studies.blocks.block_size`):
  tiles of B rows by B columns, as every study ran them before the columns could widen;
- ``wide``: the rule, B rows by :func:`~hwks_lab.studies.blocks.block_width` columns.

Per run: wall seconds of the whole command, the tiles, the mesh reads of the tiles per pair
and their seconds, the seconds of the pairs (map and descriptor), the worker time per pair
(tile reads plus pairs), and the largest resident memory of any process (the scheduler's
worker processes included; from ``/usr/bin/time``-style accounting of the children). The
results of the two runs must be the same bytes (``skull_similarity.csv``); the script
refuses to print a table otherwise.

Besides, on 3 pairs of the cohort in this process: one composed pair map with refine 1 with
and without the orientation score a study never reads (``composed_map(score=...)``).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def skull_manifest(folder: Path, n: int, vertices: int) -> Path:
    from hwks_lab.cohorts.samples import write_samples

    write_samples(folder, subjects=n, skull_vertices=vertices, expression_subjects=0)
    rows = list(csv.DictReader(open(folder / "manifest.csv")))
    out = folder / "skulls.csv"
    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["subject", "group", "skull"])
        w.writeheader()
        w.writerows({k: r[k] for k in ("subject", "group", "skull")} for r in rows)
    return out


def study(manifest: Path, out: Path, cache: Path, k: int, workers: int, *extra) -> dict:
    cmd = [sys.executable, "-m", "hwks_lab.cli", "study", str(manifest), "--out", str(out),
           "--cache", str(cache), "--correspondence", "template", "-k", str(k),
           "--scheduler", "processes", "--workers", str(workers), "--no-progress",
           "--permutations", "99", "--resamples", "99", *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if run.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{run.stderr[-3000:]}")
    info = json.loads((out / "study.json").read_text())
    return {"wall": wall, "cpu": (after.ru_utime + after.ru_stime)
            - (before.ru_utime + before.ru_stime),
            "peak_mb": after.ru_maxrss / 1024, "cache": info["cache"]["skull"],
            "block": info["params"]["block"]["skull"],
            "width": info["params"].get("block_width", {}).get("skull"),
            "csv": (out / "skull_similarity.csv").read_bytes()}


def score_timing(manifest: Path, cache: Path, k: int) -> tuple[float, float]:
    """Seconds of one composed pair map (refine 1) with and without the orientation score,
    the median over 3 pairs of the cohort's first 4 subjects, each mapped to the first."""
    import numpy as np
    from threadpoolctl import threadpool_limits

    from hwks_lab.cache import ArrayCache
    from hwks_lab.correspondence import template as tp
    from hwks_lab.correspondence.fmaps import neighbour_graph
    from hwks_lab.manifest import read_manifest
    from hwks_lab.studies.tasks import resolve_correspondence, study_options

    m = read_manifest(manifest)
    opts, store = study_options(k=k), ArrayCache(cache)
    meshes = [opts.mesh.load(p) for p in m.meshes["skull"][:4]]
    spectra = [opts.spectrum.compute(x, store) for x in meshes]
    corr = resolve_correspondence("zoomout")
    with threadpool_limits(1):
        maps = [tp.map_to_template(x, s, meshes[0], spectra[0], corr, store)
                for x, s in zip(meshes[1:], spectra[1:])]
        nbs = [neighbour_graph(x.vertices, 16) for x in meshes[1:]]
        times = {True: [], False: []}
        for i, j in ((0, 1), (0, 2), (1, 2)):
            for score in (True, False):
                t0 = time.perf_counter()
                tp.composed_map(maps[i], maps[j], meshes[i + 1], spectra[i + 1], meshes[j + 1],
                                spectra[j + 1], refine=1, neighbours=(nbs[i], nbs[j]),
                                score=score)
                times[score].append(time.perf_counter() - t0)
    return float(np.median(times[True])), float(np.median(times[False]))


def main(argv=None) -> int:
    from hwks_lab.studies.blocks import block_size, block_width

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--subjects", type=int, default=48)
    p.add_argument("--skull-vertices", type=int, default=50000)
    p.add_argument("--k", type=int, default=300)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", help="also write the runs to this file")
    args = p.parse_args(argv)
    n = args.subjects
    b = block_size(n, args.workers)
    print(f"# {time.strftime('%Y-%m-%d %H:%M')}, load average at the start: "
          f"{open('/proc/loadavg').read().strip()}", flush=True)
    print(f"# rule for {n} files and {args.workers} workers: {b} rows, "
          f"{block_width(n, args.workers, b)} columns", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        manifest = skull_manifest(tmp / "cohort", n, args.skull_vertices)
        warm = tmp / "warm"
        t0 = time.perf_counter()
        study(manifest, tmp / "warm-out", warm, args.k, args.workers, "--distance", "template")
        print(f"  warm-up (spectra, maps, cohort step): {time.perf_counter() - t0:.0f} s",
              flush=True)
        runs = {}
        for name, extra in (("square", ["--block", str(b)]), ("wide", [])):
            cache = tmp / f"cache-{name}"
            subprocess.run(["cp", "-al", str(warm), str(cache)], check=True)
            runs[name] = study(manifest, tmp / f"out-{name}", cache, args.k, args.workers,
                               *extra)
            print(f"  {name}: {runs[name]['wall']:.0f} s", flush=True)
        with_score, without = score_timing(manifest, warm, args.k)
    if runs["square"]["csv"] != runs["wide"]["csv"]:
        raise SystemExit("the square and the wide tiles gave different similarity matrices")
    print(f"\nskull-only samples --subjects {n} --skull-vertices {args.skull_vertices}, "
          f"k = {args.k}, {args.workers} workers, template study, paper's distance\n")
    print("| tiles | rows x columns | tiles run | pairs | mesh reads per pair | read s | "
          "pair s | worker s per pair | wall (s) | CPU (s) | peak MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in runs.items():
        c = r["cache"]
        per = (c["tile_read_seconds"] + c["pair_seconds"]) / max(c["pairs_computed"], 1)
        print(f"| {name} | {r['block']} x {r['width'] or r['block']} | {c['tiles']} | "
              f"{c['pairs_computed']} | {c['tile_meshes_read'] / max(c['pairs_computed'], 1):.3f} "
              f"| {c['tile_read_seconds']:.0f} | {c['pair_seconds']:.0f} | {per:.3f} | "
              f"{r['wall']:.0f} | {r['cpu']:.0f} | {r['peak_mb']:.0f} |")
    ratio = runs["square"]["wall"] / runs["wide"]["wall"]
    print(f"\nwall square / wide: {ratio:.2f}; the same skull_similarity.csv bytes")
    print(f"one composed pair map (refine 1), median of 3 pairs: {with_score:.3f} s with the "
          f"orientation score, {without:.3f} s without ({with_score / without:.2f}x)")
    print(f"# load average at the end: {open('/proc/loadavg').read().strip()}")
    if args.json:
        Path(args.json).write_text(json.dumps({k: {x: y for x, y in r.items() if x != "csv"}
                                               for k, r in runs.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
