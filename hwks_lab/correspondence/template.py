"""Cohort correspondence through a template: one map per subject, pair maps by composition.

A study of N subjects needs N(N-1)/2 pairwise maps; dense phenotyping pipelines instead map
every subject once to one template T and compare subjects through it (N maps, consistent by
construction). The pieces, each usable alone on meshes and spectra:

1. :func:`~.template_choice.choose_template` picks a representative subject, the medoid of
   the shape-DNA distance (Reuter et al. 2006: the first eigenvalues, made scale-free by
   the area; :mod:`.template_choice`); it
   reads only eigenvalues, so it needs no map and does not change when a subject is moved
   rigidly or its vertices renumbered. A user may give a mesh instead
   (:func:`build_template` with a path), or ask for ``"mean"``: the cohort's mean shape in
   the chosen subject's topology after a first round of maps, then one more round.
2. :func:`map_to_template`: the subject <-> template maps, both directions, by a registered
   correspondence (ZoomOut by default, with its rigid pre-alignment and flip check; cached on
   disk like any pair map). One independent task per subject.
3. :func:`compose`: the pair map A -> T -> B (``p2p_ab = p2p_tb[p2p_at]``), two index
   look-ups; :func:`refine_composed` optionally runs a few ZoomOut steps at full size from
   that start (:func:`.zoomout.zoomout_steps`), or :func:`zoomout_from_composed` a whole
   ZoomOut run from its small functional map (``pair_maps="zoomout"``).
4. :func:`pull_back` and :func:`aligned_positions`: a subject's descriptor field and its
   rigidly aligned vertex positions on the template's vertices (rows of a cohort table).

Map directions are in the names: ``p2p_st[i]`` is the template vertex matched to subject
vertex ``i``; ``p2p_ts[j]`` the subject vertex matched to template vertex ``j``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .._checks import check_int
from ..errors import HwksError
from ..geometry import apply, kabsch, procrustes
from ..mesh import Mesh, as_mesh
from ..spectral import compute_spectrum
from .base import PointMap
from .evaluation import orientation_score
from .fmaps import neighbour_graph
from .map_guard import pair_leak
from .pointmap import point_map
from .template_choice import (DNA_EIGENVALUES, TemplateChoice, choose_from_dna,  # noqa: F401
                              choose_template, medoid, shape_dna)
from .zoomout import K_FINAL, ZoomOut, zoomout_steps

#: ZoomOut steps run on a composed map by default (:func:`refine_composed`, ``hwks-lab
#: correspond --via``, ``hwks-lab study --correspondence template``): one. Measured by
#: ``benchmarks/bench_template.py`` on 10 face pairs with ground truth, the worst ratio of
#: composed to direct ZoomOut error was 1.61 with no step (two expressions of one ICT
#: identity, where the direct map is best), 1.13 with one, 1.09 with three: one step already
#: meets the 1.25 target, costs a third of three, and the study matrices agreed no better
#: with the identity-map truth with three (Spearman 0.905 against 0.907; "Template maps" and
#: "Template studies" in benchmarks/README.md). The one home of the default: a study used
#: one step before this constant was shared, so no study result changes.
DEFAULT_REFINE = 1
#: the most refinement steps (``--refine``). A step is a local search from the map before it,
#: and the steps stop early where the map no longer changes (a fixed point,
#: :func:`.zoomout.zoomout_steps`); the measurement above found no gain past 3.
MAX_REFINE = 50
#: Template choices besides a mesh or a path.
TEMPLATE_CHOICES = ("auto", "mean")
#: How a pair map is made from the two subject maps; the first is the default.
#: ``composed``: the map composed through the template, refined by ``refine`` ZoomOut steps
#: at the final size (:func:`refine_composed`). ``zoomout``: the composed map as the start of
#: a whole ZoomOut run (:func:`zoomout_from_composed`). ``smoother``: both, and the one that
#: carries smooth functions more smoothly (:func:`.map_guard.pair_leak`, which reads no
#: descriptor). On the faces of 24-subject sample cohorts (378 pairs each, 2,409 vertices) a
#: ZoomOut run took 0.33 s per pair against 0.63 s for a direct ZoomOut map and 0.025 s for
#: ``composed`` (benchmarks/README.md, "Pair maps as ZoomOut runs from the composed map").
PAIR_MAPS = ("composed", "zoomout", "smoother")
#: ``pair_maps="zoomout"``: the size of the functional map ZoomOut starts from. The composed
#: map's local errors (a region of one subject map that slid) live in the high frequencies, so
#: a small start drops them; too small a start drops what the template map knows as well
#: (at 4, ZoomOut's own start size, the run gave the direct map's results on 12 sample face
#: pairs; at 20 a map error of 1.14 mm against 1.29 mm direct and 1.24 mm composed; at 40
#: the slid regions partly stayed). 20 is also ZoomOut's start size from descriptors.
ZOOMOUT_START_K = 20


@dataclass
class TemplateMap:
    """Maps between one subject S and the template T, both directions (mesh vertex order)."""

    p2p_st: np.ndarray          # (n_s,) int64: for every vertex of S, a vertex of T
    p2p_ts: np.ndarray          # (n_t,) int64: for every vertex of T, a vertex of S
    info: dict = field(default_factory=dict)

    @classmethod
    def from_point_map(cls, pm: PointMap) -> "TemplateMap":
        """From a :class:`PointMap` computed with the subject as A and the template as B."""
        return cls(np.asarray(pm.p2p_ab, dtype=np.int64), np.asarray(pm.p2p_ba, dtype=np.int64),
                   dict(pm.info))


# ---------------------------------------------------------------------------------------
# one map per subject, composition, refinement
# ---------------------------------------------------------------------------------------
def map_to_template(mesh, spectrum, template, template_spectrum, correspondence="zoomout",
                    cache="default", **params) -> TemplateMap:
    """Subject <-> template maps, both directions (one independent task per subject).

    Parameters
    ----------
    mesh, spectrum : the subject and its spectrum
    template, template_spectrum : the template and its spectrum
    correspondence : str or Correspondence
        Any registered method (default ZoomOut: rigid pre-alignment, flip check).
    cache : where pair maps are cached (:func:`.pointmap.point_map`)
    **params : parameters of the method

    Returns
    -------
    TemplateMap
        ``info`` is the method's: for ZoomOut ``orientation_score`` and ``flip_detected``. A
        flip of the aligned start is reported, not replaced (ZoomOut falls back only from
        descriptor and nearest-point starts); it would spoil every pair of this subject, so
        a study should check it.
    """
    pm = point_map(mesh, spectrum, template, template_spectrum, correspondence, cache=cache,
                   **params)
    tm = TemplateMap.from_point_map(pm)
    tm.info.update(subject=mesh.name, template=template.name)
    return tm


def compose(map_a: TemplateMap, map_b: TemplateMap) -> PointMap:
    """Pair maps through the template: ``p2p_ab = p2p_tb[p2p_at]`` and the reverse.

    O(n_a + n_b) index look-ups; ``map_a`` and ``map_b`` must share one template.
    """
    n_t = len(map_a.p2p_ts)
    if len(map_b.p2p_ts) != n_t:
        raise HwksError(f"compose: the maps go to different templates ({n_t} and "
                        f"{len(map_b.p2p_ts)} template vertices)")
    p2p_ab = map_b.p2p_ts[map_a.p2p_st]                 # (n_a,) A -> T -> B
    p2p_ba = map_a.p2p_ts[map_b.p2p_st]                 # (n_b,) B -> T -> A
    info = {"method": "template", "refine": 0,
            "template": map_a.info.get("template"),
            "subjects": [map_a.info.get("subject"), map_b.info.get("subject")]}
    return PointMap(p2p_ab, p2p_ba, info=info)




def check_refine(steps, option: str = "refine") -> int:
    """``steps`` as an int in ``[0, MAX_REFINE]``, or an error naming ``option``."""
    return check_int(steps, option, minimum=0, maximum=MAX_REFINE, hint="ZoomOut steps")


def refine_composed(pm: PointMap, mesh_a, spectrum_a, mesh_b, spectrum_b,
                    steps: int = DEFAULT_REFINE, k: int | None = None,
                    n_neighbours: int = 16, neighbours=None) -> PointMap:
    """``steps`` ZoomOut steps at size ``k`` from a composed map, each direction on its own.

    Parameters
    ----------
    pm : PointMap from :func:`compose` (A -> B and B -> A)
    mesh_a, spectrum_a, mesh_b, spectrum_b : the pair
    steps : int
        0 returns ``pm`` unchanged.
    k : int or None
        Basis size (None: the ZoomOut default :data:`.zoomout.K_FINAL`, capped by the spectra).
    n_neighbours : int
        Neighbourhood of the local search (as ZoomOut's).
    neighbours : ((n_a, K), (n_b, K)) int arrays, optional
        Each mesh's nearest vertices in 3D (:func:`.fmaps.neighbour_graph` of its vertices),
        for a caller that reuses them over many pairs; None: computed here.

    Returns
    -------
    PointMap with both point maps refined and the functional maps they followed.
    """
    check_refine(steps)
    if steps == 0:
        return pm
    t0 = time.perf_counter()
    k = min(K_FINAL if k is None else int(k), spectrum_a.k, spectrum_b.k)
    phi_a = spectrum_a.eigenvectors[:, :k]
    phi_b = spectrum_b.eigenvectors[:, :k]
    if neighbours is None:
        neighbours = (neighbour_graph(mesh_a.vertices, n_neighbours),
                      neighbour_graph(mesh_b.vertices, n_neighbours))
    nb_a, nb_b = neighbours
    fmap_ab, p2p_ba = zoomout_steps(pm.p2p_ba, phi_a, phi_b, spectrum_b.mass, nb_a, steps)
    fmap_ba, p2p_ab = zoomout_steps(pm.p2p_ab, phi_b, phi_a, spectrum_a.mass, nb_b, steps)
    info = {**pm.info, "refine": int(steps), "refine_k": int(k),
            "refine_seconds": time.perf_counter() - t0}
    return PointMap(p2p_ab, p2p_ba, fmap_ab, fmap_ba, info)


def check_pair_maps(mode, option: str = "pair_maps", refine=None) -> str:
    """``mode`` if it is one of :data:`PAIR_MAPS`, else an error naming ``option``; an
    error too where ``refine`` is given for ZoomOut-run pair maps, which it cannot refine."""
    if not isinstance(mode, str) or mode not in PAIR_MAPS:
        raise HwksError(f"{option} must be one of {', '.join(PAIR_MAPS)}, got {mode!r}")
    if refine is not None and mode == PAIR_MAPS[1]:
        raise HwksError(f"refine {refine!r} refines composed pair maps; {option} "
                        f"'{mode}' runs ZoomOut from them instead: leave refine out")
    return mode


def zoomout_from_composed(pm: PointMap, mesh_a, spectrum_a, mesh_b, spectrum_b,
                          zoomout=None) -> PointMap:
    """A whole ZoomOut run from a composed map (``pair_maps="zoomout"``).

    The composed map B -> A becomes a functional map of size :data:`ZOOMOUT_START_K`, which
    ZoomOut upsamples to its final size as from any start (:meth:`.zoomout.ZoomOut.refine_from`:
    farthest-point samples on large meshes, the local search, both directions). The start
    keeps the template map's coarse correspondence and drops its local errors, which the few
    steps at the final size of :func:`refine_composed` cannot leave (each is a local search
    from the map before it).

    Parameters
    ----------
    pm : PointMap from :func:`compose`
    mesh_a, spectrum_a, mesh_b, spectrum_b : the pair
    zoomout : ZoomOut, optional
        Its parameters (final size, samples, search) are used, with ``k_init`` set to
        :data:`ZOOMOUT_START_K` (capped by its ``k_final``); None: ZoomOut's defaults.

    Returns
    -------
    PointMap; ``info`` has the composed map's entries, ZoomOut's, and ``pair_maps``.
    """
    zo = zoomout if isinstance(zoomout, ZoomOut) else ZoomOut()
    zo = zo.set_params(k_init=min(ZOOMOUT_START_K, zo.k_final))
    out = zo.refine_from(pm.p2p_ba, mesh_a, spectrum_a, mesh_b, spectrum_b)
    out.info = {**pm.info, **out.info, "method": "template", "pair_maps": PAIR_MAPS[1],
                "start_k": int(zo.k_init)}
    return out


def _pair_map(pm: PointMap, pair, mode: str, refine: int, neighbours, zoomout) -> PointMap:
    """The pair map of ``mode`` from the composed map ``pm`` (:func:`composed_map`)."""
    if mode == PAIR_MAPS[1]:
        return zoomout_from_composed(pm, *pair, zoomout)
    refined = refine_composed(pm, *pair, refine, neighbours=neighbours)
    if mode == PAIR_MAPS[0]:
        return refined
    run = zoomout_from_composed(pm, *pair, zoomout)
    leak = {name: pair_leak(m.p2p_ab, m.p2p_ba, pair[1], pair[3])
            for name, m in (("composed", refined), ("zoomout", run))}
    kept = "zoomout" if leak["zoomout"] < leak["composed"] else "composed"
    out = run if kept == "zoomout" else refined
    out.info = {**out.info, "pair_maps": mode, "kept": kept, "leaks": leak}
    return out


def composed_map(map_a: TemplateMap, map_b: TemplateMap, mesh_a=None, spectrum_a=None,
                 mesh_b=None, spectrum_b=None, refine: int = DEFAULT_REFINE,
                 neighbours=None, score: bool = True, pair_maps: str = PAIR_MAPS[0],
                 zoomout=None) -> PointMap:
    """The pair map A <-> B through the template: composed and refined by ``refine``
    ZoomOut steps (``pair_maps="composed"``), a ZoomOut run from the composed map
    (``"zoomout"``, :func:`zoomout_from_composed`; ``refine`` is not used, ``zoomout`` gives
    ZoomOut's parameters), or the smoother of the two (``"smoother"``: the lower
    :func:`.map_guard.pair_leak`; ``info`` has both leaks and ``kept``).

    The meshes and spectra are needed when ``refine > 0`` or for ``"zoomout"`` and
    ``"smoother"`` (``neighbours``: see :func:`refine_composed`). With the meshes and
    ``score``, ``info`` holds the orientation score of the result
    (:func:`.evaluation.orientation_score`; a study, which reads no pair map's score, passes
    ``score=False``: 12% of a 50k-vertex pair map's time).
    """
    check_pair_maps(pair_maps)
    pm = compose(map_a, map_b)
    if pair_maps != PAIR_MAPS[0] or refine:
        if any(x is None for x in (mesh_a, spectrum_a, mesh_b, spectrum_b)):
            raise HwksError("composed_map: "
                            + (f"pair_maps {pair_maps}" if pair_maps != PAIR_MAPS[0]
                               else "refine > 0") + " needs both meshes and both spectra")
        pm = _pair_map(pm, (mesh_a, spectrum_a, mesh_b, spectrum_b), pair_maps, refine,
                       neighbours, zoomout)
    if score and mesh_a is not None and mesh_b is not None:
        pm.info["orientation_score"] = orientation_score(mesh_a, mesh_b, pm.p2p_ab)
    return pm


# ---------------------------------------------------------------------------------------
# subjects on the template's vertices
# ---------------------------------------------------------------------------------------
def pull_back(values: np.ndarray, tmap: TemplateMap) -> np.ndarray:
    """A subject's per-vertex field on the template vertices: ``values[p2p_ts]``.

    ``values`` is (n_s,) or (n_s, d); the result (n_t,) or (n_t, d).
    """
    values = np.asarray(values)
    n_s = int(tmap.p2p_st.shape[0])
    if values.shape[:1] != (n_s,):
        raise HwksError(f"pull_back: the field has {values.shape[0] if values.ndim else 0} rows, "
                        f"the subject {tmap.info.get('subject', '')!s} has {n_s} vertices")
    return values[tmap.p2p_ts]


def aligned_positions(mesh, template, tmap: TemplateMap) -> np.ndarray:
    """(n_t, 3) the subject's matched vertices, rigidly aligned onto the template.

    Row ``j`` is the subject vertex ``p2p_ts[j]`` after the rotation and translation that
    best fit all matched points onto the template's (Kabsch, least squares; no scaling, so
    size stays in the positions, as in a Procrustes form space).
    """
    points = mesh.vertices[tmap.p2p_ts]                             # (n_t, 3)
    return apply(template_motion(mesh, template, tmap), points)


def template_motion(mesh, template, tmap: TemplateMap) -> np.ndarray:
    """(4, 4) the rigid motion :func:`aligned_positions` applies to the subject's matched
    vertices (rotation ``[:3, :3]``, translation ``[:3, 3]``). A face scanned with its skull
    is carried into the skull's frame by the skull's motion (:mod:`hwks_lab.studies.prediction`)."""
    return kabsch(mesh.vertices[tmap.p2p_ts], template.vertices)


#: a map fitting this many times worse than the cohort's median is suspect
SUSPECT_FACTOR = 3.0


def map_residual(positions, template) -> float:
    """How badly a subject's matched vertices fit the template's, without size: the RMS
    distance after the best similarity transform (Procrustes with scaling), divided by the
    template's RMS distance to its centroid (so 0 for a subject that is a scaled, moved copy
    of the template through a right map).

    A right map between two shapes of one kind leaves the shape difference; a wrong one
    (matched vertices from elsewhere on the subject) leaves much more, whatever the size.
    """
    p = np.asarray(positions, dtype=np.float64)
    t = np.asarray(template.vertices, dtype=np.float64)
    rot, scale, shift = procrustes(p, t, scale=True)
    misfit = np.sqrt(((scale * p @ rot.T + shift - t) ** 2).sum(axis=1).mean())
    size = np.sqrt(((t - t.mean(axis=0)) ** 2).sum(axis=1).mean())
    return float(misfit / max(size, 1e-300))


def suspect_maps(residuals, factor: float = SUSPECT_FACTOR) -> np.ndarray:
    """Indices of the maps whose :func:`map_residual` exceeds ``factor`` times the median of
    the cohort's (the template's own map, residual 0, left out of the median); none with
    fewer than three other maps, where a median says nothing."""
    r = np.asarray(residuals, dtype=np.float64)
    if np.count_nonzero(r > 0) < 3:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(r > factor * median_residual(r))


def median_residual(residuals) -> float:
    """The median of the maps' residuals, the template's own (0) left out; 0 with none."""
    r = np.asarray(residuals, dtype=np.float64)
    return float(np.median(r[r > 0])) if np.any(r > 0) else 0.0


# ---------------------------------------------------------------------------------------
# the whole cohort (a study calls the per-subject pieces itself, as separate tasks)
# ---------------------------------------------------------------------------------------
@dataclass
class CohortTemplate:
    """A cohort's template and every subject's map to it (in the order of the meshes given)."""

    template: object            # Mesh
    spectrum: object            # the template's Spectrum
    maps: list                  # TemplateMap per subject
    choice: TemplateChoice | None = None
    info: dict = field(default_factory=dict)


def identity_template_map(mesh) -> TemplateMap:
    """The map of the subject that is itself the template."""
    idx = np.arange(mesh.n_vertices, dtype=np.int64)
    return TemplateMap(idx, idx.copy(), {"method": "identity", "subject": mesh.name,
                                         "template": mesh.name, "seconds": 0.0})


def mean_shape(template, meshes, maps, name: str | None = None):
    """The mean of the subjects' :func:`aligned_positions`, with the template's faces."""
    total = np.zeros_like(template.vertices)
    for mesh, tmap in zip(meshes, maps):
        total += aligned_positions(mesh, template, tmap)
    return Mesh(total / len(maps), template.faces, name=name or f"mean-on-{template.name}")


def _map_all(meshes, spectra, template, template_spectrum, skip, correspondence, cache,
             progress, params):
    maps = []
    for i, (mesh, spec) in enumerate(tqdm(list(zip(meshes, spectra)), desc="maps to template",
                                          unit="subject", disable=not progress)):
        if i == skip:
            maps.append(identity_template_map(mesh))
        else:
            maps.append(map_to_template(mesh, spec, template, template_spectrum, correspondence,
                                        cache, **params))
    return maps


def build_template(meshes, spectra, template="auto", *, correspondence="zoomout",
                   cache="default", n_eigenvalues: int = DNA_EIGENVALUES, progress: bool = True,
                   **params) -> CohortTemplate:
    """Choose (or read) a template and map every subject to it.

    Parameters
    ----------
    meshes, spectra : sequences, one Spectrum per Mesh (one modality)
    template : "auto", "mean", a path or a Mesh
        ``"auto"``: :func:`.template_choice.choose_template` (the subject's own map is the
        identity);
        ``"mean"``: the auto template's topology carrying the mean of every subject's
        :func:`aligned_positions` after a first round of maps, then a second round onto it;
        a path or Mesh: that mesh (spectrum computed with the subjects' ``k``).
    correspondence, cache, **params : as :func:`map_to_template`
    progress : bool
        A progress bar over subjects.

    Returns
    -------
    CohortTemplate
    """
    meshes, spectra = list(meshes), list(spectra)
    if len(meshes) != len(spectra) or not meshes:
        raise HwksError(f"build_template: {len(meshes)} meshes and {len(spectra)} spectra; "
                        "give one spectrum per mesh, at least one")
    if not isinstance(template, Mesh) and not (isinstance(template, str)
                                               and template in TEMPLATE_CHOICES):
        if not isinstance(template, (str, Path)) or not Path(template).is_file():
            raise HwksError(f"template must be one of {TEMPLATE_CHOICES}, a mesh or the path "
                            f"of a mesh file; {template!r} is none of these")
    t0 = time.perf_counter()
    choice = None
    k = min(s.k for s in spectra)
    if isinstance(template, str) and template in TEMPLATE_CHOICES:
        choice = choose_template(meshes, spectra, n_eigenvalues)
        mesh_t, spec_t, skip = meshes[choice.index], spectra[choice.index], choice.index
    else:
        mesh_t = as_mesh(template)
        spec_t, skip = compute_spectrum(mesh_t, k, cache=cache), None
    maps = _map_all(meshes, spectra, mesh_t, spec_t, skip, correspondence, cache, progress,
                    params)
    info = {"template": mesh_t.name, "kind": template if isinstance(template, str)
            and template in TEMPLATE_CHOICES else "given", "rounds": 1}
    if isinstance(template, str) and template == "mean":
        mesh_t = mean_shape(mesh_t, meshes, maps)
        spec_t = compute_spectrum(mesh_t, k, cache=cache)
        maps = _map_all(meshes, spectra, mesh_t, spec_t, None, correspondence, cache, progress,
                        params)
        info.update(template=mesh_t.name, rounds=2)
    info["seconds"] = time.perf_counter() - t0
    return CohortTemplate(mesh_t, spec_t, maps, choice, info)
