"""Time GPS, HKS, WKS and HWKS at the paper's size: 100k vertices, k = 300 eigenpairs.

The eigenpairs are fake (random, columns normalised; eigenvalues spread like a surface's,
lambda_k ~ k): descriptor cost depends only on the array shapes, not on where they came
from. Each descriptor is timed with 1 BLAS thread and with the default thread count, and the
thread settings are printed with the table.

    python benchmarks/bench_descriptors.py [--vertices 100000] [-k 300] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from hwks_lab.spectral import Spectrum
from hwks_lab.descriptors import get


def fake_spectrum(n: int, k: int, seed: int = 0) -> Spectrum:
    rng = np.random.default_rng(seed)
    evecs = rng.standard_normal((n, k))  # (n, k)
    evecs /= np.linalg.norm(evecs, axis=0, keepdims=True)  # orthonormal-ish for n >> k
    evecs[:, 0] = 1.0 / np.sqrt(n)
    evals = np.concatenate([[0.0], np.sort(rng.uniform(0.5, 1.5, k - 1)) * np.arange(1, k)])
    return Spectrum(evals, evecs, np.ones(n), 1e-8 * evals.max())


CASES = [
    ("gps", {}),
    ("hks", {"times": 100}),
    ("wks", {"energies": 100}),
    ("wks", {"energies": 100, "grid": "pyfm"}),
    ("wks", {"energies": 100, "grid": "aubry"}),
    ("hwks", {"H": 60, "L": 10}),
    ("hwks", {"H": 80, "L": 30, "log": True}),
]


def plain_product(spectrum, name):
    """The unblocked reference: ``spectrum.nonzero()``, ``phi**2``, then one ``@``."""
    from hwks_lab.descriptors.grids import energy_grid, heat_times, log_filters

    evals, evecs = spectrum.nonzero()
    if name == "wks":
        e, sigma = energy_grid(evals, 100)
        w = np.exp(log_filters(evals, e, sigma))
        w /= w.sum(axis=1, keepdims=True)
    else:
        w = np.exp(-np.outer(heat_times(evals, 100), evals))
    return np.square(evecs) @ w.T


def best_of(fn, repeat: int, clock=time.perf_counter) -> float:
    times = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return min(times)


def timings(fn, repeat: int) -> tuple[float, float, float]:
    """(wall s on 1 BLAS thread, CPU s on 1 thread, wall s on the default threads).

    On a shared machine the wall time includes waiting for a core; the process's CPU time
    on one thread is what the work itself costs.
    """
    with threadpool_limits(1):
        wall1 = best_of(fn, repeat)
        cpu1 = best_of(fn, repeat, time.process_time)
    return wall1, cpu1, best_of(fn, repeat)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vertices", type=int, default=100_000)
    p.add_argument("-k", type=int, default=300)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    spec = fake_spectrum(args.vertices, args.k)
    blas = [f"{i['internal_api']} {i.get('version', '')} ({i['num_threads']} threads)"
            for i in threadpool_info()]
    print(f"descriptors on {args.vertices} vertices x {args.k} eigenpairs, best of "
          f"{args.repeat}; {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}; BLAS: {', '.join(blas)}")
    print(f"{'descriptor':52s} {'shape':>13s} {'1 thread s':>10s} {'1 thr CPU s':>11s} "
          f"{'default s':>9s}")
    rows = [(repr(get(n, **p))[:52], get(n, **p).compute) for n, p in CASES]
    rows += [(f"reference: plain nonzero(), phi**2 @ W ({n})",
              lambda s, n=n: plain_product(s, n)) for n in ("hks", "wks")]
    for label, fn in rows:
        shape = fn(spec).shape  # warm-up, and the shape
        wall1, cpu1, walln = timings(lambda: fn(spec), args.repeat)
        print(f"{label:52s} {str(shape):>13s} {wall1:10.3f} {cpu1:11.3f} {walln:9.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
