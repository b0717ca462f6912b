"""The two-way point map of a mesh pair by a registered correspondence, cached on disk.

One assembly used by :func:`hwks_lab.similarity`, studies, template maps and morphs
(:func:`point_map`; also importable from :mod:`hwks_lab.measure`).
"""

from __future__ import annotations

import time

import numpy as np

from ..cache import make_key, resolve
from . import get
from .base import PointMap


def point_map(mesh_a, spec_a, mesh_b, spec_b, correspondence="zoomout", cache="default",
              **params):
    """Two-way map between two meshes by a registered correspondence (cached on disk).

    ``correspondence`` may be a plugin or a registered name (``"identity"`` for meshes that
    share a topology). The cache key is both meshes' content hashes, the plugin's repr and
    the spectra sizes; it lives in the ``pointmaps`` namespace of :mod:`hwks_lab.cache`.
    Plugins with ``cached = False`` (identity) are not stored.
    """
    plugin = get(correspondence, **params)
    store = resolve(cache) if getattr(plugin, "cached", True) else None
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
