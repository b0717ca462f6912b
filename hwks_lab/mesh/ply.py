"""A strict PLY reader (ASCII and binary): a damaged file is refused, never read as another mesh.

open3d's reader reads a truncated binary PLY as a smaller mesh and an ASCII PLY whose header
announces more vertices than it holds by reading face lines as vertices. This reader checks
every count, type and length against the header: the header must be well formed (known
keywords, property types and formats, ``x y z`` on the vertex element, an integer list of
vertex indices on the face element); every element must be complete; every row must hold
exactly the values its properties need; nothing but whitespace may follow the last
element; every face needs at least 3 vertex indices, each in range. Binary data is read with
numpy structured dtypes (one ``frombuffer`` per element when every face has the same number
of corners, the common case), so the checks cost little.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import MeshError
from .reader_rules import fan_faces, warn_no_final_newline

TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
         "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4",
         "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
INDEX_NAMES = ("vertex_indices", "vertex_index")
_NAME = re.compile(r"\S+")


@dataclass
class Prop:
    name: str
    dtype: str  # numpy code without byte order
    count_dtype: str | None = None  # list properties only


@dataclass
class Element:
    name: str
    count: int
    props: list = field(default_factory=list)

    def is_scalar(self) -> bool:
        return all(p.count_dtype is None for p in self.props)


def read_ply(path, data: bytes):
    """PLY bytes -> (vertices (n,3) float64, faces (m,3) int64); raises :class:`MeshError`."""
    fmt, elements, start = parse_header(path, data)
    values = {}
    if fmt is None:
        values = _read_ascii(path, data, start, elements)
    else:
        pos = start
        for el in elements:
            values[el.name], pos = _read_binary_element(path, data, pos, el, fmt)
        tail = data[pos:]
        if tail.strip(b" \t\r\n"):
            raise MeshError(path, f"{len(tail)} bytes follow the last element the header "
                                  f"announces ({_counts(elements)}): the counts are wrong or "
                                  "the file is damaged")
    return _mesh_arrays(path, elements, values)


def parse_header(path, data: bytes):
    """-> (byte order or None for ASCII, [Element], offset of the first data byte)."""
    if not data.startswith(b"ply"):
        raise MeshError(path, "not a PLY file (it does not start with 'ply')")
    fmt, elements, pos, lineno = "missing", [], 0, 0
    while True:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise MeshError(path, "the PLY header has no end_header line (truncated or not a PLY file)")
        raw, pos, lineno = data[pos:nl].rstrip(b"\r"), nl + 1, lineno + 1
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            raise MeshError(path, f"header line {lineno} is not ASCII text") from None
        words = line.split()
        if lineno == 1:
            if words != ["ply"]:
                raise MeshError(path, "not a PLY file (its first line is not 'ply')")
            continue
        if not words:
            raise MeshError(path, f"header line {lineno} is empty")
        key = words[0]
        if key in ("comment", "obj_info"):
            continue
        if key == "end_header":
            break
        if key == "format":
            if fmt != "missing" or len(words) != 3 or words[1] not in FORMATS or words[2] != "1.0":
                raise MeshError(path, f"header line {lineno}: {line!r} is not a PLY format "
                                      f"line (format {'|'.join(FORMATS)} 1.0)")
            fmt = words[1]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise MeshError(path, f"header line {lineno}: {line!r}: an element needs a "
                                      "name and a non-negative count")
            if any(e.name == words[1] for e in elements):
                raise MeshError(path, f"header line {lineno}: element {words[1]!r} is declared twice")
            elements.append(Element(words[1], int(words[2])))
        elif key == "property":
            if not elements:
                raise MeshError(path, f"header line {lineno}: a property before any element")
            elements[-1].props.append(_prop(path, lineno, line, words, elements[-1]))
        else:
            raise MeshError(path, f"header line {lineno}: unknown PLY header keyword {key!r}")
    if fmt == "missing":
        raise MeshError(path, "the PLY header has no format line")
    return FORMATS[fmt], elements, pos


def _prop(path, lineno, line, words, element) -> Prop:
    bad = MeshError(path, f"header line {lineno}: {line!r} is not a valid property "
                          f"(known types: {', '.join(sorted(TYPES))})")
    if len(words) == 3 and words[1] in TYPES:
        prop = Prop(words[2], TYPES[words[1]])
    elif (len(words) == 5 and words[1] == "list" and words[2] in TYPES and words[3] in TYPES):
        if TYPES[words[2]][0] not in "iu":
            raise MeshError(path, f"header line {lineno}: a list count must have an integer "
                                  f"type, not {words[2]!r}")
        prop = Prop(words[4], TYPES[words[3]], TYPES[words[2]])
    else:
        raise bad
    if any(p.name == prop.name for p in element.props):
        raise MeshError(path, f"header line {lineno}: property {prop.name!r} of element "
                              f"{element.name!r} is declared twice")
    return prop


def _counts(elements) -> str:
    return ", ".join(f"{e.count} {e.name}" for e in elements)


# ---------------------------------------------------------------------------------------
# binary
# ---------------------------------------------------------------------------------------
def _read_binary_element(path, data, pos, el: Element, order: str):
    """-> ({prop name: array or list of arrays}, offset after the element)."""
    if el.is_scalar():
        dt = np.dtype([(p.name, order + p.dtype) for p in el.props])
        _need(path, data, pos, el, dt.itemsize * el.count, el.count, dt.itemsize)
        arr = np.frombuffer(data, dt, el.count, pos)
        return {p.name: arr[p.name] for p in el.props}, pos + dt.itemsize * el.count
    if el.count == 0:
        return {p.name: [] for p in el.props}, pos
    # fast path: every row has the list lengths of the first row
    lengths, _ = _walk_row(path, data, pos, el, order, 0)
    dt = _fixed_fields(el, order, lengths)
    size = dt.itemsize * el.count
    if pos + size <= len(data):
        arr = np.frombuffer(data, dt, el.count, pos)
        if all((arr[f"#{p.name}"] == n).all() for p, n in zip(el.props, lengths)
               if p.count_dtype is not None):
            return {p.name: arr[p.name] for p in el.props}, pos + size
    return _read_binary_rows(path, data, pos, el, order)


def _fixed_fields(el, order, lengths):
    fields = []
    for p, n in zip(el.props, lengths):
        if p.count_dtype is None:
            fields.append((p.name, order + p.dtype))
        else:
            fields.append((f"#{p.name}", order + p.count_dtype))
            fields.append((p.name, order + p.dtype, (n,)))
    return np.dtype(fields)


def _walk_row(path, data, pos, el, order, row):
    """List lengths of one row and the offset after it (bounds-checked)."""
    lengths = []
    for p in el.props:
        if p.count_dtype is None:
            size = np.dtype(p.dtype).itemsize
            lengths.append(None)
        else:
            cdt = np.dtype(order + p.count_dtype)
            _need(path, data, pos, el, cdt.itemsize, row)
            n = int(np.frombuffer(data, cdt, 1, pos)[0])
            if n < 0:
                raise MeshError(path, f"{el.name} {row}: list {p.name!r} has a negative length {n}")
            lengths.append(n)
            pos += cdt.itemsize
            size = n * np.dtype(p.dtype).itemsize
        _need(path, data, pos, el, size, row)
        pos += size
    return lengths, pos


def _read_binary_rows(path, data, pos, el, order):
    """Rows of varying list lengths, one at a time (polygons of mixed sizes)."""
    out = {p.name: [] for p in el.props}
    for row in range(el.count):
        for p in el.props:
            if p.count_dtype is None:
                dt = np.dtype(order + p.dtype)
                _need(path, data, pos, el, dt.itemsize, row)
                out[p.name].append(np.frombuffer(data, dt, 1, pos)[0])
                pos += dt.itemsize
            else:
                cdt, dt = np.dtype(order + p.count_dtype), np.dtype(order + p.dtype)
                _need(path, data, pos, el, cdt.itemsize, row)
                n = int(np.frombuffer(data, cdt, 1, pos)[0])
                pos += cdt.itemsize
                if n < 0:
                    raise MeshError(path, f"{el.name} {row}: list {p.name!r} has a negative length {n}")
                _need(path, data, pos, el, n * dt.itemsize, row)
                out[p.name].append(np.frombuffer(data, dt, n, pos))
                pos += n * dt.itemsize
    return out, pos


def _need(path, data, pos, el, size, row, row_size=None):
    if pos + size > len(data):
        held = f", the file holds {(len(data) - pos) // row_size} whole rows" if row_size else \
            f" and the file ends inside row {row}"
        raise MeshError(path, f"truncated: the header announces {el.count} {el.name} rows{held}")


# ---------------------------------------------------------------------------------------
# ASCII
# ---------------------------------------------------------------------------------------
def _read_ascii(path, data, start, elements):
    try:
        text = data[start:].decode("ascii")
    except UnicodeDecodeError as exc:
        raise MeshError(path, f"an ASCII PLY holds a non-ASCII byte in its data "
                              f"(byte {start + exc.start})") from None
    if text and not text.endswith("\n"):
        warn_no_final_newline(path)
    lines = [ln for ln in text.split("\n") if ln.strip()]
    header_lines = data[:start].count(b"\n")
    values, at = {}, 0
    for el in elements:
        rows = lines[at:at + el.count]
        if len(rows) < el.count:
            raise MeshError(path, f"the header announces {el.count} {el.name} rows, the file "
                                  f"holds {len(rows)} ({_counts(elements)} announced in all, "
                                  f"{len(lines)} data lines)")
        values[el.name] = _ascii_element(path, el, rows, at, header_lines)
        at += el.count
    if at < len(lines):
        raise MeshError(path, f"{len(lines) - at} data lines follow the last element the "
                              f"header announces ({_counts(elements)}): the counts are wrong "
                              "or the file is damaged")
    return values


def _ascii_element(path, el, rows, at, header_lines):
    tokens = [r.split() for r in rows]
    if el.is_scalar():
        n = len(el.props)
        for i, t in enumerate(tokens):
            if len(t) != n:
                raise MeshError(path, f"{el.name} {i} has {len(t)} values, its {n} properties "
                                      f"need {n} ({_where(rows, i, at, header_lines)})")
        try:
            arr = np.asarray(tokens, dtype=np.float64).reshape(-1, n)
        except ValueError:
            bad = next(i for i, t in enumerate(tokens) if not _all_numbers(t))
            raise MeshError(path, f"{el.name} {bad} holds a value that is not a number "
                                  f"({_where(rows, bad, at, header_lines)})") from None
        return {p.name: _checked(path, el, p, arr[:, j], rows, at, header_lines)
                for j, p in enumerate(el.props)}
    fast = _ascii_one_list(el, tokens)
    if fast is not None:
        return fast
    out = {p.name: [] for p in el.props}
    for i, t in enumerate(tokens):
        k = 0
        try:
            for p in el.props:
                if p.count_dtype is None:
                    out[p.name].append(float(t[k]))
                    k += 1
                else:
                    n = _int(t[k])
                    if n < 0:
                        raise ValueError
                    item = _int if p.dtype[0] in "iu" else float
                    vals = [item(x) for x in t[k + 1:k + 1 + n]]
                    if len(vals) != n:
                        raise IndexError
                    out[p.name].append(np.asarray(vals))
                    k += 1 + n
        except (ValueError, IndexError):
            raise MeshError(path, f"{el.name} {i} does not match its properties (a bad number "
                                  f"or too few values; {_where(rows, i, at, header_lines)})") from None
        if k != len(t):
            raise MeshError(path, f"{el.name} {i} has {len(t)} values, its properties need {k} "
                                  f"({_where(rows, i, at, header_lines)})")
    return out


def _ascii_one_list(el, tokens):
    """Fast path of an element that is one integer list of a fixed length (triangles)."""
    if len(el.props) != 1 or el.props[0].dtype[0] not in "iu" or not tokens:
        return None
    width = len(tokens[0])
    if any(len(t) != width for t in tokens):
        return None
    try:
        arr = np.asarray(tokens, dtype=np.int64)
    except (ValueError, OverflowError):
        return None
    if not (arr[:, 0] == width - 1).all():
        return None
    return {el.props[0].name: arr[:, 1:]}


def _checked(path, el, p, col, rows, at, header_lines):
    if p.dtype[0] in "iu":
        bad = np.flatnonzero(col != np.round(col))
        if len(bad):
            raise MeshError(path, f"{el.name} {bad[0]}: property {p.name!r} is an integer, got "
                                  f"{col[bad[0]]!r} ({_where(rows, bad[0], at, header_lines)})")
    return col


def _int(tok: str) -> int:
    return int(tok)


def _all_numbers(tokens) -> bool:
    try:
        [float(x) for x in tokens]
        return True
    except ValueError:
        return False


def _where(rows, i, at, header_lines) -> str:
    return f"data line {at + i + 1}: {rows[i].strip()[:60]!r}"


# ---------------------------------------------------------------------------------------
# elements -> arrays
# ---------------------------------------------------------------------------------------
def _mesh_arrays(path, elements, values):

    by_name = {e.name: e for e in elements}
    vert = by_name.get("vertex")
    if vert is None:
        raise MeshError(path, "the PLY file has no vertex element")
    names = {p.name: p for p in vert.props}
    missing = [c for c in "xyz" if c not in names or names[c].count_dtype is not None]
    if missing:
        raise MeshError(path, f"the vertex element has no scalar {', '.join(missing)} property")
    vals = values["vertex"]
    v = np.column_stack([np.asarray(vals[c], dtype=np.float64) for c in "xyz"]).reshape(-1, 3)
    face = by_name.get("face")
    if face is None or face.count == 0:
        return v, np.zeros((0, 3), dtype=np.int64)
    lists = [p for p in face.props if p.name in INDEX_NAMES and p.count_dtype is not None]
    if not lists:
        raise MeshError(path, "the face element has no list property vertex_indices")
    if lists[0].dtype[0] not in "iu":
        raise MeshError(path, f"face indices must have an integer type, not {lists[0].dtype}")
    idx = values["face"][lists[0].name]
    return v, fan_faces(path, idx, len(v), base=0, label="face")
