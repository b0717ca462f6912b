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
file is written atomically (:mod:`.outputs`).

The options come in groups, each an object that checked itself when it was made:
:class:`~hwks_lab.mesh.MeshOptions`, :class:`~hwks_lab.spectral.SpectrumOptions`,
:class:`~hwks_lab.correspondence.options.MapOptions` (whose map planner, :mod:`.planners`, maps
the pairs), :class:`~hwks_lab.stats.options.StatsOptions` and
:class:`~hwks_lab.studies.options.RunOptions`.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import descriptors
from .._checks import check_int, check_required_k
from .._threads import solve_threads
from ..correspondence.options import MapOptions
from ..errors import HwksError
from ..manifest import read_manifest, require_subjects
from ..mesh.options import MeshOptions
from ..outdir import releasing
from ..spectral.options import SpectrumOptions
from ..stats.options import StatsOptions
from .covariation_report import study_covariation
from .engine import plan_modality
from .guards import screen_rows, warn_shared_files
from .matrices import descriptor_result
from .options import RunOptions
from .outputs import check_out_folder, finish_outputs, write_marker, write_outputs
from .planners import planner_for
from .prediction import study_prediction
from .report import interval_text, show_stat, suspect_lines, undefined_lines
from .scheduling import open_scheduler, progress_bar, worker_count
from .tasks import StudyOptions, resolve_cache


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
    covariation : dict or None
        ``covariation.json`` (template studies of both modalities), computed from
        ``templates`` whether or not ``out`` is given.
    prediction : dict or None
        ``prediction.json`` (template studies of both modalities and enough subjects; issue
        25), computed from ``templates`` in the frame of ``stats.frame`` or the manifest's.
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
    covariation: dict | None = None  # covariation.json (template studies)
    prediction: dict | None = None  # prediction.json (issue 25), template studies
    skipped: list = field(default_factory=list)
    templates: dict = field(default_factory=dict)
    loadings: dict = field(default_factory=dict, repr=False)  # covariation_loadings.npz
    predicted: dict = field(default_factory=dict, repr=False)  # the model behind prediction

    def summary(self) -> str:
        lines = [f"study of {len(self.manifest)} rows ({', '.join(self.matrices)}) "
                 f"in {self.seconds.get('total', 0):.1f} s"]
        for s in self.skipped:
            lines.append(f"  left out: line {s['line']} (subject {s['subject']}, {s['modality']} "
                         f"{s['file']}): {s['reason']}")
        lines += suspect_lines(self.params)
        for m, c in self.cache.items():
            lines.append(f"  {m}: {c['pairs']} pairs ({c['pairs_from_cache']} from the cache, "
                         f"{c['pairs_computed']} computed), {c['meshes']} meshes "
                         f"({c['spectra_from_cache']} spectra from the cache, "
                         f"{c['spectra_computed']} computed, {c['meshes_not_read']} not needed)")
        r = self.relationship
        if r:
            lines.append(f"  skull vs face: Pearson r = {show_stat(r['pearson'])}, Spearman = "
                         f"{show_stat(r['spearman'])}, Mantel r = {show_stat(r['mantel_r'])}, p = "
                         f"{show_stat(r['mantel_p'], '.4f')} ({r['permutations']} permutations), "
                         f"bootstrap {int(100 * r['bootstrap_level'])}% {interval_text(r)}")
            lines += undefined_lines(r, "    ")
            for g, gr in r.get("per_group", {}).items():
                lines += undefined_lines(gr, f"    group {g}: ")
        for name, d in self.descriptors.items():
            rel = d["relationship"] or {}
            mantel = (f"Mantel r = {show_stat(rel['mantel_r'])}, p = "
                      f"{show_stat(rel['mantel_p'], '.4f')}; " if rel else "")
            top1 = ", ".join(f"{m} top-1 {v:.2f}" for m, v in d["top1"].items() if v == v)
            lines.append(f"  {name}: {mantel}{top1 or 'no repeated subjects'}; "
                         f"{d['seconds']:.2f} s")
        for step, why in self.params.get("skipped_steps", {}).items():
            lines.append(f"  {step} skipped: {why}")
        if self.out is not None:
            lines.append(f"  report: {self.out / 'index.html'}")
        return "\n".join(lines)


@releasing
def run_study(manifest, out=None, descriptor="hwks", presets=None, *, mesh=None,
              spectrum=None, maps=None, stats=None, run=None, weighted: bool = False,
              top: int = 5, force: bool = False) -> StudyResult:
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
    mesh : MeshOptions, optional
        How each mesh file is read and cleaned.
    spectrum : SpectrumOptions, optional
        The eigenpairs of each mesh (:data:`hwks_lab.spectral.options.DEFAULT_K` by default).
    maps : MapOptions, optional
        How the pairs are mapped: the correspondence (``"zoomout"`` by default; ``"template"``:
        one map per subject to a template per modality, the outputs then add
        ``template_<modality>.ply``, the cohort fields ``fields/*.npy`` and
        ``covariation.json``), the template, its refine steps, the distance.
    stats : StatsOptions, optional
        Permutations, resamples and seed of the statistics.
    run : RunOptions, optional
        Scheduler, workers, cache, resume, block, progress, on_error and threads.
    weighted : bool
        Area-weighted z-scores.
    top : int
        Rows per ranking table in ``index.html``.
    force : bool
        Write into an ``out`` folder that holds files no earlier study wrote (they are left
        alone; a file with the name of an output is refused, never replaced).

    Every option is checked before the manifest is read or anything is written;
    :func:`hwks_lab.studies.options.options_from_keywords` makes the groups from flat
    keywords (``k=``, ``correspondence=``, ``permutations=``, ``scheduler=``...).

    Returns
    -------
    StudyResult
        With several descriptors, ``matrices`` and ``relationship`` are the first one's and
        ``descriptors`` holds every descriptor's.
    """
    t_start = time.perf_counter()
    maps, stats, run = maps or MapOptions(), stats or StatsOptions(), run or RunOptions()
    check_int(top, "--top", hint="rows per ranking table")
    manifest = manifest if hasattr(manifest, "meshes") else read_manifest(manifest)
    require_subjects(manifest, 2, "a study")
    planner = planner_for(maps)
    planner.check(manifest.modalities)
    if run.cache is False or run.cache is None:
        raise HwksError("a study needs its cache (it is how pairs travel and how a study "
                        "resumes): give a cache folder")
    options = StudyOptions(mesh or MeshOptions(), spectrum or SpectrumOptions(),
                           solve_threads(run.threads, worker_count(run.scheduler, run.workers)))
    specs = study_descriptors(descriptor, manifest.modalities, presets)
    check_required_k([p for per in specs.values() for p in per.values()]
                     + [planner.correspondence], options.k)
    planner.check_study(options)
    out = None if out is None else Path(out)
    earlier = check_out_folder(out, force) if out is not None else set()
    store = resolve_cache(run.cache, run.resume)
    warn_shared_files(manifest)
    manifest, skipped = _screen(manifest, specs, options, planner, store, weighted, run)
    task_maps = planner.prepare(manifest, options, store, run)
    manifest, skipped = planner.leave_out(manifest, skipped)
    plans = {m: plan_modality(manifest, m, {n: per[m] for n, per in specs.items()}, options,
                              None, store, weighted, maps=task_maps[m], block=run.block,
                              workers=run.workers, pairs=planner.pairs)
             for m in manifest.modalities}
    for plan in plans.values():
        planner.add_tasks(plan, manifest, store)
    results, t_tasks = _run_tasks(plans, run)
    templates = planner.collect(plans, results, manifest)
    per_descriptor = {name: descriptor_result(manifest, plans, results, name, stats)
                      for name in specs}
    first = per_descriptor[next(iter(specs))]
    params = study_params(specs, planner.params(templates), options, weighted, stats, run,
                          store, n_skipped=len(skipped), manifest=manifest, plans=plans,
                          distance=maps.distance)
    result = StudyResult(first["matrices"], first["relationship"], first["cache"],
                         {"tasks": t_tasks, "statistics": first["seconds_statistics"]},
                         manifest, out, [], params,
                         per_descriptor if len(specs) > 1 else {}, skipped=skipped,
                         templates=templates)
    if result.relationship is not None and templates:
        _extras(result, next(iter(specs)), stats)
    if out is not None:
        t0 = time.perf_counter()
        write_marker(result)  # first, so that a study killed while writing can write again
        write_outputs(result, top=top)
        result.seconds["report"] = time.perf_counter() - t0
    result.seconds["total"] = time.perf_counter() - t_start
    if out is not None:
        finish_outputs(result, earlier)
    return result


def _extras(result: StudyResult, descriptor: str, stats) -> None:
    """The template study's extras: covariation (``result.covariation`` and its loadings) and
    the skull -> face prediction (``result.prediction``, the model ``result.predicted``).
    Each is optional: its failure leaves the similarity matrices and the relationship
    written, and ``params["skipped_steps"]``, the summary and the report say what it skipped."""
    def covariation():
        result.covariation, result.loadings = study_covariation(
            result.manifest, result.matrices, result.templates, descriptor, stats)

    def prediction():
        result.predicted = study_prediction(result.manifest, result.templates, stats) or {}
        result.prediction = result.predicted.get("doc")

    for step, run in (("covariation", covariation), ("prediction", prediction)):
        try:
            run()
        except (HwksError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            reason = " ".join(str(exc).split()) or type(exc).__name__
            result.params.setdefault("skipped_steps", {})[step] = reason
            warnings.warn(f"{step} skipped: {reason}", RuntimeWarning, stacklevel=3)


def study_params(specs, map_params, options, weighted, stats, run, store, *, n_skipped,
                 manifest, plans, distance) -> dict:
    """``study.json``'s ``params``: the option groups as they were used (keys and values as
    every earlier study wrote them)."""
    first = specs[next(iter(specs))]
    return {"descriptor": {m: repr(first[m]) for m in plans},
            "descriptors": {n: {m: repr(p) for m, p in per.items()} for n, per in specs.items()},
            "correspondence": map_params["correspondence"], "k": options.k, "weighted": weighted,
            "permutations": stats.permutations, "seed": stats.seed, "resamples": stats.resamples,
            "scheduler": str(run.scheduler), "resume": run.resume, "cache": str(store.root),
            "mesh_options": options.key_params(), "threads_per_solve": options.threads,
            "manifest": str(manifest.path), "on_error": run.on_error,
            "skipped": n_skipped, "distance": distance, "frame": stats.frame,
            "block": {m: plan.block for m, plan in plans.items()},
            "block_width": {m: plan.width for m, plan in plans.items()},
            **{k: v for k, v in map_params.items() if k != "correspondence"}}


def _screen(manifest, specs, options, planner, store, weighted, run):
    """``on_error="skip"``: the manifest without the rows whose meshes fail, and those rows."""
    if run.on_error != "skip":
        return manifest, []
    plans = {m: plan_modality(manifest, m, {n: per[m] for n, per in specs.items()}, options,
                              planner.screen(), store, weighted) for m in manifest.modalities}
    skipped = screen_rows(manifest, plans, options, store, run.scheduler, run.workers)
    if skipped:
        left = {s["row"] for s in skipped}
        manifest = manifest.subset(i for i in range(len(manifest)) if i not in left)
        first = skipped[0]
        require_subjects(manifest, 2, f"a study (after leaving out {len(skipped)} "
                                      f"row(s) that failed, the first, line "
                                      f"{first['line']}: {first['reason']})")
    return manifest, skipped


def study_descriptors(descriptor, modalities, presets=None) -> dict:
    """``{name: {modality: Descriptor}}`` of a study, in the order given.

    ``descriptor``: a name, several (comma-separated or a list), a Descriptor instance, or
    ``{modality: name or Descriptor}``; each name is resolved per modality by
    :func:`hwks_lab.descriptors.for_modality` (``presets[modality]`` when given).
    """
    presets = presets or {}
    if isinstance(descriptor, dict):
        per = {m: descriptors.for_modality(descriptor[m], m, presets.get(m)) for m in modalities}
        return {next(iter(per.values())).name: per}
    if isinstance(descriptor, descriptors.Descriptor):
        return {descriptor.name: {m: descriptor for m in modalities}}
    return {name: {m: descriptors.for_modality(name, m, presets.get(m)) for m in modalities}
            for name in descriptors.parse_names(descriptor)}


def _run_tasks(plans, run: RunOptions):
    """Every task of every modality on one scheduler, under one progress bar."""
    delayeds = {name: d for plan in plans.values() for name, d in plan.delayeds.items()}
    weights = {name: w for plan in plans.values() for name, w in plan.weights.items()}
    # a mesh or fields task counts 1, a block of pairs its pairs: the bar counts pairs
    bar = progress_bar(len(delayeds) - len(weights) + sum(weights.values()),
                       "study: spectra and pairs", run.progress)
    t0 = time.perf_counter()
    results = {}
    if delayeds:
        with open_scheduler(run.scheduler, run.workers) as runner:
            if hasattr(bar, "set_postfix_str"):
                bar.set_postfix_str(runner.describe(), refresh=False)
            results = runner.run(delayeds, None if bar is None else
                                 (lambda n, v: bar.update(weights.get(n, 1))))
    if bar is not None and run.progress is True:
        bar.close()
    return results, time.perf_counter() - t0
