"""Benchmark: plain ``eigsh(W, k, M, sigma=...)`` (SuperLU) against hwks_lab's block Lanczos.

Usage::

    python benchmarks/bench_eigensolvers.py [--sizes 20000 50000 100000 200000] [--k 300]
                                            [--repeats 1] [--timeout 1200] [--json-out FILE]

For every size a bumpy torus of about that many vertices is built (``bumpy_torus_with``),
and four configurations are timed, each in a fresh subprocess so that its peak memory can
be read on its own (``os.wait4`` returns the child's resource usage; ``ru_maxrss``):

- ``eigsh``: ``scipy.sparse.linalg.eigsh(W, k, M, sigma=sigma, which="LM")``, the plain
  shift-invert ARPACK call (SciPy factorises ``W - sigma M`` with SuperLU);
- ``ours``: ``hwks_lab.spectral.eigenpairs(W, M, k, solver="lanczos")``, the whole call
  (factorisation, block Lanczos, M-normalisation, signs, residual check);

- ``command``: the whole ``hwks-lab spectrum MESH -k K --no-cache --json`` command on the
  mesh written as a PLY file (interpreter start, reading, clean-up, Laplacian, solve,
  output), timed from outside; ``threads=1`` passes ``--threads 1``, ``default`` leaves the
  library's thread policy (every core for a single solve);

each with BLAS threads limited to 1 (threadpoolctl) and at the library default. All use
the same shift. Seconds are wall-clock seconds of the solve alone (mesh and Laplacian are
built before the clock starts), the median over ``--repeats`` runs; the ratio is
eigsh / ours for the same thread setting in the same run; the residual is the largest
``|W phi - lambda M phi| / (max(lambda, lambda_1) |M phi|)``; "peak" is the subprocess's
peak resident memory (it includes the Python interpreter, the mesh and W, the same for
both). A configuration that runs past ``--timeout`` seconds is reported as such.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIGS = [("ours", "1"), ("eigsh", "1"), ("ours", "default"), ("eigsh", "default"),
           ("command", "1"), ("command", "default")]


def worker(n: int, k: int, method: str, threads: str, out: str) -> None:
    """Run one configuration in this process and write a JSON result to ``out``."""
    import numpy as np
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla
    from threadpoolctl import threadpool_info, threadpool_limits

    from hwks_lab.mesh.shapes import bumpy_torus_with
    from hwks_lab.spectral import eigenpairs, laplacian, relative_residuals
    from hwks_lab.spectral.eigensolvers import default_shift

    mesh = bumpy_torus_with(n)
    if method == "command":
        Path(out).write_text(json.dumps(time_command(mesh, k, threads)))
        return
    W, M = laplacian(mesh.vertices, mesh.faces)
    sigma = default_shift(W, M)
    limit = 1 if threads == "1" else None
    info = {}
    t0 = time.perf_counter()
    if method == "eigsh":
        with threadpool_limits(limits=limit) if limit else _null():
            pools = threadpool_info()
            evals, evecs = spla.eigsh(W, k=k, M=sp.diags(M).tocsc(), sigma=sigma, which="LM")
        seconds = time.perf_counter() - t0
        order = np.argsort(evals)
        evals, evecs = evals[order], evecs[:, order]
        residual = float(relative_residuals(W, M, evals, evecs).max())
    else:
        with threadpool_limits(limits=limit) if limit else _null():
            pools = threadpool_info()  # eigenpairs(threads=None) leaves these as they are
        evals, evecs, info = eigenpairs(W, M, k, solver="lanczos", threads=limit)
        seconds = time.perf_counter() - t0
        residual = info["max_residual"]
    result = {
        "n": int(mesh.n_vertices), "k": k, "method": method, "threads": threads,
        "seconds": seconds, "max_residual": residual, "sigma": sigma,
        "eigenvalues": evals.tolist(),
        "blas": [{"api": p.get("internal_api"), "version": p.get("version"),
                  "num_threads": p.get("num_threads")} for p in pools],
        "basis": info.get("basis"), "factor": info.get("factor"),
    }
    Path(out).write_text(json.dumps(result))


def time_command(mesh, k: int, threads: str) -> dict:
    """Wall seconds of the whole ``hwks-lab spectrum`` command on ``mesh`` (as a PLY file)."""
    from hwks_lab.mesh import write_ply

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mesh.ply"
        write_ply(path, mesh.vertices, mesh.faces)
        cmd = [sys.executable, "-m", "hwks_lab.cli", "spectrum", str(path), "-k", str(k),
               "--no-cache", "--json"] + (["--threads", "1"] if threads == "1" else [])
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, check=True)
        seconds = time.perf_counter() - t0
    rep = json.loads(done.stdout)
    return {"n": int(rep["vertices"]), "k": k, "method": "command", "threads": threads,
            "seconds": seconds, "max_residual": rep["max_residual"], "eigenvalues": rep["eigenvalues"],
            "blas": [], "basis": None, "factor": None, "solve_seconds": rep["compute_seconds"]}


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def run_config(n: int, k: int, method: str, threads: str, timeout: float) -> dict:
    """One configuration in a fresh subprocess; its result with ``peak_mb`` from wait4."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, __file__, "--worker", "--n", str(n), "--k", str(k),
               "--method", method, "--threads", threads, "--result", str(out)]
        proc = subprocess.Popen(cmd)
        t0 = time.monotonic()
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() - t0 > timeout:
                proc.kill()
                _, status, usage = os.wait4(proc.pid, 0)
                return {"n": n, "k": k, "method": method, "threads": threads,
                        "timed_out": True, "seconds": float("inf"),
                        "peak_mb": usage.ru_maxrss / 1024}
            time.sleep(0.2)
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0 or not out.exists():
            raise RuntimeError(f"{method} threads={threads} n={n} failed (exit {proc.returncode})")
        result = json.loads(out.read_text())
    result["peak_mb"] = usage.ru_maxrss / 1024  # ru_maxrss is in KiB on Linux
    return result


def summarise(runs: list[dict]) -> dict:
    ok = [r for r in runs if not r.get("timed_out")]
    if not ok:
        return {**runs[0], "seconds": float("inf"), "timed_out": True}
    out = dict(ok[0])
    out["seconds"] = statistics.median(r["seconds"] for r in ok)
    out["all_seconds"] = [r["seconds"] for r in runs]
    out["max_residual"] = max(r["max_residual"] for r in ok)
    out["peak_mb"] = max(r["peak_mb"] for r in runs)
    return out


def thread_settings() -> str:
    import numpy  # noqa: F401 - load the BLAS that the workers use, so that it is listed
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    pools = ", ".join(f"{p.get('internal_api')} {p.get('version')} ({p.get('threading_layer', '')}"
                      f"{', ' if p.get('threading_layer') else ''}default {p.get('num_threads')} threads)"
                      for p in threadpool_info()) or "none found"
    return (f"machine: {platform.machine()}, {os.cpu_count()} CPUs, load average at start "
            f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}\n"
            f"BLAS/OpenMP pools (threadpoolctl, importing numpy/scipy): {pools}\n"
            "threads=1: threadpool_limits(limits=1) around the solve; "
            "threads=default: no limit (the library default above)")


def table(results: dict, sizes: list[int], k: int) -> str:
    import numpy as np

    lines = [f"k = {k}; seconds are medians; ratio = eigsh / ours for the same thread setting",
             "",
             "| vertices | threads | plain eigsh (s) | ours (s) | ratio | residual eigsh | residual ours "
             "| peak eigsh (MB) | peak ours (MB) | max rel. eigenvalue diff |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    fastest = {}
    for (n, method, threads), r in results.items():
        if method == "eigsh" and not r.get("timed_out"):
            fastest[n] = min(fastest.get(n, float("inf")), r["seconds"])
    for n in sizes:
        for threads in ("1", "default"):
            base = results.get((n, "eigsh", threads))
            ours = results.get((n, "ours", threads))
            if base is None or ours is None:
                continue

            def secs(r):
                return f"> {r['timeout']:.0f} (timed out)" if r.get("timed_out") else f"{r['seconds']:.1f}"

            ratio = ("-" if ours.get("timed_out") else
                     f"> {base['timeout'] / ours['seconds']:.1f}" if base.get("timed_out") else
                     f"{base['seconds'] / ours['seconds']:.1f}")
            diff = "-"
            if not base.get("timed_out") and not ours.get("timed_out"):
                a, b = np.asarray(base["eigenvalues"]), np.asarray(ours["eigenvalues"])
                scale = np.maximum(np.abs(a), np.abs(a[a > 1e-8 * np.abs(a).max()]).min())
                diff = f"{np.max(np.abs(a - b) / scale):.1e}"

            def res(r):
                return "-" if r.get("timed_out") else f"{r['max_residual']:.1e}"

            nv = ours.get("n", n)
            lines.append(f"| {nv} | {threads} | {secs(base)} | {secs(ours)} | {ratio} | {res(base)} | "
                         f"{res(ours)} | {base['peak_mb']:.0f} | {ours['peak_mb']:.0f} | {diff} |")
    cmd_lines = []
    for n in sizes:
        for threads in ("1", "default"):
            c = results.get((n, "command", threads))
            if c is None or n not in fastest:
                continue
            cmd_lines.append(f"| {c.get('n', n)} | {threads} | {fastest[n]:.1f} | "
                             f"{c['seconds']:.1f} | {fastest[n] / c['seconds']:.1f} | "
                             f"{c['solve_seconds']:.1f} | {fastest[n] / c['solve_seconds']:.1f} |")
    if cmd_lines:
        lines += ["", "whole command against plain eigsh at its faster thread setting:", "",
                  "| vertices | command threads | eigsh, faster (s) | `hwks-lab spectrum` (s) | "
                  "ratio | its solve (s) | ratio |", "|---|---|---|---|---|---|---|"] + cmd_lines
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[20000, 50000, 100000, 200000])
    p.add_argument("--k", type=int, default=300)
    p.add_argument("--repeats", type=int, default=1, help="runs per configuration (median)")
    p.add_argument("--timeout", type=float, default=1200.0, help="seconds per run before it is stopped")
    p.add_argument("--configs", nargs="+", default=[f"{m}:{t}" for m, t in CONFIGS],
                   help="METHOD:THREADS pairs (default: all four)")
    p.add_argument("--json-out", help="also write every result to this JSON file")
    # the per-configuration subprocess
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--n", type=int, help=argparse.SUPPRESS)
    p.add_argument("--method", help=argparse.SUPPRESS)
    p.add_argument("--threads", help=argparse.SUPPRESS)
    p.add_argument("--result", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        worker(args.n, args.k, args.method, args.threads, args.result)
        return 0

    configs = [tuple(c.split(":")) for c in args.configs]
    print(thread_settings(), flush=True)
    print(f"command: python benchmarks/bench_eigensolvers.py {' '.join(sys.argv[1:])}", flush=True)
    results: dict = {}
    for n in args.sizes:
        for method, threads in configs:
            runs = []
            for _ in range(args.repeats):
                r = run_config(n, args.k, method, threads, args.timeout)
                r["timeout"] = args.timeout
                runs.append(r)
                state = "timed out" if r.get("timed_out") else (
                    f"{r['seconds']:.2f} s, residual {r['max_residual']:.1e}")
                print(f"  n={n} {method:5s} threads={threads:7s}: {state}, peak {r['peak_mb']:.0f} MB",
                      flush=True)
            results[(n, method, threads)] = summarise(runs)
        print(table(results, [n], args.k), flush=True)
    print()
    print(thread_settings())
    print(table(results, args.sizes, args.k))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(
            [{**v, "eigenvalues": None} for v in results.values()], indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
