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
    params = {"k": int(k), "laplacian": laplacian_type, "mass": mass, "version": CACHE_VERSION}
    key = make_key("spectrum", mesh.content_hash(), params)
    if store is not None:
        t0 = time.perf_counter()
        hit = store.get("spectra", key, expect={"mesh_hash": mesh.content_hash(), "k": int(k),
                                                "laplacian": laplacian_type, "mass_type": mass})
        if hit is not None:
            arrays, meta = hit
            # the tolerance is recomputed, not read: entries of older versions stored one
            # that called the zero eigenvalue non-zero at k=1
            ztol = zero_tolerance(arrays["eigenvalues"], float(np.sum(arrays["mass"])))
            info = {**meta, "zero_tol": ztol, "n_zero": int((arrays["eigenvalues"] <= ztol).sum()),
                    "from_cache": True, "read_seconds": time.perf_counter() - t0}
            return Spectrum(arrays["eigenvalues"], arrays["eigenvectors"], arrays["mass"],
                            ztol, info)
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
    return Spectrum(evals, evecs, M, ztol, info)
