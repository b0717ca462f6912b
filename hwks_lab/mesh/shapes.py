"""Analytic test shapes: icosphere, rectangle grid, (bumpy) torus, ellipsoid.

They carry truths that do not come from the code: the unit sphere's Laplace-Beltrami
eigenvalues are l(l+1) with multiplicity 2l+1; a flat a x b rectangle with Neumann boundary
has pi^2 (m^2/a^2 + n^2/b^2).
"""

from __future__ import annotations

import numpy as np

from .core import Mesh


def icosphere(subdivisions: int = 4, radius: float = 1.0) -> Mesh:
    """Unit icosphere: 10 * 4**s + 2 vertices (s=6: 40962)."""
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], np.int64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        mids = v[uniq[:, 0]] + v[uniq[:, 1]]
        mids /= np.linalg.norm(mids, axis=1, keepdims=True)
        m = len(f)
        a = inv[:m] + len(v)
        b = inv[m:2 * m] + len(v)
        c = inv[2 * m:] + len(v)
        v = np.vstack([v, mids])
        f = np.concatenate([np.stack([f[:, 0], a, c], 1), np.stack([f[:, 1], b, a], 1),
                            np.stack([f[:, 2], c, b], 1), np.stack([a, b, c], 1)])
    return Mesh(v * radius, f, name=f"icosphere{subdivisions}")


def rectangle(a: float = 1.0, b: float = 1.0, nx: int = 40, ny: int = 40, jitter: float = 0.0,
              seed: int = 0) -> Mesh:
    """Flat a x b rectangle in the z=0 plane, triangulated grid (optionally jittered inside)."""
    x, y = np.meshgrid(np.linspace(0, a, nx + 1), np.linspace(0, b, ny + 1), indexing="xy")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    if jitter:
        rng = np.random.default_rng(seed)
        inner = (v[:, 0] > 0) & (v[:, 0] < a) & (v[:, 1] > 0) & (v[:, 1] < b)
        v[inner, :2] += rng.uniform(-jitter, jitter, (inner.sum(), 2)) * np.array([a / nx, b / ny])
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    p00, p10, p01, p11 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    f = np.concatenate([np.stack([p00, p10, p11], -1).reshape(-1, 3),
                        np.stack([p00, p11, p01], -1).reshape(-1, 3)])
    return Mesh(v, f, name=f"rectangle{a}x{b}")


def torus(n_major: int = 64, n_minor: int = 32, R: float = 1.0, r: float = 0.35,
          bumps: float = 0.0, seed: int = 0) -> Mesh:
    """Torus (optionally bumpy: radial noise of relative amplitude ``bumps``)."""
    u, w = np.meshgrid(np.linspace(0, 2 * np.pi, n_major, endpoint=False),
                       np.linspace(0, 2 * np.pi, n_minor, endpoint=False), indexing="ij")
    rr = np.full(u.shape, r)
    if bumps:
        rng = np.random.default_rng(seed)
        for _ in range(6):
            a, b = rng.integers(1, 7, 2)
            ph = rng.uniform(0, 2 * np.pi, 2)
            rr = rr + bumps * r * rng.uniform(0.3, 1.0) * np.sin(a * u + ph[0]) * np.cos(b * w + ph[1]) / 3
    x = (R + rr * np.cos(w)) * np.cos(u)
    y = (R + rr * np.cos(w)) * np.sin(u)
    z = rr * np.sin(w)
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    idx = np.arange(n_major * n_minor).reshape(n_major, n_minor)
    i1 = np.roll(idx, -1, axis=0)
    j1 = np.roll(idx, -1, axis=1)
    ij1 = np.roll(i1, -1, axis=1)
    f = np.concatenate([np.stack([idx, i1, ij1], -1).reshape(-1, 3),
                        np.stack([idx, ij1, j1], -1).reshape(-1, 3)])
    return Mesh(v, f, name="bumpy_torus" if bumps else "torus")


def bumpy_torus_with(n_vertices: int, seed: int = 0) -> Mesh:
    """A bumpy torus of about ``n_vertices`` vertices (aspect 2:1), for benchmarks."""
    n_minor = max(8, int(round((n_vertices / 2) ** 0.5)))
    n_major = max(8, int(round(n_vertices / n_minor)))
    return torus(n_major, n_minor, bumps=0.6, seed=seed)


def ellipsoid(a: float = 1.0, b: float = 0.8, c: float = 0.6, subdivisions: int = 4) -> Mesh:
    s = icosphere(subdivisions)
    return Mesh(s.vertices * np.array([a, b, c]), s.faces, name="ellipsoid")
