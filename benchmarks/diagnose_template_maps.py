"""Where wrong template maps come from: the start, ZoomOut, the model or the pose search.

    python benchmarks/diagnose_template_maps.py --cohort FOLDER [--modality skulls]
        [--k-init 4 10 20 40] [--true 12] [--modes 6] [--offsets]

On a shared-topology sample cohort, renumbered as ``bench_template_maps.py`` does (so the
true subject -> template map is known), for every subject other than the auto template T:

1. **starts and ZoomOut**: the error of the subject's own map (the default ZoomOut from the
   rigid alignment), of nearest points from the *true* similarity pose, of 2 ZoomOut steps
   at k = 100 from them (``consistent.polish``) and of a whole ZoomOut from them
   (``ZoomOut.refine_from``), for each ``--k-init``;
2. **the pose search with a perfect model** (``--true N``): a shape model (``--modes``) of
   the N subjects whose own maps err least, made from their *true* maps; for each other
   subject, ``consistent.fit_pose`` from its own map's pose, its score (the model's
   reconstruction error) against the score of the true pose, and the same search from 12
   more starts (turned 4 and 8 degrees either way about each axis), the best score kept;
3. **where the refined maps stop** (``--offsets``, instead of 1 and 2): ``refine_maps`` as a
   study runs it (no final ZoomOut steps), then for each subject whose refined map errs
   over 3 mm the similarity motion from its pose to the true one (degrees, axis, and the
   shift of its centroid in mm), and along the straight path between them (the rotation
   vector and the shift scaled by 0, 0.1, ..., 1) the score of the nearest-point map under
   a perfect model: the leave-one-out model of every other subject's true map. A score
   that rises on the way before it falls is a barrier that a local search cannot cross.

Errors as in ``bench_template_maps.py``: in parts 1 and 2 the mean distance on T between
each subject vertex's image and its true image (subject -> template), in part 3 the mean
distance on the subject between the vertex matched to each template vertex and the true one
(template -> subject, the direction a study reads); mm. One BLAS thread; spectra and maps go through
``$HWKS_LAB_CACHE``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import bench_template_maps as btm  # noqa: E402
from hwks_lab import correspondence as corr  # noqa: E402
from hwks_lab.correspondence import consistent as cs  # noqa: E402
from hwks_lab.correspondence import template as tp  # noqa: E402
from hwks_lab.correspondence.fmaps import neighbour_graph  # noqa: E402
from hwks_lab.correspondence.map_repair import repair_maps  # noqa: E402
from hwks_lab.spectral import compute_spectrum  # noqa: E402

#: the extra starts of the multi-start search: degrees about each axis
TURNS = (-8.0, -4.0, 4.0, 8.0)


def true_map(new_of_old, i, ti) -> tp.TemplateMap:
    """Subject i's true map to the template ti, from the renumbering."""
    return tp.TemplateMap(btm.true_p2p(new_of_old, i, ti).astype(np.int64),
                          btm.true_p2p(new_of_old, ti, i).astype(np.int64))


def nearest_map(posed, target) -> tp.TemplateMap:
    """Nearest points both ways between a posed subject and ``target`` (T's topology)."""
    return tp.TemplateMap(cKDTree(target).query(posed)[1].astype(np.int64),
                          cKDTree(posed).query(target)[1].astype(np.int64))


def starts_table(meshes, spectra, ct, new_of_old, k_inits) -> None:
    ti, T = ct.choice.index, ct.template.vertices
    nb_t = neighbour_graph(T, cs.N_NEIGHBOURS)
    cols = ["own", "nearest at the true pose", "2 steps from it"] + \
        [f"ZoomOut from it, k_init {k}" for k in k_inits]
    rows = []
    for i, m in enumerate(meshes):
        if i == ti:
            continue
        v = m.vertices
        posed = cs.posed_vertices(v, v[true_map(new_of_old, i, ti).p2p_ts], T)
        start = nearest_map(posed, T)
        maps = [ct.maps[i], start, cs.polish(start, spectra[i], ct.spectrum,
                                              neighbour_graph(v, cs.N_NEIGHBOURS), nb_t, 2,
                                              cs.POLISH_K)]
        for k in k_inits:
            maps.append(cs.zoomout_from(start, m, spectra[i], ct.template, ct.spectrum,
                                        corr.get("zoomout", k_init=k)))
        rows.append([btm.map_error(x, ct.template, new_of_old, i, ti) for x in maps])
    e = np.array(rows)
    print("\n| map | mean error | max | over 5 mm |\n|---|---|---|---|")
    for c, name in enumerate(cols):
        print(f"| {name} | {e[:, c].mean():.2f} | {e[:, c].max():.2f} | {(e[:, c] > 5).sum()} |")


def turned_starts(v, p2p_ts, mean):
    """The start maps of the multi-start search: the posed subject turned by :data:`TURNS`."""
    start = cs.posed_vertices(v, v[p2p_ts], mean)
    c = start.mean(axis=0)
    for axis in range(3):
        for deg in TURNS:
            rv = np.zeros(3)
            rv[axis] = np.radians(deg)
            moved = (start - c) @ Rotation.from_rotvec(rv).as_matrix().T + c
            yield cKDTree(moved).query(mean)[1]


def search_table(meshes, ct, new_of_old, n_true, modes) -> None:
    ti, T = ct.choice.index, ct.template.vertices
    verts = [m.vertices for m in meshes]
    own_err = btm.errors(ct.maps, ct.template, new_of_old, ti)
    order = [int(i) for i in np.argsort(own_err) if i != ti]
    good = order[:n_true]
    truths = {i: true_map(new_of_old, i, ti) for i in range(len(meshes))}
    mean = cs.cohort_mean([verts[i] for i in good], [truths[i] for i in good], T)
    model = cs.shape_model(cs._pose_rows([verts[i] for i in good],
                                         [truths[i].p2p_ts for i in good], mean), modes)

    def score(v, p2p_ts):
        matched = v[p2p_ts]
        return cs.reconstruction_error(cs.posed_vertices(matched, matched, mean).ravel(), model)

    def err(i, tmap):
        return btm.map_error(tmap, ct.template, new_of_old, i, ti)

    print(f"\nmodel: the true maps of the {n_true} subjects whose own maps err least, "
          f"{modes} modes\n")
    print("| subject | own error | search: error / score | true pose: error / score | "
          "multi-start: error / score |\n|---|---|---|---|---|")
    t0 = time.process_time()
    for i in order[n_true:]:
        v = verts[i]
        posed = cs.posed_vertices(v, v[truths[i].p2p_ts], mean)
        at_truth = nearest_map(posed, mean)
        found = cs.fit_pose(v, ct.maps[i].p2p_ts, mean, model)
        best = found
        for p2p in turned_starts(v, ct.maps[i].p2p_ts, mean):
            cand = cs.fit_pose(v, p2p, mean, model)
            best = cand if cand[1] < best[1] else best
        print(f"| {meshes[i].name} | {own_err[i]:.2f} | {err(i, found[0]):.2f} / {found[1]:.3f} | "
              f"{err(i, at_truth):.2f} / {score(v, at_truth.p2p_ts):.3f} | "
              f"{err(i, best[0]):.2f} / {best[1]:.3f} |", flush=True)
    print(f"\nCPU of the searches: {time.process_time() - t0:.1f} s")


def offsets_table(meshes, ct, new_of_old, modes, steps: int = 10) -> None:
    ti = ct.choice.index
    verts = [np.asarray(m.vertices, dtype=np.float64) for m in meshes]
    rep = repair_maps(meshes, ct.maps, ct.template, skip=ti)
    ref = cs.refine_maps(meshes, rep.maps, ct.template, skip=ti, polish_steps=0, modes=modes)
    truth = [true_map(new_of_old, i, ti).p2p_ts for i in range(len(meshes))]
    rows = cs._pose_rows(verts, truth, ref.mean)
    err = btm.errors_ts(ref.maps, meshes, new_of_old, ti)
    print(f"\nrefined maps (no final steps): template -> subject error mean "
          f"{np.delete(err, ti).mean():.2f} mm, {int((np.delete(err, ti) > 5).sum())} over 5 mm")
    print("\n| subject | error | degrees to the true pose | axis | shift (mm) | perfect model's "
          f"score from the found pose (0) to the true one ({steps}) |\n|---|---|---|---|---|---|")
    for i in np.argsort(-err):
        if i == ti or err[i] <= 3:
            continue
        a = cs.posed_vertices(verts[i], verts[i][ref.maps[i].p2p_ts], ref.mean)
        b = cs.posed_vertices(verts[i], verts[i][truth[i]], ref.mean)
        rot, scale, _ = cs.pose(a, b)
        rv, c = Rotation.from_matrix(rot).as_rotvec(), a.mean(axis=0)
        shift = b.mean(axis=0) - c
        model = cs.shape_model(np.delete(rows, i, 0), modes)
        path = []
        for f in np.linspace(0.0, 1.0, steps + 1):
            x = ((a - c) @ Rotation.from_rotvec(f * rv).as_matrix().T * (1 + f * (scale - 1))
                 + c + f * shift)
            m = x[cKDTree(x).query(ref.mean)[1]]
            path.append(cs.reconstruction_error(cs.posed_vertices(m, m, ref.mean).ravel(), model))
        deg = np.degrees(np.linalg.norm(rv))
        print(f"| {meshes[i].name} | {err[i]:.2f} | {deg:.2f} | "
              f"{np.round(rv / max(np.linalg.norm(rv), 1e-300), 2).tolist()} | "
              f"{np.round(shift, 2).tolist()} | {' '.join(f'{x:.2f}' for x in path)} |")


def main(argv=None) -> int:
    from threadpoolctl import threadpool_limits

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cohort", required=True, help="a sample cohort folder (hwks-lab samples)")
    p.add_argument("--modality", default="skulls", choices=["skulls", "faces"])
    p.add_argument("--k-init", type=int, nargs="*", default=[4, 10, 20, 40])
    p.add_argument("--true", type=int, default=12, help="subjects in the perfect model")
    p.add_argument("--modes", type=int, default=cs.MODES)
    p.add_argument("--offsets", action="store_true",
                   help="where the refined maps stop, instead of the starts and the search")
    args = p.parse_args(argv)
    args.ict, args.subjects = False, None
    print(f"# load at the start {os.getloadavg()}", flush=True)
    meshes, new_of_old = btm.renumbered(btm.cohort_files(args))
    with threadpool_limits(1):
        spectra = [compute_spectrum(m, cs.POLISH_K, threads=1) for m in meshes]
        ct = tp.build_template(meshes, spectra, "auto", progress=False)
        print(f"template {ct.template.name}; {len(meshes)} subjects")
        if args.offsets:
            offsets_table(meshes, ct, new_of_old, args.modes)
            print(f"# load at the end {os.getloadavg()}")
            return 0
        starts_table(meshes, spectra, ct, new_of_old, args.k_init)
        if args.true:
            search_table(meshes, ct, new_of_old, args.true, args.modes)
    print(f"# load at the end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
