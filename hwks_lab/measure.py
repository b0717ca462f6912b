"""Stage 5 of the pipeline: similarity of two descriptor fields over a correspondence.

SPEC section 5 (paper Sec. 3.4, eq. 16-19):

- each mesh's descriptor field is z-scored per column (eq. 16), with the plain mean and
  standard deviation over its vertices by default (``weighted=True`` uses the lumped vertex
  areas as weights instead, so that dense regions do not dominate);
- the cosine distance over the correspondence point set (eq. 17),
  ``d(P,Q) = 1 - <u, v> / (|u| |v|)`` with ``u_i = F*_P(x_i)`` and ``v_i = F*_Q(T(x_i))``,
  multi-column fields column-stacked;
- eq. 17 is not symmetric for a one-directional map: we average the distances of both
  directions, ``d = (d_PQ + d_QP) / 2``, and we always evaluate a pair in a canonical order
  (by content hash), so that ``similarity(P, Q) == similarity(Q, P)`` exactly;
- ``D_cosine = 1 / (1 + d)`` in ``[1/3, 1]`` (eq. 18), exactly 1 for identical inputs;
- the "theoretical" similarity of a morph pair (eq. 19):
  ``1 / (1 + sqrt(sum_i |a_i - b_i|^2))`` over corresponding points (it depends on units).

The module is called ``measure`` so that ``hwks_lab.similarity`` can be the function.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from . import correspondence as corr
from . import descriptors
from ._checks import check_required_k
from .correspondence.identity import Identity
from .correspondence.pointmap import point_map
from .errors import HwksError
from .mesh import as_mesh
from .mesh.options import MeshOptions
from .spectral.options import SpectrumOptions



# ---------------------------------------------------------------------------------------
# pure array functions
# ---------------------------------------------------------------------------------------
def zscore(values: np.ndarray, weights: np.ndarray | None = None, source=None) -> np.ndarray:
    """Per-column z-score of an (n,) or (n, d) field (eq. 16); weighted by ``weights``."""
    F = np.asarray(values, dtype=np.float64)
    F = F[:, None] if F.ndim == 1 else F
    if not np.all(np.isfinite(F)):
        raise HwksError(f"{source or 'descriptor'}: the descriptor field holds NaN or inf values")
    if weights is None:
        mu = F.mean(axis=0)
        sd = F.std(axis=0)
    else:
        w = np.asarray(weights, dtype=np.float64)
        w = w / w.sum()
        mu = w @ F
        sd = np.sqrt(w @ (F - mu) ** 2)
    flat = sd <= 1e-12 * np.maximum(np.abs(mu), 1e-300)
    if flat.all():
        raise HwksError(f"{source or 'descriptor'}: the descriptor field is constant over the "
                        "mesh; its z-score (eq. 16) is undefined")
    sd = np.where(flat, 1.0, sd)
    Z = (F - mu) / sd
    Z[:, flat] = 0.0  # a constant column carries no shape information
    return Z


def cosine_distance(u: np.ndarray, v: np.ndarray) -> float:
    """``1 - <u, v> / (|u| |v|)`` over column-stacked fields (eq. 17), in [0, 2]."""
    u = np.asarray(u, dtype=np.float64).ravel(order="F")
    v = np.asarray(v, dtype=np.float64).ravel(order="F")
    if u.shape != v.shape:
        raise ValueError(f"fields of different sizes: {u.shape} vs {v.shape}")
    if np.array_equal(u, v):
        return 0.0
    nu, nv = np.linalg.norm(u), np.linalg.norm(v)
    if nu == 0 or nv == 0:
        raise HwksError("cosine distance of a zero field is undefined")
    c = float(np.dot(u, v) / (nu * nv))
    return float(1.0 - min(1.0, max(-1.0, c)))


def d_cosine(distance: float) -> float:
    """``1 / (1 + d)`` (eq. 18)."""
    return 1.0 / (1.0 + float(distance))


def theoretical_similarity(points_a: np.ndarray, points_b: np.ndarray) -> float:
    """``1 / (1 + sqrt(sum_i |a_i - b_i|^2))`` over corresponding points (eq. 19)."""
    a = np.asarray(points_a, dtype=np.float64)
    b = np.asarray(points_b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"point sets of different shapes: {a.shape} vs {b.shape}")
    return 1.0 / (1.0 + float(np.sqrt(np.sum((a - b) ** 2))))


def field_distance(F_p: np.ndarray, F_q: np.ndarray, p2p_pq: np.ndarray, p2p_qp: np.ndarray,
                   weights_p=None, weights_q=None, names=("P", "Q")) -> tuple[float, float, float]:
    """Symmetrised cosine distance of two descriptor fields over a two-way map.

    Returns ``(d, d_pq, d_qp)`` with ``d = (d_pq + d_qp) / 2``. ``p2p_pq[i]`` is the vertex
    of Q matched to vertex i of P.
    """
    Zp = zscore(F_p, weights_p, names[0])
    Zq = zscore(F_q, weights_q, names[1])
    if Zp.shape[1] != Zq.shape[1]:
        raise HwksError(f"descriptor fields of {names[0]} and {names[1]} have different widths "
                        f"({Zp.shape[1]} vs {Zq.shape[1]}): use the same descriptor parameters")
    p2p_pq = _check_map(p2p_pq, len(Zp), len(Zq), names)
    p2p_qp = _check_map(p2p_qp, len(Zq), len(Zp), names[::-1])
    d_pq = cosine_distance(Zp, Zq[p2p_pq])
    d_qp = cosine_distance(Zq, Zp[p2p_qp])
    return 0.5 * (d_pq + d_qp), d_pq, d_qp


def _check_map(p2p, n_from, n_to, names):
    p2p = np.asarray(p2p)
    if p2p.shape != (n_from,):
        raise HwksError(f"the map {names[0]} -> {names[1]} has shape {p2p.shape}, expected ({n_from},)")
    if not np.issubdtype(p2p.dtype, np.integer):
        raise HwksError(f"the map {names[0]} -> {names[1]} must hold integer vertex indices")
    if len(p2p) and (p2p.min() < 0 or p2p.max() >= n_to):
        raise HwksError(f"the map {names[0]} -> {names[1]} has indices out of range [0, {n_to - 1}]")
    return p2p


# ---------------------------------------------------------------------------------------
# the pair path: one assembly used by similarity(), studies, sweeps and morph curves
# ---------------------------------------------------------------------------------------
def same_topology(a, b) -> bool:
    return a.n_vertices == b.n_vertices and a.n_faces == b.n_faces and np.array_equal(a.faces, b.faces)


def identity_map(a, b):
    """The identity correspondence of two meshes that share a topology."""
    return Identity().match(a, None, b, None)


@dataclass
class PairSide:
    """One mesh of a pair: the mesh, its spectrum and its descriptor fields by name.

    Anything with these three attributes works (the study engine's ``MeshData`` does).
    """

    mesh: object
    spectrum: object
    fields: dict = field(default_factory=dict)


@dataclass
class PairComparison:
    """What :func:`compare_pair` returns, oriented from ``p`` to ``q``.

    ``distances[name] = (d, d_pq, d_qp)`` per descriptor field; ``point_map`` goes p -> q.
    """

    distances: dict
    point_map: object


def canonical(p, q) -> tuple:
    """``(a, b, swapped)``: the two sides in the order of their meshes' content hashes.

    The one place the canonical order of a pair is decided: every pair is mapped and
    compared in this order, so that ``similarity(P, Q) == similarity(Q, P)`` exactly and a
    study's pair does not depend on the order of the manifest's rows.
    """
    swapped = p.mesh.content_hash() > q.mesh.content_hash()
    return (q, p, True) if swapped else (p, q, False)


def canonical_map(a, b, correspondence, cache="default"):
    """The two-way map of a pair already in canonical order (``a`` first)."""
    return point_map(a.mesh, a.spectrum, b.mesh, b.spectrum, correspondence, cache=cache)


def compare_pair(p, q, correspondence="zoomout", *, cache="default", weighted: bool = False,
                 pair_map=None, names=None) -> PairComparison:
    """The pair comparison of SPEC sections 4-5 for every descriptor field of two sides.

    The one assembly of "two-way map -> field distances" that ``similarity``, the study
    engine, parameter sweeps and morph curves call.

    Parameters
    ----------
    p, q : PairSide (or anything with ``mesh``, ``spectrum``, ``fields``)
    correspondence : str or Correspondence
        Used when ``pair_map`` is None: the map is computed (or read from the cache) with
        the pair in :func:`canonical` order.
    weighted : bool
        Area-weighted z-scores.
    pair_map : PointMap, optional
        A map already planned (from ``p`` to ``q``), e.g. by a study's map planner.
    names : list of str, optional
        The fields to compare (default: every field of ``p``).

    Returns
    -------
    PairComparison
        ``distances[name] = (d, d_pq, d_qp)``; ``d`` does not depend on the order of p, q.
    """
    a, b, swapped = canonical(p, q)
    if pair_map is None:
        pm = canonical_map(a, b, correspondence, cache)
    else:
        pm = pair_map.reversed() if swapped else pair_map
    out = {}
    for name in (list(p.fields) if names is None else names):
        d, d_ab, d_ba = field_distance(a.fields[name], b.fields[name], pm.p2p_ab, pm.p2p_ba,
                                       a.spectrum.mass if weighted else None,
                                       b.spectrum.mass if weighted else None,
                                       names=(a.mesh.name, b.mesh.name))
        out[name] = (d, d_ba, d_ab) if swapped else (d, d_ab, d_ba)
    return PairComparison(out, pm.reversed() if swapped else pm)


def descriptor_field(plugin, spectrum, mesh=None) -> np.ndarray:
    """``plugin.compute(spectrum)`` as an (n, d) float64 array, checked against the mesh."""
    F = np.asarray(plugin.compute(spectrum), dtype=np.float64)
    F = F[:, None] if F.ndim == 1 else F
    n = spectrum.n_vertices if mesh is None else mesh.n_vertices
    if len(F) != n:
        where = getattr(mesh, "name", "mesh")
        raise HwksError(f"{where}: descriptor {plugin!r} returned {len(F)} values for {n} vertices")
    return F


@dataclass
class SimilarityResult:
    """One similarity measurement of a pair (SPEC section 5)."""

    distance: float                 # symmetrised cosine distance d
    similarity: float               # D_cosine = 1 / (1 + d)
    points: int                     # corresponding points used (both directions together)
    distance_pq: float
    distance_qp: float
    p: str
    q: str
    descriptor: str                 # the plugin's repr (its exact parameters)
    correspondence: str
    k: int
    weighted: bool
    seconds: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)

    def to_frame(self):
        """One tidy row (pandas DataFrame)."""
        import pandas as pd   # here: 0.4 s to import, and pair tasks never make a table

        row = {k: v for k, v in self.to_dict().items() if k not in ("seconds", "info")}
        row.update({f"seconds_{k}": v for k, v in self.seconds.items()})
        return pd.DataFrame([row])


def similarity(P, Q, descriptor="hwks", correspondence="zoomout", *, preset=None,
               k: int | None = None, descriptor_params: dict | None = None,
               correspondence_params: dict | None = None, weighted: bool = False,
               cache="default", spectra=None, mesh_options=None, spectrum_options=None,
               modality: str | None = None, threads="auto", normalize_area: bool | None = None,
               components: str | None = None) -> SimilarityResult:
    """Similarity ``D_cosine`` of two meshes (paper steps A-E).

    Every pair of a study is reproduced by the same options: ``mesh_options``,
    ``spectrum_options``, the descriptor (resolved per ``modality`` as a study does) and the
    correspondence.

    Parameters
    ----------
    P, Q : Mesh or path
    descriptor : str or Descriptor
        Any registered descriptor (``hwks_lab.descriptors.available()``), e.g. ``"hwks"``.
    correspondence : str or Correspondence
        Any registered correspondence (``"identity"`` for meshes sharing a topology).
    preset : str, optional
        Descriptor preset, e.g. ``"face"`` or ``"skull"`` for HWKS.
    modality : str, optional
        ``"skull"`` or ``"face"``: the preset of that name when the descriptor has one
        (:func:`hwks_lab.descriptors.for_modality`), as in a study.
    k : int, optional
        Eigenpairs per mesh (overrides ``spectrum_options.k``; default 300).
    weighted : bool
        Area-weighted z-score (default False: plain mean and std over vertices).
    spectra : (Spectrum, Spectrum), optional
        Precomputed spectra of P and Q.
    mesh_options : hwks_lab.mesh.MeshOptions, optional
        How paths are read (clean-up, components, area normalisation).
    spectrum_options : hwks_lab.spectral.SpectrumOptions, optional
        Laplacian, mass, solver and k.
    threads : "auto", int or None
        BLAS threads of the solves (default: ``HWKS_LAB_THREADS``, else every idle core).
    normalize_area, components : optional
        Shorthands that override the same fields of ``mesh_options``.

    Returns
    -------
    SimilarityResult
        ``similarity(P, Q) == similarity(Q, P)``; identical inputs give exactly 1.
    """
    mesh_options = mesh_options or MeshOptions()
    overrides = {n: v for n, v in (("normalize_area", normalize_area),
                                   ("components", components)) if v is not None}
    mesh_options = replace(mesh_options, **overrides) if overrides else mesh_options
    spectrum_options = spectrum_options or SpectrumOptions()
    if k is not None:
        spectrum_options = spectrum_options.with_k(k)
    plugin = descriptors.for_modality(descriptor, modality, preset, **(descriptor_params or {}))
    corr_plugin = corr.get(correspondence, **(correspondence_params or {}))
    if spectra is None:  # every option checked before any work
        check_required_k([plugin, corr_plugin], spectrum_options.k, "k")
    timings = {}
    t0 = time.perf_counter()
    mp, mq = mesh_options.load(P), mesh_options.load(Q)
    timings["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sp, sq = spectra if spectra is not None else (
        spectrum_options.compute(mp, cache, threads), spectrum_options.compute(mq, cache, threads))
    timings["spectra"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    a, b, _ = canonical(PairSide(mp, sp), PairSide(mq, sq))
    pm = canonical_map(a, b, corr_plugin, cache)
    timings["correspondence"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    p = PairSide(mp, sp, {"F": descriptor_field(plugin, sp)})
    q = PairSide(mq, sq, {"F": descriptor_field(plugin, sq)})
    timings["descriptors"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pm_pq = pm if a.mesh is mp else pm.reversed()
    d, d_pq, d_qp = compare_pair(p, q, weighted=weighted, pair_map=pm_pq).distances["F"]
    timings["similarity"] = time.perf_counter() - t0
    return SimilarityResult(
        distance=d, similarity=d_cosine(d), points=int(len(pm.p2p_ab) + len(pm.p2p_ba)),
        distance_pq=d_pq, distance_qp=d_qp, p=mp.name, q=mq.name, descriptor=repr(plugin),
        correspondence=pm.info.get("method", str(correspondence)),
        k=int(min(sp.k, sq.k)), weighted=weighted, seconds=timings,
        info={"correspondence_info": {kk: v for kk, v in pm.info.items() if kk != "params"},
              "correspondence_params": pm.info.get("params", {}),
              "spectra_from_cache": [sp.info.get("from_cache", False),
                                     sq.info.get("from_cache", False)]},
    )
