"""The correspondence plugin contract and the PointMap it returns.

Names carry direction (as in pyFM): ``p2p_ab[i]`` is the vertex of B matched to vertex ``i``
of A (the map T: A -> B of SPEC section 4); ``p2p_ba`` goes the other way. ``fmap_ab`` is the
functional map that takes spectral coefficients of functions on A to coefficients on B
(``C_ab = Phi_b^+ Pi_ba Phi_a``, shape (k_b, k_a)).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..plugins import Plugin


@dataclass
class PointMap:
    """Vertex-to-vertex maps between meshes A and B, both directions."""

    p2p_ab: np.ndarray          # (n_a,) int64: for every vertex of A, a vertex of B
    p2p_ba: np.ndarray          # (n_b,) int64: for every vertex of B, a vertex of A
    fmap_ab: np.ndarray | None = None   # (k_b, k_a) functional map A -> B, if the method has one
    fmap_ba: np.ndarray | None = None   # (k_a, k_b)
    info: dict = field(default_factory=dict)  # method, params, seconds, initialisation, ...

    def reversed(self) -> "PointMap":
        return PointMap(self.p2p_ba, self.p2p_ab, self.fmap_ba, self.fmap_ab,
                        {**self.info, "reversed": not self.info.get("reversed", False)})


class Correspondence(Plugin):
    """Base class of correspondence plugins."""

    def match(self, mesh_a, spectrum_a, mesh_b, spectrum_b) -> PointMap:  # pragma: no cover
        """Maps in both directions between ``mesh_a`` and ``mesh_b``.

        ``spectrum_*`` may be None for methods that do not use spectra (nearest point).
        """
        raise NotImplementedError

    #: True when ``match`` needs the spectra (the caller computes them first)
    needs_spectra: bool = True
    #: False for methods cheaper than a cache read (identity): their maps are not stored
    cached: bool = True
