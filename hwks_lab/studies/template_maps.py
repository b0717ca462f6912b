"""The template map planner of a study: one map per subject, pair maps composed through it.

``hwks-lab study --correspondence template`` replaces the N(N-1)/2 ZoomOut maps of a
modality by N subject <-> template maps (:mod:`hwks_lab.correspondence.template`):

1. **Template** (:func:`plan_templates`, before the study's tasks): ``auto`` runs one task
   per distinct file that solves (or reads) its spectrum and returns its shape-DNA (a few
   numbers), and takes the medoid; ``mean`` then maps every subject to that medoid (one
   task each, returning its aligned template-vertex positions), averages them and solves
   the mean mesh; a path is read with the study's mesh options and solved once.
2. **Maps** (:meth:`TemplateMaps.prepare_mesh`, at the end of each mesh task): the
   subject's two-way map to the template by ZoomOut (rigid pre-alignment, flip check;
   cached like any pair map), and its 3D neighbour graph for the refinement.
3. **Pairs** (:meth:`TemplateMaps.pair_map`, in each pair task): the composed map
   A -> T -> B, refined by ``refine`` ZoomOut steps, in the pair's canonical order; the
   pair is then compared by the unchanged :func:`hwks_lab.measure.compare_pair`, so that
   template and pairwise studies measure the same symmetric distance.
4. **Fields** (:func:`add_field_tasks`, one task per distinct file): every descriptor field
   pulled back onto the template vertices and the rigidly aligned positions, written by
   :func:`hwks_lab.studies.outputs.write_template_outputs` as
   ``fields/<modality>_<descriptor>.npy`` and
   ``fields/<modality>_positions.npy`` beside ``template_<modality>.ply``.

What crosses between processes: the pair tiles (:mod:`.blocks`) get cache keys and file
paths and read their subjects' results (mesh, spectrum, fields, template map) back from the
cache, as in a pairwise study; ``--distance template`` (:mod:`.template_space`) has no pair
task at all, only one matrix product of the fields tasks' results; the client receives
shape-DNAs, per-subject timings and the pulled-back fields (O(N) arrays of the template's
size), never a spectrum.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..correspondence import template as tp
from ..correspondence.fmaps import neighbour_graph
from ..correspondence.options import CORRESPONDENCE, parse_per_modality
from ..correspondence.template import DEFAULT_REFINE, PAIR_MAPS, TEMPLATE_CHOICES
from ..errors import HwksError
from ..measure import canonical, descriptor_field
from ..mesh import Mesh
from .cohort_maps import check_consistent, read_map, run_cohort
from .engine import mesh_delayeds
from .scheduling import one_blas_thread, open_scheduler, progress_bar
from .tasks import MeshData, mesh_task, resolve_correspondence
from .template_space import unit_field

#: The correspondence of the subject <-> template maps (a study's default correspondence).
TEMPLATE_CORRESPONDENCE = CORRESPONDENCE
#: 3D neighbours of the refinement's local search (as ZoomOut's).
N_NEIGHBOURS = 16

_PER_PROCESS: dict = {}     # per process: (template hash, options) -> the template's Spectrum,
                            # ("neighbours", template hash) -> its neighbour graph


@dataclass
class TemplateMeshData(MeshData):
    """A mesh task's result with the subject's map to the template and its neighbour graph."""

    tmap: object = None         # TemplateMap
    neighbours: object = None   # (n, K) int array, or None when refine == 0


def check_template_options(maps, modalities=("skull", "face")) -> dict:
    """``{modality: template}`` of a template study's :class:`MapOptions`, checked before any work.

    ``maps.template``: ``"auto"`` (default), ``"mean"``, a mesh path (a study of one modality
    only), ``{modality: choice}``, or the text ``"skull=PATH,face=auto"``.
    """
    per = _per_modality(maps.template, list(modalities))
    for m, t in per.items():
        if not (isinstance(t, str) and t in TEMPLATE_CHOICES) and not Path(str(t)).is_file():
            raise HwksError(f"template for {m}: must be one of {TEMPLATE_CHOICES} or the path "
                            f"of a mesh file; {t!r} is neither")
    return per


def check_given_templates(per_modality: dict, options) -> None:
    """Read each template given as a mesh file before any work: an error in it (unreadable,
    fewer vertices than eigenpairs) is the template's, not a manifest row's."""
    for m, t in (per_modality or {}).items():
        if isinstance(t, str) and t in TEMPLATE_CHOICES:
            continue
        try:
            mesh = options.mesh.load(str(t))
        except HwksError as exc:
            raise HwksError(f"--template {t} ({m} template): {exc}") from None
        if mesh.n_vertices <= options.k:
            raise HwksError(f"--template {t} ({m} template): the mesh has {mesh.n_vertices} "
                            f"vertices, fewer than the {options.k} eigenpairs -k asks for: give a "
                            "finer template mesh or a smaller -k")


def _per_modality(template, modalities) -> dict:
    if template is None:
        template = "auto"
    if isinstance(template, str) and "=" in template:
        template = parse_per_modality(template, "template", "CHOICE", "skull=auto,face=mean")
    if isinstance(template, dict):
        unknown = set(template) - set(modalities)
        if unknown:
            raise HwksError(f"template: {sorted(unknown)} not among the manifest's modalities "
                            f"{modalities}")
        return {m: template.get(m, "auto") for m in modalities}
    if not (isinstance(template, str) and template in TEMPLATE_CHOICES) and len(modalities) > 1:
        raise HwksError(f"template {template!r}: one mesh cannot be the template of "
                        f"{' and '.join(modalities)}; give one per modality "
                        "(skull=PATH,face=PATH, or auto for either)")
    return {m: template for m in modalities}


class TemplateMaps:
    """The map planner of a template study (the hooks of :class:`~.tasks.PairwiseMaps`).

    Parameters
    ----------
    template : Mesh
        The modality's template (a subject, a given mesh or the cohort mean).
    template_key : str
        The file hash of the subject that is the template (its own map is the identity),
        or the template's content hash when no subject is.
    options : StudyOptions
        The template's spectrum is solved (or read) with the subjects' options.
    refine : int
        ZoomOut steps on each composed map.
    kind : {"auto", "mean", "given"}
    correspondence : str or Correspondence, optional
        Of the subject <-> template maps (default :data:`TEMPLATE_CORRESPONDENCE`); with
        ``pair_maps="zoomout"`` also the ZoomOut of the pair maps.
    pair_maps : {"composed", "zoomout", "smoother"}
        How a pair map is made from the two subject maps
        (:func:`hwks_lab.correspondence.template.composed_map`).
    """

    name = "template"

    def __init__(self, template, template_key, options, refine=DEFAULT_REFINE, kind="auto",
                 correspondence=None, pair_maps=PAIR_MAPS[0]):
        self.template = template
        self.template_key = template_key
        self.options = options
        self.refine = int(refine)
        self.pair_maps = pair_maps
        self.kind = kind
        self.correspondence = resolve_correspondence(correspondence or TEMPLATE_CORRESPONDENCE)
        #: the key of the cohort's maps (:mod:`.cohort_maps`), None: each subject's own map
        self.cohort = None
        #: file hashes whose map the cohort step could not mend
        self.still_suspect: list = []
        #: file hashes whose map its shape model still fits worst (cohort 'consistent')
        self.poorly_fitted: list = []

    def __repr__(self) -> str:  # enters the pair cache keys
        cohort = "" if self.cohort is None else f", cohort={self.cohort[:16]}"
        pairs = "" if self.pair_maps == PAIR_MAPS[0] else f", pair_maps={self.pair_maps}"
        return (f"TemplateMaps(template={self.template.content_hash()[:16]}, "
                f"correspondence={self.correspondence!r}, refine={self.refine}{cohort}{pairs})")

    @property
    def composed_refine(self) -> int:
        """The refine steps of the composed pair maps (none where the pair maps are ZoomOut
        runs only, ``pair_maps="zoomout"``)."""
        return 0 if self.pair_maps == PAIR_MAPS[1] else self.refine

    def template_spectrum(self, cache):
        """The template's spectrum, solved (or read) once per process."""
        key = (self.template.content_hash(), repr(self.options.key_params()))
        if key not in _PER_PROCESS:
            _PER_PROCESS[key] = self.options.spectrum.compute(
                self.template, cache if cache is not None else False, threads=self.options.threads)
        return _PER_PROCESS[key]

    def prepare_mesh(self, md: MeshData, cache, cohort: bool = True) -> TemplateMeshData:
        """Map the subject to the template (cached) and build its neighbour graph.

        Once the cohort step has run (``self.cohort``), the subject's map is the cohort's,
        read as the cohort step finished it (:func:`.cohort_maps.read_map`); ``cohort=False``:
        its own map (the cohort step's first tasks).
        """
        t0 = time.perf_counter()
        with one_blas_thread():
            if md.key == self.template_key:
                tmap = tp.identity_template_map(md.mesh)
            elif cohort and self.cohort is not None:
                tmap = read_map(cache, self.cohort, md.key)
            else:
                tmap = tp.map_to_template(md.mesh, md.spectrum, self.template,
                                          self.template_spectrum(cache), self.correspondence,
                                          cache if cache is not None else False)
            nb = (neighbour_graph(md.mesh.vertices, N_NEIGHBOURS) if self.composed_refine
                  else None)
        info = {**md.info, "template_map_seconds": time.perf_counter() - t0,
                "template_map_from_cache": bool(tmap.info.get("from_cache", False)),
                "flip_detected": bool(tmap.info.get("flip_detected", False))}
        return TemplateMeshData(md.key, md.mesh, md.spectrum, md.fields, info, tmap, nb)

    def template_neighbours(self):
        """The template's 3D neighbour graph, built once per process."""
        key = ("neighbours", self.template.content_hash())
        if key not in _PER_PROCESS:
            _PER_PROCESS[key] = neighbour_graph(self.template.vertices, N_NEIGHBOURS)
        return _PER_PROCESS[key]

    def pair_map(self, md_i, md_j, cache):
        """The map from row i's mesh to row j's through the template (composed and refined,
        a ZoomOut run from the composed map, or the smoother of the two; canonical order
        inside)."""
        a, b, swapped = canonical(md_i, md_j)
        refine = self.composed_refine
        t0 = time.perf_counter()
        with one_blas_thread():
            pm = tp.composed_map(a.tmap, b.tmap, a.mesh, a.spectrum, b.mesh, b.spectrum,
                                 refine=refine, neighbours=(a.neighbours, b.neighbours)
                                 if refine else None, score=False, pair_maps=self.pair_maps,
                                 zoomout=self.correspondence)
        pm.info["seconds"] = time.perf_counter() - t0
        return pm.reversed() if swapped else pm


# ---------------------------------------------------------------------------------------
# choosing the template (tasks run before the study's own)
# ---------------------------------------------------------------------------------------
def dna_task(path, file_hash, options, cache) -> np.ndarray:
    """One subject's shape-DNA (its spectrum solved or read, and stored in the cache)."""
    md = mesh_task(path, file_hash, options, cache)
    return tp.shape_dna(md.spectrum, md.mesh.area)


def positions_task(path, file_hash, options, cache, planner) -> np.ndarray:
    """One subject's aligned positions on the medoid template (the first round of ``mean``)."""
    md = planner.prepare_mesh(mesh_task(path, file_hash, options, cache), cache)
    return tp.aligned_positions(md.mesh, planner.template, md.tmap)


def _distinct_paths(manifest, modality) -> dict:
    paths = {}
    for h, p in zip(manifest.file_hashes(modality), manifest.meshes[modality]):
        paths.setdefault(h, str(p))
    return paths


def _run(runner, tasks, desc, progress):
    bar = progress_bar(len(tasks), desc, progress)
    out = runner.run(tasks, None if bar is None else (lambda n, v: bar.update(1)))
    if bar is not None and progress is True:
        bar.close()
    return out


def plan_templates(manifest, options, cache, scheduler, workers, progress, template,
                   refine=DEFAULT_REFINE, cohort=None, pair_maps=None) -> tuple[dict, dict]:
    """``({modality: TemplateMaps}, {modality: choice info, "seconds": ...})``.

    ``template``: ``{modality: "auto" | "mean" | path}`` (:func:`check_template_options`);
    ``cohort`` and ``pair_maps``: ``{modality: mode}`` (a modality not named: the default).
    The shape-DNA (and, for ``mean``, first-round map) tasks of every modality run on the
    study's scheduler; only a few numbers per subject (and, for ``mean``, its positions on
    the medoid) come back.
    """
    import dask  # heavy (and its scheduler): loaded only when a study plans its tasks

    cohort = cohort or {}
    pairs = {m: (pair_maps or {}).get(m, PAIR_MAPS[0]) for m in manifest.modalities}
    for m, mode in cohort.items():
        if mode == "consistent":
            check_consistent(m, len(_distinct_paths(manifest, m)))
    chosen = [m for m in manifest.modalities if template[m] in ("auto", "mean")]
    paths = {m: _distinct_paths(manifest, m) for m in chosen}
    planners, info = {}, {}
    t0 = time.perf_counter()
    for m in manifest.modalities:
        if m not in chosen:
            mesh_t = options.mesh.load(str(template[m]))
            planners[m] = TemplateMaps(mesh_t, mesh_t.content_hash(), options, refine, "given",
                                       pair_maps=pairs[m])
            info[m] = {"kind": "given", "path": str(template[m])}
    with open_scheduler(scheduler, workers) as runner:
        tasks = {(m, h): dask.delayed(dna_task, pure=False)(
                    p, h, options, cache, dask_key_name=f"dna-{m}-{h[:16]}")
                 for m in paths for h, p in paths[m].items()}
        dna = _run(runner, tasks, "study: spectra for the template", progress)
        for m in chosen:
            hashes = list(paths[m])
            choice = tp.choose_from_dna([dna[(m, h)] for h in hashes], hashes)
            h_t = hashes[choice.index]
            planners[m] = TemplateMaps(options.mesh.load(paths[m][h_t]), h_t, options, refine,
                                       pair_maps=pairs[m])
            label = manifest.labels[manifest.file_hashes(m).index(h_t)]
            info[m] = {"kind": "auto", "criterion": choice.criterion, "row": label,
                       "file": paths[m][h_t]}
        mean = {m: paths[m] for m in chosen if template[m] == "mean"}
        if mean:
            _mean_round(runner, mean, planners, options, cache, progress)
            for m in mean:
                info[m]["kind"] = "mean"
        for m in manifest.modalities:
            if cohort.get(m, "none") != "none":
                hashes = _distinct_paths(manifest, m)
                labels = {}
                for h, label in zip(manifest.file_hashes(m), manifest.labels):
                    labels.setdefault(h, label)
                info[m]["cohort_maps"] = run_cohort(
                    runner, lambda r, t, d: _run(r, t, d, progress), hashes, planners[m],
                    options, cache, cohort[m], labels)
    for m, p in planners.items():
        info[m].update(vertices=int(p.template.n_vertices), refine=p.composed_refine,
                       pair_maps=p.pair_maps, correspondence=repr(p.correspondence))
    info["seconds"] = time.perf_counter() - t0
    return planners, info


def _mean_round(runner, paths, planners, options, cache, progress):
    """Replace each modality's medoid template by the mean of the subjects mapped onto it
    (:func:`hwks_lab.correspondence.template.mean_shape`, from task results)."""
    import dask  # heavy (and its scheduler): loaded only when a study plans its tasks

    tasks = {(m, h): dask.delayed(positions_task, pure=False)(
                p, h, options, cache, planners[m], dask_key_name=f"meanpos-{m}-{h[:16]}")
             for m in paths for h, p in paths[m].items()}
    pos = _run(runner, tasks, "study: first round of maps (mean template)", progress)
    for m in paths:
        planner = planners[m]
        total = sum(pos[(m, h)] for h in paths[m])
        t = planner.template
        mean = Mesh(total / len(paths[m]), t.faces, name=f"mean-on-{t.name}")
        planners[m] = TemplateMaps(mean, mean.content_hash(), options, planner.refine, "mean",
                                   pair_maps=planner.pair_maps)


# ---------------------------------------------------------------------------------------
# cohort fields: one task per distinct file, results written by the client
# ---------------------------------------------------------------------------------------
def subject_fields(md: TemplateMeshData, descriptors: dict, template, units=False,
                   weighted=False) -> dict:
    """Every descriptor field on the template vertices, and the aligned positions.

    ``units``: also each field's unit vector of the template-space distance
    (:func:`hwks_lab.studies.template_space.unit_field`, under ``"units"``).
    """
    out, unit = {}, {}
    with one_blas_thread():
        for name, plugin in descriptors.items():
            values = md.fields.get(name)
            if values is None:
                values = descriptor_field(plugin, md.spectrum, md.mesh)
            out[name] = tp.pull_back(values, md.tmap)
            if units:
                unit[name] = unit_field(values, md.tmap, md.spectrum.mass if weighted else None,
                                        md.mesh.name)
        positions = tp.aligned_positions(md.mesh, template, md.tmap)
    return {"fields": out, "positions": positions, "flip_detected": md.info["flip_detected"],
            "map_residual": tp.map_residual(positions, template),
            "units": unit, "motion": tp.template_motion(md.mesh, template, md.tmap),  # issue 25
            "template_map_seconds": md.info["template_map_seconds"],
            "template_map_from_cache": md.info["template_map_from_cache"]}


def add_field_tasks(plan, manifest, cache) -> None:
    """A fields task for every distinct file of ``plan`` (reusing its mesh tasks)."""
    import dask  # heavy (and its scheduler): loaded only when a study plans its tasks

    missing = [h for h in plan.uniq if h not in plan.meshes]
    meshes = {**plan.meshes, **mesh_delayeds(manifest, plan.modality, missing, plan.options,
                                             cache, plan.descriptors, plan.maps)}
    for h in plan.uniq:
        plan.delayeds[(plan.modality, "fields", h)] = dask.delayed(subject_fields, pure=False)(
            meshes[h], plan.descriptors, plan.maps.template, not plan.pairs, plan.weighted,
            dask_key_name=f"fields-{plan.modality}-{h[:16]}")


def collect_fields(plan, results, labels=None) -> dict:
    """``{"fields": {name: array}, "positions": array, ...}`` in the rows' order.

    ``suspect_maps`` lists the distinct files whose template map fits far worse than the
    cohort's (:func:`hwks_lab.correspondence.template.suspect_maps`), each with the first
    row (of ``labels``, the manifest's) that uses it, its residual and its ratio to the median.
    """
    per = [results[(plan.modality, "fields", plan.uniq[u])] for u in plan.row_of]
    fields = {}
    for name in plan.descriptors:
        stack = np.stack([r["fields"][name] for r in per])
        fields[name] = stack[..., 0] if stack.ndim == 3 and stack.shape[2] == 1 else stack
    distinct = [results[(plan.modality, "fields", h)] for h in plan.uniq]
    residuals = np.array([r["map_residual"] for r in distinct])
    labels = list(labels) if labels is not None else [str(i) for i in range(len(plan.row_of))]
    first_row = {u: labels[i] for i, u in reversed(list(enumerate(plan.row_of)))}
    median = tp.median_residual(residuals)
    suspects = [{"row": first_row[int(u)], "residual": float(residuals[u]),
                 "ratio": float(residuals[u] / median)} for u in tp.suspect_maps(residuals)]
    return {"template": plan.maps.template, "fields": fields,
            "map_residual_median": median, "suspect_maps": suspects,
            "positions": np.stack([r["positions"] for r in per]),
            "motions": np.stack([r["motion"] for r in per]),  # issue 25: fields/motion_*.npy
            "flips": int(sum(r["flip_detected"] for r in distinct)),
            "template_map_seconds": float(sum(r["template_map_seconds"] for r in distinct)),
            "template_maps_from_cache": int(sum(r["template_map_from_cache"] for r in distinct))}


def warn_suspect_maps(modality: str, suspects: list) -> None:
    """A warning naming the rows whose template map looks wrong (see :func:`collect_fields`);
    the study goes on, and ``study.json`` lists them under ``params.template``."""
    if not suspects:
        return
    rows = ", ".join(f"{s['row']} ({s['ratio']:.1f}x)" for s in suspects)
    warnings.warn(
        f"{modality}: the template maps of {len(suspects)} file(s) fit the template more than "
        f"{tp.SUSPECT_FACTOR:g} times worse than the cohort's median map (after a similarity fit): "
        f"{rows}. Such a map is likely wrong (matched points from elsewhere on the mesh), and "
        f"so are these rows' similarities and cohort fields: look at them (fields/"
        f"{modality}_positions.npy), clean the meshes, or give a template (--template PATH).",
        stacklevel=2)
