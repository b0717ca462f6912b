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
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import HwksError

DEFAULT_K = 300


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
# mesh-level pipeline pieces (shared with morphs and studies)
# ---------------------------------------------------------------------------------------
def as_mesh(obj, **load_kwargs):
    """A Mesh from a Mesh or a path."""
    from .mesh import Mesh, load_mesh

    if isinstance(obj, Mesh):
        return obj
    if isinstance(obj, (str, Path)):
        return load_mesh(obj, **load_kwargs)
    raise TypeError(f"expected a Mesh or a path, got {type(obj).__name__}")


def same_topology(a, b) -> bool:
    return a.n_vertices == b.n_vertices and a.n_faces == b.n_faces and np.array_equal(a.faces, b.faces)


def identity_map(a, b):
    """The identity correspondence of two meshes that share a topology."""
    from .correspondence.base import PointMap

    if a.n_vertices != b.n_vertices:
        raise HwksError(f"identity correspondence needs equal vertex counts: {a.name} has "
                        f"{a.n_vertices}, {b.name} has {b.n_vertices}")
    idx = np.arange(a.n_vertices)
    return PointMap(idx, idx.copy(), info={"method": "identity", "seconds": 0.0, "params": {}})


def point_map(mesh_a, spec_a, mesh_b, spec_b, correspondence="zoomout", cache="default",
              **params):
    """Two-way map between two meshes by a registered correspondence (cached on disk).

    ``correspondence`` may be a plugin, a registered name or ``"identity"`` (meshes that
    share a topology). The cache key is both meshes' content hashes, the plugin's repr and
    the spectra sizes; it lives in the ``pointmaps`` namespace of :mod:`hwks_lab.cache`.
    """
    from .cache import make_key, resolve
    from .correspondence.base import PointMap

    if isinstance(correspondence, str) and correspondence == "identity":
        return identity_map(mesh_a, mesh_b)
    from . import correspondence as corr

    plugin = corr.get(correspondence, **params)
    store = resolve(cache)
    key = make_key("pointmap", mesh_a.content_hash(), mesh_b.content_hash(), repr(plugin),
                   None if spec_a is None else spec_a.k, None if spec_b is None else spec_b.k)
    inputs = {"mesh_a": mesh_a.content_hash(), "mesh_b": mesh_b.content_hash(),
              "plugin": repr(plugin)}
    if store is not None:
        hit = store.get("pointmaps", key, expect=inputs)
        if hit is not None:
            arrays, meta = hit
            return PointMap(arrays["p2p_ab"], arrays["p2p_ba"], arrays.get("fmap_ab"),
                            arrays.get("fmap_ba"), {**meta, "from_cache": True})
    t0 = time.perf_counter()
    pm = plugin.match(mesh_a, spec_a, mesh_b, spec_b)
    pm.info.setdefault("seconds", time.perf_counter() - t0)
    pm.info.setdefault("method", plugin.name)
    pm.info.setdefault("params", plugin.get_params())
    if store is not None:
        arrays = {"p2p_ab": np.asarray(pm.p2p_ab), "p2p_ba": np.asarray(pm.p2p_ba)}
        if pm.fmap_ab is not None:
            arrays["fmap_ab"] = np.asarray(pm.fmap_ab)
        if pm.fmap_ba is not None:
            arrays["fmap_ba"] = np.asarray(pm.fmap_ba)
        store.put("pointmaps", key, arrays, {**pm.info, **inputs})
    pm.info["from_cache"] = False
    return pm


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
        import pandas as pd

        row = {k: v for k, v in self.to_dict().items() if k not in ("seconds", "info")}
        row.update({f"seconds_{k}": v for k, v in self.seconds.items()})
        return pd.DataFrame([row])


def similarity(P, Q, descriptor="hwks", correspondence="zoomout", *, preset=None, k: int = DEFAULT_K,
               descriptor_params: dict | None = None, correspondence_params: dict | None = None,
               weighted: bool = False, cache="default", spectra=None, normalize_area: bool = False,
               components: str = "largest") -> SimilarityResult:
    """Similarity ``D_cosine`` of two meshes (paper steps A-E).

    Parameters
    ----------
    P, Q : Mesh or path
    descriptor : str or Descriptor
        Any registered descriptor (``hwks_lab.descriptors.available()``), e.g. ``"hwks"``.
    correspondence : str, Correspondence or "identity"
        Any registered correspondence, or ``"identity"`` for meshes sharing a topology.
    preset : str, optional
        Descriptor preset, e.g. ``"face"`` or ``"skull"`` for HWKS.
    k : int
        Eigenpairs per mesh (default 300).
    weighted : bool
        Area-weighted z-score (default False: plain mean and std over vertices).
    spectra : (Spectrum, Spectrum), optional
        Precomputed spectra of P and Q.

    Returns
    -------
    SimilarityResult
        ``similarity(P, Q) == similarity(Q, P)``; identical inputs give exactly 1.
    """
    from .spectral import compute_spectrum

    timings = {}
    t0 = time.perf_counter()
    mp = as_mesh(P, normalize_area=normalize_area, components=components)
    mq = as_mesh(Q, normalize_area=normalize_area, components=components)
    timings["load"] = time.perf_counter() - t0
    # canonical order, so that the result is exactly symmetric
    swapped = mp.content_hash() > mq.content_hash()
    a, b = (mq, mp) if swapped else (mp, mq)
    t0 = time.perf_counter()
    if spectra is not None:
        sa, sb = (spectra[1], spectra[0]) if swapped else spectra
    else:
        sa = compute_spectrum(a, k, cache=cache)
        sb = compute_spectrum(b, k, cache=cache)
    timings["spectra"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pm = point_map(a, sa, b, sb, correspondence, cache=cache, **(correspondence_params or {}))
    timings["correspondence"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    from . import descriptors

    plugin = descriptors.get(descriptor, preset=preset, **(descriptor_params or {})) \
        if isinstance(descriptor, str) else descriptor
    Fa = np.asarray(plugin.compute(sa), dtype=np.float64)
    Fb = np.asarray(plugin.compute(sb), dtype=np.float64)
    timings["descriptors"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    d, d_ab, d_ba = field_distance(Fa, Fb, pm.p2p_ab, pm.p2p_ba,
                                   sa.mass if weighted else None, sb.mass if weighted else None,
                                   names=(a.name, b.name))
    timings["similarity"] = time.perf_counter() - t0
    d_pq, d_qp = (d_ba, d_ab) if swapped else (d_ab, d_ba)
    corr_name = pm.info.get("method", str(correspondence))
    return SimilarityResult(
        distance=d, similarity=d_cosine(d), points=int(len(pm.p2p_ab) + len(pm.p2p_ba)),
        distance_pq=d_pq, distance_qp=d_qp, p=mp.name, q=mq.name, descriptor=repr(plugin),
        correspondence=corr_name, k=int(min(sa.k, sb.k)), weighted=weighted, seconds=timings,
        info={"correspondence_info": {kk: v for kk, v in pm.info.items() if kk != "params"},
              "correspondence_params": pm.info.get("params", {}),
              "spectra_from_cache": [sa.info.get("from_cache", False), sb.info.get("from_cache", False)]},
    )
