"""The rules every mesh reader shares: polygons to triangle fans with their index checks,
and the warning for a text file cut short (a leaf module: it imports no other reader)."""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import MeshError


def fan_faces(path, polys, n_vertices: int, base: int = 0, label: str = "face",
              checked: bool = False) -> np.ndarray:
    """Polygons (an (m, k) array or a list of index lists) -> (t, 3) triangles as fans.

    The one rule of every reader: a face needs at least 3 vertex indices, and each must be
    in ``[0, n_vertices)`` (``base`` is added back in messages, so that they quote the
    file's own indices). ``checked=True`` skips the range check (done by the caller).
    """
    if isinstance(polys, np.ndarray) and polys.ndim == 2:
        groups = {polys.shape[1]: (np.arange(len(polys)), polys.astype(np.int64))}
    else:
        by_len: dict = {}
        for i, p in enumerate(polys):
            by_len.setdefault(len(p), []).append(i)
        groups = {k: (np.asarray(rows), np.asarray([polys[r] for r in rows], dtype=np.int64)
                      .reshape(len(rows), k)) for k, rows in by_len.items()}
    order, tris = [], []
    for k, (rows, arr) in sorted(groups.items()):
        if k < 3 and len(rows):
            raise MeshError(path, f"{label} {int(rows[0])} has {k} vertex "
                                  f"{'index' if k == 1 else 'indices'}; a face needs at least 3 "
                                  f"({int(np.sum([len(groups[j][0]) for j in groups if j < 3]))} such faces)")
        if not checked and len(arr):
            bad = (arr < 0) | (arr >= n_vertices)
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise MeshError(path, f"{label} {int(rows[r])} has vertex index "
                                      f"{int(arr[r, c]) + base}, out of range: the file has "
                                      f"{n_vertices} vertices (indices {base} to "
                                      f"{n_vertices - 1 + base}); {int(bad.any(axis=1).sum())} "
                                      "faces are out of range")
        for j in range(1, k - 1):
            tris.append(arr[:, [0, j, j + 1]])
            order.append(rows * (1 << 20) + j)  # keep file order: face, then fan position
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    tri = np.concatenate(tris)
    return tri[np.argsort(np.concatenate(order), kind="stable")]


def warn_no_final_newline(path) -> None:
    """A text mesh file whose last line has no line break may have been cut inside a number."""
    warnings.warn(f"{path}: the file does not end with a line break; if it was cut short, its "
                  "last number may be incomplete", RuntimeWarning, stacklevel=4)
