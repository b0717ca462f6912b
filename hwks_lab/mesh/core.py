"""The Mesh: vertices, faces, and where each vertex came from in its file."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..geometry import face_areas


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh after reading (and usually clean-up).

    Attributes
    ----------
    vertices : (n, 3) float64 array
    faces : (m, 3) int64 array of vertex indices
    name : str
        A short label (the file's stem for meshes read from disk).
    source : Path or None
        The file the mesh was read from.
    file_to_mesh : (n_file,) int64 array
        For every vertex of the file, in file order, its index in this mesh, or -1 where
        clean-up removed it (merged duplicates point to the vertex they were merged into).
    mesh_to_file : (n,) int64 array
        For every vertex of this mesh, its index in the file.
    scale : float
        Factor applied to the file's coordinates (1 unless scale normalisation was asked for).
    report : CleanupReport or None
        What clean-up changed.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    source: Path | None = None
    file_to_mesh: np.ndarray | None = None
    mesh_to_file: np.ndarray | None = None
    scale: float = 1.0
    report: object | None = None
    _hash: list = field(default_factory=list, repr=False)

    def __post_init__(self):
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        n = len(v)
        if self.file_to_mesh is None:
            object.__setattr__(self, "file_to_mesh", np.arange(n, dtype=np.int64))
        if self.mesh_to_file is None:
            object.__setattr__(self, "mesh_to_file", np.arange(n, dtype=np.int64))

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @property
    def n_file_vertices(self) -> int:
        return len(self.file_to_mesh)

    def face_areas(self) -> np.ndarray:
        """(m,) triangle areas."""
        return face_areas(self.vertices, self.faces)

    @property
    def area(self) -> float:
        return float(self.face_areas().sum())

    def content_hash(self) -> str:
        """sha256 of the vertex and face arrays (the cache key of everything derived)."""
        if not self._hash:
            h = hashlib.sha256()
            h.update(np.asarray(self.vertices.shape, dtype=np.int64).tobytes())
            h.update(memoryview(self.vertices).cast("B"))
            h.update(np.asarray(self.faces.shape, dtype=np.int64).tobytes())
            h.update(memoryview(self.faces).cast("B"))
            self._hash.append(h.hexdigest())
        return self._hash[0]

    def to_file_order(self, values: np.ndarray, fill=np.nan) -> np.ndarray:
        """Per-vertex ``values`` (n, ...) -> one row per vertex of the file, in file order.

        Vertices removed by clean-up get ``fill``; merged duplicates get their
        representative's value.
        """
        values = np.asarray(values)
        out_shape = (self.n_file_vertices,) + values.shape[1:]
        dtype = np.result_type(values.dtype, np.asarray(fill).dtype)
        out = np.full(out_shape, fill, dtype=dtype)
        keep = self.file_to_mesh >= 0
        out[keep] = values[self.file_to_mesh[keep]]
        return out

    def with_vertices(self, vertices: np.ndarray, name: str | None = None) -> "Mesh":
        """The same connectivity with new vertex positions (morphs, rigid motions)."""
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.shape != self.vertices.shape:
            raise ValueError(f"expected vertices of shape {self.vertices.shape}, got {vertices.shape}")
        return Mesh(vertices, self.faces, name=name or self.name, source=None,
                    file_to_mesh=self.file_to_mesh, mesh_to_file=self.mesh_to_file,
                    scale=self.scale, report=self.report)

    def __repr__(self) -> str:
        return f"Mesh({self.name!r}, vertices={self.n_vertices}, faces={self.n_faces})"
