"""Stage 2 of the pipeline: the Laplace-Beltrami operator and its eigenpairs."""

from __future__ import annotations

import time

import numpy as np

from ..cache import ArrayCache, make_key, resolve
from ..errors import SpectrumError
from .eigensolvers import DENSE_MAX, SOLVERS, eigenpairs, relative_residuals, zero_tolerance
from .laplacian import LAPLACIANS, MASSES, cotangent_stiffness, laplacian, lumped_mass
from .options import DEFAULT_K, SpectrumOptions
from .spectrum import Spectrum

__all__ = [
    "Spectrum", "compute_spectrum", "laplacian", "cotangent_stiffness", "lumped_mass",
    "eigenpairs", "relative_residuals", "SOLVERS", "LAPLACIANS", "MASSES", "SpectrumError",
    "SpectrumOptions", "DEFAULT_K",
]

#: bumped when a change alters computed spectra, so that old cache entries are not reused
CACHE_VERSION = 1


def compute_spectrum(mesh, k: int = DEFAULT_K, *, laplacian_type: str = "cotangent",
                     mass: str = "barycentric", solver: str = "auto", cache="default",
                     threads="auto", **solver_kwargs) -> Spectrum:
    """The ``k`` smallest eigenpairs of ``W phi = lambda M phi`` on ``mesh`` (SPEC section 2).

    Parameters
    ----------
    mesh : Mesh
    k : int
        Number of eigenpairs (default 300, paper Sec. 3.2). Must be below the vertex count.
    laplacian_type : {"cotangent", "robust"}
    mass : {"barycentric", "voronoi"}
    solver : {"auto", "lanczos", "eigsh", "dense"}
        ``auto``: dense LAPACK up to 1500 vertices, block Lanczos above.
    cache : "default", path, ArrayCache, or False
        Content-addressed cache (key: the mesh's vertices and faces and these parameters);
        a second call on the same mesh costs a file read.
    threads : "auto", int or None
        BLAS threads during the solve. ``"auto"`` (default): ``HWKS_LAB_THREADS`` when set,
        else a thread per core that is idle when the solve starts
        (``hwks_lab._threads.solve_threads``); None leaves them as they are. The result does not depend on it beyond rounding.

    Returns
    -------
    Spectrum
        ``info["from_cache"]`` says whether it was read from the cache.
    """
    source = getattr(mesh, "source", None) or getattr(mesh, "name", None)
    n = mesh.n_vertices
    if not isinstance(k, (int, np.integer)) or k < 1:
        raise SpectrumError(f"{source}: k must be a positive integer, got {k!r}")
    if k >= n:
        raise SpectrumError(f"{source}: the mesh has {n} vertices, fewer than the {k} eigenpairs "
                            "asked for (k must be below the number of vertices)")
    store = resolve(cache)
    key = _key(mesh.content_hash(), k, laplacian_type, mass)
    if store is not None:
        hit = _cached(store, mesh, int(k), laplacian_type, mass)
        if hit is not None:
            return hit
    t0 = time.perf_counter()
    W, M = laplacian(mesh.vertices, mesh.faces, kind=laplacian_type, mass=mass, source=source)
    t_lap = time.perf_counter() - t0
    from .._threads import solve_threads

    # the dense solver runs on one thread whatever it is given: no need to measure the load
    dense = solver == "dense" or (solver == "auto" and n <= DENSE_MAX)
    evals, evecs, info = eigenpairs(W, M, int(k), solver=solver, source=source,
                                    threads=solve_threads(threads, measure=not dense),
                                    **solver_kwargs)
    ztol = zero_tolerance(evals, float(np.sum(M)))
    info = {**info, "laplacian": laplacian_type, "mass_type": mass, "k": int(k),
            "laplacian_seconds": t_lap, "seconds": t_lap + info["seconds"],
            "mesh_hash": mesh.content_hash(), "zero_tol": ztol, "n_zero": int((evals <= ztol).sum()),
            "from_cache": False}
    if store is not None:
        store.put("spectra", key, {"eigenvalues": evals, "eigenvectors": evecs, "mass": M}, info)
        _index_k(store, mesh.content_hash(), laplacian_type, mass, int(k))
    return Spectrum(evals, evecs, M, ztol, info)


def _key(mesh_hash: str, k: int, laplacian_type: str, mass: str) -> str:
    return make_key("spectrum", mesh_hash, {"k": int(k), "laplacian": laplacian_type,
                                            "mass": mass, "version": CACHE_VERSION})


def _index_key(mesh_hash: str, laplacian_type: str, mass: str) -> str:
    return make_key("spectrum-ks", mesh_hash, {"laplacian": laplacian_type, "mass": mass,
                                               "version": CACHE_VERSION})


def _cached_ks(store, mesh_hash: str, laplacian_type: str, mass: str) -> list[int]:
    """The k of every spectrum of this mesh and operator the cache holds (its index entry)."""
    hit = store.get("spectra-k", _index_key(mesh_hash, laplacian_type, mass),
                    expect={"mesh_hash": mesh_hash})
    return [] if hit is None else sorted(int(v) for v in hit[0]["ks"])


def _index_k(store, mesh_hash: str, laplacian_type: str, mass: str, k: int) -> None:
    """Add ``k`` to the index of this mesh's cached spectra. Two processes adding at once
    can lose one k from the index: that costs a solve later, never a wrong spectrum (each
    entry is still checked against its own key when read)."""
    ks = sorted(set(_cached_ks(store, mesh_hash, laplacian_type, mass)) | {int(k)})
    store.put("spectra-k", _index_key(mesh_hash, laplacian_type, mass),
              {"ks": np.asarray(ks, dtype=np.int64)}, {"mesh_hash": mesh_hash})


def _cached(store, mesh, k: int, laplacian_type: str, mass: str):
    """The cached spectrum of ``mesh`` at ``k``, or the first ``k`` eigenpairs of a cached
    one at a larger k (the smallest there is), or None.

    One spectrum per mesh serves every k up to its own: ``spectrum -k 300`` then
    ``correspond`` (k 100) reads the 300 and keeps 100 eigenpairs instead of solving again.
    A truncated spectrum is not the bits a solve at k would give: both are eigenpairs of
    the same operator to the solver's residuals (below 1e-8), so eigenvalues agree to about
    1e-12 relative, and eigenvectors up to sign (fixed by the same rule) and, within an
    eigenvalue of several eigenvectors, up to a rotation of that eigenspace.
    ``info["truncated_from"]`` says which k was read.
    """
    h = mesh.content_hash()
    t0 = time.perf_counter()

    def candidates():  # the index is read only when the entry of k itself is missing
        yield k
        yield from (c for c in _cached_ks(store, h, laplacian_type, mass) if c > k)

    for kk in candidates():
        hit = store.get("spectra", _key(h, kk, laplacian_type, mass),
                        expect={"mesh_hash": h, "k": int(kk), "laplacian": laplacian_type,
                                "mass_type": mass})
        if hit is None:
            continue
        arrays, meta = hit
        evals = arrays["eigenvalues"][:k]
        # the tolerance is recomputed, not read: entries of older versions stored one that
        # called the zero eigenvalue non-zero at k=1 (and a truncated spectrum has its own)
        ztol = zero_tolerance(evals, float(np.sum(arrays["mass"])))
        info = {**meta, "k": int(k), "zero_tol": ztol, "n_zero": int((evals <= ztol).sum()),
                "from_cache": True, "read_seconds": time.perf_counter() - t0}
        if kk != k:
            info["truncated_from"] = int(kk)
        return Spectrum(evals, arrays["eigenvectors"][:, :k], arrays["mass"], ztol, info)
    return None
