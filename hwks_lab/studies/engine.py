"""The study pipeline as tasks: spectra (O(N)) and pair comparisons (O(N^2)) on Dask.

Two layers:

- :func:`prepare_modality` computes, for one modality of a manifest, every mesh's spectrum and
  the two-way point maps of every pair; :func:`similarity_matrix` then only computes the
  descriptor fields (once per mesh) and the field distances. A parameter sweep (``tune``)
  prepares once and calls :func:`similarity_matrix` per setting.
- :func:`plan_modality` is what ``run_study`` uses: it looks every pair result up in the
  shared cache and makes tasks for the missing pairs only (and for the meshes they need);
  each pair task computes (or reads) the point map and the distance in the worker, writes
  the pair result into the cache and returns three floats, so that only numbers travel back
  and an interrupted study resumes from the cache.

Schedulers (:func:`open_scheduler`): ``"serial"`` (in this process, in order), ``"threads"``
(Dask's threaded scheduler), ``"processes"`` (a ``dask.distributed.LocalCluster`` of single-
threaded worker processes, the default of ``hwks-lab study``), an address ``"tcp://HOST:PORT"``
of a running Dask scheduler (its workers must see the same cache folder), or a
``distributed.Client``. Every task runs with one BLAS thread, so results do not depend on
where a task ran: the Dask runs are identical to the serial run, bit for bit.

Identical mesh files (a skull repeated over a subject's expression rows) are read, solved and
compared once; two rows with the same mesh have distance exactly 0.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np

from ..cache import ArrayCache, make_key, resolve
from ..errors import HwksError

#: bumped when a change alters pair results, so that old cache entries are not reused
PAIR_VERSION = 1
PAIR_NAMESPACE = "pairs"
SCHEDULERS = ("serial", "threads", "processes")


# ---------------------------------------------------------------------------------------
# options shared by every task of one modality
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MeshOptions:
    """How a mesh file becomes a spectrum (the parameters that enter every cache key)."""

    k: int = 300
    laplacian: str = "cotangent"
    mass: str = "barycentric"
    solver: str = "auto"
    cleanup: bool = True
    components: str = "largest"
    normalize_area: bool = False

    def key_params(self) -> dict:
        from ..spectral import CACHE_VERSION

        return {"k": self.k, "laplacian": self.laplacian, "mass": self.mass,
                "cleanup": self.cleanup, "components": self.components,
                "normalize_area": self.normalize_area, "spectrum_version": CACHE_VERSION}


class WriteOnlyCache(ArrayCache):
    """A cache that never returns an entry but still stores new ones (``resume=False``)."""

    def get(self, namespace, key, expect=None):
        self.misses += 1
        return None


def resolve_cache(cache, resume: bool = True):
    store = resolve(cache)
    if store is not None:
        store.clean_partials()  # temporary files of writers killed an hour ago or more
    if store is not None and not resume:
        store = WriteOnlyCache(store.root)
    return store


def resolve_correspondence(correspondence, **params):
    """A correspondence plugin, or the string ``"identity"``."""
    if isinstance(correspondence, str) and correspondence == "identity":
        return "identity"
    from .. import correspondence as corr

    return corr.get(correspondence, **params)


@contextlib.contextmanager
def one_blas_thread():
    # a dot product's rounding depends on how BLAS splits it over threads: one thread
    # everywhere makes a task's result the same in every process
    from .._threads import blas_threads

    with blas_threads(1):
        yield


# ---------------------------------------------------------------------------------------
# task functions (plain functions of picklable arguments)
# ---------------------------------------------------------------------------------------
@dataclass
class MeshData:
    """What a mesh task hands to the pair tasks that need it."""

    key: str                    # sha256 of the file's bytes
    mesh: object                # Mesh
    spectrum: object            # Spectrum
    field: np.ndarray | None    # (n, d) descriptor values, when a descriptor was given
    info: dict = field(default_factory=dict)


def mesh_task(path, file_hash, options: MeshOptions, cache, descriptor=None) -> MeshData:
    """Read one mesh, solve (or read) its spectrum, and compute its descriptor field."""
    from ..mesh import load_mesh
    from ..spectral import compute_spectrum

    t0 = time.perf_counter()
    with one_blas_thread():
        mesh = load_mesh(path, cleanup=options.cleanup, components=options.components,
                         normalize_area=options.normalize_area)
        spec = compute_spectrum(mesh, options.k, laplacian_type=options.laplacian,
                                mass=options.mass, solver=options.solver,
                                cache=cache if cache is not None else False)
        F = None if descriptor is None else _field(descriptor, spec, mesh)
    info = {"spectrum_from_cache": bool(spec.info.get("from_cache", False)),
            "seconds": time.perf_counter() - t0, "n_vertices": mesh.n_vertices}
    return MeshData(file_hash, mesh, spec, F, info)


def mesh_summary(md: MeshData) -> dict:
    """The small part of a mesh task's result that travels back to the client."""
    return {"key": md.key, **md.info}


def _field(descriptor, spectrum, mesh) -> np.ndarray:
    F = np.asarray(descriptor.compute(spectrum), dtype=np.float64)
    F = F[:, None] if F.ndim == 1 else F
    if len(F) != mesh.n_vertices:
        raise HwksError(f"{mesh.name}: descriptor {descriptor!r} returned {len(F)} values for "
                        f"{mesh.n_vertices} vertices")
    return F


def canonical(md_i: MeshData, md_j: MeshData) -> tuple[MeshData, MeshData, bool]:
    """The pair in the order of the meshes' content hashes (as ``measure.similarity``)."""
    swapped = md_i.mesh.content_hash() > md_j.mesh.content_hash()
    return (md_j, md_i, True) if swapped else (md_i, md_j, False)


def pair_map(md_a: MeshData, md_b: MeshData, correspondence, cache):
    from ..measure import point_map

    return point_map(md_a.mesh, md_a.spectrum, md_b.mesh, md_b.spectrum, correspondence,
                     cache=cache if cache is not None else False)


def pair_distance(F_a, F_b, pm, md_a: MeshData, md_b: MeshData, weighted: bool):
    """``(d, d_ab, d_ba)``: the symmetrised cosine distance (SPEC section 5) of one pair."""
    from ..measure import field_distance

    with one_blas_thread():
        return field_distance(F_a, F_b, pm.p2p_ab, pm.p2p_ba,
                              md_a.spectrum.mass if weighted else None,
                              md_b.spectrum.mass if weighted else None,
                              names=(md_a.mesh.name, md_b.mesh.name))


def pair_task(md_i: MeshData, md_j: MeshData, pair_key: str, correspondence, cache,
              weighted: bool) -> dict:
    """Map, compare and store one pair; returns its distances and where they came from.

    The stored distances are ``(d, d_lo_hi, d_hi_lo)`` with the files in the order of their
    hashes, so that a cached result reads back the right way round whatever order a later
    manifest lists the two rows in.
    """
    t0 = time.perf_counter()
    a, b, swapped = canonical(md_i, md_j)
    with one_blas_thread():
        pm = pair_map(a, b, correspondence, cache)
    d, d_ab, d_ba = pair_distance(a.field, b.field, pm, a, b, weighted)
    d_ij, d_ji = (d_ba, d_ab) if swapped else (d_ab, d_ba)
    seconds = time.perf_counter() - t0
    if cache is not None:
        lo_first = md_i.key <= md_j.key
        stored = [d, d_ij, d_ji] if lo_first else [d, d_ji, d_ij]
        cache.put(PAIR_NAMESPACE, pair_key, {"distances": np.array(stored)},
                  {"map_seconds": pm.info.get("seconds"), "seconds": seconds,
                   **_pair_inputs(md_i.key, md_j.key)})
    return {"distances": (d, d_ij, d_ji), "map_from_cache": bool(pm.info.get("from_cache", False)),
            "seconds": seconds}


def pair_key(hash_i: str, hash_j: str, options: MeshOptions, correspondence, descriptor,
             weighted: bool) -> str:
    """Cache key of one pair result: both files' contents (in sorted order) and every parameter."""
    lo, hi = sorted((hash_i, hash_j))
    return make_key("study-pair", lo, hi, options.key_params(), repr(correspondence),
                    repr(descriptor), bool(weighted), PAIR_VERSION)


def _pair_inputs(hash_i: str, hash_j: str) -> dict:
    """The files a pair entry was computed from, stored in it and checked when it is read."""
    lo, hi = sorted((hash_i, hash_j))
    return {"file_lo": lo, "file_hi": hi}


def cached_pair(cache, key: str, hash_i: str, hash_j: str):
    """``(d, d_ij, d_ji)`` from the cache, oriented from file i to file j, or None."""
    if cache is None:
        return None
    hit = cache.get(PAIR_NAMESPACE, key, expect=_pair_inputs(hash_i, hash_j))
    if hit is None:
        return None
    d, d_lo_hi, d_hi_lo = (float(x) for x in hit[0]["distances"])
    return (d, d_lo_hi, d_hi_lo) if hash_i <= hash_j else (d, d_hi_lo, d_lo_hi)


# ---------------------------------------------------------------------------------------
# schedulers
# ---------------------------------------------------------------------------------------
class Runner:
    """Runs a dict of named ``dask.delayed`` objects and returns their results by name."""

    def __init__(self, kind: str, client=None, workers: int | None = None, owns=False):
        self.kind = kind
        self.client = client
        self.workers = workers
        self._owns = owns

    def describe(self) -> str:
        if self.client is None:
            return self.kind if self.kind == "serial" else f"{self.kind} ({self.workers or 'all'} cores)"
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"{self.kind} ({n} workers at {self.client.scheduler.address})"

    def run(self, delayeds: dict, progress=None) -> dict:
        """Compute every value of ``delayeds``; ``progress`` is called once per finished one."""
        if not delayeds:
            return {}
        names = list(delayeds)
        if self.client is not None:
            return self._run_distributed(names, delayeds, progress)
        import dask
        from dask.callbacks import Callback

        wanted = {d.key: name for name, d in delayeds.items()}

        class _Tick(Callback):
            def _posttask(self, key, result, dsk, state, id):  # noqa: A002 - dask's name
                if progress is not None and key in wanted:
                    progress(wanted[key], result)

        sched = "sync" if self.kind == "serial" else "threads"
        kwargs = {} if self.workers is None or sched == "sync" else {"num_workers": self.workers}
        # the BLAS limit is process-wide: set it once here, so that one thread leaving its
        # task cannot lift it while another thread's task is still computing
        with one_blas_thread(), _Tick():
            values = dask.compute(*[delayeds[n] for n in names], scheduler=sched, **kwargs)
        return dict(zip(names, values))

    def _run_distributed(self, names, delayeds, progress):
        from distributed import as_completed

        futures = self.client.compute([delayeds[n] for n in names])
        by_key = {f.key: n for f, n in zip(futures, names)}
        out = {}
        try:
            for fut in as_completed(futures):
                value = fut.result()  # re-raises a task's own exception
                out[by_key[fut.key]] = value
                if progress is not None:
                    progress(by_key[fut.key], value)
                fut.release()
        except BaseException:
            self.client.cancel(futures)
            raise
        return out

    def close(self):
        if self._owns and self.client is not None:
            cluster = self.client.cluster
            self.client.close()
            if cluster is not None:
                cluster.close()


def check_workers(workers) -> None:
    """``workers`` must be None (every core) or a positive integer."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise HwksError(f"--workers must be a positive number of workers, got {workers!r} "
                        "(leave it out to use every core)")


@contextlib.contextmanager
def open_scheduler(scheduler="serial", workers: int | None = None):
    """A :class:`Runner` for ``"serial"``, ``"threads"``, ``"processes"``, an address or a Client.

    ``workers``: threads or worker processes (default: every core of this machine).
    """
    check_workers(workers)
    if isinstance(scheduler, Runner):
        yield scheduler
        return
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - distributed is a dependency
        Client = None
    if Client is not None and isinstance(scheduler, Client):
        yield Runner("cluster", client=scheduler)
        return
    if scheduler in (None, "serial", "sync"):
        yield Runner("serial")
        return
    if scheduler == "threads":
        yield Runner("threads", workers=workers)
        return
    if scheduler == "processes":
        import os
        import warnings

        from distributed import LocalCluster

        import shutil
        import tempfile

        n = workers or os.cpu_count() or 1
        # worker scratch (dask-scratch-space) in a folder of this run, removed at the end
        scratch = tempfile.mkdtemp(prefix="hwks-lab-dask-")
        try:
            import dask

            with warnings.catch_warnings(), dask.config.set({"temporary-directory": scratch}):
                warnings.simplefilter("ignore")  # distributed's start-up chatter
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None,
                                       local_directory=scratch)
                client = Client(cluster)
            runner = Runner("processes", client=client, workers=n, owns=True)
            try:
                yield runner
            finally:
                runner.close()
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        return
    if isinstance(scheduler, str) and "://" in scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise HwksError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        runner = Runner("cluster", client=client, owns=False)
        try:
            yield runner
        finally:
            client.close()
        return
    raise HwksError(f"unknown scheduler {scheduler!r}: use serial, threads, processes or the "
                    "address of a Dask scheduler (tcp://HOST:PORT)")


def _bar(total: int, desc: str, progress):
    """A tqdm bar (or None); ``progress`` may be True/False or a tqdm-like object."""
    if progress is False or progress is None or total == 0:
        return None
    if progress is True:
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit="task", leave=True)
    return progress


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
    """

    modality: str
    labels: list
    subjects: list
    meshes: list
    spectra: list
    maps: dict
    options: MeshOptions
    correspondence: object
    info: dict = field(default_factory=dict)
    _data: list = field(default_factory=list, repr=False)  # MeshData per row


def unique_rows(hashes: list[str]) -> tuple[list[str], list[int]]:
    """Distinct file hashes in first-seen order, and each row's index into them."""
    uniq: dict[str, int] = {}
    for h in hashes:
        uniq.setdefault(h, len(uniq))
    return list(uniq), [uniq[h] for h in hashes]


def _mesh_delayeds(manifest, modality, uniq, options, cache, descriptor=None):
    import dask

    paths = {}
    for h, p in zip(manifest.file_hashes(modality), manifest.meshes[modality]):
        paths.setdefault(h, p)
    return {h: dask.delayed(mesh_task, pure=False)(
                str(paths[h]), h, options, cache, descriptor,
                dask_key_name=f"mesh-{modality}-{h[:16]}")
            for h in uniq}


def prepare_modality(manifest, modality: str, k: int = 300, correspondence="zoomout",
                     scheduler="serial", cache="default", progress=True, workers=None,
                     resume: bool = True, **mesh_options) -> Prepared:
    """Spectra and two-way maps of every pair of one modality (the expensive, reusable part).

    Parameters
    ----------
    manifest : Manifest or path
    modality : {"skull", "face"}
    k : int
        Eigenpairs per mesh.
    correspondence : str, Correspondence or "identity"
    scheduler : "serial", "threads", "processes", "tcp://HOST:PORT", a Client or a Runner
    cache : "default", path, ArrayCache or False
    progress : bool or tqdm-like
    mesh_options : laplacian, mass, solver, cleanup, components, normalize_area

    Returns
    -------
    Prepared
    """
    import dask

    from .manifest import read_manifest

    manifest = manifest if hasattr(manifest, "meshes") else read_manifest(manifest)
    if modality not in manifest.meshes:
        raise HwksError(f"{manifest.path}: the manifest has no {modality!r} column")
    options = MeshOptions(k=int(k), **mesh_options)
    store = resolve_cache(cache, resume)
    corr = resolve_correspondence(correspondence)
    uniq, row_of = unique_rows(manifest.file_hashes(modality))
    meshes = _mesh_delayeds(manifest, modality, uniq, options, store)
    pairs = {}
    for u in range(len(uniq)):
        for v in range(u + 1, len(uniq)):
            pairs[(u, v)] = dask.delayed(_oriented_map, pure=False)(
                meshes[uniq[u]], meshes[uniq[v]], corr, store,
                dask_key_name=f"map-{modality}-{uniq[u][:12]}-{uniq[v][:12]}")
    bar = _bar(len(meshes) + len(pairs), f"{modality} spectra and maps", progress)
    t0 = time.perf_counter()
    with open_scheduler(scheduler, workers) as runner:
        out = runner.run({**{("mesh", h): d for h, d in meshes.items()},
                          **{("map", u, v): d for (u, v), d in pairs.items()}},
                         progress=None if bar is None else (lambda name, value: bar.update(1)))
    if bar is not None and progress is True:
        bar.close()
    data = [out[("mesh", h)] for h in uniq]
    maps = {}
    n = len(manifest)
    for i in range(n):
        for j in range(i + 1, n):
            u, v = row_of[i], row_of[j]
            if u == v:
                maps[(i, j)] = _identity(data[u].mesh)
            else:
                pm = out[("map", min(u, v), max(u, v))]
                maps[(i, j)] = pm if u < v else pm.reversed()
    rows = [data[u] for u in row_of]
    info = {"spectra_from_cache": sum(d.info["spectrum_from_cache"] for d in data),
            "spectra_computed": sum(not d.info["spectrum_from_cache"] for d in data),
            "maps_from_cache": sum(bool(out[("map",) + p].info.get("from_cache")) for p in pairs),
            "maps_computed": sum(not out[("map",) + p].info.get("from_cache") for p in pairs),
            "seconds": time.perf_counter() - t0, "scheduler": str(scheduler)}
    return Prepared(modality, list(manifest.labels), list(manifest.subjects),
                    [d.mesh for d in rows], [d.spectrum for d in rows], maps, options, corr,
                    info, rows)


def _oriented_map(md_u: MeshData, md_v: MeshData, correspondence, cache):
    """The canonical map of a pair, turned to go from ``md_u`` to ``md_v``."""
    a, b, swapped = canonical(md_u, md_v)
    with one_blas_thread():
        pm = pair_map(a, b, correspondence, cache)
    return pm.reversed() if swapped else pm


def _identity(mesh):
    from ..measure import identity_map

    return identity_map(mesh, mesh)


def similarity_matrix(prepared: Prepared, descriptor_plugin, weighted: bool = False):
    """The similarity matrix ``D_cosine`` of one descriptor over a prepared modality.

    Computes only the descriptor fields (once per distinct mesh) and the field distances, so
    that a parameter sweep reuses the spectra and the maps.

    Returns
    -------
    pandas.DataFrame
        Square, labels as index and columns, symmetric, diagonal exactly 1.
    """
    import pandas as pd

    from ..measure import d_cosine

    plugin = _descriptor(descriptor_plugin)
    fields: dict[int, np.ndarray] = {}
    with one_blas_thread():
        for md in prepared._data:
            if id(md) not in fields:
                fields[id(md)] = _field(plugin, md.spectrum, md.mesh)
    n = len(prepared.labels)
    S = np.eye(n)
    with one_blas_thread():  # once around the loop: entering it costs milliseconds
        for (i, j), pm in prepared.maps.items():
            mi, mj = prepared._data[i], prepared._data[j]
            if mi is mj:
                continue  # the same mesh: distance 0, similarity exactly 1
            d = pair_distance(fields[id(mi)], fields[id(mj)], pm, mi, mj, weighted)[0]
            S[i, j] = S[j, i] = d_cosine(d)
    return pd.DataFrame(S, index=pd.Index(prepared.labels, name=prepared.modality),
                        columns=list(prepared.labels))


def _descriptor(descriptor, preset=None):
    from ..descriptors import Descriptor, get

    if isinstance(descriptor, Descriptor) and preset is None:
        return descriptor
    return get(descriptor, preset=preset)


# ---------------------------------------------------------------------------------------
# layer 2: a study's pair results, computed in the workers and cached
# ---------------------------------------------------------------------------------------
@dataclass
class ModalityPlan:
    """The tasks of one modality of a study, and what the cache already holds."""

    modality: str
    options: MeshOptions
    descriptor: object
    correspondence: object
    weighted: bool
    hashes: list                 # per row
    uniq: list                   # distinct file hashes
    row_of: list                 # per row: index into uniq
    cached: dict = field(default_factory=dict)      # (u, v) -> (d, d_uv, d_vu)
    delayeds: dict = field(default_factory=dict)    # task name -> Delayed
    n_pairs: int = 0


def plan_modality(manifest, modality, descriptor, options: MeshOptions, correspondence, cache,
                  weighted=False) -> ModalityPlan:
    """Look up every pair result in the cache; build tasks for the missing ones only.

    A mesh is read and solved only when one of its pairs is missing, so that a finished
    study re-run from the cache reads nothing but the pair results.
    """
    import dask

    hashes = manifest.file_hashes(modality)
    uniq, row_of = unique_rows(hashes)
    plan = ModalityPlan(modality, options, descriptor, correspondence, weighted, hashes, uniq,
                        row_of)
    missing = []
    for u in range(len(uniq)):
        for v in range(u + 1, len(uniq)):
            key = pair_key(uniq[u], uniq[v], options, correspondence, descriptor, weighted)
            hit = cached_pair(cache, key, uniq[u], uniq[v])
            if hit is None:
                missing.append((u, v, key))
            else:
                plan.cached[(u, v)] = hit
    plan.n_pairs = len(uniq) * (len(uniq) - 1) // 2
    needed = sorted({u for u, _, _ in missing} | {v for _, v, _ in missing})
    meshes = _mesh_delayeds(manifest, modality, [uniq[u] for u in needed], options, cache,
                            descriptor)
    for h, d in meshes.items():
        plan.delayeds[(modality, "mesh", h)] = dask.delayed(mesh_summary, pure=False)(
            d, dask_key_name=f"summary-{modality}-{h[:16]}")
    for u, v, key in missing:
        plan.delayeds[(modality, "pair", u, v)] = dask.delayed(pair_task, pure=False)(
            meshes[uniq[u]], meshes[uniq[v]], key, correspondence, cache, weighted,
            dask_key_name=f"pair-{modality}-{key[:24]}")
    return plan
