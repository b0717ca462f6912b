"""Reading and writing triangle meshes (PLY, OBJ, STL, OFF), keeping the file's vertex order.

PLY and STL are read through open3d. OBJ and OFF are parsed here: open3d's OBJ reader
reorders and drops vertices (open3d issues 2614 and 5582), and vertex order carries the
ground-truth correspondence of meshes that share a topology. Polygons are triangulated as
fans. STL files are triangle soups: their vertices are welded (exactly equal coordinates
become one vertex, in order of first appearance).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from ..errors import MeshError

FORMATS = (".ply", ".obj", ".stl", ".off")


def read_raw(path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read ``path`` -> (vertices (n,3) float64, faces (m,3) int64, notes).

    No clean-up happens here except STL welding (reported in ``notes``). Raises
    :class:`MeshError` naming the file for a missing file, an unknown format, a file that is
    not a mesh, or a point cloud without faces.
    """
    path = Path(path)
    if not path.exists():
        raise MeshError(path, "no such file")
    if path.is_dir():
        raise MeshError(path, "is a directory, not a mesh file")
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise MeshError(path, f"unknown mesh format {ext!r}; supported: {', '.join(FORMATS)}")
    if path.stat().st_size == 0:
        raise MeshError(path, "the file is empty")
    notes: dict = {}
    try:
        if ext == ".obj":
            v, f = _read_obj(path)
        elif ext == ".off":
            v, f = _read_off(path)
        elif ext == ".ply":
            _sniff(path, b"ply", "PLY")
            v, f = _read_open3d(path)
        else:
            v, f = _read_open3d(path)
            n_soup = len(v)
            v, f = weld(v, f)
            notes["welded_vertices"] = int(n_soup - len(v))
    except MeshError:
        raise
    except (UnicodeDecodeError, ValueError, IndexError) as exc:
        raise MeshError(path, f"not a readable {ext[1:].upper()} mesh ({exc})") from None
    if len(v) == 0:
        raise MeshError(path, f"no vertices could be read: not a {ext[1:].upper()} mesh, or an empty one")
    if len(f) == 0:
        raise MeshError(path, f"{len(v)} vertices but no faces: a point cloud, not a surface mesh")
    return v, f, notes


def _sniff(path: Path, magic: bytes, fmt: str) -> None:
    with open(path, "rb") as fh:
        head = fh.read(len(magic))
    if head != magic:
        raise MeshError(path, f"not a {fmt} file (it does not start with {magic.decode()!r})")


def _open3d():
    try:
        import open3d as o3d
    except ImportError as exc:  # e.g. libusb-1.0.so.0 missing on a bare Debian
        raise MeshError(None, f"open3d could not be imported ({exc}); on Debian/Ubuntu run "
                              "./bootstrap or apt-get install libusb-1.0-0 libgl1 libgomp1") from None
    return o3d


def _read_open3d(path: Path):
    o3d = _open3d()

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    mesh = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False, print_progress=False)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.triangles, dtype=np.int64)
    if len(v) == 0 and path.suffix.lower() == ".ply":
        # open3d reads no vertices from a PLY without faces: tell a point cloud apart.
        pcd = o3d.io.read_point_cloud(str(path))
        if len(pcd.points):
            return np.asarray(pcd.points, dtype=np.float64), np.zeros((0, 3), dtype=np.int64)
    return v, f


def weld(vertices: np.ndarray, faces: np.ndarray):
    """Merge vertices with exactly equal coordinates, keeping first-appearance order."""
    from .cleanup import merge_equal_vertices

    merged, old_to_new = merge_equal_vertices(vertices)
    return merged, old_to_new[faces]


def _fan(polys: list[list[int]]) -> np.ndarray:
    tris = []
    for p in polys:
        for i in range(1, len(p) - 1):
            tris.append((p[0], p[i], p[i + 1]))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _read_obj(path: Path):
    verts: list[tuple[float, float, float]] = []
    polys: list[list[int]] = []
    with open(path, "r", encoding="utf-8", errors="strict") as fh:
        for lineno, line in enumerate(fh, 1):
            if line.startswith("v "):
                parts = line.split()
                if len(parts) < 4:
                    raise MeshError(path, f"line {lineno}: a vertex needs 3 coordinates")
                verts.append((float(parts[1]), float(parts[2]), float(parts[3])))
            elif line.startswith("f "):
                idx = []
                for tok in line.split()[1:]:
                    i = int(tok.split("/")[0])
                    # OBJ indices are 1-based; negative ones count back from the last vertex
                    idx.append(i - 1 if i > 0 else len(verts) + i)
                if len(idx) < 3:
                    raise MeshError(path, f"line {lineno}: a face needs at least 3 vertices")
                polys.append(idx)
    return np.asarray(verts, dtype=np.float64).reshape(-1, 3), _fan(polys)


def _read_off(path: Path):
    with open(path, "r", encoding="utf-8") as fh:
        tokens_lines = [ln.split("#", 1)[0].split() for ln in fh]
    lines = [t for t in tokens_lines if t]
    if not lines or not lines[0][0].upper().endswith("OFF"):
        raise MeshError(path, "not an OFF file (no OFF header)")
    head = lines[0][1:] if len(lines[0]) > 1 else None
    body = lines[1:]
    if head is None:
        head, body = body[0], body[1:]
    nv, nf = int(head[0]), int(head[1])
    if len(body) < nv + nf:
        raise MeshError(path, f"header announces {nv} vertices and {nf} faces, file has {len(body)} lines")
    v = np.asarray([[float(x) for x in ln[:3]] for ln in body[:nv]], dtype=np.float64).reshape(-1, 3)
    polys = []
    for ln in body[nv : nv + nf]:
        k = int(ln[0])
        polys.append([int(x) for x in ln[1 : 1 + k]])
    return v, _fan(polys)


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
