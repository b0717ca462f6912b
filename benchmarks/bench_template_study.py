"""Whole studies through a template against pairwise ZoomOut, on sample cohorts of N subjects.

For every (method, N) a fresh process generates ``hwks-lab samples --subjects N`` (two
subjects with smile and jaw_open faces, as the sample cohort) and runs ``run_study`` on it
with an empty cache, and reports the wall time of the whole study and where the time goes:

- ``spectra``: the O(N) spectrum tasks (summed task seconds; for the template method the
  wall time of the shape-DNA phase, which solves them);
- ``maps``: template: the subject <-> template ZoomOut maps (summed) plus the composed and
  refined pair maps (summed over pair tasks); pairwise: the ZoomOut pair maps (summed);
- ``distances``: the descriptor distances of the pair tasks (summed);
- ``statistics`` and ``report``: wall time in the client;

and the peak resident memory of the run's process. Then a cost model per method, built
from those parts (:func:`rates`: seconds per mesh for spectra and subject maps, per pair of
distinct files for pair maps and distances, per pair of rows for statistics and report,
pooled over the measured N), is checked against each measured run and predicts N = 24, 140
and 1000, serially and on W workers (task time / W, which assumes the tasks spread evenly;
statistics and report stay in the client, at their measured mean). The meshes are the samples' (about 2,500
vertices); a cost per mesh or pair at another mesh size must be measured at that size.

Usage (the numbers of benchmarks/README.md)::

    python benchmarks/bench_template_study.py --template-sizes 8 16 24 32 --pairwise-sizes 8 24
    # template studies with the template-space distance (--distance template): no pair maps
    python benchmarks/bench_template_study.py --template-sizes --pairwise-sizes --space-sizes 64

Both methods use the serial scheduler, so that the ratio is that of the work done, not of
how many cores a loaded machine happened to give each run.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def run_one(method: str, n: int, k: int, refine: int | None, sizes: dict | None = None) -> dict:
    """One study in this process (called in a fresh process by :func:`measure`); ``sizes``:
    ``face_vertices`` / ``skull_vertices`` of ``hwks-lab samples`` (None: the samples' own)."""
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.studies.runner import run_study
    from hwks_lab.cohorts.samples import write_samples

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        sizes = {key: v for key, v in (sizes or {}).items() if v}
        write_samples(root / "samples", subjects=n, **sizes)
        kw = {"refine": refine} if method != "pairwise" else {}
        if method == "template-space":  # --distance template: no pair maps at all
            kw["distance"] = "template"
        t0, cpu0 = time.perf_counter(), _cpu()
        res = run_study(root / "samples" / "manifest.csv", root / "out", **options_from_keywords(
            k=k, correspondence="zoomout" if method == "pairwise" else "template",
            scheduler="serial", progress=False, permutations=999, resamples=999,
            cache=root / "cache", **kw))
        wall, cpu = time.perf_counter() - t0, _cpu() - cpu0
    c = res.cache
    meshes = sum(v["meshes"] for v in c.values())
    pairs = sum(v["pairs"] for v in c.values())
    pair_map = sum(v["pair_map_seconds"] for v in c.values())
    distances = sum(v["pair_seconds"] for v in c.values()) - pair_map
    if method != "pairwise":
        t = res.params["template"]
        spectra = t["seconds"]
        subject_maps = sum(t[m]["template_map_seconds"] for m in c)
    else:
        spectra = sum(v["mesh_seconds"] for v in c.values())
        subject_maps = 0.0
    return {"method": method, "n": n, "k": k, "meshes": meshes, "pairs": pairs, "wall": wall,
            "cpu": cpu,
            "spectra": spectra, "maps": subject_maps + pair_map, "subject_maps": subject_maps,
            "pair_maps": pair_map, "distances": distances,
            "statistics": res.seconds["statistics"], "report": res.seconds.get("report", 0.0),
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "refine": res.params.get("template", {}).get("face", {}).get("refine"),
            **{key: v for key, v in sizes.items()}}


def _cpu() -> float:
    """CPU seconds of this process so far (user + system, every thread)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def measure(method, n, k, refine, sizes=None) -> dict:
    cmd = [sys.executable, __file__, "--one", method, str(n), "--k", str(k)]
    for key, v in (sizes or {}).items():
        if v:
            cmd += ["--" + key.replace("_", "-"), str(v)]
    if refine is not None:
        cmd += ["--refine", str(refine)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"{method} N={n} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


COLUMNS = ("method", "n", "meshes", "pairs", "wall", "cpu", "spectra", "maps", "distances",
           "statistics", "report", "peak_mb")


def table(rows) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[c]:.1f}" if isinstance(r.get(c), float) else str(r.get(c, "-"))
                                       for c in COLUMNS) + " |")
    return "\n".join(lines)


def rates(rows) -> dict:
    """Seconds per unit of each part, pooled over the runs (sum of part / sum of units):
    spectra and subject maps per mesh, pair maps and distances per pair; statistics and
    report as their mean (at the measured N they are mostly figures and fixed costs: the
    model does not extrapolate them, the Mantel permutations' growth with N^2 is not in it)."""
    tot = {key: sum(r[key] for r in rows) for key in ("spectra", "maps", "distances",
                                                      "statistics", "report")}
    meshes = sum(r["meshes"] for r in rows)
    pairs = sum(r["pairs"] for r in rows)
    out = {"spectra": tot["spectra"] / meshes, "distances": tot["distances"] / pairs,
           "client": (tot["statistics"] + tot["report"]) / len(rows)}
    out.update(map_per_mesh=sum(r.get("subject_maps", 0.0) for r in rows) / meshes,
               map_per_pair=sum(r.get("pair_maps", r["maps"]) for r in rows) / pairs)
    return out


def predict(rt: dict, n: int, workers: int = 1) -> float:
    """Seconds of a whole study of ``samples --subjects n`` on ``workers`` (tasks / W)."""
    meshes, pairs = cohort_size(n)
    tasks = (meshes * (rt["spectra"] + rt["map_per_mesh"])
             + pairs * (rt["map_per_pair"] + rt["distances"]))
    return tasks / workers + rt["client"]


def cohort_size(n: int) -> tuple[int, int]:
    """Distinct meshes and pairs (both modalities) of ``samples --subjects n``."""
    faces = n + 2 * 2
    return n + faces, n * (n - 1) // 2 + faces * (faces - 1) // 2


def predictions(rows, workers) -> str:
    lines = []
    for method in sorted({r["method"] for r in rows}):
        mine = [r for r in rows if r["method"] == method]
        rt = rates(mine)
        lines.append(f"{method}: spectra {rt['spectra']:.2f} s/mesh, subject maps "
                     f"{rt['map_per_mesh']:.2f} s/mesh, pair maps {rt['map_per_pair']:.3f} s/pair, "
                     f"distances {rt['distances']:.4f} s/pair, statistics and report "
                     f"{rt['client']:.1f} s")
        for r in mine:
            lines.append(f"  N = {r['n']}: measured {r['wall']:.0f} s, model {predict(rt, r['n']):.0f} s")
    lines += ["", "| method | N | meshes | pairs | serial (h) | "
              + " | ".join(f"{w} workers (h)" for w in workers) + " |",
              "|" + "---|" * (5 + len(workers))]
    for method in sorted({r["method"] for r in rows}):
        rt = rates([r for r in rows if r["method"] == method])
        for n in (24, 140, 1000):
            meshes, pairs = cohort_size(n)
            cells = [f"{predict(rt, n, w) / 3600:.2f}" for w in [1] + list(workers)]
            lines.append(f"| {method} | {n} | {meshes} | {pairs} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--template-sizes", type=int, nargs="*", default=[8, 16, 24, 32])
    p.add_argument("--pairwise-sizes", type=int, nargs="*", default=[8, 24])
    p.add_argument("--space-sizes", type=int, nargs="*", default=[],
                   help="template studies with the template-space distance (--distance template)")
    p.add_argument("--k", type=int, default=100, help="eigenpairs (default 100, ZoomOut's k_final)")
    p.add_argument("--refine", type=int, default=None, help="template studies' refine")
    p.add_argument("--face-vertices", type=int, default=None,
                   help="samples --face-vertices (default: the samples' own size)")
    p.add_argument("--skull-vertices", type=int, default=None,
                   help="samples --skull-vertices (default: the samples' own size)")
    p.add_argument("--workers", type=int, nargs="*", default=[2, 16, 64])
    p.add_argument("--json", help="also write the rows to this file")
    p.add_argument("--from-json", nargs="+", help="print the tables of saved runs")
    p.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    sizes = {"face_vertices": args.face_vertices, "skull_vertices": args.skull_vertices}
    if args.one:
        print(json.dumps(run_one(args.one[0], int(args.one[1]), args.k, args.refine, sizes)))
        return 0
    if args.from_json:
        rows = [r for f in args.from_json for r in json.loads(Path(f).read_text())]
    else:
        rows = []
        print(f"load average before: {open('/proc/loadavg').read().split()[:3]}", flush=True)
        plan = ([("template", n) for n in args.template_sizes]
                + [("pairwise", n) for n in args.pairwise_sizes]
                + [("template-space", n) for n in args.space_sizes])
        for method, n in plan:
            rows.append(measure(method, n, args.k, args.refine, sizes))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
            if args.json:
                Path(args.json).write_text(json.dumps(rows, indent=1))
        print(f"load average after: {open('/proc/loadavg').read().split()[:3]}")
    print(table(rows))
    for n in sorted({r["n"] for r in rows}):
        by = {r["method"]: r for r in rows if r["n"] == n}
        for other in ("template", "template-space"):
            if "pairwise" in by and other in by:
                a, b = by["pairwise"], by[other]
                cpu = (f", CPU time = {a['cpu'] / b['cpu']:.1f}x"
                       if "cpu" in a and "cpu" in b else "")
                print(f"N = {n}: pairwise / {other} whole-study wall time = "
                      f"{a['wall'] / b['wall']:.1f}x{cpu}")
    print()
    print(predictions(rows, args.workers))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
