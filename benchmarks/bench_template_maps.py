"""Template maps against ground truth: today's, refined over the cohort, repaired.

    python benchmarks/bench_template_maps.py --cohort FOLDER --modality skulls [--subjects 24]
        [--k 100] [--rounds 3] [--tolerance 1.2]
    python benchmarks/bench_template_maps.py --ict [--subjects 20]
    ... [--pairs 12]

A shared-topology cohort (a sample cohort's skulls or faces, ``hwks-lab samples``; or the
ICT faces of the real data folder), every mesh renumbered (``groundtruth.rigid_permuted``,
so that no code can see the shared numbering), so the true subject -> template map is known.
Template maps as a template study makes them (``template.build_template``, auto template,
default ZoomOut), then :func:`hwks_lab.correspondence.map_repair.repair_maps` and
:func:`~hwks_lab.correspondence.consistent.refine_maps`. Error of a map, in mesh units (mm
for the sample cohorts), each direction on its own:

- subject -> template (``p2p_st``): the mean distance on the template between each subject
  vertex's image and its true image;
- template -> subject (``p2p_ts``): the mean distance on the subject between the vertex
  matched to each template vertex and the true one. This is the direction a study's
  per-vertex answers read (its aligned positions, fields and loadings, the face
  prediction), and the one ``bench_cohort_maps.py`` measures in whole studies.

Prints one row per subject (both errors, ``st / ts``) and a summary; spectra and template
maps go through ``$HWKS_LAB_CACHE`` (their seconds count only what was computed).

``--pairs N``: besides, N pairs of subjects (seeded, the template left out), each mapped
directly (the default ZoomOut A <-> B) and composed through the template with the study's
default refinement (``template.DEFAULT_REFINE`` steps), from the own maps, from the refined
maps and from the guarded ones (:func:`~hwks_lab.correspondence.map_guard.cohort_guard`, the
rule of a study's consistent mode), and from the guarded ones as ZoomOut runs (``guarded,
zoomout``: ``--pair-maps zoomout``).
Error of a pair map: the mean distance on B between each vertex's image and its true image,
the mean of both directions; ratio = composed / direct.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwks_lab.correspondence import consistent as cs  # noqa: E402
from hwks_lab.correspondence import groundtruth as gt  # noqa: E402
from hwks_lab.correspondence import template as tp  # noqa: E402
from hwks_lab.correspondence.map_guard import LEAK_TOLERANCE, cohort_guard, leaks  # noqa: E402
from hwks_lab.correspondence.map_repair import repair_maps  # noqa: E402
from hwks_lab.mesh import load_mesh  # noqa: E402
from hwks_lab.spectral import compute_spectrum  # noqa: E402


def cohort_files(args) -> list[Path]:
    if args.ict:
        data = Path(os.environ.get("HWKS_LAB_REAL_DATA", ROOT.parent / "shared" / "data"))
        files = sorted((data / "faces" / "ict").glob("ict_id*_*.ply"))
    else:
        files = sorted((Path(args.cohort) / args.modality).glob("S??.ply"))
    return files[:args.subjects] if args.subjects else files


def renumbered(files):
    """Meshes renumbered (seeded per file) and, per mesh, new vertex number of each old one."""
    meshes, new_of_old = [], []
    for i, f in enumerate(files):
        m = load_mesh(f)
        moved, truth = gt.rigid_permuted(m, np.arange(m.n_vertices), seed=100 + i)
        meshes.append(dataclasses.replace(moved, name=m.name))
        new_of_old.append(truth)
    return meshes, new_of_old


def true_p2p(new_of_old, a: int, b: int) -> np.ndarray:
    """For each vertex of renumbered mesh a, its true vertex on renumbered mesh b."""
    return new_of_old[b][np.argsort(new_of_old[a])]


def map_error(tmap, template, new_of_old, i, ti) -> float:
    """Subject i's map error: the mean distance on the template ti between each subject
    vertex's image and its true image."""
    v = template.vertices
    return float(np.linalg.norm(v[tmap.p2p_st] - v[true_p2p(new_of_old, i, ti)], axis=1).mean())


def map_error_ts(tmap, mesh, new_of_old, i, ti) -> float:
    """Subject i's map error the other way: the mean distance on subject i between the vertex
    matched to each template vertex and its true vertex."""
    v = mesh.vertices
    return float(np.linalg.norm(v[tmap.p2p_ts] - v[true_p2p(new_of_old, ti, i)], axis=1).mean())


def errors(maps, template, new_of_old, ti) -> np.ndarray:
    return np.array([map_error(m, template, new_of_old, i, ti) for i, m in enumerate(maps)])


def errors_ts(maps, meshes, new_of_old, ti) -> np.ndarray:
    return np.array([map_error_ts(m, meshes[i], new_of_old, i, ti) for i, m in enumerate(maps)])


def guarded(own, refined, spectra, template_spectrum, skip, **rule):
    """The maps a study's consistent mode uses (:func:`map_guard.cohort_guard` over the
    subjects but the template; ``rule``: its ``ratio`` and ``tolerance``), and the cohort's
    median leak ratio."""
    subjects = [i for i in range(len(own)) if i != skip]
    pairs = [leaks(refined[i], own[i], spectra[i], template_spectrum) for i in subjects]
    use, ratio, _ = cohort_guard([p[0] for p in pairs], [p[1] for p in pairs], **rule)
    chosen = list(refined)
    for i, u in zip(subjects, use):
        if not u:
            chosen[i] = own[i]
    return chosen, ratio


def pair_error(pm, a, b, truth_ab) -> float:
    """Mean distance on B (A's units) of A's images from the truth, averaged with B -> A."""
    truth_ba = np.argsort(truth_ab)
    e_ab = np.linalg.norm(b.vertices[pm.p2p_ab] - b.vertices[truth_ab], axis=1).mean()
    e_ba = np.linalg.norm(a.vertices[pm.p2p_ba] - a.vertices[truth_ba], axis=1).mean()
    return float(0.5 * (e_ab + e_ba))


def pair_table(meshes, spectra, new_of_old, ti, map_sets: dict, n_pairs: int, seed: int = 0):
    """Rows ``(A, B, direct error, {map set: composed error})`` for ``n_pairs`` pairs;
    ``map_sets``: ``{name: (subject maps, pair_maps mode)}``."""
    from hwks_lab import correspondence as corr

    rng = np.random.default_rng(seed)
    others = [i for i in range(len(meshes)) if i != ti]
    pairs = set()
    while len(pairs) < min(n_pairs, len(others) * (len(others) - 1) // 2):
        i, j = sorted(rng.choice(others, 2, replace=False).tolist())
        pairs.add((i, j))
    zoomout = corr.get("zoomout")
    rows = []
    for i, j in sorted(pairs):
        a, b = meshes[i], meshes[j]
        truth_ab = true_p2p(new_of_old, i, j)
        direct = pair_error(zoomout.match(a, spectra[i], b, spectra[j]), a, b, truth_ab)
        composed = {name: pair_error(tp.composed_map(maps[i], maps[j], a, spectra[i], b,
                                                     spectra[j], score=False, pair_maps=mode),
                                     a, b, truth_ab)
                    for name, (maps, mode) in map_sets.items()}
        rows.append((a.name, b.name, direct, composed))
    return rows


def print_pairs(rows) -> None:
    names = list(rows[0][3])
    print(f"\n| pair | direct | " + " | ".join(f"{n} | {n} / direct" for n in names) + " |")
    print("|---|---|" + "---|---|" * len(names))
    for a, b, d, comp in rows:
        print(f"| {a} - {b} | {d:.3f} | "
              + " | ".join(f"{comp[n]:.3f} | {comp[n] / d:.2f}" for n in names) + " |")
    direct = np.array([r[2] for r in rows])
    for n in names:
        c = np.array([r[3][n] for r in rows])
        print(f"{n}: mean {c.mean():.3f} against direct {direct.mean():.3f} "
              f"({c.mean() / direct.mean():.2f}x); worst pair ratio {(c / direct).max():.2f}; "
              f"median ratio {np.median(c / direct):.2f}")


def main(argv=None) -> int:
    from threadpoolctl import threadpool_limits

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cohort", help="a sample cohort folder (hwks-lab samples --out)")
    p.add_argument("--modality", default="skulls", choices=["skulls", "faces"])
    p.add_argument("--ict", action="store_true", help="the ICT faces of the real data folder")
    p.add_argument("--subjects", type=int, default=None)
    p.add_argument("--k", type=int, default=100)
    p.add_argument("--rounds", type=int, default=cs.ROUNDS)
    p.add_argument("--polish", type=int, default=cs.POLISH_STEPS,
                   help="ZoomOut steps on the refined maps (default consistent.POLISH_STEPS)")
    p.add_argument("--tolerance", type=float, default=LEAK_TOLERANCE,
                   help="the guard's tolerance (default map_guard.LEAK_TOLERANCE)")
    p.add_argument("--pairs", type=int, default=0,
                   help="also this many pairs: direct ZoomOut against composed maps")
    args = p.parse_args(argv)
    if not args.ict and not args.cohort:
        p.error("give --cohort FOLDER or --ict")
    print(f"# load at the start {os.getloadavg()}", flush=True)
    meshes, new_of_old = renumbered(cohort_files(args))
    with threadpool_limits(1):
        t0 = time.perf_counter()
        spectra = [compute_spectrum(m, args.k, threads=1) for m in meshes]
        t1 = time.perf_counter()
        ct = tp.build_template(meshes, spectra, "auto", progress=False)
        t2 = time.perf_counter()
        ti = ct.choice.index
        rep = repair_maps(meshes, ct.maps, ct.template, skip=ti)
        t3, c3 = time.perf_counter(), time.process_time()
        ref = cs.refine_maps(meshes, rep.maps, ct.template, rounds=args.rounds, skip=ti,
                             polish_steps=args.polish, spectra=spectra,
                             template_spectrum=ct.spectrum, k=args.k, progress=True)
        t4, c4 = time.perf_counter(), time.process_time()
    e0 = errors(ct.maps, ct.template, new_of_old, ti)
    e1 = errors(rep.maps, ct.template, new_of_old, ti)
    e2 = errors(ref.maps, ct.template, new_of_old, ti)
    with threadpool_limits(1):
        kept, leak_ratio = guarded(rep.maps, ref.maps, spectra, ct.spectrum, ti,
                                   tolerance=args.tolerance)
        # the rule before the cohort's: a refined map only where it is as smooth as the own
        per_map, _ = guarded(rep.maps, ref.maps, spectra, ct.spectrum, ti, ratio=-np.inf)
    e3 = errors(kept, ct.template, new_of_old, ti)
    e4 = errors(per_map, ct.template, new_of_old, ti)
    ts = [errors_ts(x, meshes, new_of_old, ti) for x in (ct.maps, rep.maps, ref.maps, kept,
                                                         per_map)]
    print(f"template {ct.template.name}; {len(meshes)} subjects")
    print("| subject | error today (st / ts) | after repair | after refinement | score before "
          "| score after | pose change (degrees) |")
    print("|---|---|---|---|---|---|---|")
    for i, m in enumerate(meshes):
        if i != ti:
            print(f"| {m.name} | {e0[i]:.2f} / {ts[0][i]:.2f} | {e1[i]:.2f} / {ts[1][i]:.2f} | "
                  f"{e2[i]:.2f} / {ts[2][i]:.2f} | {ref.score_before[i]:.2f} | "
                  f"{ref.score_after[i]:.2f} | {ref.pose_change[i]:.2f} |")
    others = np.arange(len(meshes)) != ti
    for label, e, t in zip(("today", "repaired", "refined", "guarded", "per map"),
                           (e0, e1, e2, e3, e4), ts):
        print(f"{label}: subject -> template mean {e[others].mean():.2f}, max "
              f"{e[others].max():.2f}, over 5: {int((e[others] > 5).sum())}; template -> "
              f"subject mean {t[others].mean():.2f}, max {t[others].max():.2f}, over 5: "
              f"{int((t[others] > 5).sum())}")
    print(f"guard: median leak ratio {leak_ratio:.3f}, "
          f"{sum(m is not o for m, o in zip(kept, rep.maps))} refined maps used")
    print(f"searched again {[(meshes[i].name, round(float(e2[i]), 2)) for i in ref.searched_again]}"
          f", poorly fitted {[meshes[i].name for i in ref.poorly_fitted]}")
    print(f"suspect {[meshes[i].name for i in rep.suspect_before]}, repaired "
          f"{[meshes[i].name for i in rep.repaired]}")
    print(f"seconds: spectra {t1 - t0:.1f}, template maps {t2 - t1:.1f}, repair {t3 - t2:.1f}, "
          f"refinement {t4 - t3:.1f} ({args.rounds} rounds; CPU {c4 - c3:.1f})")
    if args.pairs:
        with threadpool_limits(1):
            t5 = time.perf_counter()
            rows = pair_table(meshes, spectra, new_of_old, ti,
                              {"own": (rep.maps, "composed"),
                               "refined": (ref.maps, "composed"),
                               "guarded": (kept, "composed"),
                               "guarded, zoomout": (kept, "zoomout")},
                              args.pairs)
        print_pairs(rows)
        print(f"guarded: {sum(m is not o for m, o in zip(kept, rep.maps))} refined maps used; "
              f"pairs {time.perf_counter() - t5:.1f} s")
    print(f"# load at the end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
