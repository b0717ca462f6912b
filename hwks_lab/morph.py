"""Morph sequences between two subjects and their similarity curves (paper Sec. 4.3).

``M_i = (1 - i alpha) S_1 + i alpha S_2`` for ``i = 1..steps`` with ``alpha = 1/(steps+1)``
(the paper: 4 steps, alpha = 1/5; SPEC section 6). Two meshes that share a topology morph
vertex by vertex. Two that do not are morphed through a correspondence: S_2's points are
pulled back onto S_1's connectivity (``S_2' = S_2[p2p_12]``), and the sequence ends at S_2'.

The similarity curve of a descriptor is ``D_cosine(S_1, M_i)`` for ``i = 1..steps`` and then
``D_cosine(S_1, S_2)``. Every morph mesh shares S_1's connectivity, so the correspondence
between S_1 and M_i is the identity (ground truth, no matching error enters the curve);
``correspondence="zoomout"`` runs the full pipeline on each pair instead. The theoretical
curve is eq. 19 over the same corresponding points. When S_2 was pulled back through a map,
the last point of a descriptor curve compares S_1 with S_2 itself through that map: the
pulled-back S_2' has collapsed triangles wherever the map is many-to-one (a finer S_1), and
the cotangent Laplacian is undefined on them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from . import descriptors
from ._atomic import atomic_path
from .geometry import procrustes, rotation_angle   # procrustes: public here too (morph.procrustes)
from .measure import (PairSide, as_mesh, compare_pair, d_cosine, descriptor_field, point_map,
                      same_topology, theoretical_similarity)
from .spectral import compute_spectrum
from .spectral.options import SpectrumOptions

DEFAULT_METHODS = ("hks", "wks", "hwks")


@dataclass
class MorphSequence:
    """S_1, the morphs M_1..M_steps and the end S_2 (on S_1's connectivity when pulled back)."""

    start: object                  # Mesh S_1
    morphs: list                   # [Mesh M_1, ..., M_steps]
    end: object                    # Mesh S_2 (or S_2' on S_1's connectivity)
    mode: str                      # "vertex-wise" or "through correspondence"
    info: dict = field(default_factory=dict)
    original_end: object = None    # S_2 as given, when it was pulled back through a map
    end_map: object = None         # PointMap S_1 -> original S_2 (through-correspondence mode)

    @property
    def steps(self) -> int:
        return len(self.morphs)

    def meshes(self) -> list:
        """[S_1, M_1, ..., M_steps, S_2] (step 0 .. steps+1)."""
        return [self.start, *self.morphs, self.end]


def morph_sequence(S1, S2, steps: int = 4, correspondence="zoomout", k: int = 100,
                   cache="default", align: str = "rigid") -> MorphSequence:
    """The morph meshes between ``S1`` and ``S2`` (Mesh or path).

    When the two do not share a topology, S2's points are pulled back onto S1's connectivity
    through ``correspondence``; with ``align="rigid"`` (the default in that case) the pulled
    back points are first moved rigidly onto S1 (Kabsch over the correspondence), because a
    blend of two shapes in different coordinate frames would mostly morph the frame;
    ``"similarity"`` also matches the scale, ``"none"`` keeps S2's frame. Meshes that share a
    topology morph vertex by vertex in their own frames, as in the paper.
    """
    if align not in ("rigid", "similarity", "none"):
        raise ValueError("align must be 'rigid', 'similarity' or 'none'")
    if steps < 1:
        raise ValueError("steps must be at least 1")
    a = as_mesh(S1)
    b = as_mesh(S2)
    info = {}
    if same_topology(a, b):
        end_vertices = b.vertices
        mode = "vertex-wise"
    else:
        sa = compute_spectrum(a, min(k, a.n_vertices - 1), cache=cache)
        sb = compute_spectrum(b, min(k, b.n_vertices - 1), cache=cache)
        pm = point_map(a, sa, b, sb, correspondence, cache=cache)
        end_vertices = b.vertices[pm.p2p_ab]
        mode = "through correspondence"
        info["correspondence"] = {kk: v for kk, v in pm.info.items() if kk != "params"}
        if align != "none":
            R, sc, t = procrustes(end_vertices, a.vertices, scale=(align == "similarity"))
            end_vertices = sc * end_vertices @ R.T + t
            info["alignment"] = {"kind": align, "scale": sc, "rotation_degrees": rotation_angle(R)}
    alpha = 1.0 / (steps + 1)
    morphs = [a.with_vertices((1 - i * alpha) * a.vertices + i * alpha * end_vertices,
                              name=f"M{i}") for i in range(1, steps + 1)]
    if mode == "vertex-wise":
        return MorphSequence(a, morphs, b, mode, {**info, "alpha": alpha})
    end = a.with_vertices(end_vertices, name=f"{b.name}_on_{a.name}")
    return MorphSequence(a, morphs, end, mode, {**info, "alpha": alpha}, original_end=b,
                         end_map=pm)


def morph_curves(sequence: MorphSequence, methods=DEFAULT_METHODS, modality: str = "face",
                 preset: str | None = None, k: int | None = None, correspondence="identity",
                 descriptor_params: dict | None = None, cache="default", weighted: bool = False,
                 spectrum_options=None):
    """Tidy DataFrame of the similarity of S_1 to M_1..M_steps and S_2.

    Columns: ``step`` (0 = S_1 .. steps+1 = S_2), ``modality``, ``method`` (``theoretical``
    and each descriptor), ``similarity``, ``distance``. Each descriptor is resolved by
    :func:`hwks_lab.descriptors.for_modality` (``preset``, else the preset named like
    ``modality`` when the plugin has one: HWKS face H=80 L=30, skull H=60 L=10); each pair
    goes through :func:`hwks_lab.measure.compare_pair`, in canonical order like every pair.
    ``k`` overrides ``spectrum_options.k`` (default 300).
    """
    spectrum_options = spectrum_options or SpectrumOptions()
    if k is not None:
        spectrum_options = spectrum_options.with_k(k)
    meshes = sequence.meshes()
    # S_2 pulled back through a many-to-one map has collapsed (zero-area) triangles, on which
    # the cotangent Laplacian is undefined: the descriptor curve's last point compares S_1
    # with S_2 itself through the same map (the theoretical one uses the pulled-back points)
    through = sequence.mode == "through correspondence" and sequence.original_end is not None
    spectral_meshes = meshes[:-1] + [sequence.original_end] if through else meshes
    spectra = [spectrum_options.compute(m, cache) for m in spectral_meshes]
    rows = []
    start = meshes[0]
    for step, m in enumerate(meshes):
        th = 1.0 if step == 0 else theoretical_similarity(start.vertices, m.vertices)
        rows.append({"step": step, "modality": modality, "method": "theoretical",
                     "similarity": th, "distance": 1.0 / th - 1.0})
    plugins = [_curve_descriptor(method, modality, preset, descriptor_params)
               for method in methods]
    sides = [PairSide(mesh, spec, {i: descriptor_field(p, spec) for i, p in enumerate(plugins)})
             for mesh, spec in zip(spectral_meshes, spectra)]
    last = len(meshes) - 1
    distances = [None] + [compare_pair(sides[0], sides[step], correspondence, cache=cache,
                                       weighted=weighted,
                                       pair_map=sequence.end_map if through and step == last
                                       else None).distances
                          for step in range(1, len(meshes))]
    for i, plugin in enumerate(plugins):
        for step in range(len(meshes)):
            d = 0.0 if step == 0 else distances[step][i][0]
            rows.append({"step": step, "modality": modality, "method": plugin.name,
                         "similarity": d_cosine(d), "distance": d})
    return pd.DataFrame(rows)


def _curve_descriptor(method, modality, preset, descriptor_params):
    params = dict((descriptor_params or {}).get(method, {})) if isinstance(method, str) else {}
    return descriptors.for_modality(method, modality, preset, **params)


def monotonicity(curves):
    """Kendall tau of similarity against step, per modality and method (-1: strictly falling),
    and the steps where the curve turns up (the paper's 'turning points')."""
    from scipy.stats import kendalltau   # here: scipy.stats takes 0.3 s to import

    out = []
    for (modality, method), g in curves.groupby(["modality", "method"], sort=False):
        g = g.sort_values("step")
        # tau of a strictly monotone curve is exactly -1 (scipy's may be off by one ulp)
        tau = round(float(kendalltau(g["step"], g["similarity"]).statistic), 12)
        s = g["similarity"].to_numpy()
        turns = [int(st) for st, up in zip(g["step"].to_numpy()[1:], np.diff(s) > 0) if up]
        out.append({"modality": modality, "method": method, "kendall_tau": float(tau),
                    "turning_points": turns})
    return pd.DataFrame(out)


def plot_curves(curves, path=None, title: str | None = None, size=(7.0, 5.0), dpi: int = 120):
    """Similarity against morph step, one line per modality and method (paper Fig. 12-15).

    Skull curves solid, face curves dashed, the theoretical ones (eq. 19) thick and black.
    Drawn on a bare matplotlib ``Figure`` (no pyplot, so no backend is switched: notebooks
    keep their inline plots); written atomically to ``path`` when given.
    """
    from matplotlib.figure import Figure   # here: matplotlib is heavy and only for pictures

    fig = Figure(figsize=size, dpi=dpi, layout="constrained")
    ax = fig.add_subplot()
    # eq. 19 depends on the units of the coordinates and falls far below the descriptor
    # curves on mm-scale meshes: it gets its own axis on the right, so both shapes show
    has_theory = (curves["method"] == "theoretical").any()
    ax_t = ax.twinx() if has_theory else None
    styles = {"skull": "-", "face": "--"}
    for (modality, method), g in curves.groupby(["modality", "method"], sort=False):
        g = g.sort_values("step")
        theo = method == "theoretical"
        (ax_t if theo else ax).plot(g["step"], g["similarity"], styles.get(modality, "-."),
                                    marker="o", ms=4, color="k" if theo else None,
                                    lw=2.6 if theo else 1.6, label=f"{modality} {method}")
    n = int(curves["step"].max())
    ax.set_xticks(range(n + 1))
    ax.set_xticklabels(["S1"] + [f"M{i}" for i in range(1, n)] + ["S2"])
    ax.set_ylabel("descriptor similarity to S1 (D_cosine)")
    ax.set_xlabel("morph step")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if ax_t is not None:
        ax_t.set_ylabel("theoretical similarity (eq. 19), black")
        h2, l2 = ax_t.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    ax.legend(handles, labels, fontsize=8, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    if title:
        ax.set_title(title, fontsize=10)
    if path is not None:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=dpi)
    return fig
