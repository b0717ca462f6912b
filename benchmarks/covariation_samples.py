"""Covariation of synthetic sample cohorts, end to end through ``hwks-lab study`` (issue 14).

    python benchmarks/covariation_samples.py [--subjects 8 40] [--relationship strong none] \
        [--k 60] [--permutations 999]

The sample cohorts share one topology per modality, so the template map of every subject is
the identity: the cohort fields (``DIR/fields/<modality>_hwks.npy``, ``_positions.npy``, the
first subject's meshes as templates) are written from the meshes themselves, then
:func:`hwks_lab.studies.run_study` (identity correspondence) runs and writes
``covariation.json``. One table row per cohort (``hwks-lab samples --subjects N --relationship
R``, seed 0): the first PLS axis of the fields and shape blocks, RV, CCA and identification.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def write_fields(folder: Path, k: int) -> None:
    """Cohort fields of a shared-topology cohort (identity template maps)."""
    from hwks_lab import descriptors
    from hwks_lab.mesh import load_mesh
    from hwks_lab.mesh.io import write_mesh
    from hwks_lab.spectral import compute_spectrum
    from hwks_lab.manifest import read_manifest

    manifest = read_manifest(folder / "manifest.csv")
    fields = folder / "study" / "fields"
    fields.mkdir(parents=True)
    for m in ("skull", "face"):
        desc = descriptors.get("hwks", preset=m)
        done, F, P = {}, [], []
        for path in manifest.meshes[m]:
            if path not in done:
                mesh = load_mesh(path, cleanup=False)
                done[path] = (np.asarray(desc.compute(compute_spectrum(mesh, k, cache=None))),
                              mesh.vertices)
                if len(done) == 1:
                    write_mesh(fields / f"{m}_template.ply", mesh.vertices, mesh.faces)
            F.append(done[path][0])
            P.append(done[path][1])
        np.save(fields / f"{m}_hwks.npy", np.stack(F))
        np.save(fields / f"{m}_positions.npy", np.stack(P))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, nargs="+", default=[8, 40])
    ap.add_argument("--relationship", nargs="+", default=["strong", "none"])
    ap.add_argument("--k", type=int, default=60)
    ap.add_argument("--permutations", type=int, default=999)
    args = ap.parse_args(argv)

    from hwks_lab.studies import run_study
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.cohorts.samples import write_samples

    print("| subjects | relationship | block | PLS1 cov. fraction | r-PLS | p | Z | RV (p) | "
          "CCA r1 (ridge, r_cv) | rank-1 (chance, p) | seconds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.subjects:
        for rel in args.relationship:
            with tempfile.TemporaryDirectory() as tmp:
                folder = Path(tmp) / "cohort"
                write_samples(folder, subjects=n, seed=0, relationship=rel)
                t0 = time.perf_counter()
                write_fields(folder, args.k)
                res = run_study(folder / "manifest.csv", folder / "study", force=True,
                                **options_from_keywords(
                                    k=args.k, correspondence="identity", scheduler="serial",
                                    progress=False, permutations=args.permutations,
                                    resamples=99, cache=Path(tmp) / "cache"))
                seconds = time.perf_counter() - t0
                doc = json.loads((folder / "study" / "covariation.json").read_text())
                for kind in ("fields", "shape"):
                    a, d = doc[kind]["pls"][0], doc[kind]
                    i = d["identification"]
                    print(f"| {doc['subjects']} | {rel} | {kind} | {a['covariance_fraction']:.3f} | "
                          f"{a['r']:.3f} | {a['p']:.3g} | {a['z']:.2f} | {d['rv']['value']:.3f} "
                          f"({d['rv']['p']:.3g}) | {d['cca']['r'][0]:.3f} ({d['cca']['ridge']:g}, "
                          f"{d['cca']['r_cv'] if d['cca']['r_cv'] is None else round(d['cca']['r_cv'], 3)}) | "
                          f"{i['rank1']:.2f} ({i['chance']:.2f}, {i['p']:.3g}) | {seconds:.0f} |")
                s = doc.get("similarity_identification")
                pm = doc.get("partial_mantel", {})
                print(f"| {doc['subjects']} | {rel} | similarity | | | | | | | {s['rank1']:.2f} "
                      f"({s['chance']:.2f}, {s['p']:.3g}) | partial Mantel r {pm.get('r', float('nan')):.3f}"
                      f" p {pm.get('p', float('nan')):.3g}; Mantel r {res.relationship['mantel_r']:.3f} |")


if __name__ == "__main__":
    main()
