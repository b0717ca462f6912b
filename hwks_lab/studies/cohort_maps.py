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
   best-fitting subjects, each pose searched for the best model fit; the worst-fitting
   searched again from turned starts). Which refined maps are used is the cohort's guard
   (:func:`hwks_lab.correspondence.map_guard.cohort_guard`, after step 4). In whole
   studies of three 24-subject sample cohorts (``benchmarks/bench_cohort_maps.py``) it
   brought the skulls' mean map error from 3.73, 4.85, 3.55 to 1.52, 4.04, 1.32 mm and
   their matrices' rho against the truth from 0.879, 0.896, 0.971 to 0.931, 0.947, 0.973
   (pairwise ZoomOut 0.891, 0.932, 0.922), and on 140 subjects from 2.89 to 0.71 mm, but
   on two cohorts it made the face matrix worse. It cost 1.29-1.48x the CPU of the study
   without it on 24 subjects (paired rounds, median 1.38) and 1.29x on 140. It is not the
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
   ZoomOut steps and the smoothness leaks of it and of the own map for a refined one. On
   the client the guard then uses a refined map up to
   :data:`~hwks_lab.correspondence.map_guard.LEAK_TOLERANCE` times its own map's leak
   where the cohort's median leak ratio is at most
   :data:`~hwks_lab.correspondence.map_guard.COHORT_LEAK_RATIO`, and otherwise the smoother
   map of each subject (status ``kept``: the own map). Once per study: every
   later task that reads the map (the fields, each pair tile) gets it finished.
5. **Storage**: every subject's resulting map goes to the shared cache under the cohort's key
   (:func:`cohort_key`: the template, the subject-map method, the mode and every file of
   the cohort), with its status. The study's mesh tasks read it there (:func:`read_map`),
   so it crosses to worker processes like a spectrum does.

What the step found goes to ``study.json`` (``params.template.<modality>.cohort_maps``) and
to the report: each subject's misfit before and after, and its status (``ok``, ``refined``,
``kept``, ``repaired``, ``suspect``). The misfit is measured before the final ZoomOut steps, against
the cohort mean. A consistent study adds the guard (its median leak ratio, bound, tolerance
and rule), the subjects searched again and those still *poorly fitted* after it: a warning
to distrust their maps. They leave the study only by option
(``MapOptions.leave_out_poorly_fitted``), since the list also holds right maps of unusual
subjects.
"""

from __future__ import annotations

import time

import numpy as np

from ..cache import ArrayCache, make_key
from ..correspondence import consistent as cm
from ..correspondence import template as tp
from ..correspondence.fmaps import neighbour_graph
from ..correspondence.map_guard import COHORT_LEAK_RATIO, LEAK_TOLERANCE, cohort_guard, leaks
from ..correspondence.map_repair import repair_maps
from ..correspondence.template import SUSPECT_FACTOR, TemplateMap
from ..errors import HwksError
from .scheduling import one_blas_thread
from .tasks import mesh_task, readable

#: bumped when a change alters the cohort's maps or what an entry holds, so that old entries
#: are not reused (2: entries hold the finished maps; 3: the cohort's guard, the second search)
COHORT_VERSION = 3
NAMESPACE = "cohort-maps"
#: fewer distinct files than this: no cohort to judge a map by (the step is skipped, saying so)
MIN_FILES = 4


def cohort_key(planner, hashes, mode: str) -> str:
    """The key of one modality's cohort maps: the template, how subjects are mapped to it,
    the mode, and every file of the cohort (another cohort is another mean)."""
    return make_key("cohort-maps", repr(planner), mode, sorted(hashes), COHORT_VERSION,
                    {"factor": SUSPECT_FACTOR, "polish": cm.POLISH_STEPS,
                     "polish_k": cm.POLISH_K, "guard": "smoothness_leak",
                     "guard_ratio": COHORT_LEAK_RATIO, "tolerance": LEAK_TOLERANCE,
                     "second_factor": cm.SECOND_FACTOR, "second_turns": cm.SECOND_TURNS,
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
      (:func:`.consistent.polish`), and ``info`` the smoothness leaks of it and of the
      subject's own map (:func:`.map_guard.leaks`), by which :func:`run_cohort` chooses
      between the two (:func:`.map_guard.cohort_guard`). A map finished by a full ZoomOut
      instead slides back on skulls.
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
    leak_r, leak_o = leaks(refined, own, md.spectrum, t_spec)
    refined.info.update(cohort_status="refined", leak_refined=leak_r, leak_own=leak_o)
    return refined


def finish_task(path, file_hash, options, cache, planner, p2p_st, p2p_ts, status) -> dict:
    """One redone or refined map finished (:func:`finish_map`), once per study, in a task
    that reads the subject's spectrum back from the cache the cohort's first tasks wrote.

    Returns ``{"p2p_st", "p2p_ts", "status", "leak_own", "leak_refined"}`` (the leaks only
    for a refined map): the finished map and its status.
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


def _statuses(n: int, rep, refined) -> list:
    """Each subject's status after the refinement (``refined``: its subjects) and the repair."""
    return ["repaired" if i in rep.repaired else "suspect" if i in rep.still_suspect
            else "refined" if i in refined else "ok" for i in range(n)]


def _choose_refined(done: dict, own: dict) -> dict:
    """The cohort's guard over its finished refined maps (:func:`.map_guard.cohort_guard`):
    in ``done`` (``{file hash: finish_task result}``) each refined map not to be used is
    replaced by the subject's own map (``own[h]``, :func:`map_task`'s), status ``kept``.
    Returns the guard's entry of ``study.json``."""
    refined = [h for h, f in done.items() if f["status"] == "refined"]
    use, ratio, tol = cohort_guard([done[h]["leak_refined"] for h in refined],
                                   [done[h]["leak_own"] for h in refined], COHORT_LEAK_RATIO)
    for h, u in zip(refined, use):
        if not u:
            done[h] = {**done[h], "p2p_st": own[h]["p2p_st"], "p2p_ts": own[h]["p2p_ts"],
                       "status": "kept"}
    return {"median_leak_ratio": ratio if refined else None, "bound": COHORT_LEAK_RATIO,
            "tolerance": tol, "rule": f"a refined map where its leak is at most {tol:g}x the "
            "own map's" if tol != 1.0 else "the smoother map of each subject"}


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
    refined, mean, ref = set(), None, None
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
    status = _statuses(len(hashes), rep, refined)
    # the redone and refined maps are finished once, where the spectra are read back
    finish = {h: dask.delayed(finish_task, pure=False)(
                  paths[h], h, options, cache, planner, rep.maps[i].p2p_st, rep.maps[i].p2p_ts,
                  status[i], dask_key_name=f"cohortfinish-{h[:16]}")
              for i, h in enumerate(hashes) if status[i] in ("repaired", "refined")}
    done = run_tasks(runner, finish, "study: finishing the cohort's maps") if finish else {}
    guard = _choose_refined(done, got) if ref is not None else None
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
    planner.poorly_fitted = [] if ref is None else [hashes[i] for i in ref.poorly_fitted]
    subjects = [{"row": labels[h], "file": paths[h], "file_hash": h,
                 "misfit_before": float(before[i]),
                 "misfit_after": float(rep.misfits[i]), "status": status[i],
                 **{k: v for k, v in done.get(h, {}).items() if k.startswith("leak_")}}
                for i, h in enumerate(hashes)]
    by = lambda s: [x["row"] for x in subjects if x["status"] == s]  # noqa: E731
    extra = {} if ref is None else {
        "guard": guard, "second_factor": cm.SECOND_FACTOR,
        "searched_again": [labels[hashes[i]] for i in ref.searched_again],
        "poorly_fitted": [labels[hashes[i]] for i in ref.poorly_fitted]}
    return {"mode": mode, "factor": SUSPECT_FACTOR, **extra,
            "median_misfit_before": float(np.median(np.delete(before, skip) if skip is not None
                                                    else before)),
            "median_misfit_after": rep.median, "suspect_before": [labels[hashes[i]]
                                                                  for i in rep.suspect_before],
            "repaired": by("repaired"), "still_suspect": by("suspect"),
            "refined": len(by("refined")), "kept": by("kept"), "subjects": subjects,
            "seconds": time.perf_counter() - t0}
