"""The paper's claims on real data, as a table (issue 5).

1. Morph curves: Kendall tau of similarity against morph step for the theoretical measure
   (eq. 19), HKS, WKS and HWKS, on ICT face pairs (shared topology: vertex-wise morphs).
2. Skull morphs through a correspondence (real skulls share no topology).
3. Expression robustness: identity retrieval over the ICT faces (5 identities x 4
   expressions): top-1 accuracy and mean rank, per descriptor, with the identity
   correspondence (the ground truth of a shared topology) and with ZoomOut.

    python benchmarks/paper_claims.py [--k 300] [--data DIR] [--correspondence identity zoomout]
                                      [--parts faces skulls retrieval]

Needs the real data folder (../shared/data or $HWKS_LAB_REAL_DATA).
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]


def data_dir(arg):
    for cand in [arg, os.environ.get("HWKS_LAB_REAL_DATA"), ROOT.parent / "shared" / "data"]:
        if cand and Path(cand).is_dir():
            return Path(cand)
    sys.exit("real data not found: pass --data or set HWKS_LAB_REAL_DATA")


def ict_retrieval(data: Path, k: int, correspondence: str, methods=("hks", "wks", "hwks")):
    from hwks_lab import descriptors
    from hwks_lab.measure import field_distance, d_cosine, point_map
    from hwks_lab.mesh import load_mesh
    from hwks_lab.spectral import compute_spectrum
    from hwks_lab.stats.retrieval import retrieval, separation

    files = sorted((data / "faces" / "ict").glob("ict_id*_*.ply"))
    meshes = [load_mesh(f) for f in files]
    subjects = np.array([f.stem.split("_")[1] for f in files])
    spectra = [compute_spectrum(m, k) for m in meshes]
    n = len(meshes)
    t0 = time.perf_counter()
    maps = {(i, j): point_map(meshes[i], spectra[i], meshes[j], spectra[j], correspondence)
            for i, j in itertools.combinations(range(n), 2)}
    t_maps = time.perf_counter() - t0
    rows = []
    for method in methods:
        plugin = descriptors.get(method, preset="face") if "face" in descriptors.get_class(method).presets \
            else descriptors.get(method)
        fields = [plugin.compute(s) for s in spectra]
        S = np.eye(n)
        for (i, j), pm in maps.items():
            d, _, _ = field_distance(fields[i], fields[j], pm.p2p_ab, pm.p2p_ba)
            S[i, j] = S[j, i] = d_cosine(d)
        r = retrieval(S, subjects)
        rows.append({"correspondence": correspondence, "descriptor": method, "k": k,
                     "top1": r["top1"], "mean_rank": r["mean_rank"],
                     **separation(S, subjects), "map_seconds": t_maps})
    return rows


def ict_morphs(data: Path, k: int):
    from hwks_lab import morph

    rows = []
    d = data / "faces" / "ict"
    for a, b in [("id0", "id1"), ("id2", "id3"), ("id4", "id0")]:
        seq = morph.morph_sequence(d / f"ict_{a}_neutral.ply", d / f"ict_{b}_neutral.ply")
        curves = morph.morph_curves(seq, modality="face", k=k)
        for r in morph.monotonicity(curves).to_dict(orient="records"):
            rows.append({"pair": f"face {a}->{b}", **r})
    return rows


def skull_morphs(data: Path, k: int):
    """Real skulls do not share a topology: S2 is pulled onto S1 through ZoomOut, moved
    rigidly onto S1, and the meshes are scaled to unit area first (their units differ)."""
    from hwks_lab import morph
    from hwks_lab.mesh import load_mesh

    d = data / "skulls"
    pairs = [("oded/skull_low_resolution.obj", "openforge/skull.c.stl"),
             ("openforge/skull.d.stl", "openforge/skull.e.stl"),
             ("openforge/skull.c.stl", "openforge/skull.a.stl")]
    rows = []
    for a, b in pairs:
        ma = load_mesh(d / a, normalize_area=True)
        mb = load_mesh(d / b, normalize_area=True)
        seq = morph.morph_sequence(ma, mb, correspondence="zoomout")
        curves = morph.morph_curves(seq, modality="skull", k=k)
        for r in morph.monotonicity(curves).to_dict(orient="records"):
            rows.append({"pair": f"skull {Path(a).stem}->{Path(b).stem}", **r,
                         "vertices": f"{ma.n_vertices}/{mb.n_vertices}"})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, default=300)
    ap.add_argument("--data")
    ap.add_argument("--correspondence", nargs="+", default=["identity"])
    ap.add_argument("--parts", nargs="+", default=["faces", "skulls", "retrieval"],
                    choices=["faces", "skulls", "retrieval"])
    args = ap.parse_args(argv)
    data = data_dir(args.data)
    if "faces" in args.parts:
        print(f"# face morph curves (k={args.k}): Kendall tau of similarity vs step, -1 = monotone")
        print(pd.DataFrame(ict_morphs(data, args.k)).to_string(index=False))
        print()
    if "skulls" in args.parts:
        print(f"# skull morph curves through ZoomOut (k={args.k}), unit-area meshes")
        print(pd.DataFrame(skull_morphs(data, args.k)).to_string(index=False))
        print()
    if "retrieval" in args.parts:
        print(f"# identity retrieval over ICT faces, 5 identities x 4 expressions (k={args.k})")
        rows = []
        for corr in args.correspondence:
            rows += ict_retrieval(data, args.k, corr)
        print(pd.DataFrame(rows).round(4).to_string(index=False))


if __name__ == "__main__":
    main()
