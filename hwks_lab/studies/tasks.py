"""The task functions of a study (plain functions of picklable arguments) and their options.

A mesh task reads one file, solves (or reads) its spectrum and computes its descriptor
fields; a pair task gets the pair's two-way map from the study's map planner and compares
every descriptor field over it (:func:`hwks_lab.measure.compare_pair`), storing each
descriptor's result in the shared cache as soon as it is computed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from dataclasses import replace

import numpy as np

from .. import correspondence as corr
from ..cache import ArrayCache, make_key, resolve
from ..measure import canonical, canonical_map, compare_pair, descriptor_field
from ..mesh.options import MeshOptions
from ..outdir import check_writable
from ..spectral import CACHE_VERSION
from ..spectral.options import SpectrumOptions
from .scheduling import one_blas_thread

#: bumped when a change alters pair results, so that old cache entries are not reused
PAIR_VERSION = 1
PAIR_NAMESPACE = "pairs"


@dataclass(frozen=True)
class StudyOptions:
    """How every mesh of a study becomes a spectrum: the mesh and spectrum option groups,
    and the BLAS threads of each solve (which do not enter any cache key)."""

    mesh: object = None        # hwks_lab.mesh.MeshOptions
    spectrum: object = None    # hwks_lab.spectral.SpectrumOptions
    threads: int | None = 1

    def __post_init__(self):
        if self.mesh is None:
            object.__setattr__(self, "mesh", MeshOptions())
        if self.spectrum is None:
            object.__setattr__(self, "spectrum", SpectrumOptions())

    @property
    def k(self) -> int:
        return self.spectrum.k

    def key_params(self) -> dict:
        """The parameters that enter every pair's cache key."""
        s, m = self.spectrum, self.mesh
        return {"k": s.k, "laplacian": s.laplacian, "mass": s.mass, "cleanup": m.cleanup,
                "components": m.components, "normalize_area": m.normalize_area,
                "spectrum_version": CACHE_VERSION}


def study_options(k=None, mesh_options=None, spectrum_options=None, threads=None) -> StudyOptions:
    """A :class:`StudyOptions` from the option objects, ``k`` (when given) overriding theirs."""
    spec = spectrum_options or SpectrumOptions()
    return StudyOptions(mesh_options or MeshOptions(),
                        spec if k is None else replace(spec, k=k), threads)


class WriteOnlyCache(ArrayCache):
    """A cache that never returns an entry but still stores new ones (``resume=False``)."""

    def get(self, namespace, key, expect=None):
        self.misses += 1
        return None


def readable(cache):
    """The cache to read what this study's own tasks have just written: ``cache`` itself,
    or, when the study does not resume (a write-only cache), the same folder read normally
    (the pair tiles' per-mesh results, the cohort step's spectra and maps)."""
    return ArrayCache(cache.root) if isinstance(cache, WriteOnlyCache) else cache


def resolve_cache(cache, resume: bool = True):
    """The study's :class:`ArrayCache` (write-only when ``resume`` is False), or None."""
    store = resolve(cache)
    if store is not None:
        check_writable(store.root, "--cache")  # before any work, not in the first task
        store.clean_partials()  # temporary files of writers killed an hour ago or more
    if store is not None and not resume:
        store = WriteOnlyCache(store.root)
    return store


def resolve_correspondence(correspondence, **params):
    """A correspondence plugin from a name or a plugin (``"identity"`` included)."""
    return corr.get(correspondence, **params)


@dataclass
class MeshData:
    """What a mesh task hands to the pair tasks that need it (a :class:`PairSide`)."""

    key: str                    # sha256 of the file's bytes
    mesh: object                # Mesh
    spectrum: object            # Spectrum
    fields: dict = field(default_factory=dict)   # descriptor name -> (n, d) values
    info: dict = field(default_factory=dict)


def mesh_task(path, file_hash, options: StudyOptions, cache, descriptors=None,
              maps=None) -> MeshData:
    """Read one mesh, solve (or read) its spectrum, and compute its descriptor fields.

    ``descriptors`` maps names to plugins; ``maps`` is the study's map planner, whose
    ``prepare_mesh`` hook may add what its pair maps need (nothing, for pairwise maps).
    """
    t0 = time.perf_counter()
    with one_blas_thread():
        mesh = options.mesh.load(path)
        spec = options.spectrum.compute(mesh, cache if cache is not None else False,
                                        threads=options.threads)
        t1 = time.perf_counter()
        fields, seconds = {}, {}
        for name, plugin in (descriptors or {}).items():
            t = time.perf_counter()
            fields[name] = descriptor_field(plugin, spec, mesh)
            seconds[name] = time.perf_counter() - t
    info = {"spectrum_from_cache": bool(spec.info.get("from_cache", False)),
            "seconds": time.perf_counter() - t0, "spectrum_seconds": t1 - t0,
            "descriptor_seconds": seconds, "n_vertices": mesh.n_vertices}
    md = MeshData(file_hash, mesh, spec, fields, info)
    return md if maps is None else maps.prepare_mesh(md, cache)


def mesh_summary(md: MeshData) -> dict:
    """The small part of a mesh task's result that travels back to the client."""
    return {"key": md.key, **md.info}


class PairwiseMaps:
    """The map planner of today's studies: one map per pair, computed by a correspondence.

    A planner has two hooks, called inside the tasks: ``prepare_mesh(md, cache)`` at the end
    of each mesh task (a template planner maps the subject to the template there) and
    ``pair_map(md_i, md_j, cache)``, the two-way map from row i's mesh to row j's (a
    template planner composes the two subjects' template maps). ``name`` and ``repr``
    enter the pair cache keys.
    """

    name = "pairwise"

    def __init__(self, correspondence):
        self.correspondence = correspondence

    def __repr__(self) -> str:
        return repr(self.correspondence)

    def prepare_mesh(self, md: MeshData, cache) -> MeshData:
        return md

    def pair_map(self, md_i: MeshData, md_j: MeshData, cache):
        """The canonical map of the pair (:func:`hwks_lab.measure.canonical`), from i to j."""
        a, b, swapped = canonical(md_i, md_j)
        with one_blas_thread():
            pm = canonical_map(a, b, self.correspondence, cache if cache is not None else False)
        return pm.reversed() if swapped else pm


def pair_key(hash_i: str, hash_j: str, options: StudyOptions, correspondence, descriptor,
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


def pair_task(md_i: MeshData, md_j: MeshData, keys: dict, maps, cache, weighted: bool) -> dict:
    """Map once, compare every descriptor of ``keys`` (name -> pair cache key), store each.

    The stored distances are ``(d, d_lo_hi, d_hi_lo)`` with the files in the order of their
    hashes, so that a cached result reads back the right way round whatever order a later
    manifest lists the two rows in.
    """
    t0 = time.perf_counter()
    pm = maps.pair_map(md_i, md_j, cache)
    t_map = time.perf_counter() - t0
    distances, seconds = {}, {}
    with one_blas_thread():
        for name, key in keys.items():
            t = time.perf_counter()
            d, d_ij, d_ji = compare_pair(md_i, md_j, weighted=weighted, pair_map=pm,
                                         names=[name]).distances[name]
            seconds[name] = time.perf_counter() - t
            distances[name] = (d, d_ij, d_ji)
            if cache is not None:
                stored = [d, d_ij, d_ji] if md_i.key <= md_j.key else [d, d_ji, d_ij]
                cache.put(PAIR_NAMESPACE, key, {"distances": np.array(stored)},
                          {"map_seconds": pm.info.get("seconds"),
                           "seconds": t_map + seconds[name],
                           **_pair_inputs(md_i.key, md_j.key)})
    return {"distances": distances, "map_from_cache": bool(pm.info.get("from_cache", False)),
            "seconds": time.perf_counter() - t0, "map_seconds": t_map,
            "descriptor_seconds": seconds}
