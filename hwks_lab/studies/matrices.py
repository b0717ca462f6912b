"""A study's matrices and statistics from its task results: one descriptor at a time.

:func:`descriptor_result` assembles one descriptor's similarity matrices (``D_cosine`` of the
pair distances, read from the cache or computed by the pair tasks, or the template-space
distances), relates them (:func:`hwks_lab.stats.mantel.relationship`, per group too) and
scores identity retrieval (:func:`hwks_lab.stats.retrieval.retrieval`).
"""

from __future__ import annotations

import time

import numpy as np

from ..measure import d_cosine
from ..stats.mantel import relationship
from ..stats.options import StatsOptions
from ..stats.retrieval import retrieval
from .engine import pair_results
from .template_space import plan_distances


def descriptor_result(manifest, plans, results, name: str, stats: StatsOptions) -> dict:
    """One descriptor's matrices, cache use, relationship, retrieval and seconds."""
    matrices, cache_use = {}, {}
    for m, plan in plans.items():
        matrices[m], cache_use[m] = _assemble(manifest, plan, results, name)
    t0 = time.perf_counter()
    rel = None
    if len(matrices) == 2:
        rel = relationship(matrices["skull"].to_numpy(), matrices["face"].to_numpy(),
                           manifest.subjects, stats.permutations, stats.seed, stats.resamples)
        rel["per_group"] = _per_group(manifest, matrices, stats)
    t_stats = time.perf_counter() - t0
    top1 = {m: retrieval(S.to_numpy(), manifest.subjects)["top1"] for m, S in matrices.items()}
    seconds = t_stats + sum(c["descriptor_seconds"] for c in cache_use.values())
    return {"matrices": matrices, "relationship": rel, "cache": cache_use, "top1": top1,
            "seconds": seconds, "seconds_statistics": t_stats}


def _assemble(manifest, plan, results, name):
    """The similarity frame of one descriptor and modality, and its cache use."""
    import pandas as pd  # heavy: loaded when the first matrix is assembled

    n_u = len(plan.uniq)
    D = np.zeros((n_u, n_u))
    cached = 0
    for (u, v), hits in plan.cached.items():
        if name in hits:
            D[u, v] = D[v, u] = hits[name][0]
            cached += 1
    if not plan.pairs:  # the template-space distance: one matrix product, no pair task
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


def _per_group(manifest, matrices, stats: StatsOptions) -> dict:
    groups = {}
    for g in sorted(set(manifest.groups) - {""}):
        idx = [i for i, x in enumerate(manifest.groups) if x == g]
        subjects = [manifest.subjects[i] for i in idx]
        if len(set(subjects)) < 4:
            continue  # fewer than 6 pairs: no test worth reporting
        A = matrices["skull"].to_numpy()[np.ix_(idx, idx)]
        B = matrices["face"].to_numpy()[np.ix_(idx, idx)]
        groups[g] = relationship(A, B, subjects, stats.permutations, stats.seed, stats.resamples)
    return groups
