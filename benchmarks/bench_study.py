"""Study runner at N = 4, 8, 16 subjects: serial against 1 and 2 Dask worker processes.

For every cohort size and scheduler, a fresh process runs ``run_study`` with an empty cache
(so every spectrum and every pair is computed) and reports:

- the wall time of the tasks, and the summed task time of the O(N) part (spectra: one task
  per mesh, both modalities) and of the O(N^2) part (pairs: map + descriptor distance);
- the CPU seconds used by the worker processes (by the one process for serial) and the cores
  that amounts to over the wall time: on a shared machine this shows how much of the two
  cores the run actually got;
- the peak resident memory of each worker process (of the one process for serial);
- the speed-up over serial.

The largest serial run's cost per mesh and per pair, ``T = meshes * t_mesh + pairs * t_pair``,
then gives an estimate for the paper's N = 140 (280 meshes, 2 x 9730 pairs), also with ZoomOut maps, whose cost per
pair is measured on a few pairs of the same cohort (the table itself uses the correspondence
given by ``--correspondence``, ``nearest`` by default, so that it runs in minutes).

Usage::

    python benchmarks/bench_study.py                      # N = 4 8 16, k = 100
    python benchmarks/bench_study.py --sizes 4 8 --k 300 --zoomout-pairs 0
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


def make_manifest(root: Path, n: int, seed: int = 0) -> Path:
    """A cohort of ``n`` subjects (skull and face each), from the sample generator if present."""
    try:
        from hwks_lab.cohorts.samples import write_samples
    except ImportError:
        return _fallback_cohort(root, n, seed)
    write_samples(root, subjects=n, seed=seed, relationship="strong", expression_subjects=0)
    return root / "manifest.csv"


def _fallback_cohort(root: Path, n: int, seed: int) -> Path:
    # radial shapes over an icosphere of 2562 vertices: the size of the sample meshes
    from hwks_lab.mesh import write_ply
    from hwks_lab.mesh.shapes import icosphere
    from hwks_lab.manifest import write_manifest

    rng = np.random.default_rng(seed)
    s = icosphere(4)
    d = s.vertices
    rows = []
    for i in range(n):
        for m in ("skull", "face"):
            c = rng.normal(size=3)
            r = 1 + 0.15 * c[0] * d[:, 0] ** 2 + 0.15 * c[1] * d[:, 1] ** 2 + 0.1 * c[2] * d[:, 2] ** 3
            write_ply(root / f"{m}_{i}.ply", d * r[:, None], s.faces)
        rows.append({"subject": f"S{i:02d}", "skull": f"skull_{i}.ply", "face": f"face_{i}.ply"})
    return write_manifest(root / "manifest.csv", rows)


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def _cpu_s() -> float:
    """CPU seconds this process has used, all its threads (user + system)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run_one(args) -> dict:
    """One configuration in this (fresh) process; prints one JSON line."""
    from hwks_lab.cache import ArrayCache
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.studies.runner import run_study

    cache = ArrayCache(tempfile.mkdtemp(prefix="bench_study_cache_"))
    client = cluster = None
    startup = 0.0
    scheduler = "serial"
    if args.workers:
        import warnings

        from distributed import Client, LocalCluster

        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None)
            client = Client(cluster)
        startup = time.perf_counter() - t0
        scheduler = client
    if client is not None:
        cpu0 = sum(client.run(_cpu_s).values())
    else:
        cpu0 = _cpu_s()
    res = run_study(args.manifest, None, **options_from_keywords(
        k=args.k, correspondence=args.correspondence, scheduler=scheduler, cache=cache,
        progress=False, permutations=999, resamples=199))
    c = res.cache
    out = {
        "meshes": sum(x["meshes"] for x in c.values()),
        "pairs": sum(x["pairs"] for x in c.values()),
        "wall": res.seconds["tasks"], "startup": startup,
        "spectra_task_s": sum(x["mesh_seconds"] for x in c.values()),
        "pairs_task_s": sum(x["pair_seconds"] for x in c.values()),
        "statistics_s": res.seconds["statistics"],
        "mantel_r": res.relationship["mantel_r"], "mantel_p": res.relationship["mantel_p"],
    }
    if client is not None:
        out["cpu_s"] = sum(client.run(_cpu_s).values()) - cpu0
        peaks = client.run(_peak_mb)
        out["peak_mb_per_worker"] = sorted(peaks.values())
        client.close()
        cluster.close()
    else:
        out["cpu_s"] = _cpu_s() - cpu0  # includes the statistics, a second or two
        out["peak_mb_per_worker"] = [_peak_mb()]
    print(json.dumps(out))
    return out


def zoomout_pair_seconds(manifest: Path, k: int, pairs: int) -> float | None:
    """Mean seconds of one ZoomOut point map (both directions) over ``pairs`` face pairs."""
    if pairs <= 0:
        return None
    from hwks_lab.measure import point_map
    from hwks_lab.mesh import load_mesh
    from hwks_lab.spectral import compute_spectrum
    from hwks_lab.manifest import read_manifest

    m = read_manifest(manifest)
    times = []
    for i in range(pairs):
        a, b = (load_mesh(m.meshes["face"][j]) for j in (i, i + 1))
        sa, sb = (compute_spectrum(x, k, cache=False) for x in (a, b))
        t0 = time.perf_counter()
        point_map(a, sa, b, sb, "zoomout", cache=False)
        times.append(time.perf_counter() - t0)
    return float(np.mean(times))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--k", type=int, default=100)
    p.add_argument("--correspondence", default="nearest")
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2],
                   help="0 = serial, else Dask worker processes")
    p.add_argument("--zoomout-pairs", type=int, default=2)
    p.add_argument("--json", help="also write the rows to this file")
    p.add_argument("--from-json", help="print the table and estimate of a saved run")
    p.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--manifest", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        args.workers = args.workers[0]
        run_one(args)
        return 0
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        args.k, args.correspondence = saved.get("k", args.k), saved.get("correspondence",
                                                                         args.correspondence)
        rows = []
        for row in saved["rows"]:
            rows.append(row)
            _print_row(row, rows)
        print()
        print(estimate(rows, saved.get("zoomout_pair_s"), args))
        return 0

    print(f"# k = {args.k}, correspondence = {args.correspondence}, cores = {os.cpu_count()}, "
          f"load average at start = {os.getloadavg()[0]:.1f}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_study_") as tmp:
        manifests = {}
        for n in args.sizes:
            manifests[n] = make_manifest(Path(tmp) / f"n{n}", n)
            for w in args.workers:
                cmd = [sys.executable, __file__, "--one", "--manifest", str(manifests[n]),
                       "--k", str(args.k), "--correspondence", args.correspondence,
                       "--workers", str(w)]
                r = subprocess.run(cmd, capture_output=True, text=True)
                if r.returncode != 0:
                    sys.stderr.write(r.stderr)
                    return 1
                row = {"N": n, "workers": w, **json.loads(r.stdout.strip().splitlines()[-1])}
                rows.append(row)
                _print_row(row, rows)
        zo = zoomout_pair_seconds(manifests[max(args.sizes)], args.k, args.zoomout_pairs)
    print()
    print(estimate(rows, zo, args))
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "zoomout_pair_s": zo, "k": args.k,
                                               "correspondence": args.correspondence}, indent=2))
    return 0


HEADER = (f"{'N':>3} {'scheduler':>10} {'meshes':>6} {'pairs':>5} {'wall s':>7} {'O(N) s':>7} "
          f"{'O(N^2) s':>8} {'s/mesh':>7} {'s/pair':>7} {'speed-up':>8} {'start s':>7} "
          f"{'CPU s':>6} {'cores':>5} {'peak MB/worker':>16}")


def _print_row(row, rows):
    if len(rows) == 1:
        print(HEADER)
    serial = next((r for r in rows if r["N"] == row["N"] and r["workers"] == 0), None)
    speed = f"{serial['wall'] / row['wall']:.2f}" if serial else "-"
    name = "serial" if row["workers"] == 0 else f"{row['workers']} worker" + "s" * (row["workers"] > 1)
    peaks = "/".join(f"{x:.0f}" for x in row["peak_mb_per_worker"])
    print(f"{row['N']:>3} {name:>10} {row['meshes']:>6} {row['pairs']:>5} {row['wall']:>7.1f} "
          f"{row['spectra_task_s']:>7.1f} {row['pairs_task_s']:>8.1f} "
          f"{row['spectra_task_s'] / row['meshes']:>7.3f} {row['pairs_task_s'] / row['pairs']:>7.3f} "
          f"{speed:>8} {row['startup']:>7.1f} {row['cpu_s']:>6.1f} "
          f"{row['cpu_s'] / row['wall']:>5.2f} {peaks:>16}", flush=True)


def estimate(rows, zoomout_pair_s, args) -> str:
    """Extrapolate the largest serial run's cost per mesh and per pair to N = 140.

    ``T = meshes * t_mesh + pairs * (t_pair + t_overhead)``: ``t_mesh`` and ``t_pair`` are the
    summed task times over the task counts, ``t_overhead`` the rest of the wall time (the
    scheduler, the cache look-ups) per task. The 1- and 2-worker estimates divide by the
    speed-up measured at the largest N.
    """
    serial = [r for r in rows if r["workers"] == 0]
    if not serial:
        return "(no serial run: no estimate)"
    big = max(r["N"] for r in serial)
    ref = next(r for r in serial if r["N"] == big)
    t_mesh = ref["spectra_task_s"] / ref["meshes"]
    t_pair = ref["pairs_task_s"] / ref["pairs"]
    t_over = max(0.0, ref["wall"] - ref["spectra_task_s"] - ref["pairs_task_s"]) / (
        ref["meshes"] + ref["pairs"])
    n = 140
    meshes, pairs = 2 * n, 2 * (n * (n - 1) // 2)
    speedups = {r["workers"]: ref["wall"] / r["wall"] for r in rows
                if r["N"] == big and r["workers"]}
    t1 = meshes * (t_mesh + t_over) + pairs * (t_pair + t_over)
    lines = [f"per task at N = {big} (serial): {t_mesh:.3f} s per mesh (spectrum + descriptor), "
             f"{t_pair:.4f} s per pair ({args.correspondence} map + distance), {t_over:.4f} s "
             "overhead per task",
             f"N = {n}: {meshes} meshes, {pairs} pairs -> serial {t1 / 60:.1f} min (O(N) "
             f"{meshes * t_mesh / 60:.1f} min + O(N^2) {pairs * t_pair / 60:.1f} min)"
             + "".join(f"; {w} worker{'s' * (w > 1)} {t1 / s / 60:.1f} min (speed-up {s:.2f} "
                       f"measured at N = {big})" for w, s in sorted(speedups.items()))]
    # on a shared machine the wall times say how many cores the run got; the CPU seconds say
    # what the speed-up would be with the cores to itself: w workers spread their CPU time
    cpu_speedups = {r["workers"]: ref["cpu_s"] / (r["cpu_s"] / r["workers"]) for r in rows
                    if r["N"] == big and r["workers"] and "cpu_s" in r and "cpu_s" in ref}
    if cpu_speedups:
        lines.append("with the cores to itself (CPU seconds spread over the workers): speed-up "
                     + ", ".join(f"{s:.2f} with {w} worker{'s' * (w > 1)}"
                                 for w, s in sorted(cpu_speedups.items()))
                     + f" at N = {big}")
    if zoomout_pair_s:
        tz = meshes * (t_mesh + t_over) + pairs * (t_pair + t_over + zoomout_pair_s)
        best_w, best = max({**speedups, **cpu_speedups}.items(), key=lambda x: x[1],
                           default=(1, 1.0))
        lines.append(f"with ZoomOut maps ({zoomout_pair_s:.1f} s per pair measured, k = {args.k}): "
                     f"serial {tz / 3600:.1f} h, {best_w} worker{'s' * (best_w > 1)} about "
                     f"{tz / max(best, 1.0) / 3600:.1f} h")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
