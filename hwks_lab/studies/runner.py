"""``run_study``: a cohort compared all against all, per modality, and the relationship.

The main job of the toolkit (paper Sec. 4.4-4.5, SPEC section 6). One call reads the manifest,
runs the spectra and the pair comparisons of both modalities as one set of tasks (one progress
bar), builds the similarity matrices, tests skull against face similarity, and writes the
outputs into ``out``: ``skull_similarity.csv``, ``face_similarity.csv``, ``relationship.json``
(both modalities only), ``rankings.csv``, ``figures/*.png``, ``index.html`` and
``study.json`` (parameters, cache use, timings, and the list of files written).

Every pair result goes to the shared cache as soon as it is computed, so an interrupted study
run again (``resume=True``, the default) computes only what is missing.

An ``out`` folder is checked before any work (:mod:`hwks_lab.outdir`): one that holds files no
study wrote is refused unless ``force=True``, and even then no such file is replaced; every
file is written atomically.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import _json as strict_json
from .._atomic import write_text
from ..errors import HwksError
from .engine import plan_modality
from .scheduling import open_scheduler, progress_bar
from .tasks import resolve_cache, resolve_correspondence

MARKER = "study.json"


@dataclass
class StudyResult:
    """The outcome of :func:`run_study`.

    Attributes
    ----------
    matrices : dict
        ``modality -> pandas.DataFrame`` of similarities (square, labels as index and columns).
    relationship : dict or None
        Pearson, Spearman, Mantel and bootstrap (both modalities only).
    cache : dict
        Per modality: pairs and spectra computed and read from the cache.
    seconds : dict
        ``tasks`` (spectra and pairs), ``statistics``, ``report``, ``total``.
    out : Path or None
    files : list of str, relative to ``out``
    descriptors : dict
        Several descriptors only: ``name -> {"matrices", "relationship", "cache", "top1",
        "seconds"}`` (``matrices`` and ``relationship`` above are the first one's).
    skipped : list of dict
        ``on_error="skip"``: the rows left out (line, subject, modality, file, reason).
    templates : dict
        Template studies only: ``modality -> {"fields": {descriptor: array}, "positions":
        array, ...}``, rows in the order of the matrices (:mod:`.template_maps`).
    """

    matrices: dict
    relationship: dict | None
    cache: dict
    seconds: dict
    manifest: object = None
    out: Path | None = None
    files: list = field(default_factory=list)
    params: dict = field(default_factory=dict)
    descriptors: dict = field(default_factory=dict)
    covariation: dict | None = None  # covariation.json, when the folder has cohort fields
    prediction: dict | None = None  # prediction.json (issue 25), template studies
    skipped: list = field(default_factory=list)
    templates: dict = field(default_factory=dict)

    def summary(self) -> str:
        lines = [f"study of {len(self.manifest)} rows ({', '.join(self.matrices)}) "
                 f"in {self.seconds.get('total', 0):.1f} s"]
        for s in self.skipped:
            lines.append(f"  left out: line {s['line']} (subject {s['subject']}, {s['modality']} "
                         f"{s['file']}): {s['reason']}")
        from .template_maps import suspect_lines

        lines += suspect_lines(self.params)
        for m, c in self.cache.items():
            lines.append(f"  {m}: {c['pairs']} pairs ({c['pairs_from_cache']} from the cache, "
                         f"{c['pairs_computed']} computed), {c['meshes']} meshes "
                         f"({c['spectra_from_cache']} spectra from the cache, "
                         f"{c['spectra_computed']} computed, {c['meshes_not_read']} not needed)")
        r = self.relationship
        if r:
            lines.append(f"  skull vs face: Pearson r = {r['pearson']:.3f}, Spearman = "
                         f"{r['spearman']:.3f}, Mantel r = {r['mantel_r']:.3f}, p = "
                         f"{r['mantel_p']:.4f} ({r['permutations']} permutations), bootstrap "
                         f"{int(100 * r['bootstrap_level'])}% [{r['bootstrap_low']:.3f}, "
                         f"{r['bootstrap_high']:.3f}]")
        for name, d in self.descriptors.items():
            rel = d["relationship"] or {}
            mantel = (f"Mantel r = {rel['mantel_r']:.3f}, p = {rel['mantel_p']:.4f}; "
                      if rel else "")
            top1 = ", ".join(f"{m} top-1 {v:.2f}" for m, v in d["top1"].items() if v == v)
            lines.append(f"  {name}: {mantel}{top1 or 'no repeated subjects'}; "
                         f"{d['seconds']:.2f} s")
        if self.out is not None:
            lines.append(f"  report: {self.out / 'index.html'}")
        return "\n".join(lines)


def run_study(manifest, out=None, descriptor="hwks", presets=None, k: int | None = None,
              correspondence="zoomout", scheduler="processes", resume: bool = True,
              permutations: int = 999, seed: int = 0, progress=True, *, cache="default",
              workers: int | None = None, weighted: bool = False, force: bool = False,
              resamples: int = 999, top: int = 5, mesh_options=None, spectrum_options=None,
              threads: int | None = None, on_error: str = "stop", template=None,
              refine: int | None = None, block: int | None = None, distance: str = "maps",
              frame: str | None = None, **fields) -> StudyResult:
    """Compare every row of a manifest with every other, per modality, and relate them.

    Parameters
    ----------
    manifest : Manifest or path
    out : path, optional
        Folder for the outputs (nothing is written when None).
    descriptor : str, list of str, Descriptor, or dict
        A registered name, several (``"hwks,hks,wks,gps"`` or a list: each spectrum and each
        map is computed once and every descriptor's matrices from them), a Descriptor
        instance (used as is for both modalities), or ``{"skull": ..., "face": ...}``.
        Names are resolved per modality by :func:`hwks_lab.descriptors.for_modality`.
    presets : dict
        ``modality -> preset`` of named descriptors (default: the preset named like the
        modality when the plugin has one, as HWKS's "skull" and "face").
    k : int, optional
        Eigenpairs per mesh (overrides ``spectrum_options.k``; default 300).
    correspondence : str or Correspondence
        ``"template"``: one map per subject to a template per modality, pair maps composed
        through it (:mod:`hwks_lab.studies.template_maps`); the outputs add
        ``template_<modality>.ply`` and the cohort fields ``fields/*.npy``.
    scheduler : "serial", "threads", "processes" (default), "tcp://HOST:PORT" or a Client
    resume : bool
        Read what the cache already holds (default). False recomputes everything (and still
        stores it).
    permutations : int
        Mantel permutations (at least 999 for the report's p-value to mean much).
    seed : int
        Seed of the permutations and of the bootstrap.
    progress : bool or tqdm-like
        One progress bar over all tasks of both modalities.
    cache : "default", path or ArrayCache
        The shared cache (spectra, point maps, pair results); workers of a remote cluster
        must see the same folder.
    workers : int, optional
        Worker processes or threads (default: every core).
    force : bool
        Write into an ``out`` folder that holds files no earlier study wrote (they are left
        alone; a file with the name of an output is refused, never replaced).
    mesh_options, spectrum_options : option objects (hwks_lab.mesh, hwks_lab.spectral)
    threads : int, optional
        BLAS threads of each solve (default ``HWKS_LAB_THREADS``, else
        ``max(1, cores // workers)``).
    on_error : {"stop", "skip"}
        A row whose mesh cannot be read or cleaned, or whose spectrum or descriptor fails:
        stop with an error naming its manifest line, subject and file (default), or leave it
        out, list it in ``skipped.csv`` and the report, and go on (:mod:`.guards`).
    template : "auto" (default), "mean", a mesh path (one modality), or per modality
        (``{"skull": ..., "face": ...}`` or ``"skull=PATH,face=auto"``); template studies only
    refine : int, optional
        ZoomOut steps on each composed map of a template study
        (:data:`~hwks_lab.studies.template_maps.STUDY_REFINE` by default).
    block : int, optional
        Rows (and columns) of each tile of pairs, one task per tile (default: the rule of
        :func:`hwks_lab.studies.blocks.block_size`); the results do not depend on it.
    distance : {"maps", "template"}
        ``"maps"`` (default): the paper's symmetric cosine distance over each pair's two-way
        map. ``"template"`` (template studies only): the fields pulled back onto the
        template, compared by one matrix product, no pair maps at all
        (:func:`hwks_lab.studies.template_space.template_space_distances`).
    frame : {"skull", "face"} or None
        The frame of the skull -> face prediction of a template study
        (:func:`hwks_lab.studies.prediction.cohort_frame`; None: the manifest's ``frame``
        column says whether skull and face share one).
    fields : laplacian, mass, solver, cleanup, components, normalize_area (override the
        option objects' fields)

    Every option is checked before the manifest is read or anything is written.

    Returns
    -------
    StudyResult
        With several descriptors, ``matrices`` and ``relationship`` are the first one's and
        ``descriptors`` holds every descriptor's.
    """
    from .._threads import solve_threads
    from .manifest import read_manifest, require_subjects
    from .guards import (check_plugins_k, check_study_args, screen_rows,
                         warn_shared_files)
    from .scheduling import worker_count
    from .tasks import study_options
    from .blocks import check_block
    from .template_maps import check_template_options
    from .template_space import check_distance

    t_start = time.perf_counter()
    check_study_args(scheduler=scheduler, workers=workers, permutations=permutations,
                     resamples=resamples, seed=seed, top=top, on_error=on_error, resume=resume,
                     threads=threads)
    check_block(block)
    check_distance(distance, correspondence)
    if frame is not None:  # issue 25: checked before any work
        from .prediction import cohort_frame

        cohort_frame(None, frame)
    manifest = manifest if hasattr(manifest, "meshes") else read_manifest(manifest)
    require_subjects(manifest, 2, "a study")
    template, refine = check_template_options(correspondence, template, refine,
                                              manifest.modalities)
    if cache is False or cache is None:
        raise HwksError("a study needs its cache (it is how pairs travel and how a study "
                        "resumes): give a cache folder")
    n_threads = solve_threads("auto" if threads is None else threads,
                              worker_count(scheduler, workers))
    options = study_options(k, mesh_options, spectrum_options, n_threads, **fields)
    corr = None if template is not None else resolve_correspondence(correspondence)
    specs = study_descriptors(descriptor, manifest.modalities, presets)
    check_plugins_k(specs, corr, options.k)
    out = None if out is None else Path(out)
    if out is not None:
        check_out_folder(out, force)
    store = resolve_cache(cache, resume)
    warn_shared_files(manifest)
    skipped = []
    if on_error == "skip":
        screen = corr if corr is not None else resolve_correspondence("zoomout")
        plans = {m: plan_modality(manifest, m, {n: per[m] for n, per in specs.items()}, options,
                                  screen, store, weighted) for m in manifest.modalities}
        skipped = screen_rows(manifest, plans, options, store, scheduler, workers)
        if skipped:
            left = {s["row"] for s in skipped}
            manifest = manifest.subset(i for i in range(len(manifest)) if i not in left)
            first = skipped[0]
            require_subjects(manifest, 2, f"a study (after leaving out {len(skipped)} "
                                          f"row(s) that failed, the first, line "
                                          f"{first['line']}: {first['reason']})")
    planners, template_info = {}, None
    if template is not None:
        from . import template_maps as tm

        planners, template_info = tm.plan_templates(manifest, options, store, scheduler,
                                                    workers, progress, template, refine)
        corr = "template"
    plans = {m: plan_modality(manifest, m, {n: per[m] for n, per in specs.items()}, options,
                              corr, store, weighted, maps=planners.get(m), block=block,
                              workers=workers, pairs=distance == "maps")
             for m in manifest.modalities}
    for plan in plans.values() if planners else ():
        tm.add_field_tasks(plan, manifest, store)
    results, t_tasks = _run_tasks(plans, scheduler, workers, progress)
    templates = {m: tm.collect_fields(plans[m], results, manifest.labels) for m in planners}
    for m, t in templates.items():
        tm.warn_suspect_maps(m, t["suspect_maps"])
    per_descriptor = {name: _descriptor_result(manifest, plans, results, name, permutations,
                                               seed, resamples) for name in specs}
    first = per_descriptor[next(iter(specs))]
    params = {"descriptor": {m: repr(specs[next(iter(specs))][m]) for m in plans},
              "descriptors": {n: {m: repr(p) for m, p in per.items()} for n, per in specs.items()},
              "correspondence": corr if isinstance(corr, str) else repr(corr), "k": options.k, "weighted": weighted,
              "permutations": permutations, "seed": seed, "resamples": resamples,
              "scheduler": str(scheduler), "resume": resume, "cache": str(store.root),
              "mesh_options": options.key_params(), "threads_per_solve": n_threads,
              "manifest": str(manifest.path), "on_error": on_error,
              "skipped": len(skipped), "distance": distance, "frame": frame,
              "block": {m: plan.block for m, plan in plans.items()}}
    if template_info is not None:
        params["template"] = {**template_info, **{m: {**template_info[m], **{
            k: v for k, v in t.items() if k not in ("template", "fields", "positions", "motions")}}
            for m, t in templates.items()}}
    result = StudyResult(first["matrices"], first["relationship"], first["cache"],
                         {"tasks": t_tasks, "statistics": first["seconds_statistics"]},
                         manifest, out, [], params,
                         per_descriptor if len(specs) > 1 else {}, skipped=skipped,
                         templates=templates)
    if out is not None:
        t0 = time.perf_counter()
        _write_marker(result)  # first, so that a study killed while writing can write again
        write_outputs(result, top=top)
        result.seconds["report"] = time.perf_counter() - t0
    result.seconds["total"] = time.perf_counter() - t_start
    if out is not None:
        _write_marker(result)
    return result


def study_descriptors(descriptor, modalities, presets=None) -> dict:
    """``{name: {modality: Descriptor}}`` of a study, in the order given.

    ``descriptor``: a name, several (comma-separated or a list), a Descriptor instance, or
    ``{modality: name or Descriptor}``; each name is resolved per modality by
    :func:`hwks_lab.descriptors.for_modality` (``presets[modality]`` when given).
    """
    from .. import descriptors

    presets = presets or {}
    if isinstance(descriptor, dict):
        per = {m: descriptors.for_modality(descriptor[m], m, presets.get(m)) for m in modalities}
        return {next(iter(per.values())).name: per}
    if isinstance(descriptor, descriptors.Descriptor):
        return {descriptor.name: {m: descriptor for m in modalities}}
    return {name: {m: descriptors.for_modality(name, m, presets.get(m)) for m in modalities}
            for name in descriptors.parse_names(descriptor)}


def _run_tasks(plans, scheduler, workers, progress):
    """Every task of every modality on one scheduler, under one progress bar."""
    delayeds = {name: d for plan in plans.values() for name, d in plan.delayeds.items()}
    weights = {name: w for plan in plans.values() for name, w in plan.weights.items()}
    # a mesh or fields task counts 1, a block of pairs its pairs: the bar counts pairs
    bar = progress_bar(len(delayeds) - len(weights) + sum(weights.values()),
                       "study: spectra and pairs", progress)
    t0 = time.perf_counter()
    results = {}
    if delayeds:
        with open_scheduler(scheduler, workers) as runner:
            if hasattr(bar, "set_postfix_str"):
                bar.set_postfix_str(runner.describe(), refresh=False)
            results = runner.run(delayeds, None if bar is None else
                                 (lambda n, v: bar.update(weights.get(n, 1))))
    if bar is not None and progress is True:
        bar.close()
    return results, time.perf_counter() - t0


def _descriptor_result(manifest, plans, results, name, permutations, seed, resamples) -> dict:
    """One descriptor's matrices, cache use, relationship, retrieval and seconds."""
    from .tune import retrieval

    matrices, cache_use = {}, {}
    for m, plan in plans.items():
        matrices[m], cache_use[m] = _assemble(manifest, plan, results, name)
    t0 = time.perf_counter()
    rel = None
    if len(matrices) == 2:
        from .stats import relationship

        rel = relationship(matrices["skull"].to_numpy(), matrices["face"].to_numpy(),
                           manifest.subjects, permutations, seed, resamples)
        rel["per_group"] = _per_group(manifest, matrices, permutations, seed, resamples)
    t_stats = time.perf_counter() - t0
    top1 = {m: retrieval(S.to_numpy(), manifest.subjects)["top1"] for m, S in matrices.items()}
    seconds = t_stats + sum(c["descriptor_seconds"] for c in cache_use.values())
    return {"matrices": matrices, "relationship": rel, "cache": cache_use, "top1": top1,
            "seconds": seconds, "seconds_statistics": t_stats}


def _assemble(manifest, plan, results, name):
    import pandas as pd

    from ..measure import d_cosine
    from .engine import pair_results

    n_u = len(plan.uniq)
    D = np.zeros((n_u, n_u))
    cached = 0
    for (u, v), hits in plan.cached.items():
        if name in hits:
            D[u, v] = D[v, u] = hits[name][0]
            cached += 1
    if not plan.pairs:  # the template-space distance: one matrix product, no pair task
        from .template_space import plan_distances

        D = plan_distances(plan, results, name)
    pairs = list(pair_results(plan, results))
    tiles = [v for n, v in results.items() if n[0] == plan.modality and n[1] == "block"]
    computed = 0
    for (u, v), value in pairs:
        if name in value["distances"]:
            D[u, v] = D[v, u] = value["distances"][name][0]
            computed += 1
    meshes = [v for n, v in results.items() if n[0] == plan.modality and n[1] == "mesh"]
    rows = np.asarray(plan.row_of)
    S = np.vectorize(d_cosine)(D[np.ix_(rows, rows)]) if len(rows) else np.zeros((0, 0))
    np.fill_diagonal(S, 1.0)
    frame = pd.DataFrame(S, index=pd.Index(manifest.labels, name="subject"),
                         columns=list(manifest.labels))
    use = {"pairs": plan.n_pairs, "pairs_from_cache": cached, "pairs_computed": computed,
           "meshes": n_u, "meshes_read": len(meshes), "meshes_not_read": n_u - len(meshes),
           "spectra_from_cache": sum(m["spectrum_from_cache"] for m in meshes),
           "spectra_computed": sum(not m["spectrum_from_cache"] for m in meshes),
           "maps_from_cache": sum(v["map_from_cache"] for _, v in pairs),
           "mesh_seconds": sum(m["seconds"] for m in meshes),
           "pair_seconds": sum(v["seconds"] for _, v in pairs),
           "pair_map_seconds": sum(v["map_seconds"] for _, v in pairs),
           "tiles": len(tiles), "tile_meshes_read": sum(t["loaded"] for t in tiles),
           "tile_read_seconds": sum(t["load_seconds"] for t in tiles),
           "descriptor_seconds": sum(m["descriptor_seconds"].get(name, 0.0) for m in meshes)
           + sum(v["descriptor_seconds"].get(name, 0.0) for _, v in pairs)}
    return frame, use


def _per_group(manifest, matrices, permutations, seed, resamples):
    from .stats import relationship

    groups = {}
    for g in sorted(set(manifest.groups) - {""}):
        idx = [i for i, x in enumerate(manifest.groups) if x == g]
        subjects = [manifest.subjects[i] for i in idx]
        if len(set(subjects)) < 4:
            continue  # fewer than 6 pairs: no test worth reporting
        A = matrices["skull"].to_numpy()[np.ix_(idx, idx)]
        B = matrices["face"].to_numpy()[np.ix_(idx, idx)]
        groups[g] = relationship(A, B, subjects, permutations, seed, resamples)
    return groups


# ---------------------------------------------------------------------------------------
# the out folder: never overwrite what a user made
# ---------------------------------------------------------------------------------------
# with several descriptors, each one's files are in a folder named after it
STUDY_NAMES = (r"([A-Za-z0-9_.-]+/)?((skull|face)_similarity\.csv|relationship\.json|"
               r"rankings\.csv|covariation\.json|covariation_loadings\.npz|index\.html|"
               r"figures/[^/]+\.png)|descriptors\.csv|"
               r"study\.json|skipped\.csv|"
               r"template_(skull|face)\.ply|fields/(skull|face)_[A-Za-z0-9_.-]+\.npy|"
               r"fields/motion_(skull|face)\.npy|prediction\.json|prediction/[a-z_]+\.npy|"
               r"prediction/model\.npz|tissue_depth\.npz|tissue_depth_landmarks\.csv")  # issue 25


def check_out_folder(out: Path, force: bool = False) -> None:
    """Refuse, before any work, an ``out`` a study cannot or must not write (:mod:`hwks_lab.outdir`)."""
    from ..outdir import prepare_out

    prepare_out(out, "study", MARKER, STUDY_NAMES, force=force)


def write_outputs(result: StudyResult, top: int = 5) -> list[str]:
    """Every output file into ``result.out`` (:mod:`hwks_lab.studies.outputs`)."""
    from .outputs import write_several, write_single

    from .guards import write_skipped

    result.out.mkdir(parents=True, exist_ok=True)
    template_files = []
    if result.templates:  # first: the covariation reads the cohort fields from the folder
        from .template_maps import write_template_outputs

        template_files = write_template_outputs(result.out, result.templates)
    covariation_files = template_files + _write_covariation(result)  # before the report
    covariation_files += _write_prediction(result)  # issue 25: prediction.json, before the report
    files = write_several(result, top) if result.descriptors else write_single(result, top)
    files += covariation_files
    if result.params.get("on_error") == "skip":
        files.append(write_skipped(result.out, result.skipped))
    result.files = files
    return files


def _write_covariation(result: StudyResult) -> list[str]:
    """covariation.json and its figures, when the study folder has cohort fields (issue 14)."""
    from .covariation_report import write_covariation

    if result.relationship is None:
        return []
    files, result.covariation = write_covariation(
        result.out, result.manifest, result.matrices,
        descriptor=next(iter(result.descriptors), None),  # several: the first one's fields
        permutations=result.params.get("permutations", 999), seed=result.params.get("seed", 0))
    return files


def _write_prediction(result: StudyResult) -> list[str]:
    """prediction.json and its arrays and figures, in template studies (issue 25)."""
    from .prediction import write_prediction

    if not result.templates or len(result.templates) < 2:
        return []
    from .tissue_depth import write_tissue_depth

    files, result.prediction = write_prediction(
        result.out, result.manifest, frame=result.params.get("frame"),
        seed=result.params.get("seed", 0))
    if result.prediction and result.prediction["frame"] == "skull":
        files += write_tissue_depth(result.out, result.manifest, frame="skull")
    return files


def _write_marker(result: StudyResult) -> None:
    from ..outdir import run_record

    data = {**run_record("study", set(result.files) | {MARKER}, pending=not result.files),
            "params": result.params, "cache": result.cache, "seconds": result.seconds,
            "rows": len(result.manifest), "labels": list(result.manifest.labels),
            "pid": os.getpid()}
    write_text(result.out / MARKER, strict_json.dumps(data) + "\n")

