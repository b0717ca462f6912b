"""The pair phase of a study in blocks: tiles of the upper triangle of D, one task each.

A study's missing pairs ``(u, v)``, ``u < v`` over its distinct files, are grouped into tiles
of ``b`` rows by ``w`` columns (:func:`block_size`, :func:`block_width`); each tile is one
task (:func:`block_task`) that gets only the cache keys and file paths of its rows and
columns, reads their per-mesh results (mesh, spectrum, descriptor fields, template map) back
from the shared cache in the worker, holds its ``b`` rows and streams its columns one at a
time, and returns the small floats of its pairs. Nothing O(N^2) crosses the network (a
tile's arguments and result are O(b + w) and O(b w)) and no process holds more than ``b + 1``
spectra, whatever the cohort's size; every pair is still computed by
:func:`~hwks_lab.studies.tasks.pair_task`, stored in the cache as soon as it is done, and
read back on resume, so that the blocked study gives the pair-by-pair results exactly.

The tile rule: ``b = floor(n / s)`` rows with ``s = ceil(sqrt(8 W))`` tiles per side, so
that the ``s (s + 1) / 2`` tiles are at least four per worker (the scheduler can balance
them), capped at :data:`MAX_BLOCK` rows (memory: ``b + 1`` spectra per worker). Where the
cap binds (large cohorts) square tiles would be many more than the balance needs, and each
reads its ``b`` rows again: a tile reads up to ``b + w`` meshes for up to ``b w`` pairs, so
the columns widen, ``w`` a multiple of ``b``, while the tiles stay at least four per worker
(:func:`block_width`). At the paper's size (144 distinct faces, 2 workers) that is one
strip of 8 rows by every column per tile, 0.13 mesh reads per pair instead of 0.25. A read
is dear: on 48 skulls of 50k vertices at k = 300 with 2 workers, a tile's mesh read (the
mesh, its 120 MB spectrum and checksum, its fields, its map, its 3D neighbour graph) took
0.78 s and a composed pair map with its distance 0.51-0.59 s; tiles of 8 x 16 instead of
8 x 8 read 0.19 meshes per pair instead of 0.26, and the whole study took 415 s instead of
541 s (``benchmarks/bench_pair_tiles.py``).
"""

from __future__ import annotations

import math
import time

from ..errors import HwksError
from .guards import located_mesh_task
from .tasks import pair_task

#: Most rows of one tile (and columns of a square one). 8: a worker holds at most 9 spectra
#: (about 1.1 GB at 50,000 vertices and 300 eigenpairs) and reads each mesh at most once per
#: 4 pairs it computes (once per 8 pairs in the widest tiles).
MAX_BLOCK = 8


def block_size(n: int, workers: int) -> int:
    """Rows of a tile for ``n`` distinct files and ``workers`` workers (the module's rule)."""
    s = math.ceil(math.sqrt(8 * max(1, int(workers))))
    return max(1, min(MAX_BLOCK, n // s))


def block_width(n: int, workers: int, b: int) -> int:
    """Columns of a tile of ``b`` rows for ``n`` distinct files and ``workers`` workers: the
    widest multiple of ``b`` whose tiles, about ``n^2 / (2 b w)``, are still at least four
    per worker (``b`` itself where the row rule already gives that many)."""
    w = b * max(1, (n * n) // (8 * max(1, int(workers)) * b * b))
    return max(b, min(w, b * -(-n // b)))


def check_block(block) -> None:
    """``block``: None (the rule) or a whole number of rows >= 1, checked before any work."""
    if block is None:
        return
    if isinstance(block, bool) or not isinstance(block, int) or block < 1:
        raise HwksError(f"block must be a whole number of rows >= 1 (or None for the rule "
                        f"of hwks_lab.studies.blocks.block_size), got {block!r}")


def tiles(missing: dict, b: int, w: int | None = None) -> dict:
    """``{(I, J): {(u, v): keys}}``: the missing pairs grouped by tile of ``b`` rows and
    ``w`` columns (None: ``b``), in tile order."""
    w = b if w is None else int(w)
    out: dict = {}
    for (u, v), keys in sorted(missing.items()):
        out.setdefault((u // b, v // w), {})[(u, v)] = keys
    return out


def block_task(sources: dict, pairs: dict, options, cache, read_cache, descriptors, maps,
               weighted: bool, after=None) -> dict:
    """Every pair of one tile, from per-mesh results read back from the cache.

    Parameters
    ----------
    sources : dict
        ``{u: (where, path, file hash)}`` for every row and column of the tile.
    pairs : dict
        ``{(u, v): {descriptor name: pair cache key}}``, ``u < v``: the tile's missing pairs.
    options : StudyOptions
    cache : ArrayCache
        Where pair results (and pairwise maps) are stored (write-only without resume).
    read_cache : ArrayCache
        Where the mesh tasks of this study stored spectra and template maps (readable).
    descriptors : dict
        ``{name: plugin}`` whose fields the pairs compare.
    maps : the study's map planner
    weighted : bool
    after : list, optional
        The mesh tasks' summaries (only so that the tile runs after them).

    Returns
    -------
    dict
        ``{"pairs": {(u, v): pair_task result}, "seconds", "load_seconds", "loaded"}``.
    """
    t0 = time.perf_counter()
    load_s, loaded = 0.0, 0

    def load(u):
        nonlocal load_s, loaded
        t = time.perf_counter()
        where, path, h = sources[u]
        md = located_mesh_task(where, path, h, options, read_cache, descriptors, maps)
        load_s += time.perf_counter() - t
        loaded += 1
        return md

    rows = {u: load(u) for u in sorted({u for u, _ in pairs})}
    out = {}
    for v in sorted({v for _, v in pairs}):
        md_v = rows[v] if v in rows else load(v)  # a column: held only for its pairs
        for (u, w), keys in pairs.items():
            if w == v:
                out[(u, v)] = pair_task(rows[u], md_v, keys, maps, cache, weighted)
        del md_v
    return {"pairs": out, "seconds": time.perf_counter() - t0, "load_seconds": load_s,
            "loaded": loaded}
