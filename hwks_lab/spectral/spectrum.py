"""The Spectrum: k smallest Laplace-Beltrami eigenpairs of a mesh, and how they were got."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Spectrum:
    """Eigenpairs of ``W phi = lambda M phi`` (SPEC section 2).

    Attributes
    ----------
    eigenvalues : (k,) float64, ascending
    eigenvectors : (n, k) float64, M-orthonormal (``Phi^T M Phi = I``), deterministic signs
    mass : (n,) float64, the diagonal of the lumped mass matrix M
    zero_tol : float
        Eigenvalues at or below this are treated as zero (one per connected component).
    info : dict
        ``seconds``, ``solver``, ``laplacian``, ``mass_type``, ``max_residual``, ``mesh_hash``,
        ``from_cache`` ...
    """

    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    mass: np.ndarray
    zero_tol: float
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("eigenvalues", "eigenvectors", "mass"):
            a = np.asarray(getattr(self, name), dtype=np.float64).view()
            a.setflags(write=False)  # a read-only view: the caller's array stays writable
            object.__setattr__(self, name, a)

    @property
    def k(self) -> int:
        return len(self.eigenvalues)

    @property
    def n_vertices(self) -> int:
        return self.eigenvectors.shape[0]

    @property
    def n_zero(self) -> int:
        """Number of (near) zero eigenvalues: the number of connected components."""
        return int(np.sum(self.eigenvalues <= self.zero_tol))

    def nonzero(self) -> tuple[np.ndarray, np.ndarray]:
        """(evals (K,), evecs (n, K)) with only the eigenvalues above ``zero_tol``.

        These are what descriptors use (SPEC section 3: several components give several
        zeros, and none of them enter).
        """
        # eigenvalues are ascending, so the non-zero ones are a slice: views, no copies
        first = int(np.searchsorted(self.eigenvalues, self.zero_tol, side="right"))
        return self.eigenvalues[first:], self.eigenvectors[:, first:]

    def truncate(self, k: int) -> "Spectrum":
        """The first ``k`` eigenpairs (a view, no copy)."""
        if k > self.k:
            raise ValueError(f"asked for {k} eigenpairs, this spectrum has {self.k}")
        return Spectrum(self.eigenvalues[:k], self.eigenvectors[:, :k], self.mass, self.zero_tol,
                        {**self.info, "k": k})

    def __repr__(self) -> str:
        return (f"Spectrum(k={self.k}, n={self.n_vertices}, zeros={self.n_zero}, "
                f"lambda_1..k=[{self.eigenvalues[min(self.n_zero, self.k - 1)]:.4g}, "
                f"{self.eigenvalues[-1]:.4g}])")
