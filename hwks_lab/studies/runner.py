"""``run_study``: a cohort compared all against all, per modality, and the relationship.

The main job of the toolkit (paper Sec. 4.4-4.5, SPEC section 6). One call reads the manifest,
runs the spectra and the pair comparisons of both modalities as one set of tasks (one progress
bar), builds the similarity matrices, tests skull against face similarity, and writes the
outputs into ``out``: ``skull_similarity.csv``, ``face_similarity.csv``, ``relationship.json``
(both modalities only), ``rankings.csv``, ``figures/*.png``, ``index.html`` and
``study.json`` (parameters, cache use, timings, and the list of files written).

Every pair result goes to the shared cache as soon as it is computed, so an interrupted study
run again (``resume=True``, the default) computes only what is missing.

An ``out`` folder that holds files no study wrote is refused unless ``force=True``; every file
is written atomically.
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._atomic import write_text
from ..errors import HwksError
from .engine import (MeshOptions, _bar, open_scheduler, plan_modality, resolve_cache,
                     resolve_correspondence)

DEFAULT_PRESETS = {"skull": "skull", "face": "face"}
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
    """

    matrices: dict
    relationship: dict | None
    cache: dict
    seconds: dict
    manifest: object = None
    out: Path | None = None
    files: list = field(default_factory=list)
    params: dict = field(default_factory=dict)
    covariation: dict | None = None  # covariation.json, when the folder has cohort fields

    def summary(self) -> str:
        lines = [f"study of {len(self.manifest)} rows ({', '.join(self.matrices)}) "
                 f"in {self.seconds.get('total', 0):.1f} s"]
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
        if self.out is not None:
            lines.append(f"  report: {self.out / 'index.html'}")
        return "\n".join(lines)


def run_study(manifest, out=None, descriptor="hwks", presets=None, k: int = 300,
              correspondence="zoomout", scheduler="processes", resume: bool = True,
              permutations: int = 999, seed: int = 0, progress=True, *, cache="default",
              workers: int | None = None, weighted: bool = False, force: bool = False,
              resamples: int = 999, top: int = 5, **mesh_options) -> StudyResult:
    """Compare every row of a manifest with every other, per modality, and relate them.

    Parameters
    ----------
    manifest : Manifest or path
    out : path, optional
        Folder for the outputs (nothing is written when None).
    descriptor : str, Descriptor, or dict
        A registered name (built with ``presets[modality]``), a Descriptor instance (used
        as is for both modalities), or ``{"skull": ..., "face": ...}``.
    presets : dict
        ``modality -> preset`` of a named descriptor (default HWKS's "skull" and "face").
    k : int
        Eigenpairs per mesh.
    correspondence : str, Correspondence or "identity"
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
    force : bool
        Write into an ``out`` folder that holds other files (they are left alone).
    mesh_options : laplacian, mass, solver, cleanup, components, normalize_area

    Returns
    -------
    StudyResult
    """
    from .manifest import read_manifest

    t_start = time.perf_counter()
    manifest = manifest if hasattr(manifest, "meshes") else read_manifest(manifest)
    out = None if out is None else Path(out)
    if out is not None:
        check_out_folder(out, force)
    if resume is not True and resume is not False:
        raise HwksError(f"resume must be True or False, got {resume!r}")
    if cache is False or cache is None:
        raise HwksError("a study needs its cache (it is how pairs travel and how a study "
                        "resumes): give a cache folder")
    store = resolve_cache(cache, resume)
    presets = {**DEFAULT_PRESETS, **(presets or {})}
    options = MeshOptions(k=int(k), **mesh_options)
    corr = resolve_correspondence(correspondence)
    plans = {}
    for m in manifest.modalities:
        plugin = _descriptor_for(descriptor, m, presets)
        plans[m] = plan_modality(manifest, m, plugin, options, corr, store, weighted)
    delayeds = {name: d for plan in plans.values() for name, d in plan.delayeds.items()}
    bar = _bar(len(delayeds), "study: spectra and pairs", progress)
    t0 = time.perf_counter()
    results = {}
    if delayeds:
        with open_scheduler(scheduler, workers) as runner:
            if hasattr(bar, "set_postfix_str"):
                bar.set_postfix_str(runner.describe(), refresh=False)
            results = runner.run(delayeds, None if bar is None else (lambda n, v: bar.update(1)))
    if bar is not None and progress is True:
        bar.close()
    t_tasks = time.perf_counter() - t0
    matrices, cache_use = {}, {}
    for m, plan in plans.items():
        matrices[m], cache_use[m] = _assemble(manifest, plan, results)
    t0 = time.perf_counter()
    rel = None
    if len(matrices) == 2:
        from .stats import relationship

        rel = relationship(matrices["skull"].to_numpy(), matrices["face"].to_numpy(),
                           manifest.subjects, permutations, seed, resamples)
        rel["per_group"] = _per_group(manifest, matrices, permutations, seed, resamples)
    t_stats = time.perf_counter() - t0
    params = {"descriptor": {m: repr(p.descriptor) for m, p in plans.items()},
              "correspondence": repr(corr) if corr != "identity" else "identity",
              "k": int(k), "weighted": weighted, "permutations": permutations, "seed": seed,
              "resamples": resamples, "scheduler": str(scheduler), "resume": resume,
              "cache": str(store.root), "mesh_options": options.key_params(),
              "manifest": str(manifest.path)}
    result = StudyResult(matrices, rel, cache_use,
                         {"tasks": t_tasks, "statistics": t_stats}, manifest, out, [], params)
    if out is not None:
        t0 = time.perf_counter()
        _write_marker(result)  # first, so that a study killed while writing can write again
        write_outputs(result, top=top)
        result.seconds["report"] = time.perf_counter() - t0
    result.seconds["total"] = time.perf_counter() - t_start
    if out is not None:
        _write_marker(result)
    return result


def _descriptor_for(descriptor, modality, presets):
    from .engine import _descriptor

    if isinstance(descriptor, dict):
        descriptor = descriptor[modality]
    if isinstance(descriptor, str):
        return _descriptor(descriptor, presets.get(modality))
    return _descriptor(descriptor)


def _assemble(manifest, plan, results):
    import pandas as pd

    from ..measure import d_cosine

    n_u = len(plan.uniq)
    D = np.zeros((n_u, n_u))
    computed = 0
    for (u, v), (d, _, _) in plan.cached.items():
        D[u, v] = D[v, u] = d
    for name, value in results.items():
        if name[0] == plan.modality and name[1] == "pair":
            u, v = name[2], name[3]
            D[u, v] = D[v, u] = value["distances"][0]
            computed += 1
    meshes = [v for n, v in results.items() if n[0] == plan.modality and n[1] == "mesh"]
    rows = np.asarray(plan.row_of)
    S = np.vectorize(d_cosine)(D[np.ix_(rows, rows)]) if len(rows) else np.zeros((0, 0))
    np.fill_diagonal(S, 1.0)
    frame = pd.DataFrame(S, index=pd.Index(manifest.labels, name="subject"),
                         columns=list(manifest.labels))
    use = {"pairs": plan.n_pairs, "pairs_from_cache": len(plan.cached), "pairs_computed": computed,
           "meshes": n_u, "meshes_read": len(meshes), "meshes_not_read": n_u - len(meshes),
           "spectra_from_cache": sum(m["spectrum_from_cache"] for m in meshes),
           "spectra_computed": sum(not m["spectrum_from_cache"] for m in meshes),
           "maps_from_cache": sum(v["map_from_cache"] for n, v in results.items()
                                  if n[0] == plan.modality and n[1] == "pair"),
           "mesh_seconds": sum(m["seconds"] for m in meshes),
           "pair_seconds": sum(v["seconds"] for n, v in results.items()
                               if n[0] == plan.modality and n[1] == "pair")}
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
def _study_files(out: Path) -> set[str] | None:
    """Files an earlier study wrote into ``out`` (from its marker), or None without one."""
    marker = out / MARKER
    if not marker.is_file():
        return None
    try:
        data = json.loads(marker.read_text())
        return set(data.get("files", [])) | {MARKER}
    except (OSError, ValueError):
        return None


def _is_study_name(rel: str) -> bool:
    return bool(re.fullmatch(r"(skull|face)_similarity\.csv|relationship\.json|rankings\.csv|"
                             r"covariation\.json|"
                             r"index\.html|figures/[A-Za-z0-9_.-]+\.png", rel))


def check_out_folder(out: Path, force: bool = False) -> None:
    """Refuse a folder that holds files no study wrote (unless ``force``)."""
    if out.exists() and not out.is_dir():
        raise HwksError(f"{out}: exists and is not a folder")
    if not out.exists() or force:
        return
    present = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    if not present:
        return
    ours = _study_files(out)
    # a study killed while writing its report leaves files its marker does not list yet
    ours = set() if ours is None else ours | {p for p in present if _is_study_name(p)}
    foreign = sorted(present - ours)
    if foreign:
        shown = ", ".join(foreign[:5]) + (" ..." if len(foreign) > 5 else "")
        raise HwksError(f"{out}: the folder holds files that no study wrote ({shown}); choose "
                        "another --out folder or pass --force (those files are left alone)")


def write_outputs(result: StudyResult, top: int = 5) -> list[str]:
    """Matrices, relationship, rankings, figures and index.html into ``result.out``."""
    from .report import write_report

    out = result.out
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for m, S in result.matrices.items():
        write_text(out / f"{m}_similarity.csv", S.to_csv(float_format="%.17g"))
        files.append(f"{m}_similarity.csv")
    if result.relationship is not None:
        write_text(out / "relationship.json", json.dumps(result.relationship, indent=2,
                                                          default=str) + "\n")
        files.append("relationship.json")
    files += _write_covariation(result)
    files += write_report(result, top=top)
    result.files = files
    return files


def _write_covariation(result: StudyResult) -> list[str]:
    """covariation.json and its figures, when the study folder has cohort fields (issue 14)."""
    from .covariation_report import write_covariation

    if result.relationship is None:
        return []
    files, result.covariation = write_covariation(
        result.out, result.manifest, result.matrices,
        permutations=result.params.get("permutations", 999), seed=result.params.get("seed", 0))
    return files


def _write_marker(result: StudyResult) -> None:
    data = {"study": "hwks-lab study", "files": sorted(set(result.files) | {MARKER}),
            "params": result.params, "cache": result.cache, "seconds": result.seconds,
            "rows": len(result.manifest), "labels": list(result.manifest.labels),
            "pid": os.getpid()}
    write_text(result.out / MARKER, json.dumps(data, indent=2, default=str) + "\n")

