"""Reading and writing triangle meshes (PLY, OBJ, STL, OFF), keeping the file's vertex order.

Every format is parsed by the toolkit itself, strictly (:mod:`hwks_lab.mesh.ply`,
:mod:`hwks_lab.mesh.readers`): a truncated or damaged file is refused with an error naming
the file and what is wrong, never read as a different mesh. Vertex order is the file's (it
carries the ground-truth correspondence of meshes that share a topology). Polygons are
triangulated as fans. STL files are triangle soups: their vertices are welded (exactly equal
coordinates become one vertex, in order of first appearance).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from .._checks import file_problem
from ..errors import MeshError
from .cleanup import merge_equal_vertices
from .ply import read_ply
from .readers import read_obj, read_off, read_stl

FORMATS = (".ply", ".obj", ".stl", ".off")


#: formats that are text only: read with any line ending (LF, CRLF, classic Mac CR) and
#: with or without a UTF-8 byte order mark
TEXT_FORMATS = (".obj", ".off")


def text_bytes(data: bytes) -> bytes:
    """``data`` without a UTF-8 byte order mark, its line endings LF."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    return data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")


def read_raw(path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read ``path`` -> (vertices (n,3) float64, faces (m,3) int64, notes).

    No clean-up happens here except STL welding (reported in ``notes``). Raises
    :class:`MeshError` naming the file for a missing file, an unknown format, a file that is
    not a mesh or is damaged (truncated, counts or types that do not match its header, faces
    with fewer than 3 corners, indices out of range), or a point cloud without faces.
    """
    path = Path(path)
    problem = file_problem(path)
    if problem:
        raise MeshError(path, problem.replace("is a folder, not a file",
                                              "is a directory, not a mesh file"))
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise MeshError(path, f"unknown mesh format {ext!r}; supported: {', '.join(FORMATS)}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshError(path, f"cannot be read ({exc.strerror or exc})") from None
    if not data.strip():
        raise MeshError(path, "the file is empty")
    if ext in TEXT_FORMATS:
        data = text_bytes(data)
    notes: dict = {}
    reader = {".ply": read_ply, ".obj": read_obj, ".off": read_off, ".stl": read_stl}[ext]
    v, f = reader(path, data)
    if ext == ".stl":
        n_soup = len(v)
        v, f = weld(v, f)
        notes["welded_vertices"] = int(n_soup - len(v))
    if len(v) == 0:
        raise MeshError(path, f"no vertices could be read: not a {ext[1:].upper()} mesh, or an empty one")
    if len(f) == 0:
        raise MeshError(path, f"{len(v)} vertices but no faces: a point cloud, not a surface mesh")
    return v, f, notes


def weld(vertices: np.ndarray, faces: np.ndarray):
    """Merge vertices with exactly equal coordinates, keeping first-appearance order."""
    merged, old_to_new = merge_equal_vertices(vertices)
    return merged, old_to_new[faces]


# ---------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------
def write_ply(path, vertices, faces, colors=None, values=None, value_name: str = "value") -> Path:
    """Write a binary PLY atomically; ``colors`` (n,3) uint8 and/or ``values`` (n,) float."""
    v = np.asarray(vertices, dtype=np.float32)
    f = np.asarray(faces, dtype=np.int32)
    n = len(v)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if values is not None:
        fields += [(value_name, "<f4")]
    arr = np.empty(n, dtype=fields)
    arr["x"], arr["y"], arr["z"] = v[:, 0], v[:, 1], v[:, 2]
    if colors is not None:
        c = np.asarray(colors)
        if c.dtype != np.uint8:
            c = np.clip(np.round(c * 255 if c.max() <= 1.0 else c), 0, 255).astype(np.uint8)
        arr["red"], arr["green"], arr["blue"] = c[:, 0], c[:, 1], c[:, 2]
    if values is not None:
        arr[value_name] = np.asarray(values, dtype=np.float32)
    ply_type = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {ply_type[t]} {name}" for name, t in fields]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    face_arr = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face_arr["n"] = 3
    face_arr["i"] = f
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(arr.tobytes())
            fh.write(face_arr.tobytes())
    return path


def write_obj(path, vertices, faces) -> Path:
    """Write an OBJ atomically (vertex order kept, 1-based indices, coordinates exact)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64) + 1
    # one %-format over the whole array: 3x faster than a format per line
    text = ("# written by hwks_lab\n" + ("v %.17g %.17g %.17g\n" * len(v)) % tuple(v.ravel())
            + ("f %d %d %d\n" * len(f)) % tuple(f.ravel()))
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def write_off(path, vertices, faces) -> Path:
    """Write an OFF atomically (vertex order kept, 0-based indices)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    text = (f"OFF\n{len(v)} {len(f)} 0\n" + ("%.17g %.17g %.17g\n" * len(v)) % tuple(v.ravel())
            + ("3 %d %d %d\n" * len(f)) % tuple(f.ravel()))
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def write_mesh(path, vertices, faces, **kwargs) -> Path:
    """Write by extension (.ply, .obj, .off)."""
    ext = Path(path).suffix.lower()
    if ext == ".ply":
        return write_ply(path, vertices, faces, **kwargs)
    if ext == ".obj":
        return write_obj(path, vertices, faces)
    if ext == ".off":
        return write_off(path, vertices, faces)
    raise MeshError(path, f"cannot write format {ext!r}; use .ply, .obj or .off")
