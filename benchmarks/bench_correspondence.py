"""Correspondence accuracy and speed on pairs with ground truth: one command, one table.

    python benchmarks/bench_correspondence.py [--pairs expr-goast-smile rot90 ...]
        [--k-final 100] [--no-pyfm] [--samples 1000]

Methods on every pair (same spectra, same pairs):

- ``nearest``: closest vertex in 3D, no alignment (the paper's baseline);
- ``nearest+icp``: the same after PCA + ICP rigid alignment;
- ``zo-nearest``: ZoomOut 4 -> k_final from nearest points in 3D (the paper's setting);
- ``zo-auto``: the default, ZoomOut from nearest points after rigid alignment;
- ``zo-desc``: ZoomOut from a WKS descriptor fit at k = 20 (flip check on);
- ``pyfm``: pyFM's ``zoomout_refine`` from the very functional map ``zo-auto`` starts from,
  4 -> k_final, step 1, with B's mass (the same iterations).

Errors: mean geodesic error normalised by sqrt(area) (hwks_lab.correspondence.evaluation) on
1000 random vertices, for A -> B and B -> A (pyFM returns only B -> A). Seconds: the whole
``match`` call; for ``pyfm`` the refinement alone, compared (ratio column) with ours from the
same start without the alignment (``zo-auto`` seconds minus its initialisation, which also
computes the A -> B map that pyFM does not). BLAS limited to 1 thread for everyone.
Needs the real data folder (../shared/data or $HWKS_LAB_REAL_DATA).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwks_lab.correspondence import get  # noqa: E402
from hwks_lab.correspondence import groundtruth as gt  # noqa: E402
from hwks_lab.correspondence.evaluation import mean_geodesic_error  # noqa: E402
from hwks_lab.mesh import load_mesh  # noqa: E402
from hwks_lab.spectral import compute_spectrum  # noqa: E402


def data_dir() -> Path:
    env = os.environ.get("HWKS_LAB_REAL_DATA")
    d = Path(env) if env else ROOT.parent / "shared" / "data"
    if not d.is_dir():
        sys.exit("real data not found: set HWKS_LAB_REAL_DATA or place it at ../shared/data")
    return d


def invert_truth(truth_ab: np.ndarray, n_b: int) -> np.ndarray:
    """(n_b,) truth B -> A: a vertex of A whose true image is j, -1 where none is."""
    out = np.full(n_b, -1, dtype=np.int64)
    ok = np.flatnonzero(truth_ab >= 0)
    out[truth_ab[ok[::-1]]] = ok[::-1]
    return out


def make_pairs(data: Path) -> dict:
    faces = data / "faces"
    neutral = load_mesh(faces / "goast" / "neutral.ply")
    smile = load_mesh(faces / "goast" / "smile.ply")
    t_ns = gt.shared_topology_truth(neutral, smile)

    def shared(pa, pb):
        a, b = load_mesh(faces / pa), load_mesh(faces / pb)
        return a, b, gt.shared_topology_truth(a, b)

    pairs = {
        "expr-goast-smile": lambda: (neutral, smile, t_ns),
        "expr-goast-surprise": lambda: shared("goast/neutral.ply", "goast/surprise.ply"),
        "expr-ict-smile": lambda: shared("ict/ict_id0_neutral.ply", "ict/ict_id0_mouthSmile.ply"),
        "ident-ict-0-1": lambda: shared("ict/ict_id0_neutral.ply", "ict/ict_id1_neutral.ply"),
        "rot90": lambda: (neutral, *gt.rigid_permuted(smile, t_ns, gt.rotation("y", 90),
                                                      shift=(50.0, 0.0, 0.0))),
        "remesh": lambda: (neutral, *gt.decimated(smile, t_ns, 7000)),
        "holes": lambda: (neutral, *gt.with_holes(smile, t_ns, n_holes=3, radius=0.05)),
    }
    return pairs


def run_pyfm(fmap0, spec_a, spec_b, k_final):
    from pyFM.refine.zoomout import zoomout_refine

    k0 = fmap0.shape[0]
    t0 = time.perf_counter()
    _, p2p_ba = zoomout_refine(fmap0, spec_a.eigenvectors[:, :k_final],
                               spec_b.eigenvectors[:, :k_final], nit=k_final - k0, step=1,
                               A2=np.asarray(spec_b.mass), return_p2p=True, n_jobs=1)
    return p2p_ba, time.perf_counter() - t0


def main(argv=None) -> int:
    from threadpoolctl import threadpool_info, threadpool_limits

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", nargs="*", help="pair names (default: all)")
    parser.add_argument("--k-final", type=int, default=100)
    parser.add_argument("--samples", type=int, default=1000, help="vertices evaluated")
    parser.add_argument("--no-pyfm", action="store_true")
    args = parser.parse_args(argv)
    pairs = make_pairs(data_dir())
    names = args.pairs or list(pairs)
    k = args.k_final
    methods = {
        "nearest": ("nearest", {}),
        "nearest+icp": ("nearest", {"align": True}),
        "zo-nearest": ("zoomout", {"init": "nearest", "k_final": k}),
        "zo-auto": ("zoomout", {"k_final": k}),
        "zo-desc": ("zoomout", {"init": "descriptors", "k_final": k}),
    }
    blas = ", ".join(f"{d['internal_api']} {d['num_threads']}" for d in threadpool_info())
    print(f"# hwks_lab correspondence benchmark: k_final {k}, python {platform.python_version()}, "
          f"{os.cpu_count()} cores, BLAS ({blas}) limited to 1 thread, "
          f"{time.strftime('%Y-%m-%d %H:%M')}, load {os.getloadavg()[0]:.1f}")
    header = "| pair | n_a | n_b | method | err A->B | err B->A | seconds | note |"
    print(header)
    print("|" + "---|" * 8)
    with threadpool_limits(1):
        for name in names:
            a, b, truth_ab = pairs[name]()
            truth_ba = invert_truth(truth_ab, b.n_vertices)
            spec_a, spec_b = compute_spectrum(a, k), compute_spectrum(b, k)
            ours_refine = None
            for label, (method, params) in methods.items():
                with warnings.catch_warnings(record=True):
                    warnings.simplefilter("always")
                    pm = get(method, **params).match(a, spec_a, b, spec_b)
                e_ab = mean_geodesic_error(b, pm.p2p_ab, truth_ab, n_samples=args.samples)
                e_ba = mean_geodesic_error(a, pm.p2p_ba, truth_ba, n_samples=args.samples)
                note = ""
                if "alignment" in pm.info:
                    al = pm.info["alignment"]
                    note = f"turned {al['angle_degrees']:.0f} deg ({al['candidate']})"
                if pm.info.get("flip_detected"):
                    note = "flip detected, fell back to aligned start: " + note
                if "descriptor" in pm.info:
                    note += f" ({pm.info['descriptor']})"
                print(f"| {name} | {a.n_vertices} | {b.n_vertices} | {label} | {e_ab:.4f} | "
                      f"{e_ba:.4f} | {pm.info['seconds']:.2f} | {note} |", flush=True)
                if label == "zo-auto":
                    ours_refine = pm.info["seconds"] - pm.info["init_seconds"]
                    zo = get("zoomout", k_final=k)
                    info0: dict = {}
                    fmap0 = zo._initial_fmap("aligned", a, spec_a, b, spec_b, info0)
            if args.no_pyfm:
                continue
            p2p_ba, secs = run_pyfm(fmap0, spec_a, spec_b, k)
            e_ba = mean_geodesic_error(a, p2p_ba, truth_ba, n_samples=args.samples)
            print(f"| {name} | {a.n_vertices} | {b.n_vertices} | pyfm | - | {e_ba:.4f} | "
                  f"{secs:.2f} | {secs / ours_refine:.1f}x the time of zo-auto's refinement "
                  f"({ours_refine:.2f} s) |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
