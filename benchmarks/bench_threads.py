"""Benchmark: the BLAS thread policy of one solve, idle and beside competing CPU-bound load.

Usage::

    nice python benchmarks/bench_threads.py [--vertices 50000] [--k 300] [--loads 0 1 2]
                                            [--threads 1 2 default] [--repeats 1]
                                            [--env NAME=VALUE ...] [--json-out FILE]

A bumpy torus of about ``--vertices`` vertices is written as a PLY file, and for every load
condition the benchmark starts its own competing load: ``L`` busy-loop processes (pure
Python, no BLAS), each stopping by itself after ``--load-seconds`` and killed at the end
of the condition. Under each load it runs the whole command::

    hwks-lab spectrum MESH -k K --no-cache --json [--threads N]

once per thread setting (``default`` passes no ``--threads``: the library's policy,
:func:`hwks_lab._threads.solve_threads`), in a fresh process, timed from outside (wall
seconds), with the child's CPU seconds (``os.wait4``) beside them: CPU seconds well above
the wall seconds of one thread mean threads spinning. ``--env`` sets variables in the
children only (e.g. ``OPENBLAS_THREAD_TIMEOUT=4`` to test OpenBLAS's busy-wait); the
environment's own ``HWKS_LAB_THREADS`` is removed from them.

The table gives, per load, seconds per setting, each one's ratio to the best fixed setting
(1 thread or every core) under that load, the thread count the policy chose, and the
1-minute load average (``os.getloadavg``) when the condition began. On a shared machine
"idle" means "no load of ours": that load average says what else ran.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def busy(seconds: float) -> None:  # pragma: no cover - runs in the load processes
    """A CPU-bound loop that stops by itself after ``seconds`` (in case it is orphaned)."""
    end = time.monotonic() + seconds
    x = 0
    while time.monotonic() < end:
        for _ in range(100000):
            x += 1


def start_load(n: int, seconds: float) -> list[subprocess.Popen]:
    code = f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); " \
           f"import bench_threads as b; b.busy({seconds!r})"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]


def stop_load(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
    for p in procs:
        p.wait()


def run_command(ply: Path, k: int, threads: str, env: dict, timeout: float) -> dict:
    cmd = [sys.executable, "-m", "hwks_lab.cli", "spectrum", str(ply), "-k", str(k),
           "--no-cache", "--json"] + ([] if threads == "default" else ["--threads", threads])
    with tempfile.TemporaryFile("w+") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.DEVNULL, env=env)
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t0 > timeout:
                proc.kill()
                _, status, usage = os.wait4(proc.pid, 0)
                return {"threads": threads, "timed_out": True, "seconds": float("inf"), "timeout": timeout,
                        "cpu": usage.ru_utime + usage.ru_stime}
            time.sleep(0.05)
        seconds = time.perf_counter() - t0
        if os.waitstatus_to_exitcode(status) != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed")
        out.seek(0)
        rep = json.loads(out.read())
    return {"threads": threads, "seconds": seconds, "cpu": usage.ru_utime + usage.ru_stime,
            "solve_seconds": rep.get("compute_seconds"), "chosen": rep.get("threads"),
            "max_residual": rep.get("max_residual")}


def table(rows: list[dict], settings: list[str]) -> str:
    head = ("| competing busy processes | load avg at start | "
            + " | ".join(f"threads {s} (s) [CPU s]" for s in settings)
            + " | default / best fixed | default chose |")
    lines = [head, "|" + "---|" * (4 + len(settings))]
    for r in rows:
        res = r["results"]
        fixed = [res[s]["seconds"] for s in res if s != "default"]
        best = min(fixed) if fixed else float("nan")
        cells = [("-" if s not in res else
                  f"> {res[s]['timeout']:.0f} (timed out) [{res[s]['cpu']:.1f}]" if res[s].get("timed_out")
                  else f"{res[s]['seconds']:.1f} [{res[s]['cpu']:.1f}]") for s in settings]
        ratio = f"{res['default']['seconds'] / best:.2f}" if "default" in res and fixed else "-"
        chose = res.get("default", {}).get("chosen", "-")
        lines.append(f"| {r['load']} | {r['loadavg']:.2f} | " + " | ".join(cells)
                     + f" | {ratio} | {chose} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vertices", type=int, default=50000)
    p.add_argument("--k", type=int, default=300)
    p.add_argument("--loads", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--threads", nargs="+", default=["1", str(os.cpu_count() or 1), "default"])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--timeout", type=float, default=300.0)
    p.add_argument("--load-seconds", type=float, default=900.0,
                   help="each busy process stops by itself after this many seconds")
    p.add_argument("--env", nargs="*", default=[], help="NAME=VALUE set in the children")
    p.add_argument("--json-out")
    args = p.parse_args(argv)
    # a SIGTERM ends the run through the finally blocks, which stop the load processes
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    from hwks_lab.mesh import write_ply
    from hwks_lab.mesh.shapes import bumpy_torus_with

    env = {k: v for k, v in os.environ.items() if k != "HWKS_LAB_THREADS"}
    env.update(dict(e.split("=", 1) for e in args.env))
    print(f"command: python benchmarks/bench_threads.py {' '.join(sys.argv[1:])}")
    print(f"{os.cpu_count()} CPUs, affinity {len(os.sched_getaffinity(0))}; env for children: "
          f"{args.env or 'unchanged'}; OPENBLAS_* in env: "
          f"{ {k: v for k, v in env.items() if k.startswith(('OPENBLAS', 'OMP'))} }", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        mesh = bumpy_torus_with(args.vertices)
        ply = Path(tmp) / "mesh.ply"
        write_ply(ply, mesh.vertices, mesh.faces)
        for load in args.loads:
            loadavg = os.getloadavg()[0]
            procs = start_load(load, args.load_seconds)
            try:
                time.sleep(1.0 if load else 0.0)
                results = {}
                for _ in range(args.repeats):
                    for s in args.threads:
                        r = run_command(ply, args.k, s, env, args.timeout)
                        print(f"  load +{load} threads {s}: {r['seconds']:.1f} s wall, "
                              f"{r['cpu']:.1f} s CPU, chose {r.get('chosen')}", flush=True)
                        if s not in results or r["seconds"] < results[s]["seconds"]:
                            results[s] = r
            finally:
                stop_load(procs)
            rows.append({"load": load, "loadavg": loadavg, "results": results})
    print(f"\n{mesh.n_vertices} vertices, k = {args.k}; best of {args.repeats}; "
          f"load average at the end {os.getloadavg()[0]:.2f}\n")
    print(table(rows, args.threads))
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
