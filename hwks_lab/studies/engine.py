"""The study pipeline as tasks: spectra (O(N)) and pair comparisons (O(N^2)) on Dask.

Two layers:

- :func:`prepare_modality` computes, for one modality of a manifest, every mesh's spectrum and
  the two-way point maps of every pair; :func:`similarity_matrix` then only computes the
  descriptor fields (once per mesh) and the field distances. A parameter sweep (``tune``)
  prepares once and calls :func:`similarity_matrix` per setting.
- :func:`plan_modality` is what ``run_study`` uses: it looks every pair result of every
  descriptor up in the shared cache and makes tasks for the missing pairs only (and for the
  meshes they need); each pair task gets the pair's map once from the study's map planner
  (:class:`~hwks_lab.studies.tasks.PairwiseMaps` today), compares every descriptor over it,
  writes each result into the cache and returns floats, so that only numbers travel back and
  an interrupted study resumes from the cache.

Where tasks run is :mod:`hwks_lab.studies.scheduling`; the task functions and their options
are :mod:`hwks_lab.studies.tasks`; the pair comparison itself is
:func:`hwks_lab.measure.compare_pair`. Every pair computation runs with one BLAS thread and
every solve with the same thread count on every scheduler, so the Dask runs are identical
to the serial run, bit for bit.

Identical mesh files (a skull repeated over a subject's expression rows) are read, solved and
compared once; two rows with the same mesh have distance exactly 0.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import descriptors
from .._threads import solve_threads
from ..correspondence.options import MapOptions
from ..errors import HwksError
from ..manifest import read_manifest
from ..measure import PairSide, compare_pair, d_cosine, descriptor_field, identity_map
from ..mesh.options import MeshOptions
from ..spectral.options import SpectrumOptions
from . import blocks
from .guards import located_mesh_task
from .options import SERIAL
from .scheduling import (SCHEDULERS, Runner, one_blas_thread, open_scheduler,  # noqa: F401
                         progress_bar, worker_count)
from .tasks import (PAIR_NAMESPACE, PAIR_VERSION, MeshData, PairwiseMaps,  # noqa: F401
                    StudyOptions, WriteOnlyCache, cached_pair, mesh_summary, mesh_task,
                    pair_key, pair_task, readable, resolve_cache, resolve_correspondence,
                    study_options)


# ---------------------------------------------------------------------------------------
# layer 1: prepare a modality, then matrices for any descriptor
# ---------------------------------------------------------------------------------------
@dataclass
class Prepared:
    """Spectra and two-way point maps of every pair of one modality of a manifest.

    Attributes
    ----------
    modality : str
    labels, subjects : list of str, one per manifest row
    meshes, spectra : lists, one per manifest row (rows with the same file share objects)
    maps : dict
        ``(i, j) -> PointMap`` for every ``i < j``; ``p2p_ab`` goes from row i to row j.
    info : dict
        Cache use and timings.
    rows : list of MeshData, one per manifest row
    """

    modality: str
    labels: list
    subjects: list
    meshes: list
    spectra: list
    maps: dict
    options: StudyOptions
    correspondence: object
    info: dict = field(default_factory=dict)
    rows: list = field(default_factory=list, repr=False)


def unique_rows(hashes: list[str]) -> tuple[list[str], list[int]]:
    """Distinct file hashes in first-seen order, and each row's index into them."""
    uniq: dict[str, int] = {}
    for h in hashes:
        uniq.setdefault(h, len(uniq))
    return list(uniq), [uniq[h] for h in hashes]


def mesh_delayeds(manifest, modality, uniq, options, cache, descriptors=None, maps=None):
    """``{file hash: Delayed MeshData}`` for the distinct files ``uniq`` of one modality."""
    import dask  # heavy: loaded when the tasks are made

    paths, where = {}, {}
    for i, (h, p) in enumerate(zip(manifest.file_hashes(modality), manifest.meshes[modality])):
        if h not in paths:
            paths[h], where[h] = p, manifest.where(i, modality)
    return {h: dask.delayed(located_mesh_task, pure=False)(
                where[h], str(paths[h]), h, options, cache, descriptors, maps,
                dask_key_name=f"mesh-{modality}-{h[:16]}")
            for h in uniq}


def prepare_modality(manifest, modality: str, *, mesh=None, spectrum=None, maps=None,
                     run=None) -> Prepared:
    """Spectra and two-way maps of every pair of one modality (the expensive, reusable part).

    Parameters
    ----------
    manifest : Manifest or path
    modality : {"skull", "face"}
    mesh, spectrum : MeshOptions, SpectrumOptions, optional
    maps : MapOptions, optional
        The correspondence of the pair maps (a correspondence plugin: pairwise maps only).
    run : RunOptions, optional
        Scheduler (default :data:`hwks_lab.studies.options.SERIAL`: in this process),
        workers, cache (False: none),
        resume, progress and threads (default: the study policy, ``max(1, cores //
        workers)``).

    Returns
    -------
    Prepared
    """
    import dask  # heavy: loaded when the tasks are made

    maps, run = maps or MapOptions(), run or SERIAL
    if maps.planner != "pairwise":
        raise HwksError(f"prepare_modality maps each pair by a correspondence plugin; "
                        f"{maps.correspondence!r} is a map planner of studies (run_study)")
    manifest = manifest if hasattr(manifest, "meshes") else read_manifest(manifest)
    if modality not in manifest.meshes:
        raise HwksError(f"{manifest.path}: the manifest has no {modality!r} column")
    n_threads = solve_threads(run.threads, worker_count(run.scheduler, run.workers))
    options = StudyOptions(mesh or MeshOptions(), spectrum or SpectrumOptions(), n_threads)
    store = resolve_cache(run.cache, run.resume)
    maps = PairwiseMaps(maps.plugin())
    uniq, row_of = unique_rows(manifest.file_hashes(modality))
    meshes = mesh_delayeds(manifest, modality, uniq, options, store, maps=maps)
    pairs = {}
    for u in range(len(uniq)):
        for v in range(u + 1, len(uniq)):
            pairs[(u, v)] = dask.delayed(maps.pair_map, pure=False)(
                meshes[uniq[u]], meshes[uniq[v]], store,
                dask_key_name=f"map-{modality}-{uniq[u][:12]}-{uniq[v][:12]}")
    bar = progress_bar(len(meshes) + len(pairs), f"{modality} spectra and maps", run.progress)
    t0 = time.perf_counter()
    with open_scheduler(run.scheduler, run.workers) as runner:
        out = runner.run({**{("mesh", h): d for h, d in meshes.items()},
                          **{("map", u, v): d for (u, v), d in pairs.items()}},
                         progress=None if bar is None else (lambda name, value: bar.update(1)))
    if bar is not None and run.progress is True:
        bar.close()
    data = [out[("mesh", h)] for h in uniq]
    maps_by_row = _row_maps(len(manifest), row_of, data, out)
    rows = [data[u] for u in row_of]
    info = {"spectra_from_cache": sum(d.info["spectrum_from_cache"] for d in data),
            "spectra_computed": sum(not d.info["spectrum_from_cache"] for d in data),
            "maps_from_cache": sum(bool(out[("map",) + p].info.get("from_cache")) for p in pairs),
            "maps_computed": sum(not out[("map",) + p].info.get("from_cache") for p in pairs),
            "seconds": time.perf_counter() - t0, "scheduler": str(run.scheduler),
            "threads_per_solve": n_threads}
    return Prepared(modality, list(manifest.labels), list(manifest.subjects),
                    [d.mesh for d in rows], [d.spectrum for d in rows], maps_by_row, options,
                    maps.correspondence, info, rows)


def _row_maps(n, row_of, data, out) -> dict:
    """``(i, j) -> PointMap`` from row i to row j, for every pair of manifest rows."""
    maps = {}
    for i in range(n):
        for j in range(i + 1, n):
            u, v = row_of[i], row_of[j]
            if u == v:
                maps[(i, j)] = identity_map(data[u].mesh, data[u].mesh)
            else:
                pm = out[("map", min(u, v), max(u, v))]
                maps[(i, j)] = pm if u < v else pm.reversed()
    return maps


def similarity_matrix(prepared: Prepared, descriptor_plugin, weighted: bool = False):
    """The similarity matrix ``D_cosine`` of one descriptor over a prepared modality.

    Computes only the descriptor fields (once per distinct mesh) and the field distances
    (:func:`hwks_lab.measure.compare_pair` over the prepared maps), so that a parameter sweep
    reuses the spectra and the maps.

    Returns
    -------
    pandas.DataFrame
        Square, labels as index and columns, symmetric, diagonal exactly 1.
    """
    import pandas as pd  # heavy: loaded when the first matrix is made

    plugin = descriptors.for_modality(descriptor_plugin, prepared.modality)
    sides: dict[int, PairSide] = {}
    with one_blas_thread():
        for md in prepared.rows:
            if id(md) not in sides:
                sides[id(md)] = PairSide(md.mesh, md.spectrum,
                                         {"F": descriptor_field(plugin, md.spectrum, md.mesh)})
    n = len(prepared.labels)
    S = np.eye(n)
    with one_blas_thread():  # once around the loop: entering it costs milliseconds
        for (i, j), pm in prepared.maps.items():
            mi, mj = prepared.rows[i], prepared.rows[j]
            if mi is mj:
                continue  # the same mesh: distance 0, similarity exactly 1
            d = compare_pair(sides[id(mi)], sides[id(mj)], weighted=weighted,
                             pair_map=pm).distances["F"][0]
            S[i, j] = S[j, i] = d_cosine(d)
    return pd.DataFrame(S, index=pd.Index(prepared.labels, name=prepared.modality),
                        columns=list(prepared.labels))


# ---------------------------------------------------------------------------------------
# layer 2: a study's pair results, computed in the workers and cached
# ---------------------------------------------------------------------------------------
@dataclass
class ModalityPlan:
    """The tasks of one modality of a study, and what the cache already holds.

    ``descriptors`` maps each descriptor's name to its plugin (one or several per study);
    ``cached[(u, v)][name] = (d, d_uv, d_vu)`` for the pair results read from the cache.
    """

    modality: str
    options: StudyOptions
    descriptors: dict
    maps: object                 # the map planner
    weighted: bool
    hashes: list                 # per row
    uniq: list                   # distinct file hashes
    row_of: list                 # per row: index into uniq
    cached: dict = field(default_factory=dict)
    delayeds: dict = field(default_factory=dict)    # task name -> Delayed
    n_pairs: int = 0
    meshes: dict = field(default_factory=dict)      # file hash -> Delayed MeshData (needed ones)
    block: int = 1                                  # rows of a pair tile
    width: int = 1                                  # columns of a pair tile
    weights: dict = field(default_factory=dict)     # task name -> pairs it computes
    pairs: bool = True                              # False: no pair tasks (template space)

    @property
    def correspondence(self):
        return getattr(self.maps, "correspondence", self.maps)


def plan_modality(manifest, modality, descriptors, options: StudyOptions, correspondence, cache,
                  weighted=False, maps=None, block=None, workers=None,
                  pairs: bool = True) -> ModalityPlan:
    """Look up every pair result in the cache; build tasks for the missing ones only.

    ``descriptors``: one plugin or ``{name: plugin}``. A mesh is read and solved only when
    one of its pairs is missing, so that a finished study re-run from the cache reads
    nothing but the pair results. The missing pairs run as tiles of ``block`` rows by
    ``block`` columns (default: :func:`~hwks_lab.studies.blocks.block_size` rows and
    :func:`~hwks_lab.studies.blocks.block_width` columns for the distinct files and
    ``workers``), one task each (:func:`~hwks_lab.studies.blocks.block_task`),
    which reads its meshes' results back from the cache; a pair computes only the
    descriptors it misses. ``pairs=False`` (a template-space distance) plans no pair at all.
    """
    import dask  # heavy: loaded when the tasks are made

    if not isinstance(descriptors, dict):
        descriptors = {descriptors.name: descriptors}
    maps = maps or PairwiseMaps(correspondence)
    hashes = manifest.file_hashes(modality)
    uniq, row_of = unique_rows(hashes)
    plan = ModalityPlan(modality, options, dict(descriptors), maps, weighted, hashes, uniq,
                        row_of)
    plan.pairs = pairs
    missing = {}  # (u, v) -> {name: key}
    for u in range(len(uniq) if pairs else 0):
        for v in range(u + 1, len(uniq)):
            for name, plugin in descriptors.items():
                key = pair_key(uniq[u], uniq[v], options, maps, plugin, weighted)
                hit = cached_pair(cache, key, uniq[u], uniq[v])
                if hit is None:
                    missing.setdefault((u, v), {})[name] = key
                else:
                    plan.cached.setdefault((u, v), {})[name] = hit
    plan.n_pairs = len(uniq) * (len(uniq) - 1) // 2
    needed = sorted({u for u, _ in missing} | {v for _, v in missing})
    wanted = {n: descriptors[n] for n in descriptors
              if any(n in keys for keys in missing.values())}
    meshes = mesh_delayeds(manifest, modality, [uniq[u] for u in needed], options, cache,
                           wanted, maps)
    plan.meshes = meshes
    for h, d in meshes.items():
        plan.delayeds[(modality, "mesh", h)] = dask.delayed(mesh_summary, pure=False)(
            d, dask_key_name=f"summary-{modality}-{h[:16]}")
    n_workers = worker_count("serial", workers)
    plan.block = block or blocks.block_size(len(uniq), n_workers)
    plan.width = block or blocks.block_width(len(uniq), n_workers, plan.block)
    sources = _sources(manifest, modality, uniq)
    reader = readable(cache) if cache is not None else None
    for (I, J), tile in blocks.tiles(missing, plan.block, plan.width).items():
        rows = {u for u, _ in tile} | {v for _, v in tile}
        first = next(iter(next(iter(tile.values())).values()))
        name = (modality, "block", I, J)
        plan.delayeds[name] = dask.delayed(blocks.block_task, pure=False)(
            {u: sources[u] for u in sorted(rows)}, tile, options, cache, reader, wanted, maps,
            weighted, [plan.delayeds[(modality, "mesh", uniq[u])] for u in sorted(rows)],
            dask_key_name=f"block-{modality}-{I}-{J}-{first[:16]}")
        plan.weights[name] = len(tile)
    return plan


def _sources(manifest, modality, uniq) -> list:
    """``[(where, path, hash)]`` per distinct file: what a tile needs to read a mesh again."""
    first = {}
    for i, h in enumerate(manifest.file_hashes(modality)):
        first.setdefault(h, i)
    return [(manifest.where(first[h], modality), str(manifest.meshes[modality][first[h]]), h)
            for h in uniq]


def pair_results(plan, results):
    """``((u, v), pair result)`` for every pair a task of ``plan`` computed."""
    for name, value in results.items():
        if name[0] == plan.modality and name[1] == "block":
            yield from value["pairs"].items()
