"""How a mesh file becomes a clean mesh: the one home of the reading options and defaults."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import HwksError
from .core import Mesh

COMPONENTS = ("largest", "all")


@dataclass(frozen=True)
class MeshOptions:
    """Clean-up options of every verb and API call that reads meshes.

    Parameters
    ----------
    cleanup : bool
        Clean the mesh as read (default True; :mod:`hwks_lab.mesh.cleanup`).
    components : {"largest", "all"}
        Keep the largest connected component (default) or all of them.
    normalize_area : bool
        Scale to unit total area (default False).
    """

    cleanup: bool = True
    components: str = "largest"
    normalize_area: bool = False

    def __post_init__(self):
        for name in ("cleanup", "normalize_area"):
            if not isinstance(getattr(self, name), bool):
                raise HwksError(f"mesh option {name} must be True or False, got "
                                f"{getattr(self, name)!r}")
        if self.components not in COMPONENTS:
            raise HwksError(f"mesh option components must be one of {', '.join(COMPONENTS)}, "
                            f"got {self.components!r}")

    def as_dict(self) -> dict:
        return asdict(self)

    def load(self, obj):
        """A :class:`~hwks_lab.mesh.Mesh` read from a path with these options (a Mesh is
        returned as it is)."""
        from . import load_mesh   # here: the package's front imports this module

        if isinstance(obj, Mesh):
            return obj
        if isinstance(obj, (str, Path)):
            return load_mesh(obj, cleanup=self.cleanup, components=self.components,
                             normalize_area=self.normalize_area)
        raise TypeError(f"expected a Mesh or a path, got {type(obj).__name__}")
