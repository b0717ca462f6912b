"""The cohort step of a template study: each subject's map judged by the others', the wrong
ones redone, and, by option, every map refined with the cohort (issue 28).

A template study maps every subject to its template on its own (:mod:`.template_maps`). A
map that slid or turned by a few degrees looks right to every check a pair can make, and the
suspect-map check of the fields (:func:`hwks_lab.correspondence.template.suspect_maps`)
flagged none of the wrong skull maps of the jaw-coupled sample cohort. The cohort sees them.
This step runs after the template is chosen and before any pair or field uses a map:

1. **Maps** (one task per distinct file, on the study's scheduler): the subject's map to the
   template, as the study would use it, and the mesh, back to the client.
2. **Refinement** (``cohort="consistent"``, on the client): the groupwise refinement of
   :func:`hwks_lab.correspondence.consistent.refine_maps` (a leave-one-out shape model of the
   best-fitting subjects, each pose searched for the best model fit). A refined map is used
   only where it is no rougher than the subject's own (:func:`finish_map`). In
   whole studies it improved the sample skulls (3.73 -> 1.88 mm mean map error, matrix rho
   against the truth 0.879 -> 0.919, pairwise ZoomOut 0.891) and left the faces about as
   they were (1.10 -> 1.06 mm), but on a held-out cohort it made the face matrix worse. It
   costs 1.29-1.59x the CPU of the study without it on 24 sample subjects (median 1.35 in
   paired rounds) and 1.22x on 140 (``benchmarks/bench_cohort_maps.py``). It is not the
   default.
3. **Repair** (``"repair"``, the default, and after a refinement): every map's misfit to the
   cohort's mean shape. A map is suspect above ``SUSPECT_FACTOR`` times the median misfit, or
   when it reverses orientation. It is redone from a fresh rigid start onto the mean
   (:func:`hwks_lab.correspondence.map_repair.repair_maps`) and kept only if it falls into
   the cohort's range. Otherwise it is *still suspect*, and ``MapOptions.leave_out_suspect``
   leaves its rows out of the whole study.
4. **Finishing** (one task per redone or refined map, on the study's scheduler,
   :func:`finish_task`): a redone or refined map is a nearest-point map at a pose, and
   the task, which reads the subject's spectrum back from the cache, finishes it
   (:func:`finish_map`): ZoomOut from it for a redone map, :data:`.consistent.POLISH_STEPS`
   ZoomOut steps for a refined one, which is then used only where it is no rougher than
   the subject's own map (else status ``kept``: the own map). Once per study: every later
   task that reads the map (the fields, each pair tile) gets it finished.
5. **Storage**: every subject's resulting map goes to the shared cache under the cohort's key
   (:func:`cohort_key`: the template, the subject-map method, the mode and every file of
   the cohort), with its status. The study's mesh tasks read it there (:func:`read_map`),
   so it crosses to worker processes like a spectrum does.

What the step found goes to ``study.json`` (``params.template.<modality>.cohort_maps``) and
to the report: each subject's misfit before and after, and its status (``ok``, ``refined``,
``kept``, ``repaired``, ``suspect``). The misfit is measured before the final ZoomOut steps, against
the cohort mean.
"""

from __future__ import annotations

import time

import numpy as np

from ..cache import ArrayCache, make_key
from ..correspondence import consistent as cm
from ..correspondence import template as tp
from ..correspondence.fmaps import neighbour_graph
from ..correspondence.map_repair import repair_maps
from ..correspondence.template import SUSPECT_FACTOR, TemplateMap
from ..errors import HwksError
from .scheduling import one_blas_thread
from .tasks import mesh_task, readable

#: bumped when a change alters the cohort's maps or what an entry holds, so that old entries
#: are not reused (2: entries hold the finished maps)
COHORT_VERSION = 2
NAMESPACE = "cohort-maps"
#: fewer distinct files than this: no cohort to judge a map by (the step is skipped, saying so)
MIN_FILES = 4


def cohort_key(planner, hashes, mode: str) -> str:
    """The key of one modality's cohort maps: the template, how subjects are mapped to it,
    the mode, and every file of the cohort (another cohort is another mean)."""
    return make_key("cohort-maps", repr(planner), mode, sorted(hashes), COHORT_VERSION,
                    {"factor": SUSPECT_FACTOR, "polish": cm.POLISH_STEPS,
                     "polish_k": cm.POLISH_K, "guard": "smoothness_leak",
                     "rounds": cm.ROUNDS, "modes": cm.MODES, "trust": cm.TRUST})


def check_consistent(modality: str, n_files: int) -> None:
    """Refuse, before any work, a consistent refinement of too few files for its model."""
    if n_files < cm.MODES + 2:
        raise HwksError(f"cohort maps 'consistent': its shape model needs at least "
                        f"{cm.MODES + 2} distinct {modality} files, the manifest has "
                        f"{n_files}: use 'repair'")


def _entry_key(key: str, file_hash: str) -> str:
    return make_key(key, file_hash)


def map_task(path, file_hash, options, cache, planner) -> dict:
    """One subject's own template map and its mesh (the first step, one task per file)."""
    md = planner.prepare_mesh(mesh_task(path, file_hash, options, cache), cache, cohort=False)
    return {"mesh": md.mesh, "p2p_st": md.tmap.p2p_st, "p2p_ts": md.tmap.p2p_ts,
            "info": dict(md.tmap.info)}


def read_map(cache, key: str, file_hash: str) -> TemplateMap:
    """The subject's map in the cohort ``key``, as the study uses it (finished by the cohort
    step's :func:`finish_task`); ``info["cohort_status"]`` holds its status.

    Read with the plain :class:`ArrayCache` read, also when the study runs with
    ``resume=False`` (whose cache returns nothing): the cohort step has just written it.
    """
    if cache is None:
        raise HwksError("the cohort's template maps travel through the study's cache: give "
                        "a cache folder")
    hit = ArrayCache.get(cache, NAMESPACE, _entry_key(key, file_hash),
                         expect={"file_hash": file_hash, "cohort": key})
    if hit is None:
        raise HwksError(f"the cohort's template map of file {file_hash[:12]} is not in the "
                        f"cache {cache.root} (removed while the study ran?): run the study again")
    arrays, meta = hit
    return TemplateMap(np.asarray(arrays["p2p_st"], dtype=np.int64),
                       np.asarray(arrays["p2p_ts"], dtype=np.int64),
                       {"cohort_status": meta["status"],
                        # whether the subject's own map, which the cohort step started
                        # from, was read from the cache (the study's count of such maps)
                        "from_cache": bool(meta.get("own_from_cache", False))})


def finish_map(tmap, status: str, md, planner, cache):
    """The map a study uses of a redone or refined cohort map (in :func:`finish_task`;
    ``md``: the subject's mesh task, which holds its spectrum).

    - A redone map is the start of a ZoomOut (:func:`.consistent.zoomout_from`, with the
      study's subject-map plugin when it is a ZoomOut).
    - A refined one gets :data:`.consistent.POLISH_STEPS` ZoomOut steps
      (:func:`.consistent.polish`).
      It is then kept only if it carries the subject's low eigenfunctions onto the template
      at least as smoothly as the subject's own map (:func:`.consistent.guard`);
      otherwise the own map stays (``info["cohort_status"]`` ``"kept"``).

      Why that guard: on faces the refinement fits the shape model rather than the face,
      and its nearest-point maps are rougher than ZoomOut's. A map finished by a full
      ZoomOut instead slides back on skulls. Measured in whole studies of the renumbered
      24-subject jaw-coupled sample cohort (``benchmarks/bench_cohort_maps.py``): faces
      1.10 mm mean map error with their own maps, 1.48 with every refined map, 1.06 with
      the guard (matrix rho against the truth 0.9729, 0.8585, 0.9756); skulls 3.73, 1.48
      and 1.88 mm (rho 0.879, 0.941, 0.919).
    - Every other map is used as it is.
    """
    t_spec = planner.template_spectrum(cache)
    if status == "repaired":
        return cm.zoomout_from(tmap, md.mesh, md.spectrum, planner.template, t_spec,
                               planner.correspondence)
    if status != "refined":
        return tmap
    refined = cm.polish(tmap, md.spectrum, t_spec, neighbour_graph(md.mesh.vertices,
                                                                   cm.N_NEIGHBOURS),
                        planner.template_neighbours(), cm.POLISH_STEPS, cm.POLISH_K)
    own = tp.map_to_template(md.mesh, md.spectrum, planner.template, t_spec,
                             planner.correspondence, cache if cache is not None else False)
    use_refined, leak_r, leak_o = cm.guard(refined, own, md.spectrum, t_spec)
    chosen = refined if use_refined else TemplateMap(own.p2p_st, own.p2p_ts, dict(tmap.info))
    chosen.info.update(cohort_status="refined" if chosen is refined else "kept",
                       leak_refined=leak_r, leak_own=leak_o)
    return chosen


def finish_task(path, file_hash, options, cache, planner, p2p_st, p2p_ts, status) -> dict:
    """One redone or refined map finished (:func:`finish_map`), once per study, in a task
    that reads the subject's spectrum back from the cache the cohort's first tasks wrote.

    Returns ``{"p2p_st", "p2p_ts", "status", "leak_own", "leak_refined"}`` (the leaks only
    for a refined map): the map the study uses and its final status.
    """
    store = readable(cache)
    md = mesh_task(path, file_hash, options, store)
    with one_blas_thread():
        tmap = finish_map(TemplateMap(np.asarray(p2p_st), np.asarray(p2p_ts)), status, md,
                          planner, store)
    out = {"p2p_st": tmap.p2p_st, "p2p_ts": tmap.p2p_ts,
           "status": tmap.info.get("cohort_status", status)}
    out.update({k: float(tmap.info[k]) for k in ("leak_own", "leak_refined") if k in tmap.info})
    return out


def run_cohort(runner, run_tasks, paths: dict, planner, options, cache, mode: str,
               labels: dict) -> dict:
    """The cohort step of one modality (module docstring); returns its ``study.json`` entry.

    ``paths``: ``{file hash: path}`` of the distinct files; ``run_tasks(runner, tasks,
    desc)`` runs tasks on the study's scheduler; ``labels``: ``{file hash: first row's
    label}``. Sets ``planner.cohort`` (the key its mesh tasks read the maps under).
    """
    import dask  # heavy (and its scheduler): loaded only when a study plans its tasks

    t0 = time.perf_counter()
    hashes = list(paths)
    if len(hashes) < MIN_FILES:
        return {"mode": mode, "skipped": f"{len(hashes)} distinct files: a cohort of fewer "
                f"than {MIN_FILES} cannot judge a map"}
    tasks = {h: dask.delayed(map_task, pure=False)(paths[h], h, options, cache, planner,
                                                   dask_key_name=f"cohortmap-{h[:16]}")
             for h in hashes}
    got = run_tasks(runner, tasks, "study: subject maps for the cohort")
    meshes = [got[h]["mesh"] for h in hashes]
    maps = [TemplateMap(got[h]["p2p_st"], got[h]["p2p_ts"], got[h]["info"]) for h in hashes]
    skip = hashes.index(planner.template_key) if planner.template_key in hashes else None
    template = planner.template
    verts = [m.vertices for m in meshes]
    refined, mean = set(), None
    # one BLAS thread on the client, as in every task: the maps do not depend on its cores,
    # and its small products gain nothing from a second thread (samples 24, consistent:
    # 73.2 CPU s in 56.4 s of wall time with the default threads)
    with one_blas_thread():
        mean0 = cm.cohort_mean(verts, maps, template.vertices)
        before = np.array([cm.misfit(v, mean0, m) for v, m in zip(verts, maps)])
        if mode == "consistent":  # its file count was checked before any work (plan_templates)
            ref = cm.refine_maps(meshes, maps, template, skip=skip, polish_steps=0)
            maps, mean = ref.maps, ref.mean
            refined = {i for i in range(len(hashes)) if i != skip}
        rep = repair_maps(meshes, maps, template, mean=mean, skip=skip)
    status = []
    for i in range(len(hashes)):
        if i in rep.repaired:
            status.append("repaired")
        elif i in rep.still_suspect:
            status.append("suspect")
        else:
            status.append("refined" if i in refined else "ok")
    # the redone and refined maps are finished once, where the spectra are read back
    finish = {h: dask.delayed(finish_task, pure=False)(
                  paths[h], h, options, cache, planner, rep.maps[i].p2p_st, rep.maps[i].p2p_ts,
                  status[i], dask_key_name=f"cohortfinish-{h[:16]}")
              for i, h in enumerate(hashes) if status[i] in ("repaired", "refined")}
    done = run_tasks(runner, finish, "study: finishing the cohort's maps") if finish else {}
    key = cohort_key(planner, hashes, mode)
    for i, h in enumerate(hashes):
        f = done.get(h)
        if f is not None:
            status[i] = f["status"]
        m = f if f is not None else {"p2p_st": rep.maps[i].p2p_st, "p2p_ts": rep.maps[i].p2p_ts}
        cache.put(NAMESPACE, _entry_key(key, h), {"p2p_st": m["p2p_st"], "p2p_ts": m["p2p_ts"]},
                  {"file_hash": h, "cohort": key, "status": status[i],
                   "own_from_cache": bool(got[h]["info"].get("from_cache", False))})
    planner.cohort = key
    planner.still_suspect = [hashes[i] for i in rep.still_suspect]
    subjects = [{"row": labels[h], "file": paths[h], "file_hash": h,
                 "misfit_before": float(before[i]),
                 "misfit_after": float(rep.misfits[i]), "status": status[i],
                 **{k: v for k, v in done.get(h, {}).items() if k.startswith("leak_")}}
                for i, h in enumerate(hashes)]
    by = lambda s: [x["row"] for x in subjects if x["status"] == s]  # noqa: E731
    return {"mode": mode, "factor": SUSPECT_FACTOR,
            "median_misfit_before": float(np.median(np.delete(before, skip) if skip is not None
                                                    else before)),
            "median_misfit_after": rep.median, "suspect_before": [labels[hashes[i]]
                                                                  for i in rep.suspect_before],
            "repaired": by("repaired"), "still_suspect": by("suspect"),
            "refined": len(by("refined")), "kept": by("kept"), "subjects": subjects,
            "seconds": time.perf_counter() - t0}
