"""Wrong template maps of a cohort: found against the cohort's mean, redone from a fresh
rigid start (the ``repair`` step of a template study, :mod:`hwks_lab.studies.cohort_maps`).

Gross failures (a map turned or mirrored) lie outside the pose search of
:func:`.consistent.refine_maps`: :func:`repair_maps` finds them against the cohort mean
(misfit, orientation) and redoes them from a rigid start onto the mean (:func:`redo_map`).
A slid map (a few degrees off, :mod:`.consistent`) fits the mean as well as a right one, so
this step does not see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import Mesh
from .consistent import N_NEIGHBOURS, POLISH_K, cohort_mean, misfit, polish
from .evaluation import orientation_score
from .fmaps import nearest, neighbour_graph
from .nearest import rigid_align
from .template import SUSPECT_FACTOR, TemplateMap
from .zoomout import FLIP_THRESHOLD


@dataclass
class Repair:
    """What :func:`repair_maps` did (indices into the subjects given)."""

    maps: list                       # TemplateMap per subject (repaired ones replaced)
    misfits: np.ndarray              # (N,) misfit to the mean after the repair
    suspect_before: list             # subjects whose map was suspect
    repaired: list                   # ... and whose redone map fell into the cohort's range
    still_suspect: list              # ... and whose redone map did not (kept as it was)
    median: float                    # the cohort's median misfit (the template left out)


def redo_map(vertices, area: float, mean: np.ndarray, mean_area: float, tmap: TemplateMap,
             spectrum=None, template_spectrum=None, neighbours=None, polish_steps: int = 0,
             k: int = POLISH_K) -> TemplateMap:
    """A subject's map redone from scratch onto the cohort mean: rigid alignment of the
    whole subject onto ``mean`` (:func:`.nearest.rigid_align`: the identity and the four
    PCA-frame sign choices, ICP, trimmed chamfer; scaled by the areas), nearest points both
    ways, then ``polish_steps`` ZoomOut steps (needs the spectra and ``neighbours =
    (subject's, template's)`` 3D neighbour graphs).

    No ICP from the new matches: measured on the renumbered jaw cohort's skulls, posing
    again from nearest-point matches moved the subjects far from the mean further off
    (S20 1.05 -> 1.89 mm, S21 2.35 -> 4.66 mm from the true pose).
    """
    v = np.asarray(vertices, dtype=np.float64)
    al = rigid_align(v, mean, area_a=area, area_b=mean_area)
    moved = al["transform"](v)
    out = TemplateMap(nearest(mean, moved)[1], nearest(moved, mean)[1], dict(tmap.info))
    if polish_steps:
        out = polish(out, spectrum, template_spectrum, neighbours[0], neighbours[1],
                     polish_steps, k)
    out.info["redone"] = {"candidate": al["candidate"], "angle_degrees": al["angle_degrees"]}
    return out


def _flipped(mesh, mean_mesh, tmap) -> bool:
    return orientation_score(mesh, mean_mesh, tmap.p2p_st) < FLIP_THRESHOLD


def repair_maps(meshes, maps, template, mean: np.ndarray | None = None, skip=None,
                factor: float = SUSPECT_FACTOR, spectra=None, template_spectrum=None,
                polish_steps: int = 0, k: int = POLISH_K) -> Repair:
    """Find the wrong maps of a cohort and redo them.

    A map is suspect when its misfit to the cohort mean (``mean``, T's topology; None: the
    :func:`cohort_mean` of the maps) is over ``factor`` times the cohort's median (the
    template's own map, ``skip``, left out of the median), or when it reverses orientation
    (:func:`.evaluation.orientation_score` below :data:`.zoomout.FLIP_THRESHOLD`: a mirror
    image of a near-symmetric shape fits as well as the right map, so the misfit cannot see
    it). Each suspect map is redone (:func:`redo_map`) and kept only when the new one is
    in the cohort's range (misfit at most ``factor`` times the median, orientation kept);
    otherwise the subject stays suspect with its old map.
    """
    verts = [m.vertices for m in meshes]
    maps = list(maps)
    if mean is None:
        mean = cohort_mean(verts, maps, template.vertices)
    mean_mesh = Mesh(np.asarray(mean, dtype=np.float64), template.faces, name="cohort-mean")
    mis = np.array([misfit(v, mean, m) for v, m in zip(verts, maps)])
    others = np.ones(len(maps), bool)
    if skip is not None:
        others[skip] = False
    median = float(np.median(mis[others])) if others.any() else 0.0
    suspect = [i for i in range(len(maps)) if others[i] and (
        mis[i] > factor * median or _flipped(meshes[i], mean_mesh, maps[i]))]
    mean_area = mean_mesh.area
    nb_t = neighbour_graph(mean, N_NEIGHBOURS) if polish_steps else None
    repaired, still = [], []
    for i in suspect:
        nb = (neighbour_graph(verts[i], N_NEIGHBOURS), nb_t) if polish_steps else None
        cand = redo_map(verts[i], meshes[i].area, mean, mean_area, maps[i],
                        spectra[i] if spectra else None, template_spectrum, nb, polish_steps, k)
        m_new = misfit(verts[i], mean, cand)
        if m_new <= factor * median and not _flipped(meshes[i], mean_mesh, cand):
            maps[i], mis[i] = cand, m_new
            repaired.append(i)
        else:
            still.append(i)
    return Repair(maps, mis, suspect, repaired, still, median)

