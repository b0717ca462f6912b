"""Damaged mesh files are refused with a clear error or read exactly, never as another mesh.

A property-based test (hypothesis): valid PLY (ASCII and binary), OBJ, OFF and STL (ASCII and
binary) files are cut at random places, get random bytes replaced and random header edits,
and each result is checked against the original mesh, which the test knows independently of
the reader (it wrote the files itself). The truths:

- a truncation is refused, or gives back the original (a cut inside trailing whitespace), or,
  for OBJ (a format without counts), the file's first lines; where the cut leaves the last
  line without its line break, a warning says the last number may be incomplete;
- a replaced byte is refused, or gives back the original, or changes only the one vertex or
  face the byte belongs to (a digit of a coordinate is still a number: no format without a
  checksum can tell), never shifts, drops or adds a vertex or face;
- a header edit (a count, a type, a property, the format) is refused or gives back the
  original.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hwks_lab.errors import MeshError  # noqa: E402
from hwks_lab.mesh import read_raw, write_obj, write_off, write_ply  # noqa: E402
from hwks_lab.mesh.readers import read_stl  # noqa: E402
from hwks_lab.mesh.shapes import icosphere  # noqa: E402

_S = icosphere(1)
RNG = np.random.default_rng(3)
# float32-exact coordinates, so every format (binary float32, text %.17g) holds them exactly
V = (_S.vertices * (1 + 0.1 * RNG.random((len(_S.vertices), 1)))).astype(np.float32).astype(np.float64)
F = np.asarray(_S.faces, dtype=np.int64)


def _ascii_ply(v, f) -> bytes:
    head = (f"ply\nformat ascii 1.0\ncomment made by a test\nelement vertex {len(v)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    return (head + "".join("%r %r %r\n" % tuple(map(float, r)) for r in v)
            + "".join("3 %d %d %d\n" % tuple(r) for r in f)).encode()


def _stl_binary(v, f) -> bytes:
    tri = np.zeros(len(f), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    tri["v"] = v[f]
    return b"binary stl by a test".ljust(80, b" ") + np.uint32(len(f)).tobytes() + tri.tobytes()


def _stl_ascii(v, f) -> bytes:
    out = ["solid test"]
    for t in f:
        out += ["facet normal 0 0 1", " outer loop"]
        out += [" vertex %r %r %r" % tuple(map(float, v[i])) for i in t]
        out += [" endloop", "endfacet"]
    return ("\n".join(out + ["endsolid test"]) + "\n").encode()


def _files(tmp):
    tmp.mkdir(parents=True, exist_ok=True)
    made = {"ply-binary": write_ply(tmp / "m.ply", V, F).read_bytes(),
            "obj": write_obj(tmp / "m.obj", V, F).read_bytes(),
            "off": write_off(tmp / "m.off", V, F).read_bytes(),
            "ply-ascii": _ascii_ply(V, F), "stl-binary": _stl_binary(V, F),
            "stl-ascii": _stl_ascii(V, F)}
    return made


EXT = {"ply-binary": ".ply", "ply-ascii": ".ply", "obj": ".obj", "off": ".off",
       "stl-binary": ".stl", "stl-ascii": ".stl"}
TEXT = ("ply-ascii", "obj", "off", "stl-ascii")


@pytest.fixture(scope="module")
def originals(tmp_path_factory):
    return _files(tmp_path_factory.mktemp("orig"))


def _read(kind, data, tmp):
    """-> ("error", message) or ("mesh", (v, f), warned); STL compared as its triangle soup."""
    path = tmp / f"damaged{EXT[kind]}"
    path.write_bytes(data)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            v, f, _ = read_raw(path)
        except MeshError as exc:
            msg = str(exc)
            assert str(path) in msg and "\n" not in msg, msg
            return "error", msg, False
    if kind.startswith("stl"):
        v, f = read_stl(path, data)
    warned = any("does not end with a line break" in str(w.message) for w in caught)
    return "mesh", (v, f), warned


def _expected(kind):
    if kind.startswith("stl"):
        return V[F].reshape(-1, 3), np.arange(3 * len(F)).reshape(-1, 3)
    return V, F


def _same(got, want) -> bool:
    return (got[0].shape == want[0].shape and got[1].shape == want[1].shape
            and np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]))


def _local(got, want) -> bool:
    """Same counts, and at most one vertex row or one face row differs."""
    if got[0].shape != want[0].shape or got[1].shape != want[1].shape:
        return False
    dv = int((got[0] != want[0]).any(axis=1).sum())
    df = int((got[1] != want[1]).any(axis=1).sum())
    return dv + df <= 1


def test_the_originals_are_read_exactly(originals, tmp_path):
    for kind, data in originals.items():
        status, got, warned = _read(kind, data, tmp_path)
        assert status == "mesh" and not warned, (kind, got)
        assert _same(got, _expected(kind)), kind


KINDS = st.sampled_from(sorted(EXT))
# more examples for a longer hunt: HWKS_LAB_READER_EXAMPLES=5000 pytest tests/test_readers.py
FAST = settings(max_examples=int(os.environ.get("HWKS_LAB_READER_EXAMPLES", 250)), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@FAST
@given(kind=KINDS, cut=st.floats(0, 1, exclude_max=True))
def test_a_truncated_file_is_refused_or_read_exactly(originals, tmp_path, kind, cut):
    data = originals[kind]
    n = int(cut * len(data))
    status, got, warned = _read(kind, data[:n], tmp_path)
    if status == "error" or _same(got, _expected(kind)):
        return
    want = _expected(kind)
    assert warned or kind == "obj", f"{kind} cut at {n}/{len(data)} read as a different mesh"
    if kind == "obj":  # no counts: the file's first faces, the last one possibly cut
        k = len(got[1])
        assert np.array_equal(got[0], want[0]) and 0 < k <= len(want[1])
        assert np.array_equal(got[1][:k - 1], want[1][:k - 1])
        assert warned or np.array_equal(got[1][k - 1], want[1][k - 1])
    else:  # only the last number of the file can be cut and still be a number
        assert _local(got, want), f"{kind} cut at {n}"


@FAST
@given(kind=KINDS, where=st.floats(0, 1, exclude_max=True), byte=st.integers(0, 255),
       text_byte=st.sampled_from(b"0123456789 .-\n\t"))
def test_a_replaced_byte_is_refused_or_stays_local(originals, tmp_path, kind, where, byte,
                                                   text_byte):
    data = bytearray(originals[kind])
    i = int(where * len(data))
    data[i] = text_byte if kind in TEXT else byte
    status, got, _ = _read(kind, bytes(data), tmp_path)
    if status == "error":
        return
    assert _local(got, _expected(kind)), f"{kind}: byte {i} -> {data[i]!r} read as another mesh"


def _header_edits(kind):
    if kind.startswith("ply"):
        return [(b"element vertex 42", b"element vertex 43"),
                (b"element vertex 42", b"element vertex 41"),
                (b"element vertex 42", b"element vertex 80"),
                (b"element face 80", b"element face 81"), (b"element face 80", b"element face 79"),
                (b"element face 80", b"element face 0"),
                (b"property float x", b"property double x"),
                (b"property float z\n", b""),
                (b"property float z\n", b"property float z\nproperty float w\n"),
                (b"list uchar int", b"list uchar short"), (b"list uchar int", b"list int int"),
                (b"list uchar int", b"list uchar float"),
                (b"binary_little_endian", b"binary_big_endian"),
                (b"binary_little_endian", b"ascii"), (b"format ascii", b"format binary_little_endian"),
                (b"1.0", b"2.0"), (b"vertex_indices", b"vertex_flags")]
    if kind == "off":
        return [(b"OFF\n42 80", b"OFF\n43 80"), (b"OFF\n42 80", b"OFF\n41 80"),
                (b"OFF\n42 80", b"OFF\n42 81"), (b"OFF\n42 80", b"OFF\n42 79"),
                (b"OFF\n42 80", b"COFF\n42 80"), (b"OFF\n42 80", b"NOFF\n42 80")]
    if kind == "stl-binary":
        return [(np.uint32(80).tobytes(), np.uint32(n).tobytes()) for n in (0, 79, 81, 160)]
    if kind == "stl-ascii":
        return [(b"solid test", b"solid"), (b"endsolid test", b"endsold test")]
    return [(b"f 1 ", b"f 0 "), (b"v ", b"vn ")]


@pytest.mark.parametrize("kind", sorted(EXT))
def test_a_header_edit_is_refused_or_read_exactly(originals, tmp_path, kind):
    data = originals[kind]
    edits = [(a, b) for a, b in _header_edits(kind) if a in data]
    assert edits, kind
    for old, new in edits:
        status, got, _ = _read(kind, data.replace(old, new, 1), tmp_path)
        assert status == "error" or _same(got, _expected(kind)), (kind, old, new, got)


# ---------------------------------------------------------------------------------------
# the cases of the issue, one by one
# ---------------------------------------------------------------------------------------
_TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
_PLY_HEAD = ("ply\nformat ascii 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n"
             "property float z\nelement face {nf}\nproperty list uchar int vertex_indices\n"
             "end_header\n")


def _refused(path, *words):
    with pytest.raises(MeshError) as err:
        read_raw(path)
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def test_a_truncated_binary_ply_is_refused_wherever_it_is_cut(originals, tmp_path):
    data = originals["ply-binary"]
    p = tmp_path / "cut.ply"
    for n in range(data.index(b"end_header") + 11, len(data)):
        p.write_bytes(data[:n])
        _refused(p, "truncated")


def test_an_ascii_ply_announcing_more_vertices_than_it_holds_is_refused(tmp_path):
    body = "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n3 0 2 3\n3 1 2 3\n"
    p = tmp_path / "more.ply"
    p.write_text(_PLY_HEAD.format(nv=6, nf=4) + body)
    _refused(p)
    p.write_text(_PLY_HEAD.format(nv=4, nf=3) + body)  # one face line too many
    _refused(p, "follow the last element")


@pytest.mark.parametrize("ext, text", [
    (".ply", _PLY_HEAD.format(nv=4, nf=2) + "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n2 0 3\n"),
    (".off", "OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n2 0 3\n"),
    (".obj", _TRI + "f 1 2 3\nf 1 4\n"),
])
def test_a_face_with_two_indices_is_refused_in_every_format(tmp_path, ext, text):
    p = tmp_path / f"two{ext}"
    p.write_text(text)
    _refused(p, "a face needs at least 3")


def test_obj_index_zero_and_out_of_range_quote_the_files_own_indices(tmp_path):
    p = tmp_path / "zero.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nf 0 1 2\nv 0 1 0\n")
    _refused(p, "line 3", "index 0")
    p.write_text(_TRI + "f 1 2 -9999\n")
    _refused(p, "line 5", "-9999")
    p.write_text(_TRI + "f 1 2 9\n")
    _refused(p, "line 5", "index 9", "out of range")


def test_non_utf8_bytes_in_obj_comments_and_mtllib_lines_are_harmless(tmp_path):
    p = tmp_path / "latin.obj"
    p.write_bytes(b"# cr\xe9\xe9 par moi\nmtllib t\xeate.mtl\no cr\xe2ne\n" + _TRI.encode()
                  + b"f 1 2 3\nf 1 3 4\n")
    v, f, _ = read_raw(p)
    assert v.shape == (4, 3) and f.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_inf_written_as_text_in_an_ascii_ply_is_called_non_finite(tmp_path):
    from hwks_lab.mesh import load_mesh

    p = tmp_path / "inf.ply"
    p.write_text(_PLY_HEAD.format(nv=4, nf=2) + "0 0 0\n1 0 inf\n0 1 0\n0 0 1\n3 0 1 2\n3 0 2 3\n")
    with pytest.raises(MeshError, match="NaN or infinite") as err:
        load_mesh(p)
    assert "point cloud" not in str(err.value)


def test_a_truncated_binary_stl_whose_header_says_solid_is_called_binary(tmp_path):
    data = b"solid exported by a CAD tool".ljust(80) + _stl_binary(V, F)[80:]
    p = tmp_path / "cad.stl"
    p.write_bytes(data)
    v, f, _ = read_raw(p)  # whole: read as binary
    assert len(f) == len(F)
    p.write_bytes(data[:-7])
    _refused(p, "binary STL", "truncated")
