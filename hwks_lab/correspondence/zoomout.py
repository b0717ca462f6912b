"""ZoomOut (Melzi et al. 2019): refine a small functional map by spectral upsampling.

Start from a ``k_init x k_init`` map ``C`` (paper: 4), then alternate until ``k_final``:
point map from nearest neighbours of the spectral embeddings (KD-tree, :mod:`.fmaps`), and
the functional map of size ``k + step`` of that point map (``Phi^T M``).

Initial maps (``init``):

- ``"nearest"``: nearest points in 3D (the paper's data share one coordinate frame);
- ``"aligned"``: the same after a rigid alignment of A onto B (PCA candidates + ICP,
  :func:`.nearest.rigid_align`), for meshes in different frames;
- ``"descriptors"``: descriptor preservation with Laplacian commutativity (Ovsjanikov et al.
  2012) on a WKS, for meshes with no usable 3D relation;
- ``"auto"`` (default): ``"aligned"``. The alignment tries the identity among its
  candidates, so pre-aligned pairs keep their frame (``info["alignment"]`` says which
  candidate won and by how many degrees it turned A).

A descriptor start is intrinsic and cannot tell a face from its mirror image: at
``k_init = 4`` it often locks into a left-right flip (ZoomOut's author advises ``k >= 20`` for
descriptor starts, SGA19_zoomOut issue 7). So a descriptor start fits at ``k_init = 20``
unless told otherwise, and every map is checked by
:func:`.evaluation.orientation_score`: a score below :data:`FLIP_THRESHOLD` is a flip
(measured: the ICT identity pair 0 -> 1 flips from a k = 20 descriptor start, score -0.6). With
``flip_check="fallback"`` (default) a flipped result of a descriptor or plain nearest-point
start (the latter flips on a 90 degree rotation) is replaced by the ``"aligned"`` one and
``info["flip_detected"]`` says so; ``"warn"`` only warns.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
from scipy.spatial import cKDTree

from .. import descriptors
from .._checks import OptionError, check_choice, check_int
from .._threads import blas_threads
from ..errors import PluginError
from .base import Correspondence, PointMap
from .evaluation import orientation_score
from .fmaps import (TREE_MAX_DIM, fit_descriptors, fmap_to_p2p, local_nearest, nearest,
                    neighbour_graph, p2p_to_fmap)
from .nearest import alignment_info, rigid_align

#: Default final size. ZoomOut's experiments end near 100 (SPEC section 4); on the face
#: meshes the error stops falling between 80 and 100 (benchmarks/README.md) while the cost
#: per step grows with k.
K_FINAL = 100
#: Orientation scores below this count as a flip. Correct maps on the face meshes score
#: 0.95-1.0, left-right flips -0.7 to -0.5, maps with part of the face mirrored in between.
FLIP_THRESHOLD = 0.5
INITS = ("auto", "nearest", "aligned", "descriptors")
#: ``n_samples="auto"``: this many farthest-point samples per mesh for the iterations ...
AUTO_SAMPLES = 3000
#: ... when the larger mesh has more vertices than this (below, every vertex).
AUTO_ABOVE = 12000
#: ZoomOut steps at k_final on all vertices after subsampled iterations (see ``_run``;
#: each costs a (n, k) x (k, k) product and a local search, 0.1 s at 20k vertices).
FULL_STEPS = 3


def farthest_point_sampling(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n,) indices of ``n`` points spread out by greedy farthest-point sampling (Euclidean).

    Euclidean rather than geodesic distance: O(n * len(points)) vector operations, a fraction
    of a second for 3000 samples of 20k points, and on a surface the two agree locally.
    """
    if n >= len(points):
        return np.arange(len(points))
    rng = np.random.default_rng(seed)
    # float32 and one coordinate at a time on contiguous rows: 8x faster than (n, 3) float64
    # differences (0.1 s for 3000 of 20k points; the same samples on 20k random points)
    coords = np.array(points, dtype=np.float32).T.copy()          # (3, n)
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = rng.integers(len(points))
    dist = np.full(len(points), np.inf, dtype=np.float32)      # squared distances
    acc, tmp = np.empty_like(dist), np.empty_like(dist)
    for i in range(n):
        if i:
            chosen[i] = int(dist.argmax())
        p = coords[:, chosen[i]]
        np.subtract(coords[0], p[0], out=acc)
        np.multiply(acc, acc, out=acc)
        for c in (1, 2):
            np.subtract(coords[c], p[c], out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            acc += tmp
        np.minimum(dist, acc, out=dist)
    return chosen


def zoomout_refine(fmap_ab: np.ndarray, evecs_a: np.ndarray, evecs_b: np.ndarray,
                   mass_b: np.ndarray | None, k_final: int, step: int = 1,
                   n_jobs: int = 1, neighbours_a: np.ndarray | None = None,
                   return_p2p: bool = False):
    """ZoomOut iterations on arrays: ``fmap_ab`` (k, k) -> (k_final, k_final).

    Parameters
    ----------
    fmap_ab : (k_b, k_a) array, the initial functional map A -> B
    evecs_a : (n_a, >= k_final) array (rows may be a subsample of A's vertices)
    evecs_b : (n_b, >= k_final) array (rows may be a subsample of B's vertices)
    mass_b : (n_b,) array, or None when ``evecs_b`` is a subsample (least squares then)
    k_final : int
    step : int
        Increase of k per iteration; the last step stops at ``k_final``.
    neighbours_a : (n_a, K) int array, optional
        Neighbour graph of A's rows for :func:`.fmaps.local_nearest` above dimension
        :data:`.fmaps.TREE_MAX_DIM` (None: exact search at every size).
    return_p2p : bool
        Also return the last point map B -> A (rows of ``evecs_b`` to rows of ``evecs_a``),
        the one the final functional map was computed from.
    """
    fmap = fmap_ab
    k = fmap.shape[0]
    gram_b = None if mass_b is not None else evecs_b[:, :k_final].T @ evecs_b[:, :k_final]
    p2p_ba = None
    while k < k_final:
        if neighbours_a is None or p2p_ba is None or k <= TREE_MAX_DIM:
            p2p_ba = fmap_to_p2p(fmap, evecs_a, evecs_b, n_jobs=n_jobs)      # (n_b,)
        else:
            p2p_ba = local_nearest(evecs_a[:, :k] @ fmap.T, evecs_b[:, :k], p2p_ba,
                                   neighbours_a)
        k = min(k + step, k_final)
        fmap = p2p_to_fmap(p2p_ba, evecs_a[:, :k], evecs_b[:, :k], mass_b, gram_b)
    if return_p2p:
        return fmap, p2p_ba
    return fmap


def zoomout_steps(p2p_ba: np.ndarray, evecs_a: np.ndarray, evecs_b: np.ndarray,
                  mass_b: np.ndarray, neighbours_a: np.ndarray, n_steps: int,
                  max_rounds: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """``n_steps`` ZoomOut steps at a fixed size from a point map on all vertices.

    Each step takes the M-orthonormal functional map of the point map B -> A and returns to a
    point map by the local search over ``neighbours_a`` (:func:`.fmaps.local_nearest`,
    starting at the current match). The final steps of :class:`ZoomOut` on subsampled meshes
    and the refinement of maps composed through a template (:mod:`.template`).

    Parameters
    ----------
    p2p_ba : (n_b,) int array, for every vertex of B a vertex of A
    evecs_a, evecs_b : (n_a, k), (n_b, k) arrays, the bases at the size to refine at
    mass_b : (n_b,) array, B's lumped mass
    neighbours_a : (n_a, K) int array, A's nearest vertices in 3D
    n_steps : int
        0 returns the functional map of ``p2p_ba`` and ``p2p_ba`` itself. The steps stop
        early where a step leaves the point map unchanged (the next would repeat it).

    Returns
    -------
    fmap_ab : (k, k) array, the functional map the last search followed (that of the point
        map before it; of ``p2p_ba`` itself when ``n_steps`` is 0)
    p2p_ba : (n_b,) int array
    """
    p2p_ba = np.asarray(p2p_ba)
    fmap_ab = None
    for _ in range(n_steps):
        fmap_ab = p2p_to_fmap(p2p_ba, evecs_a, evecs_b, mass_b)
        new = local_nearest(evecs_a @ fmap_ab.T, evecs_b, p2p_ba, neighbours_a,
                            max_rounds=max_rounds)
        converged = np.array_equal(new, p2p_ba)
        p2p_ba = new
        if converged:  # a fixed point: every further step would repeat this one exactly
            break
    if fmap_ab is None:
        fmap_ab = p2p_to_fmap(p2p_ba, evecs_a, evecs_b, mass_b)
    return fmap_ab, p2p_ba


def upsample_map(fmap_ab: np.ndarray, evecs_a: np.ndarray, evecs_b: np.ndarray,
                 points_b: np.ndarray, sub_a: np.ndarray, sub_b: np.ndarray,
                 p2p_sub_ba: np.ndarray, neighbours_a: np.ndarray,
                 max_rounds: int = 64) -> np.ndarray:
    """Point map B -> A on all vertices of the functional map ``fmap_ab``, from a sample map.

    Every vertex of B starts at the match of its nearest sample of B in 3D (``p2p_sub_ba``,
    sample rows of B to sample rows of A, taken back to A's vertex numbers by ``sub_a``) and
    descends over ``neighbours_a`` (A's nearest vertices in 3D, :func:`.fmaps.local_nearest`,
    up to ``max_rounds``: a start is a few vertex spacings from its target). O(n K k) instead
    of the O(n_a n_b k) of an exact search.
    """
    k_b, k_a = fmap_ab.shape
    nearest_sample = cKDTree(points_b[sub_b]).query(points_b, k=1)[1]
    start = np.asarray(sub_a)[np.asarray(p2p_sub_ba)[nearest_sample]]
    return local_nearest(evecs_a[:, :k_a] @ fmap_ab.T, evecs_b[:, :k_b], start, neighbours_a,
                         max_rounds=max_rounds)


class ZoomOut(Correspondence):
    """ZoomOut refinement from a 3D or a descriptor start; both directions.

    Parameters
    ----------
    k_init : int or None
        Size of the initial map. None: 4 (the paper) for 3D starts, 20 for descriptor starts.
    k_final : int
        Final size (default :data:`K_FINAL` = 100, see there for the reason).
    step : int
        Increase of k per iteration (1 as in the paper).
    init : {"auto", "nearest", "aligned", "descriptors"}
        Initial map (module docstring).
    n_samples : int, "auto" or None
        Farthest-point subsample of each mesh for the iterations; the final maps are then
        computed on all vertices: the local search from the nearest sample's match
        (:func:`upsample_map`), then :data:`FULL_STEPS` ZoomOut steps at ``k_final`` on all
        vertices. None: every vertex, with exact final maps. ``"auto"`` (default):
        :data:`AUTO_SAMPLES` = 3000 samples when the larger mesh has more than
        :data:`AUTO_ABOVE` = 12000 vertices, else every vertex. Why: on two 20k-vertex bumpy
        tori (k 100) every vertex took 10.5-12.7 s (exact 20k x 20k searches at k 100,
        KD-trees on 20k points), 3000 samples 1.6 s, with maps within 0.0028 sqrt(area) of
        the full ones (under half a vertex spacing); on ICT smile (11248 vertices) 3000
        samples gave errors 0.0034 / 0.0037 against 0.0034 / 0.0036; below 12000 vertices
        every vertex costs 2-8 s and a subsample loses more (GOAST smile, 7118 vertices,
        3000 samples: 0.0093 against 0.0088).
    descriptor : str
        Signature for ``init="descriptors"`` (``hwks_lab.descriptors`` name, else local WKS).
    alpha : float
        Weight of Laplacian commutativity in the descriptor fit.
    flip_check : {"fallback", "warn", "off"}
        What to do when a descriptor or nearest-point start ends in an orientation-reversing map.
    search : {"local", "exact"}
        Nearest neighbours in the spectral embedding above dimension 16: ``"exact"``
        searches all of A (blocked products); ``"local"`` (default) descends from the last
        iteration's match over the ``n_neighbours`` nearest vertices in 3D
        (:func:`.fmaps.local_nearest`). The final maps are exact unless the iterations ran
        on a subsample (``n_samples``). Measured on GOAST
        neutral -> surprise at k 100: exact 0.0280 (B -> A) in 60 s, local with 16
        neighbours 0.0279 in 6.3 s, with 8 neighbours 0.0283 in 5.5 s.
    n_neighbours : int
        Neighbourhood of the local search (16: see above).
    n_jobs : int
        KD-tree workers and BLAS threads (1 by default: with more threads than free cores
        the products were ten times slower on a shared machine; -1 leaves BLAS alone).
    seed : int
        Seed of the subsampling and the alignment's point samples.
    """

    name = "zoomout"
    summary = "ZoomOut spectral upsampling (Melzi 2019) from a 3D or descriptor start"
    needs_spectra = True

    def __init__(self, k_init: int | None = None, k_final: int = K_FINAL, step: int = 1,
                 init: str = "auto", n_samples: int | str | None = "auto",
                 descriptor: str = "wks", alpha: float = 1.0, flip_check: str = "fallback",
                 search: str = "local", n_neighbours: int = 16, n_jobs: int = 1, seed: int = 0):
        self.search = search
        self.n_neighbours = n_neighbours
        self.k_init = k_init
        self.k_final = k_final
        self.step = step
        self.init = init
        self.n_samples = n_samples
        self.descriptor = descriptor
        self.alpha = alpha
        self.flip_check = flip_check
        self.n_jobs = n_jobs
        self.seed = seed
        self._check_params()

    def _check_params(self) -> None:
        """Every parameter checked when the plugin is made, before any work."""
        check_choice(self.init, "zoomout: init", INITS)
        check_choice(self.flip_check, "zoomout: flip_check", ("fallback", "warn", "off"))
        check_choice(self.search, "zoomout: search", ("local", "exact"))
        check_int(self.k_final, "zoomout: k_final", minimum=2)
        if self.k_init is not None:
            check_int(self.k_init, "zoomout: k_init", minimum=1, maximum=self.k_final)
        check_int(self.step, "zoomout: step")
        check_int(self.n_neighbours, "zoomout: n_neighbours")
        if self.n_samples not in ("auto", None):
            check_int(self.n_samples, "zoomout: n_samples", hint="or 'auto' or None")
        if self.n_jobs != -1:
            check_int(self.n_jobs, "zoomout: n_jobs", hint="or -1")
        check_int(self.seed, "zoomout: seed", minimum=0)
        try:
            ok = float(self.alpha) >= 0 and math.isfinite(float(self.alpha))
        except (TypeError, ValueError):
            ok = False
        if not ok or isinstance(self.alpha, bool):
            raise OptionError(f"zoomout: alpha must be a finite number >= 0, got {self.alpha!r}")

    def required_k(self) -> int:
        """Eigenpairs each spectrum must hold."""
        return int(max(self.k_final, self._k_init(self.init)))

    def _n_samples(self, n_vertices: int) -> int | None:
        """Samples for the iterations on meshes whose larger one has ``n_vertices`` (None: all)."""
        n = self.n_samples
        if n == "auto":
            n = AUTO_SAMPLES if n_vertices > AUTO_ABOVE else None
        if n is None or int(n) >= n_vertices:
            return None
        return int(n)

    def _k_init(self, init: str) -> int:
        if self.k_init is not None:
            return int(self.k_init)
        return 20 if init == "descriptors" else 4

    def _check(self, spectrum_a, spectrum_b) -> None:
        self._check_params()  # a plugin whose attributes were changed after it was made
        if spectrum_a is None or spectrum_b is None:
            raise PluginError("zoomout needs the spectra of both meshes")
        need = self.required_k()
        if min(spectrum_a.k, spectrum_b.k) < need:
            raise PluginError(f"zoomout with k_final={self.k_final} needs {need} eigenpairs; "
                              f"the spectra have {spectrum_a.k} and {spectrum_b.k}")

    # -- initial maps ------------------------------------------------------------------
    def _initial_fmap(self, init, mesh_a, spectrum_a, mesh_b, spectrum_b, info) -> np.ndarray:
        k0 = self._k_init(init)
        phi_a = spectrum_a.eigenvectors[:, :k0]
        phi_b = spectrum_b.eigenvectors[:, :k0]
        if init == "descriptors":
            plugin = descriptors.get(self.descriptor)
            desc_a = np.asarray(plugin.compute(spectrum_a), dtype=np.float64)
            desc_b = np.asarray(plugin.compute(spectrum_b), dtype=np.float64)
            info["descriptor"] = repr(plugin)
            return fit_descriptors(desc_a, desc_b, spectrum_a.eigenvalues[:k0],
                                   spectrum_b.eigenvalues[:k0], phi_a, phi_b,
                                   spectrum_a.mass, spectrum_b.mass, alpha=self.alpha)
        va = mesh_a.vertices
        if init in ("aligned", "auto"):
            al = rigid_align(va, mesh_b.vertices, area_a=mesh_a.area, area_b=mesh_b.area,
                             seed=self.seed)
            va = al["transform"](va)
            info["alignment"] = alignment_info(al)
        p2p_ba = nearest(va, mesh_b.vertices, self.n_jobs)[1]
        return p2p_to_fmap(p2p_ba, phi_a, phi_b, spectrum_b.mass)

    def refine_from(self, p2p_ba, mesh_a, spectrum_a, mesh_b, spectrum_b) -> PointMap:
        """ZoomOut from a given point map ``p2p_ba`` (for every vertex of B, one of A), as
        from any start: its ``k_init`` functional map, upsampled to ``k_final``. A rough map
        from the right pose (nearest points after an alignment) becomes a ZoomOut map."""
        self._check(spectrum_a, spectrum_b)
        with blas_threads(None if self.n_jobs == -1 else max(1, self.n_jobs)):
            t0 = time.perf_counter()
            result, info = self._run("given", mesh_a, spectrum_a, mesh_b, spectrum_b,
                                     start=np.asarray(p2p_ba, dtype=np.int64))
            info.update({"method": self.name, "params": self.get_params(),
                         "k_final": int(self.k_final), "seconds": time.perf_counter() - t0})
            result.info = info
            return result

    def _run(self, init, mesh_a, spectrum_a, mesh_b, spectrum_b,
             start=None) -> tuple[PointMap, dict]:
        info: dict = {"init": init if init != "auto" else "auto: aligned nearest point",
                      "k_init": self._k_init(init)}
        t0 = time.perf_counter()
        if start is None:
            fmap0 = self._initial_fmap(init, mesh_a, spectrum_a, mesh_b, spectrum_b, info)
        else:
            k0 = self._k_init(init)
            fmap0 = p2p_to_fmap(start, spectrum_a.eigenvectors[:, :k0],
                                spectrum_b.eigenvectors[:, :k0], spectrum_b.mass)
        info["init_seconds"] = time.perf_counter() - t0
        phi_a = spectrum_a.eigenvectors[:, :self.k_final]
        phi_b = spectrum_b.eigenvectors[:, :self.k_final]
        sub_a, sub_b, mass_b = slice(None), slice(None), spectrum_b.mass
        n_samples = self._n_samples(max(len(phi_a), len(phi_b)))
        if n_samples is not None:
            sub_a = farthest_point_sampling(mesh_a.vertices, n_samples, self.seed)
            sub_b = farthest_point_sampling(mesh_b.vertices, n_samples, self.seed + 1)
            mass_b = None  # the subsample's rows are not M-orthonormal: least squares
            info["n_samples"] = int(n_samples)
        neighbours_a = None
        if self.search == "local":
            neighbours_a = neighbour_graph(mesh_a.vertices[sub_a], self.n_neighbours)
        fmap_ab, p2p_sub_ba = zoomout_refine(fmap0, phi_a[sub_a], phi_b[sub_b], mass_b,
                                             self.k_final, self.step, self.n_jobs,
                                             neighbours_a, return_p2p=True)
        fmap_ba = fmap_ab.T.copy()
        if n_samples is None:
            # the final maps on all vertices; the reverse one from the adjoint, which for the
            # near-orthogonal maps ZoomOut converges to is the inverse
            p2p_ba = fmap_to_p2p(fmap_ab, phi_a, phi_b, n_jobs=self.n_jobs)
            p2p_ab = fmap_to_p2p(fmap_ba, phi_b, phi_a, n_jobs=self.n_jobs)
        else:
            # the final maps on all vertices by the local search from the nearest sample's
            # match (:func:`upsample_map`), then FULL_STEPS ZoomOut steps at k_final on all
            # vertices: the M-orthonormal map of that point map and its local search (the
            # samples' least-squares map is rougher: ICT smile, 4000 of 11248 samples, A -> B
            # 0.0043 with no such step, 0.0038 with one, 0.0036 with three, 0.0034 with
            # every vertex)
            nb_a = neighbour_graph(mesh_a.vertices, self.n_neighbours)
            nb_b = neighbour_graph(mesh_b.vertices, self.n_neighbours)
            p2p_ba = upsample_map(fmap_ab, phi_a, phi_b, mesh_b.vertices, sub_a, sub_b,
                                  p2p_sub_ba, nb_a)
            fmap_ab, p2p_ba = zoomout_steps(p2p_ba, phi_a, phi_b, spectrum_b.mass, nb_a,
                                            FULL_STEPS)
            fmap_ba = fmap_ab.T.copy()
            p2p_sub_ab = fmap_to_p2p(fmap_ba, phi_b[sub_b], phi_a[sub_a], n_jobs=self.n_jobs)
            p2p_ab = upsample_map(fmap_ba, phi_b, phi_a, mesh_a.vertices, sub_b, sub_a,
                                  p2p_sub_ab, nb_b)
        return PointMap(p2p_ab, p2p_ba, fmap_ab, fmap_ba, info), info

    def match(self, mesh_a, spectrum_a, mesh_b, spectrum_b) -> PointMap:
        self._check(spectrum_a, spectrum_b)
        with blas_threads(None if self.n_jobs == -1 else max(1, self.n_jobs)):
            return self._match(mesh_a, spectrum_a, mesh_b, spectrum_b)

    def _match(self, mesh_a, spectrum_a, mesh_b, spectrum_b) -> PointMap:
        t0 = time.perf_counter()
        init = self.init
        result, info = self._run(init, mesh_a, spectrum_a, mesh_b, spectrum_b)
        score = orientation_score(mesh_a, mesh_b, result.p2p_ab)
        info["orientation_score"] = score
        info["flip_detected"] = bool(score < FLIP_THRESHOLD)
        if score < FLIP_THRESHOLD and self.flip_check != "off":
            message = (f"zoomout ({info['init']}): the map {mesh_a.name} -> {mesh_b.name} "
                       f"reverses orientation (score {score:.2f}): a symmetric flip")
            if self.flip_check == "fallback" and init in ("descriptors", "nearest"):
                flipped = dict(info)
                result, info = self._run("aligned", mesh_a, spectrum_a, mesh_b, spectrum_b)
                info["orientation_score"] = orientation_score(mesh_a, mesh_b, result.p2p_ab)
                info["flip_detected"] = True
                info["fallback_from"] = flipped
                message += "; replaced by the map from the rigidly aligned start"
            warnings.warn(message, RuntimeWarning, stacklevel=4)
        info.update({"method": self.name, "params": self.get_params(),
                     "k_final": int(self.k_final), "seconds": time.perf_counter() - t0})
        result.info = info
        return result
