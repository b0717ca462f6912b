"""Strict OBJ, OFF and STL readers: a damaged file is refused with a clear error, never misread.

Parsed here rather than by open3d: open3d's OBJ reader reorders and drops vertices (open3d
issues 2614 and 5582), and its readers do not report truncation. The rules, shared with the
PLY reader (:mod:`hwks_lab.mesh.ply`) through :mod:`hwks_lab.mesh.reader_rules`: every face
needs at least 3 vertex indices, each in range (messages quote the file's own indices);
counts announced by a header (OFF, binary STL) must match what the file holds, with nothing
but whitespace after; every line holds exactly the values its kind needs. OBJ lines are read
as bytes, so non-UTF-8 bytes in comments, names or ``mtllib`` lines do no harm.
"""

from __future__ import annotations

import re

import numpy as np

from ..errors import MeshError
from .reader_rules import fan_faces, warn_no_final_newline

# the statements of the OBJ specification (and mtllib's companions): anything else is refused,
# so that a damaged "f" line is not silently skipped as an unknown statement
_OBJ_STATEMENTS = frozenset(b"""vt vn vp g o s mg usemtl mtllib maplib usemap lod shadow_obj
    trace_obj bevel c_interp d_interp cstype deg bmat step curv curv2 surf parm trim hole scrv
    sp end con ctech stech l p call csh""".split())


def read_obj(path, data: bytes):
    """OBJ bytes -> (vertices, faces). Indices are 1-based; negative ones count back."""

    verts: list = []
    polys: list = []
    lines = data.split(b"\n")
    if data and not data.endswith(b"\n"):
        warn_no_final_newline(path)
    positive: list = []  # (line, file index) of positive indices, checked once all v are read
    for lineno, raw in enumerate(lines, 1):
        parts = raw.split()
        if not parts or parts[0].startswith(b"#"):
            continue
        key = parts[0]
        if key == b"v":
            if len(parts) not in (4, 5, 7, 8):  # x y z [w] or x y z r g b [a]
                raise MeshError(path, f"line {lineno}: a vertex needs 3 coordinates (with an "
                                      f"optional w or colour), got {len(parts) - 1} values")
            try:
                verts.append((float(parts[1]), float(parts[2]), float(parts[3])))
                [float(x) for x in parts[4:]]
            except ValueError:
                raise MeshError(path, f"line {lineno}: a vertex coordinate is not a number "
                                      f"({_show(raw)})") from None
        elif key == b"f":
            polys.append(_obj_face(path, lineno, raw, parts, len(verts), positive))
        elif key not in _OBJ_STATEMENTS:
            raise MeshError(path, f"line {lineno}: not an OBJ statement ({_show(raw)})")
    n = len(verts)
    for lineno, i in positive:
        if i > n:
            raise MeshError(path, f"line {lineno}: vertex index {i} is out of range: the file "
                                  f"has {n} vertices (OBJ indices run from 1 to {n})")
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    return v, fan_faces(path, polys, n, base=0, label="face", checked=True)


def _obj_face(path, lineno, raw, parts, n_so_far, positive) -> list:
    if len(parts) < 4:
        raise MeshError(path, f"line {lineno}: a face needs at least 3 vertices, got "
                              f"{len(parts) - 1} ({_show(raw)})")
    idx = []
    for tok in parts[1:]:
        try:
            i = int(tok.split(b"/")[0])
            [int(x) for x in tok.split(b"/")[1:] if x]
        except ValueError:
            raise MeshError(path, f"line {lineno}: {tok.decode('latin-1')!r} is not a vertex "
                                  "index") from None
        if i == 0:
            raise MeshError(path, f"line {lineno}: vertex index 0 is not valid (OBJ indices "
                                  "start at 1; negative ones count back from the last vertex)")
        if i < 0:
            if -i > n_so_far:
                raise MeshError(path, f"line {lineno}: vertex index {i} is out of range: only "
                                      f"{n_so_far} vertices come before this line")
            idx.append(n_so_far + i)
        else:
            positive.append((lineno, i))
            idx.append(i - 1)
    return idx


def _show(raw: bytes) -> str:
    return repr(raw.strip()[:60].decode("latin-1"))


def read_off(path, data: bytes):
    """OFF bytes -> (vertices, faces); ``[ST][C][N]OFF`` headers, 0-based indices."""

    if data and not data.endswith(b"\n"):
        warn_no_final_newline(path)
    lines = []
    for lineno, raw in enumerate(data.split(b"\n"), 1):
        t = raw.split(b"#", 1)[0].split()
        if t:
            lines.append((lineno, t))
    if not lines:
        raise MeshError(path, "not an OFF file (no OFF header)")
    head = lines[0][1]
    kind = head[0].decode("latin-1")
    m = re.fullmatch(r"(ST)?(C)?(N)?OFF", kind)
    if not m:
        hint = " (4OFF, nOFF and binary OFF are not supported)" if kind.endswith("OFF") else ""
        raise MeshError(path, f"not an OFF file (no OFF header){hint}")
    if len(head) > 1 and head[1].upper() == b"BINARY":
        raise MeshError(path, "binary OFF is not supported")
    extra = 2 * bool(m.group(1)) + 3 * bool(m.group(3))  # texture, normal values per vertex
    colour = (0,) if not m.group(2) else (3, 4)
    counts, body = (head[1:], lines[1:]) if len(head) > 1 else (lines[1][1], lines[2:]) \
        if len(lines) > 1 else (None, [])
    try:
        if counts is None or len(counts) not in (2, 3):
            raise ValueError
        nv, nf = int(counts[0]), int(counts[1])
        if nv < 0 or nf < 0:
            raise ValueError
    except ValueError:
        raise MeshError(path, "the OFF header needs vertex, face and edge counts") from None
    if len(body) < nv + nf:
        raise MeshError(path, f"header announces {nv} vertices and {nf} faces, the file has "
                              f"{len(body)} lines after it (truncated?)")
    if len(body) > nv + nf:
        raise MeshError(path, f"header announces {nv} vertices and {nf} faces, but "
                              f"{len(body) - nv - nf} more lines follow (line "
                              f"{body[nv + nf][0]}): the counts are wrong or the file is damaged")
    sizes = {3 + extra + c for c in colour}
    verts = []
    for lineno, t in body[:nv]:
        if len(t) not in sizes:
            raise MeshError(path, f"line {lineno}: a {kind} vertex needs {min(sizes)} values, "
                                  f"got {len(t)}")
        try:
            verts.append([float(x) for x in t][:3])
        except ValueError:
            raise MeshError(path, f"line {lineno}: a vertex coordinate is not a number") from None
    polys = []
    for lineno, t in body[nv:]:
        try:
            k = int(t[0])
            if k < 0 or len(t) - 1 - k not in (0, 1, 3, 4):  # optional colour index or rgb[a]
                raise ValueError
            polys.append([int(x) for x in t[1:1 + k]])
            [float(x) for x in t[1 + k:]]
        except ValueError:
            raise MeshError(path, f"line {lineno}: not an OFF face (a count k, then k vertex "
                                  "indices, then an optional colour)") from None
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    return v, fan_faces(path, polys, nv, base=0, label="face")


_STL_DTYPE = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def read_stl(path, data: bytes):
    """STL bytes -> the triangle soup (vertices (3m,3), faces (m,3)), binary or ASCII."""
    if len(data) >= 84:
        n = int(np.frombuffer(data, "<u4", 1, 80)[0])
        if len(data) == 84 + 50 * n or not data.lstrip().startswith(b"solid"):
            if len(data) != 84 + 50 * n:
                raise MeshError(path, f"binary STL: the header announces {n} triangles "
                                      f"({84 + 50 * n} bytes), the file has {len(data)} bytes "
                                      "(truncated or damaged)")
            tri = np.frombuffer(data, _STL_DTYPE, n, 84)
            v = tri["v"].reshape(-1, 3).astype(np.float64)
            return v, np.arange(len(v), dtype=np.int64).reshape(-1, 3)
    if not data.lstrip().startswith(b"solid"):
        raise MeshError(path, "not an STL file (too short for binary STL, and not ASCII STL)")
    if b"\0" in data and len(data) >= 84:  # a binary STL whose header starts with "solid"
        n = int(np.frombuffer(data, "<u4", 1, 80)[0])
        raise MeshError(path, f"binary STL: the header announces {n} triangles "
                              f"({84 + 50 * n} bytes), the file has {len(data)} bytes "
                              "(truncated or damaged)")
    return _read_ascii_stl(path, data)


def _read_ascii_stl(path, data: bytes):
    lines = [ln.split() for ln in data.split(b"\n")]
    lines = [(i + 1, t) for i, t in enumerate(lines) if t]
    if lines[-1][1][0] != b"endsolid":
        raise MeshError(path, "ASCII STL without its closing 'endsolid' line (truncated?)")
    pattern = ([b"facet", b"normal"], [b"outer", b"loop"], [b"vertex"], [b"vertex"],
               [b"vertex"], [b"endloop"], [b"endfacet"])
    body = lines[1:-1]
    if len(body) % 7:
        raise MeshError(path, f"ASCII STL: {len(body)} lines between 'solid' and 'endsolid' "
                              "is not a whole number of facets of 7 lines (damaged)")
    verts = []
    for at in range(0, len(body), 7):
        for (lineno, t), want in zip(body[at:at + 7], pattern):
            numbers = {b"normal": 3, b"vertex": 3}.get(want[-1], 0)
            if t[:len(want)] != want or len(t) != len(want) + numbers:
                raise MeshError(path, f"line {lineno}: expected "
                                      f"'{b' '.join(want).decode()}{' x y z' if numbers else ''}'")
            try:
                vals = [float(x) for x in t[len(want):]]
            except ValueError:
                raise MeshError(path, f"line {lineno}: a coordinate is not a number") from None
            if want == [b"vertex"]:
                verts.append(vals)
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    return v, np.arange(len(v), dtype=np.int64).reshape(-1, 3)
