"""Consistent refinement of a cohort's template maps: groupwise, through a shape model.

A template study maps each subject S_i to one template T alone (:mod:`.template`). On the
renumbered 24-subject jaw-coupled sample cohort 12 of 23 skull maps erred more than 3 mm
(mean 3.5 mm). Nearest points from the true similarity pose err 0.48 mm, and 2 ZoomOut steps
at k = 100 from them 0.58 mm; but a whole ZoomOut from that right start returns the same slid
maps as from the rigid alignment (:func:`.nearest.rigid_align`, its pose 4 degrees off on
average): 3.47 mm on that cohort, 4.44 mm on a second (against 4.43), and k_init 40 instead
of 4 still 2.56 mm. The slid maps are ZoomOut's own fixed points, smooth and as good as the
truth by every measure one pair gives (misfit after a similarity fit, WKS discrepancy, the
commutativity of the functional map), so a right map needs a right pose and few steps.

The cohort can: with the right maps the subjects' matched points lie near a space of few
shape modes (the sample generator's skulls have a handful), with slid maps they do not
(leave-one-out reconstruction RMS with 8 modes: 0.7-1.5 mm for the true maps, 1.6-3.9 mm
for today's). :func:`refine_maps` makes that the criterion, in rounds:

1. every subject's matched points, similarity-fitted onto the cohort mean
   (:func:`cohort_mean`), are scored by their leave-one-out reconstruction error from the
   others' principal modes (:func:`model_scores`); the best-scored share of the cohort
   (``trust``) forms the shape model (mean and ``modes`` principal modes);
2. each other subject's pose is searched around its current one (rotations and shifts, a
   pattern search from ``max_degrees`` down to a quarter degree) for the pose whose
   nearest-point map onto the mean fits the model best (:func:`fit_pose`); the map is
   then the nearest points both ways at that pose;
3. after the last round, the subjects the model still fits worst are searched again from
   turned starts (:func:`search_again`); those still over its bound are *poorly fitted*;
4. ``polish_steps`` ZoomOut steps on each refined map (:func:`polish`).

O(N) per round: one SVD of the trusted subjects' positions per subject left out, and per
subject a few hundred nearest-point queries of the template's size.

Measured with the maps alone (renumbered 24-subject jaw cohorts of seeds 0, 1, 2,
``benchmarks/bench_template_maps.py``, benchmarks/README.md "Consistent template maps"):
skulls 3.47, 4.43, 3.53 -> **0.71, 3.71, 1.55 mm** mean error, maps over 5 mm 5, 11, 6 ->
1, 9, 3, 10-12 CPU s for 3 rounds; in a whole study of 140 such subjects 2.89 -> 0.71 mm;
sample faces 1.15, 1.53, 1.26 -> 1.21, 1.99, 1.62 and the 20 ICT faces 0.35 -> 0.46,
worse (a nearest-point map at any pose is rougher than their unslid ZoomOut maps). So this
is for slid poses of smooth shapes (skulls), not for faces; :mod:`.map_guard` chooses per
cohort, and no default uses it. The model needs many more subjects than modes (8
subjects, 6 modes, every map slid 5 degrees: 3 of 7 fixed; of 10: the tests' bound holds).

Why this and not the alternatives the issue names: rounds of re-mapping onto the cohort
mean start from the same poses and keep a slide (measured: 2 rounds, 3.32 -> 3.04 mm);
rotation synchronisation over 72 pairwise rigid alignments left 3.6 degrees of mean pose
error (3.9 mm); a shape model fitted from all maps takes the slides into its modes (3.32 ->
2.44 mm in 4 rounds). Consistent ZoomOut (not run) refines intrinsically from the same
starts, and no intrinsic measure above tells a slid map from the true one.
Gross failures (a map turned or mirrored) lie outside the pose search: :mod:`.map_repair`
finds them against the cohort mean and redoes them from a rigid start onto the mean.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from tqdm.auto import tqdm

from ..errors import HwksError
from ..geometry import procrustes
from .fmaps import neighbour_graph
from .template import TemplateMap
from .zoomout import ZoomOut, zoomout_steps

#: Rounds of :func:`refine_maps`: the renumbered jaw cohort's skulls 3.47 mm before, 0.90 after
#: 3 (a first search, steps down to half a degree: 2.00, 1.39, 1.14 mm after 1, 2, 3).
ROUNDS = 3
#: Principal modes of the shape model.
MODES = 6
#: Share of the cohort, best scored first, that forms the shape model.
TRUST = 0.4
#: Largest first step of the pose search, in degrees (then halved down to a quarter degree).
MAX_DEGREES = 4.0
#: Shift step per degree of rotation, in % of the mean's RMS radius (sample skulls: about 1 mm).
SHIFT_PER_DEGREE = 1.25
#: A subject whose model error after the rounds is over this many times the cohort's median
#: is searched again from turned starts (:func:`search_again`).
SECOND_FACTOR = 1.5
#: The turns, in degrees, of those starts: each sign about each axis.
SECOND_TURNS = (4.0, 8.0)
#: ZoomOut steps on each refined map at the end (:func:`polish`): the jaw cohort's faces
#: 2.11 mm mean error with none, 1.20 with 2 (today's maps 1.15); its skulls 0.90 and 0.93.
POLISH_STEPS = 2
#: The spectrum size of those steps, and of every ZoomOut step here.
POLISH_K = 100
#: 3D neighbours of the local spectral search (as ZoomOut's).
N_NEIGHBOURS = 16


def pose(points: np.ndarray, target: np.ndarray):
    """``(rot, scale, shift)`` of the similarity fit of ``points`` rows onto ``target`` rows."""
    return procrustes(np.asarray(points, dtype=np.float64),
                      np.asarray(target, dtype=np.float64), scale=True)


def posed_vertices(vertices: np.ndarray, matched: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(n, 3) all ``vertices`` moved by the similarity fit of ``matched`` onto ``target``."""
    rot, scale, shift = pose(matched, target)
    return scale * np.asarray(vertices, dtype=np.float64) @ rot.T + shift


def misfit(vertices: np.ndarray, target: np.ndarray, tmap: TemplateMap) -> float:
    """RMS distance of the subject's matched points to ``target`` (T's topology) after the
    similarity fit, over the target's RMS radius: 0 for a scaled, moved copy through a right
    map (:func:`.template.map_residual`'s measure, against any target)."""
    t = np.asarray(target, dtype=np.float64)
    matched = np.asarray(vertices, dtype=np.float64)[tmap.p2p_ts]
    rot, scale, shift = pose(matched, t)
    rms = np.sqrt(((scale * matched @ rot.T + shift - t) ** 2).sum(axis=1).mean())
    return float(rms / max(np.sqrt(((t - t.mean(axis=0)) ** 2).sum(axis=1).mean()), 1e-300))


def cohort_mean(vertex_sets, maps, target: np.ndarray, trusted=None,
                iterations: int = 2) -> np.ndarray:
    """(n_t, 3) the mean shape of the subjects' matched points (generalised Procrustes).

    Each subject's matched points ``vertices[p2p_ts]`` are similarity-fitted onto the
    current mean (first onto ``target``, T's vertices) and averaged; ``iterations`` times.
    ``trusted``: a boolean per subject, the maps to average (None: all).
    """
    keep = np.ones(len(maps), bool) if trusted is None else np.asarray(trusted, bool)
    if not keep.any():
        raise HwksError("cohort_mean: no map to average")
    matched = [np.asarray(v, dtype=np.float64)[m.p2p_ts]
               for v, m, k in zip(vertex_sets, maps, keep) if k]
    mean = np.asarray(target, dtype=np.float64)
    size = np.sqrt(((mean - mean.mean(axis=0)) ** 2).sum(axis=1).mean())
    for _ in range(iterations):
        total = np.zeros_like(mean)
        for p in matched:
            rot, scale, shift = pose(p, mean)
            total += scale * p @ rot.T + shift
        mean = total / len(matched)
        # keep the target's size and place (the mean of scaled fits shrinks a little)
        c = mean.mean(axis=0)
        mean = (mean - c) * size / np.sqrt(((mean - c) ** 2).sum(axis=1).mean()) + c
    return mean


def polish(tmap: TemplateMap, spectrum, template_spectrum, neighbours_s, neighbours_t,
           steps: int = 1, k: int = POLISH_K) -> TemplateMap:
    """``steps`` ZoomOut steps at size ``k`` on both directions of a subject's map."""
    if steps == 0:
        return tmap
    k = min(int(k), spectrum.k, template_spectrum.k)
    phi_s, phi_t = spectrum.eigenvectors[:, :k], template_spectrum.eigenvectors[:, :k]
    _, p2p_st = zoomout_steps(tmap.p2p_st, phi_t, phi_s, spectrum.mass, neighbours_t, steps)
    _, p2p_ts = zoomout_steps(tmap.p2p_ts, phi_s, phi_t, template_spectrum.mass, neighbours_s,
                              steps)
    return TemplateMap(p2p_st, p2p_ts, dict(tmap.info))


def zoomout_from(tmap: TemplateMap, mesh, spectrum, template, template_spectrum,
                 plugin=None) -> TemplateMap:
    """ZoomOut from a subject's map as its start (:meth:`.zoomout.ZoomOut.refine_from`;
    ``plugin``: a ZoomOut instance, default ZoomOut's defaults), subject as A, template as B.

    For a map redone from a fresh pose (:func:`.map_repair.redo_map`): its nearest points
    are right in the large and rough in the small, which a few steps at the final size do
    not mend (a jaw-open sample face redone onto the cohort mean: 0.030 sqrt(area) mean
    error after 2 steps at k = 100, against 0.0005 for ZoomOut from the same start; the
    test of the study's repair).
    """
    plugin = plugin if isinstance(plugin, ZoomOut) else ZoomOut()
    pm = plugin.refine_from(tmap.p2p_ts, mesh, spectrum, template, template_spectrum)
    return TemplateMap(np.asarray(pm.p2p_ab, dtype=np.int64),
                       np.asarray(pm.p2p_ba, dtype=np.int64), {**tmap.info, **pm.info})


def angle_between(rot_a: np.ndarray, rot_b: np.ndarray) -> float:
    """Degrees of the rotation taking ``rot_a`` to ``rot_b``."""
    c = (np.trace(rot_a.T @ rot_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _pose_rows(vertex_sets, p2p_ts_list, mean) -> np.ndarray:
    """(N, 3 n_t) each subject's matched points similarity-fitted onto ``mean``, as rows."""
    return np.stack([posed_vertices(v, np.asarray(v)[t], mean)[t].ravel()
                     for v, t in zip(vertex_sets, p2p_ts_list)])


def shape_model(rows: np.ndarray, modes: int):
    """``(mean row, (m, 3 n_t) principal modes)`` of ``rows``, ``m <= len(rows) - 1``."""
    mu = rows.mean(axis=0)
    _, _, vt = np.linalg.svd(rows - mu, full_matrices=False)
    return mu, vt[:min(int(modes), len(rows) - 1)]


def reconstruction_error(row: np.ndarray, model) -> float:
    """RMS distance per vertex between ``row`` and its projection onto ``model``."""
    mu, basis = model
    r = row - mu
    r = r - basis.T @ (basis @ r)
    return float(np.sqrt((r.reshape(-1, 3) ** 2).sum(axis=1).mean()))


def model_scores(rows: np.ndarray, modes: int = MODES) -> np.ndarray:
    """(N,) each row's :func:`reconstruction_error` from the model of the other rows."""
    n = len(rows)
    return np.array([reconstruction_error(rows[i], shape_model(np.delete(rows, i, 0), modes))
                     for i in range(n)])


class MovingNearest:
    """The nearest ``tree`` point to each query row, for queries that move a little from
    call to call (:func:`fit_pose`'s trials): exactly the tree's answer, read from each
    query's ``k`` nearest points at an anchor position.

    A point outside a query's ``k`` candidates lies at least ``reach`` (the k-th distance at
    the anchor) from the anchor, so at least ``reach - moved`` from the moved query: where
    the best candidate is nearer than that it is the nearest point, elsewhere the tree is
    asked. When more than ``renew`` of the queries need the tree, the anchor moves to them.
    On the 24-subject sample jaw cohort's skulls and faces (about 2,500 vertices) it made
    :func:`refine_maps` 1.57x and 1.56x cheaper (k 12, renew 0.5; the same maps).
    """

    def __init__(self, tree: cKDTree, queries: np.ndarray, k: int = 12, renew: float = 0.5):
        self.tree, self.k, self.renew = tree, int(k), float(renew)
        self._anchor(np.asarray(queries, dtype=np.float64))

    def _anchor(self, q: np.ndarray) -> np.ndarray:
        dist, self.candidates = self.tree.query(q, k=self.k)
        self.anchor, self.reach = q, dist[:, -1]
        self.rows = self.tree.data[self.candidates]          # (n, k, 3)
        return self.candidates[:, 0]

    def query(self, queries: np.ndarray) -> np.ndarray:
        """(n,) the index of each query's nearest point."""
        q = np.asarray(queries, dtype=np.float64)
        diff = self.rows - q[:, None, :]
        d2 = np.einsum("ijk,ijk->ij", diff, diff)
        j = d2.argmin(axis=1)
        at = np.arange(len(q))
        moved = np.sqrt(((q - self.anchor) ** 2).sum(axis=1))
        # a margin for rounding: the tree's distances and these may differ in the last bits
        unsure = np.sqrt(d2[at, j]) >= (self.reach - moved) * (1.0 - 1e-9)
        if unsure.mean() > self.renew:
            return self._anchor(q)
        best = self.candidates[at, j]
        if unsure.any():
            best[unsure] = self.tree.query(q[unsure])[1]
        return best


def fit_pose(vertices, start_p2p_ts, mean: np.ndarray, model, max_degrees: float = MAX_DEGREES):
    """The subject's map at the pose, near its current one, that fits ``model`` best.

    The subject is posed by the similarity fit of its current matches onto ``mean``; then a
    pattern search over three rotation angles (about the posed centroid) and three shifts,
    steps ``max_degrees`` halved down to a quarter degree (shifts: :data:`SHIFT_PER_DEGREE`
    percent of the mean's RMS radius per degree), each trial scored by the model's
    :func:`reconstruction_error` of its nearest-point map onto ``mean``.

    Returns
    -------
    (TemplateMap, score) : the nearest-point maps both ways at the best pose, and its score
    """
    v = np.asarray(vertices, dtype=np.float64)
    start = posed_vertices(v, v[start_p2p_ts], mean)
    centre = start.mean(axis=0)
    radius = np.sqrt(((mean - mean.mean(axis=0)) ** 2).sum(axis=1).mean())
    shift_unit = SHIFT_PER_DEGREE * radius / 100.0
    # built once: the trials move the mean instead, a little from one to the next
    nearest = MovingNearest(cKDTree(start), mean)

    def place(p):
        rot = Rotation.from_rotvec(np.radians(p[:3])).as_matrix()
        return (start - centre) @ rot.T + centre + p[3:] * shift_unit

    scored: dict = {}   # a pose met again (the search steps back and forth) is not rescored

    def score(p):
        key = tuple(p)  # sums of halved steps: exact in binary
        if key not in scored:
            scored[key] = _score(p)
        return scored[key]

    def _score(p):
        # the subject turned by R about its centre and shifted is the mean turned back
        rot = Rotation.from_rotvec(np.radians(p[:3])).as_matrix()
        p2p_ts = nearest.query((mean - centre - p[3:] * shift_unit) @ rot + centre)
        matched = start[p2p_ts]
        return reconstruction_error(posed_vertices(matched, matched, mean).ravel(), model)

    p, best = np.zeros(6), score(np.zeros(6))
    step = float(max_degrees)
    while step >= 0.25:
        improved = True
        while improved:
            improved = False
            for d in range(6):
                for sign in (1.0, -1.0):
                    q = p.copy()
                    q[d] += sign * step
                    s = score(q)
                    if s < best - 1e-12:
                        p, best, improved = q, s, True
                        break
        step /= 2
    moved = place(p)
    tmap = TemplateMap(cKDTree(mean).query(moved)[1].astype(np.int64),
                       cKDTree(moved).query(mean)[1].astype(np.int64))
    tmap.info["pose_search"] = {"degrees": p[:3].tolist(), "shift": (p[3:] * shift_unit).tolist()}
    return tmap, best


@dataclass
class Refinement:
    """What :func:`refine_maps` did: the maps and each subject's score before and after."""

    maps: list                       # TemplateMap per subject
    mean: np.ndarray                 # (n_t, 3) the last round's mean shape
    score_before: np.ndarray         # (N,) leave-one-out model error of the given maps
    score_after: np.ndarray          # (N,) the same of the returned maps
    trusted: list                    # the last round's model subjects
    pose_change: np.ndarray          # (N,) degrees between the given and the returned map's pose
    info: dict = field(default_factory=dict)
    searched_again: list = field(default_factory=list)   # subjects of the second search
    poorly_fitted: list = field(default_factory=list)    # ... still over its bound after it


def search_again(vertices, p2p_ts, mean: np.ndarray, rows: np.ndarray, scores: np.ndarray,
                 trusted, skip=None, modes: int = MODES, factor: float = SECOND_FACTOR,
                 turns=SECOND_TURNS, max_degrees: float = MAX_DEGREES):
    """The subjects the shape model still fits worst, searched again from turned starts.

    A subject whose ``scores`` entry (leave-one-out model error, :func:`model_scores` of
    ``rows``) is over ``factor`` times the cohort's median (``skip``, the template, left
    out) is searched again (:func:`fit_pose`, the model of the ``trusted`` subjects but
    itself) from its current pose and from that pose turned by each of ``turns`` degrees,
    either sign, about each axis; the best-scored result is kept. The local search cannot
    leave a pose that a wrong model of a few subjects fits a little better than its
    neighbours. Measured with the maps alone (``benchmarks/bench_template_maps.py``, after
    2 ZoomOut steps), the sample skulls searched again ended at 7.94 and 0.84 mm mean error
    (seed 0; 7.96 and 5.81 without it), 9.42 (seed 1; 8.15) and 1.37 (seed 2; 8.54), for
    1.4-4.0 CPU s a cohort of 24.

    Returns
    -------
    (better, searched, poor) : ``{subject: TemplateMap}`` of the new maps, the subjects
        searched again, and those whose best score is still over the bound
    """
    others = [i for i in range(len(scores)) if i != skip]
    bound = factor * float(np.median(np.asarray(scores)[others]))
    better, searched, poor = {}, [], []
    for i in others:
        if scores[i] <= bound:
            continue
        searched.append(i)
        model = shape_model(rows[[j for j in trusted if j != i]], modes)
        v = np.asarray(vertices[i], dtype=np.float64)
        start = posed_vertices(v, v[p2p_ts[i]], mean)
        centre = start.mean(axis=0)
        found, best = fit_pose(v, p2p_ts[i], mean, model, max_degrees)
        for axis in range(3):
            for degrees in turns:
                for sign in (1.0, -1.0):
                    rotvec = np.zeros(3)
                    rotvec[axis] = np.radians(sign * degrees)
                    turned = (start - centre) @ Rotation.from_rotvec(rotvec).as_matrix().T + centre
                    p2p = cKDTree(turned).query(mean)[1]
                    cand, s = fit_pose(v, p2p, mean, model, max_degrees)
                    if s < best - 1e-12:
                        found, best = cand, s
        better[i] = found
        if best > bound:
            poor.append(i)
    return better, searched, poor


def refine_maps(meshes, maps, template, rounds: int = ROUNDS, modes: int = MODES,
                trust: float = TRUST, max_degrees: float = MAX_DEGREES, skip=None,
                polish_steps: int = POLISH_STEPS, spectra=None, template_spectrum=None,
                k: int = POLISH_K, progress: bool = False,
                second_factor: float = SECOND_FACTOR) -> Refinement:
    """Groupwise refinement of a cohort's template maps (module docstring).

    Parameters
    ----------
    meshes : the subjects (one modality), one per map
    maps : list of TemplateMap, all to ``template``
    template : Mesh, the template T (the first mean is fitted onto its vertices)
    rounds, modes, trust, max_degrees, second_factor : see :data:`ROUNDS`, :data:`MODES`,
        :data:`TRUST`, :data:`MAX_DEGREES`, :data:`SECOND_FACTOR` (inf: no second search)
    skip : int or None
        The subject that is the template (its map, the identity, is kept as it is).
    polish_steps, spectra, template_spectrum, k : ZoomOut steps at size ``k`` on each
        refined map at the end (:func:`polish`, :data:`POLISH_STEPS`; they need the
        subjects' and T's spectra; 0: the nearest-point maps of the pose search as they are)

    Returns
    -------
    Refinement
    """
    if len(meshes) != len(maps) or not maps:
        raise HwksError(f"refine_maps: {len(meshes)} meshes and {len(maps)} maps; give one "
                        "map per subject")
    n_trust = max(int(np.ceil(trust * len(maps))), min(int(modes) + 2, len(maps)))
    if len(maps) < 4:
        raise HwksError(f"refine_maps: a shape model needs at least 4 subjects, got {len(maps)}")
    if polish_steps and (spectra is None or template_spectrum is None):
        raise HwksError("refine_maps: polish_steps > 0 needs the subjects' and the template's "
                        "spectra")
    verts = [np.asarray(m.vertices, dtype=np.float64) for m in meshes]
    p2p = [m.p2p_ts for m in maps]
    first = list(p2p)
    maps = list(maps)
    mean = np.asarray(template.vertices, dtype=np.float64)
    before = trusted = None
    for _ in tqdm(range(rounds), desc="consistent maps", unit="round", disable=not progress):
        mean = cohort_mean(verts, maps, mean)
        rows = _pose_rows(verts, p2p, mean)
        scores = model_scores(rows, modes)
        before = scores if before is None else before
        trusted = [int(i) for i in np.argsort(scores)[:n_trust]]
        for i in range(len(maps)):
            if i == skip:
                continue
            model = shape_model(rows[[j for j in trusted if j != i]], modes)
            maps[i], _ = fit_pose(verts[i], p2p[i], mean, model, max_degrees)
            p2p[i] = maps[i].p2p_ts
    mean = cohort_mean(verts, maps, mean)
    rows = _pose_rows(verts, p2p, mean)
    better, searched, poor = search_again(verts, p2p, mean, rows, model_scores(rows, modes),
                                          trusted, skip, modes, second_factor,
                                          max_degrees=max_degrees)
    for i, m in better.items():
        maps[i], p2p[i] = m, m.p2p_ts
    if polish_steps:
        nb_t = neighbour_graph(np.asarray(template.vertices), N_NEIGHBOURS)
        for i in range(len(maps)):
            if i != skip:
                maps[i] = polish(maps[i], spectra[i], template_spectrum,
                                 neighbour_graph(verts[i], N_NEIGHBOURS), nb_t, polish_steps, k)
                p2p[i] = maps[i].p2p_ts
    mean = cohort_mean(verts, maps, mean)
    after = model_scores(_pose_rows(verts, p2p, mean), modes)
    turned = np.array([angle_between(pose(v[a], mean)[0], pose(v[b], mean)[0])
                       for v, a, b in zip(verts, first, p2p)])
    return Refinement(maps, mean, before, after, trusted, turned,
                      {"rounds": int(rounds), "modes": int(modes), "trust": float(trust),
                       "max_degrees": float(max_degrees),
                       "second_factor": float(second_factor)},
                      searched, poor)
