"""Stage 1 of the pipeline: meshes in (reading, validation, clean-up, topology report)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import MeshError
from .cleanup import CleanupReport, clean, validate
from .core import Mesh
from .io import FORMATS, read_raw, write_mesh, write_obj, write_off, write_ply
from .options import MeshOptions
from .topology import topology_summary

__all__ = [
    "Mesh", "MeshError", "CleanupReport", "load_mesh", "from_arrays", "clean", "validate",
    "read_raw", "write_mesh", "write_ply", "write_obj", "write_off", "topology_summary",
    "FORMATS", "info", "MeshOptions", "as_mesh",
]


def from_arrays(vertices, faces, *, name: str = "mesh", cleanup: bool = True,
                components: str = "largest", normalize_area: bool = False, source=None) -> Mesh:
    """Build a :class:`Mesh` from arrays (cleaned by default, like :func:`load_mesh`)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    validate(v, f, source)
    f = f.astype(np.int64)
    if not cleanup:
        return Mesh(v, f, name=name, source=source, report=CleanupReport())
    v2, f2, file_to_mesh, report = clean(v, f, components=components,
                                         normalize_area=normalize_area, source=source)
    mesh_to_file = np.full(len(v2), -1, dtype=np.int64)
    kept = np.flatnonzero(file_to_mesh >= 0)
    # first file vertex that maps to each mesh vertex (the representative of merged ones)
    mesh_to_file[file_to_mesh[kept[::-1]]] = kept[::-1]
    return Mesh(v2, f2, name=name, source=source, file_to_mesh=file_to_mesh,
                mesh_to_file=mesh_to_file, scale=report.scale, report=report)


def load_mesh(path, *, cleanup: bool = True, components: str = "largest",
              normalize_area: bool = False) -> Mesh:
    """Read a PLY, OBJ, STL or OFF file into a :class:`Mesh`.

    Clean-up is on by default (see :mod:`hwks_lab.mesh.cleanup` for the steps); the report
    is ``mesh.report``. ``components="largest"`` keeps the largest connected component
    (with a warning naming what was dropped), ``"all"`` keeps every one.
    ``normalize_area=True`` scales to unit total area (``mesh.scale`` records the factor), so
    that results do not depend on units. Vertex order is the file's; ``mesh.file_to_mesh``
    maps file vertices to mesh vertices.

    Examples
    --------
    >>> mesh = load_mesh("skull.stl")                       # doctest: +SKIP
    >>> mesh.report.actions                                 # doctest: +SKIP
    [{'action': 'merged_duplicate_vertices', 'count': ...}, ...]
    """
    path = Path(path)
    v, f, notes = read_raw(path)
    report_pre = notes.get("welded_vertices", 0)
    mesh = from_arrays(v, f, name=path.stem, cleanup=cleanup, components=components,
                       normalize_area=normalize_area, source=path)
    if report_pre:
        mesh.report.actions.insert(0, {"action": "welded_stl_vertices", "count": report_pre})
    return mesh


def as_mesh(obj, mesh_options: MeshOptions | None = None, **load_kwargs) -> Mesh:
    """A Mesh from a Mesh or a path (read with ``mesh_options`` or ``load_kwargs``)."""
    return (mesh_options or MeshOptions(**load_kwargs)).load(obj)


def info(path, *, cleanup: bool = True, components: str = "largest") -> dict:
    """The ``hwks-lab info`` report: topology of the file as read, and after clean-up."""
    path = Path(path)
    v, f, notes = read_raw(path)
    validate(v, f, path)
    raw = topology_summary(v, f)
    out = {"file": str(path), **raw}
    if notes.get("welded_vertices"):
        out["welded_stl_vertices"] = notes["welded_vertices"]
    if cleanup:
        mesh = from_arrays(v, f, name=path.stem, components=components, source=path)
        out["cleanup"] = mesh.report.as_dict()
        out["after_cleanup"] = topology_summary(mesh.vertices, mesh.faces)
    return out
