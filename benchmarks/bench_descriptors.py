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


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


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
    print(f"{'descriptor':52s} {'shape':>12s} {'1 thread s':>11s} {'default s':>10s}")
    for name, params in CASES:
        desc = get(name, **params)
        shape = desc.compute(spec).shape  # warm-up, and the shape
        with threadpool_limits(1):
            t1 = best_of(lambda: desc.compute(spec), args.repeat)
        tn = best_of(lambda: desc.compute(spec), args.repeat)
        print(f"{repr(desc)[:52]:52s} {str(shape):>12s} {t1:11.3f} {tn:10.3f}")
    for name in ("hks", "wks"):
        with threadpool_limits(1):
            t1 = best_of(lambda: plain_product(spec, name), args.repeat)
        tn = best_of(lambda: plain_product(spec, name), args.repeat)
        label = f"reference: plain nonzero(), phi**2 @ W ({name})"
        print(f"{label:52s} {'':>12s} {t1:11.3f} {tn:10.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
