"""Maps through a template against direct ZoomOut: accuracy per pair, agreement of a study.

    python benchmarks/bench_template.py [--parts accuracy agreement] [--refine 0 1 3]
        [--k 300] [--samples 1000] [--subjects 20]

accuracy: pairs with ground truth (shared topology; rotated and renumbered copies). For each
pair A, B and its template T (GOAST: the disgust face; ICT: the shape-DNA medoid of the 20
ICT faces, ``choose_template``; moved copies move T too): the direct ZoomOut map A <-> B and
the map composed A -> T -> B with ``refine`` ZoomOut steps, all with the default ZoomOut.
Errors: mean geodesic error / sqrt(area) on ``--samples`` random vertices, the mean of the
two directions; ratio = composed / direct (target: at most 1.25 on every pair).

agreement: the faces-only ICT cohort (5 identities x 4 expressions; shared topology, so the
identity maps are the truth): the HWKS (face preset) similarity matrix D_cosine from identity
maps, from pairwise ZoomOut maps and from template-composed maps (auto template). Spearman
rho against the identity-map matrix over the off-diagonal entries, and mean |dD|; seconds of
the maps (pairwise: N(N-1)/2 ZoomOut maps; template: N - 1 maps plus the compositions).

Maps and spectra go through the default cache (``$HWKS_LAB_CACHE``); the seconds column
counts only what was computed. Needs the real data folder (../shared/data or
$HWKS_LAB_REAL_DATA).
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_correspondence import data_dir, invert_truth  # noqa: E402
from hwks_lab.correspondence import groundtruth as gt  # noqa: E402
from hwks_lab.correspondence import template as tp  # noqa: E402
from hwks_lab.correspondence.evaluation import mean_geodesic_error  # noqa: E402
from hwks_lab.measure import d_cosine, field_distance, identity_map, point_map  # noqa: E402
from hwks_lab.mesh import load_mesh  # noqa: E402
from hwks_lab.spectral import compute_spectrum  # noqa: E402


def ict_files(data: Path, n: int | None = None):
    files = sorted((data / "faces" / "ict").glob("ict_id*_*.ply"))
    return files[:n] if n else files


def accuracy_pairs(data: Path, k: int):
    """[(name, A, B, T, truth_ab)] with the template's cohort choice made here."""
    faces = data / "faces"
    goast = {n: load_mesh(faces / "goast" / f"{n}.ply")
             for n in ("neutral", "smile", "surprise", "disgust")}
    ict = {f.stem[4:]: load_mesh(f) for f in ict_files(data)}
    spectra = {m.name: compute_spectrum(m, k) for m in ict.values()}
    choice = tp.choose_template(list(ict.values()), [spectra[m.name] for m in ict.values()])
    t_ict = ict[list(ict)[choice.index]]
    t_goast = goast["disgust"]

    def truth(a, b):
        return gt.shared_topology_truth(a, b)

    pairs = [(f"goast-neutral-{e}", goast["neutral"], goast[e], t_goast,
              truth(goast["neutral"], goast[e])) for e in ("smile", "surprise")]
    pairs.append(("goast-smile-surprise", goast["smile"], goast["surprise"], t_goast,
                  truth(goast["smile"], goast["surprise"])))
    rot, t_rot = gt.rigid_permuted(goast["smile"], truth(goast["neutral"], goast["smile"]),
                                   gt.rotation("y", 90), shift=(50.0, 0.0, 0.0))
    t_moved, _ = gt.rigid_permuted(t_goast, np.arange(t_goast.n_vertices),
                                   gt.rotation("z", 30), seed=5)
    pairs.append(("goast-rot90-renumbered (T moved)", goast["neutral"], rot, t_moved, t_rot))
    candidates = [("id1_neutral", "id2_neutral"), ("id2_neutral", "id3_neutral"),
                  ("id1_neutral", "id1_mouthSmile"), ("id0_neutral", "id2_jawOpen"),
                  ("id3_eyeBlink", "id4_mouthSmile"), ("id4_neutral", "id1_eyeBlink")]
    # pairs that contain the template would compare a map with itself: left out
    candidates = [(a, b) for a, b in candidates if t_ict.name not in (ict[a].name, ict[b].name)]
    for a, b in candidates:
        pairs.append((f"ict-{a}-{b}", ict[a], ict[b], t_ict, truth(ict[a], ict[b])))
    a, b = candidates[0]
    moved, t_moved_ab = gt.rigid_permuted(ict[b], truth(ict[a], ict[b]), gt.rotation("x", 60),
                                          shift=(0.0, 0.3, 0.0), seed=7)
    pairs.append((f"ict-{a}-{b}-rot60-renumbered", ict[a], moved, t_ict, t_moved_ab))
    return pairs, t_ict.name, choice


def accuracy(args) -> list[dict]:
    data = data_dir()
    pairs, t_name, _ = accuracy_pairs(data, args.k)
    print(f"ICT template (shape-DNA medoid of the 20 ICT faces): {t_name}", flush=True)
    spectra, tmaps, rows = {}, {}, []

    def spec(m):
        if m.content_hash() not in spectra:
            spectra[m.content_hash()] = compute_spectrum(m, args.k)
        return spectra[m.content_hash()]

    def tmap(m, t):
        key = (m.content_hash(), t.content_hash())
        if key not in tmaps:
            tmaps[key] = tp.map_to_template(m, spec(m), t, spec(t))
        return tmaps[key]

    for name, a, b, t, truth_ab in pairs:
        truth_ba = invert_truth(truth_ab, b.n_vertices)

        def err(pm):
            e_ab = mean_geodesic_error(b, pm.p2p_ab, truth_ab, n_samples=args.samples)
            e_ba = mean_geodesic_error(a, pm.p2p_ba, truth_ba, n_samples=args.samples)
            return 0.5 * (e_ab + e_ba)

        t0 = time.perf_counter()
        direct = point_map(a, spec(a), b, spec(b))
        seconds = time.perf_counter() - t0
        row = {"pair": name, "template": t.name, "direct": err(direct), "direct_s": seconds}
        ma, mb = tmap(a, t), tmap(b, t)
        for r in args.refine:
            t0 = time.perf_counter()
            pm = tp.composed_map(ma, mb, a, spec(a), b, spec(b), refine=r)
            row[f"r{r}_s"] = time.perf_counter() - t0
            row[f"r{r}"] = err(pm)
            row[f"r{r}/direct"] = row[f"r{r}"] / row["direct"]
        rows.append(row)
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()},
              flush=True)
    return rows


def _upper(S):
    i, j = np.triu_indices(len(S), 1)
    return S[i, j]


def agreement(args) -> list[dict]:
    from scipy.stats import spearmanr

    from hwks_lab import descriptors

    files = ict_files(data_dir(), args.subjects)
    meshes = [load_mesh(f) for f in files]
    spectra = [compute_spectrum(m, args.k) for m in meshes]
    fields = [descriptors.get("hwks", preset="face").compute(s) for s in spectra]
    n = len(meshes)

    def matrix(maps):
        S = np.eye(n)
        for (i, j), pm in maps.items():
            S[i, j] = S[j, i] = d_cosine(field_distance(fields[i], fields[j], pm.p2p_ab,
                                                        pm.p2p_ba)[0])
        return S

    pairs = list(itertools.combinations(range(n), 2))
    truth = matrix({(i, j): identity_map(meshes[i], meshes[j]) for i, j in pairs})
    results = {}
    t0 = time.perf_counter()
    results["pairwise zoomout"] = (matrix({(i, j): point_map(meshes[i], spectra[i], meshes[j],
                                                             spectra[j]) for i, j in pairs}),
                                   time.perf_counter() - t0, len(pairs))
    t0 = time.perf_counter()
    cohort = tp.build_template(meshes, spectra, "auto", progress=False)
    t_maps = time.perf_counter() - t0
    print(f"agreement template: {cohort.template.name}", flush=True)
    for r in args.refine:
        t0 = time.perf_counter()
        maps = {(i, j): tp.composed_map(cohort.maps[i], cohort.maps[j], meshes[i], spectra[i],
                                        meshes[j], spectra[j], refine=r) for i, j in pairs}
        results[f"template refine={r}"] = (matrix(maps), t_maps + time.perf_counter() - t0,
                                           n - 1)
    rows = []
    for name, (S, seconds, n_maps) in results.items():
        rho = spearmanr(_upper(truth), _upper(S)).statistic
        rows.append({"maps": name, "spearman_vs_identity": float(rho),
                     "mean_abs_dD": float(np.mean(np.abs(_upper(S) - _upper(truth)))),
                     "zoomout_maps": n_maps, "map_seconds": seconds})
        print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    import pandas as pd
    from threadpoolctl import threadpool_limits

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parts", nargs="*", default=["accuracy", "agreement"],
                        choices=["accuracy", "agreement"])
    parser.add_argument("--refine", nargs="*", type=int, default=[0, 1, 3],
                        help="ZoomOut steps on composed maps (default 0 1 3)")
    parser.add_argument("--k", type=int, default=300, help="eigenpairs (default 300)")
    parser.add_argument("--samples", type=int, default=1000, help="vertices evaluated")
    parser.add_argument("--subjects", type=int, default=None,
                        help="agreement: the first N ICT faces (default all 20)")
    args = parser.parse_args(argv)
    if any(r < 0 for r in args.refine):
        parser.error("--refine takes steps >= 0")
    print(f"# {platform.node()} load {os.getloadavg()[0]:.2f}, BLAS 1 thread", flush=True)
    pd.set_option("display.width", 200)
    with threadpool_limits(1):
        if "accuracy" in args.parts:
            table = pd.DataFrame(accuracy(args))
            print("\naccuracy (mean geodesic error / sqrt(area), both directions):")
            print(table.to_string(index=False, float_format=lambda x: f"{x:.4f}"))
            worst = {r: table[f"r{r}/direct"].max() for r in args.refine}
            print("worst ratio per refine:", {r: round(v, 3) for r, v in worst.items()})
        if "agreement" in args.parts:
            table = pd.DataFrame(agreement(args))
            print("\nagreement with the identity-map matrix (ICT faces, HWKS face):")
            print(table.to_string(index=False, float_format=lambda x: f"{x:.4f}"))
    print(f"# load at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
