"""How a mesh becomes a spectrum: the one home of the eigenpair options and their defaults."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..errors import HwksError

#: eigenpairs per mesh (paper Sec. 3.2); every verb and function takes its default from here
DEFAULT_K = 300
LAPLACIAN_KINDS = ("cotangent", "robust")
MASS_KINDS = ("barycentric", "voronoi")
SOLVER_NAMES = ("auto", "lanczos", "eigsh", "dense")


@dataclass(frozen=True)
class SpectrumOptions:
    """The operator and the solver of ``W phi = lambda M phi`` (SPEC section 2).

    Parameters
    ----------
    k : int
        Eigenpairs (default :data:`DEFAULT_K` = 300).
    laplacian : {"cotangent", "robust"}
    mass : {"barycentric", "voronoi"}
    solver : {"auto", "lanczos", "eigsh", "dense"}
    """

    k: int = DEFAULT_K
    laplacian: str = "cotangent"
    mass: str = "barycentric"
    solver: str = "auto"

    def __post_init__(self):
        if isinstance(self.k, bool) or not isinstance(self.k, int) or self.k < 1:
            try:
                import numpy as np

                ok = isinstance(self.k, np.integer) and self.k >= 1
            except ImportError:  # pragma: no cover
                ok = False
            if not ok:
                raise HwksError(f"spectrum option k must be a positive integer, got {self.k!r}")
            object.__setattr__(self, "k", int(self.k))
        for name, allowed in (("laplacian", LAPLACIAN_KINDS), ("mass", MASS_KINDS),
                              ("solver", SOLVER_NAMES)):
            if getattr(self, name) not in allowed:
                raise HwksError(f"spectrum option {name} must be one of {', '.join(allowed)}, "
                                f"got {getattr(self, name)!r}")

    def as_dict(self) -> dict:
        return asdict(self)

    def with_k(self, k: int) -> "SpectrumOptions":
        return SpectrumOptions(k, self.laplacian, self.mass, self.solver)

    def compute(self, mesh, cache="default", threads="auto"):
        """:func:`hwks_lab.spectral.compute_spectrum` of ``mesh`` with these options."""
        from . import compute_spectrum

        return compute_spectrum(mesh, self.k, laplacian_type=self.laplacian, mass=self.mass,
                                solver=self.solver, cache=cache, threads=threads)
