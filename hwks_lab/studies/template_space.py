"""The template-space distance of a template study: every pair by one matrix product.

``hwks-lab study --correspondence template --distance template`` skips the pair maps: each
subject's descriptor field is z-scored on its own vertices (eq. 16, area-weighted with
``--weighted``), pulled back onto the template vertices through the subject's template map
(``Z[p2p_ts]``) and scaled to unit norm (``U_i``, one row of length ``n_t d``); the distance
of a pair is then the cosine distance of their pulled-back fields on the template::

    d_T(i, j) = 1 - <U_i, U_j>,    D_T = 1 - U U^T   (one matrix product),

clipped to [0, 2] like eq. 17, with ``D_cosine = 1 / (1 + d_T)`` as for every study.

Departure from SPEC section 5 (so not the default): the paper's ``d`` compares each field
with the other's at the matched vertices of *both* meshes over the pair's own two-way map
and averages the two directions; ``d_T`` compares both on the template's vertices, through
the two subjects' template maps only (no composed or refined pair map). It is symmetric by
construction. Its agreement with the paper's measure is reported in benchmarks/README.md
("Template-space distance").
"""

from __future__ import annotations

import numpy as np

from ..errors import HwksError

#: ``distance`` choices of a study; the first is the default (the paper's measure).
DISTANCES = ("maps", "template")


def check_distance(distance, correspondence, refine=None) -> None:
    """``distance`` is one of :data:`DISTANCES`; ``"template"`` needs a template study and
    maps no pairs, so a ``refine`` of pair maps is refused with it (it would have no effect)."""
    if distance not in DISTANCES:
        raise HwksError(f"distance must be one of {', '.join(DISTANCES)}, got {distance!r}")
    if distance == "template" and correspondence != "template":
        raise HwksError("distance 'template' compares fields on a template: give "
                        f"correspondence='template' (got {correspondence!r})")
    if distance == "template" and refine is not None:
        raise HwksError(f"refine {refine!r} refines the maps of pairs; distance 'template' maps "
                        "no pair (each subject is compared on the template): leave refine out")


def unit_field(values: np.ndarray, tmap, weights=None, source=None) -> np.ndarray:
    """``U``: the field z-scored on the subject, pulled back onto the template, unit norm.

    Parameters
    ----------
    values : (n_s,) or (n_s, d) array
        The subject's descriptor field on its own vertices.
    tmap : TemplateMap
        The subject's template map (``p2p_ts``: template vertex -> subject vertex).
    weights : (n_s,) array, optional
        Vertex areas of an area-weighted z-score (``weighted``).

    Returns
    -------
    (n_t * d,) float64 array
    """
    from ..correspondence.template import pull_back
    from ..measure import zscore

    u = pull_back(zscore(values, weights, source), tmap).ravel(order="F")
    norm = np.linalg.norm(u)
    if norm == 0:
        raise HwksError(f"{source or 'descriptor'}: the field is zero on every template vertex "
                        "(its cosine distance is undefined)")
    return u / norm


def template_space_distances(units: np.ndarray) -> np.ndarray:
    """``D_T = 1 - U U^T`` of the rows of ``units`` (n, m), clipped to [0, 2], zero diagonal."""
    U = np.asarray(units, dtype=np.float64)
    D = 1.0 - np.clip(U @ U.T, -1.0, 1.0)
    D = 0.5 * (D + D.T)  # the product is symmetric up to the last bit; make it exactly
    np.fill_diagonal(D, 0.0)
    return D


def plan_distances(plan, results, name: str) -> np.ndarray:
    """``D_T`` over the distinct files of a plan, from its fields tasks' unit fields."""
    units = np.stack([results[(plan.modality, "fields", h)]["units"][name] for h in plan.uniq])
    return template_space_distances(units)
