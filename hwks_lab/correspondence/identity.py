"""The identity correspondence: vertex i to vertex i, for meshes that share a topology."""

from __future__ import annotations

import numpy as np

from ..errors import HwksError
from .base import Correspondence, PointMap


class Identity(Correspondence):
    """Vertex ``i`` of A to vertex ``i`` of B (morphs, meshes registered to one template).

    The ground truth for meshes sharing a connectivity; no spectra needed, nothing cached
    (it costs nothing). Refuses meshes of different vertex counts.
    """

    name = "identity"
    summary = "vertex i to vertex i (meshes that share a topology)"
    needs_spectra = False
    cached = False

    def __init__(self):
        pass

    def match(self, mesh_a, spectrum_a, mesh_b, spectrum_b) -> PointMap:
        if mesh_a.n_vertices != mesh_b.n_vertices:
            raise HwksError(f"identity correspondence needs equal vertex counts: {mesh_a.name} "
                            f"has {mesh_a.n_vertices}, {mesh_b.name} has {mesh_b.n_vertices}")
        idx = np.arange(mesh_a.n_vertices)
        return PointMap(idx, idx.copy(), info={"method": "identity", "seconds": 0.0, "params": {}})
