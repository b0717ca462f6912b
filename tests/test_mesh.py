"""Mesh input: vertex order, clean-up, topology, real meshes, and clear errors on bad input."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import real_data_dir, requires_real

from hwks_lab.errors import HwksError, MeshError, SpectrumError
from hwks_lab.mesh import from_arrays, info, load_mesh, read_raw, topology_summary, write_obj, write_off, write_ply
from hwks_lab.mesh.shapes import icosphere, rectangle, torus
from hwks_lab.spectral import compute_spectrum


# ---------------------------------------------------------------------------------------
# vertex order: meshes that share a topology keep sharing it
# ---------------------------------------------------------------------------------------
def test_ict_identities_share_faces_and_keep_them_through_obj_and_off(tmp_path):
    p0 = requires_real("faces", "ict", "ict_id0_neutral.ply")
    p1 = requires_real("faces", "ict", "ict_id1_neutral.ply")
    v0, f0, _ = read_raw(p0)
    v1, f1, _ = read_raw(p1)
    assert v0.shape == v1.shape == (11248, 3)
    assert f0.shape == (22288, 3)
    assert np.array_equal(f0, f1)  # the model's shared topology, as the files give it
    assert not np.allclose(v0, v1)  # two different identities
    for p, v, f in ((p0, v0, f0), (p1, v1, f1)):
        for writer, ext in ((write_obj, ".obj"), (write_off, ".off")):
            out = writer(tmp_path / f"{p.stem}{ext}", v, f)
            v2, f2, _ = read_raw(out)
            assert np.array_equal(f2, f), ext  # same faces, same vertex indices
            assert np.array_equal(v2, v), ext  # same vertices (written exactly), same order
    # clean-up changes nothing on them: the loaded meshes share faces and file order too
    m0, m1 = load_mesh(tmp_path / f"{p0.stem}.obj"), load_mesh(p1)
    assert np.array_equal(m0.faces, m1.faces) and np.array_equal(m0.faces, f0)
    assert np.array_equal(m0.file_to_mesh, np.arange(len(v0)))


def test_obj_keeps_file_order_with_polygons_and_negative_indices(tmp_path):
    p = tmp_path / "quad.obj"
    p.write_text("# a unit square as one quad, written with its vertices in an odd order\n"
                 "v 1 1 0\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
                 "f 2/1/1 3/1/1 1/1/1 -1/1/1\n")
    v, f, _ = read_raw(p)
    assert np.array_equal(v[:, :2], [[1, 1], [0, 0], [1, 0], [0, 1]])
    assert np.array_equal(f, [[1, 2, 0], [1, 0, 3]])  # fan from the first corner


def test_stl_soup_is_welded(tmp_path):
    s = icosphere(2)
    soup_v = s.vertices[s.faces.ravel()]  # every corner its own vertex
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(soup_v), o3d.utility.Vector3iVector(soup_f))
    m.compute_triangle_normals()
    p = tmp_path / "soup.stl"
    assert o3d.io.write_triangle_mesh(str(p), m)
    mesh = load_mesh(p)
    assert mesh.n_vertices == s.n_vertices
    assert mesh.report.count("welded_stl_vertices") == len(soup_v) - s.n_vertices
    summary = topology_summary(mesh.vertices, mesh.faces)
    assert summary["euler_characteristic"] == 2 and summary["boundary_loops"] == 0


# ---------------------------------------------------------------------------------------
# topology and clean-up
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("mesh, euler, loops", [
    (icosphere(2), 2, 0),
    (torus(20, 10), 0, 0),
    (rectangle(1, 1, 6, 6), 1, 1),
])
def test_topology_of_known_shapes(mesh, euler, loops):
    t = topology_summary(mesh.vertices, mesh.faces)
    assert t["euler_characteristic"] == euler
    assert t["boundary_loops"] == loops
    assert t["components"] == 1 and t["non_manifold_edges"] == 0


def test_cleanup_reports_every_change():
    s = icosphere(2)
    n = s.n_vertices
    v = np.vstack([s.vertices, s.vertices[:1],  # n: a duplicate of vertex 0
                   [[7.0, 7, 7]]])  # n+1: unreferenced
    f = np.vstack([s.faces,
                   [[n, s.faces[0, 1], s.faces[0, 2]]],  # the first face again, via the duplicate
                   [[0, 0, 1]]])  # repeats a vertex
    mesh = from_arrays(v, f)
    counts = {a["action"]: a["count"] for a in mesh.report.actions}
    assert counts == {"merged_duplicate_vertices": 1, "removed_degenerate_faces": 1,
                      "removed_duplicate_faces": 1, "removed_unreferenced_vertices": 1}
    assert mesh.n_vertices == n and mesh.n_faces == len(s.faces)
    assert mesh.file_to_mesh[n] == 0 and mesh.file_to_mesh[n + 1] == -1
    assert np.array_equal(mesh.mesh_to_file, np.arange(n))
    assert "merged_duplicate_vertices: 1" in str(mesh.report)


def test_non_manifold_edge_is_repaired():
    s = rectangle(1, 1, 2, 2)  # 9 vertices; edge (0, 4) is inside, shared by two faces
    v = np.vstack([s.vertices, [[0.3, 0.3, 0.5]]])
    f = np.vstack([s.faces, [[0, 4, 9]]])  # a fin: a third face on that edge
    assert topology_summary(v, f)["non_manifold_edges"] == 1
    mesh = from_arrays(v, f)
    assert topology_summary(mesh.vertices, mesh.faces)["non_manifold_edges"] == 0
    assert mesh.report.count("non_manifold_edges_repaired") == 1


def test_components_largest_warns_with_what_was_dropped_and_all_keeps_them():
    a, b = icosphere(2), icosphere(1)
    v = np.vstack([a.vertices, b.vertices * 0.3 + 5])
    f = np.vstack([a.faces, b.faces + a.n_vertices])
    with pytest.warns(UserWarning, match=r"dropped 1 component\(s\) with 42 vertices and 80 faces"):
        mesh = from_arrays(v, f, name="two", source="two.ply")
    assert mesh.n_vertices == a.n_vertices
    assert "two.ply" in mesh.report.warnings[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        both = from_arrays(v, f, components="all")
    assert both.n_vertices == a.n_vertices + b.n_vertices


def test_normalize_area_records_the_scale():
    s = icosphere(3, radius=37.0)  # "millimetres"
    mesh = from_arrays(s.vertices, s.faces, normalize_area=True)
    assert np.isclose(mesh.area, 1.0)
    assert np.isclose(mesh.scale, 1 / np.sqrt(s.area))
    spec_mm = compute_spectrum(from_arrays(s.vertices, s.faces), 10, cache=False)
    spec_unit = compute_spectrum(mesh, 10, cache=False)
    # eigenvalues scale as 1 / area: unit-area spectra do not depend on units
    assert np.allclose(spec_unit.eigenvalues[1:], spec_mm.eigenvalues[1:] * s.area, rtol=1e-8)


# ---------------------------------------------------------------------------------------
# every real mesh loads, cleans and gets a spectrum, or a clear refusal
# ---------------------------------------------------------------------------------------
def _real_meshes():
    d = real_data_dir()
    if d is None:
        return [pytest.param(None, marks=pytest.mark.skip(reason="real data not found: set "
                                                          "HWKS_LAB_REAL_DATA or place it at ../shared/data"))]
    files = (sorted(d.glob("skulls/openforge/*.stl")) + sorted(d.glob("skulls/oded/*.obj"))
             + sorted(d.glob("faces/ict/*.ply")) + sorted(d.glob("faces/goast/*.ply")))
    return [pytest.param(p, id=str(p.relative_to(d))) for p in files]


@pytest.mark.parametrize("path", _real_meshes())
def test_real_mesh_loads_cleans_and_gets_a_spectrum(path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # every file of the real data is usable: a refusal (or a clean-up that cuts a skull
        # down to a few vertices) is a failure, not a skip
        mesh = load_mesh(path)
        spec = compute_spectrum(mesh, 50, cache=False)
    v, f, _ = read_raw(path)
    raw_area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1).sum()
    # the kept (largest by area) component holds nearly all of the surface of these files
    assert mesh.area >= 0.9 * raw_area and mesh.n_vertices >= 1000
    dropped = mesh.report.count("dropped_components")
    if dropped:  # the warning names what was dropped
        assert any(f"dropped {dropped} component" in str(w.message) for w in caught)
    t = topology_summary(mesh.vertices, mesh.faces)
    assert t["components"] == 1 and t["non_manifold_edges"] == 0
    assert spec.n_zero == 1
    assert spec.info["max_residual"] < 1e-8
    assert np.all(np.diff(spec.eigenvalues) >= -1e-12)
    assert spec.eigenvalues[1] > 0


def test_openforge_skull_clean_up_report():
    """The hard case: an unwelded soup with slivers, non-manifold edges and components."""
    p = requires_real("skulls", "openforge", "skull.a.stl")
    rep = info(p)
    assert rep["welded_stl_vertices"] > 0
    assert rep["non_manifold_edges"] > 0 and rep["components"] > 1
    after = rep["after_cleanup"]
    assert after["non_manifold_edges"] == 0 and after["components"] == 1
    actions = {a["action"] for a in rep["cleanup"]["actions"]}
    assert {"removed_degenerate_faces", "non_manifold_edges_repaired", "dropped_components"} <= actions


# ---------------------------------------------------------------------------------------
# bad input: a clear MeshError / SpectrumError that names the file
# ---------------------------------------------------------------------------------------
def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _write_bytes(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


BAD_INPUTS = {
    "missing": (lambda d: d / "nowhere.ply", "no such file"),
    "unknown extension": (lambda d: _write(d / "mesh.xyz", "0 0 0\n"), "unknown mesh format"),
    "text named .ply": (lambda d: _write(d / "notes.ply", "these are my notes, not a mesh\n"),
                        "not a PLY file"),
    "empty file": (lambda d: _write(d / "empty.obj", ""), "empty"),
    "point cloud": (lambda d: _write(d / "cloud.ply", "ply\nformat ascii 1.0\nelement vertex 3\n"
                                     "property float x\nproperty float y\nproperty float z\n"
                                     "end_header\n0 0 0\n1 0 0\n0 1 0\n"), "point cloud"),
    "obj without faces": (lambda d: _write(d / "cloud.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "point cloud"),
    "NaN coordinates": (lambda d: _write(d / "nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"),
                        "NaN or infinite"),
    "infinite coordinates": (lambda d: _write(d / "inf.off", "OFF\n3 1 0\n0 0 0\n1 0 inf\n0 1 0\n3 0 1 2\n"),
                             "NaN or infinite"),
    "face index out of range": (lambda d: _write(d / "range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"),
                                "out of range"),
    "OFF index out of range": (lambda d: _write(d / "range.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"),
                               "out of range"),
    "empty after clean-up": (lambda d: _write(d / "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n"),
                             "no faces left after clean-up"),
    "binary garbage .stl": (lambda d: _write_bytes(d / "noise.stl", bytes(range(256)) * 3), "STL"),
    "truncated OFF": (lambda d: _write(d / "short.off", "OFF\n4 2 0\n0 0 0\n1 0 0\n"), "announces"),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_raises_a_clear_error_naming_the_file(case, tmp_path):
    make, problem = BAD_INPUTS[case]
    path = make(tmp_path)
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    msg = str(err.value)
    assert str(path) in msg, msg
    assert problem.lower() in msg.lower(), msg
    assert "\n" not in msg


def test_directory_is_not_a_mesh(tmp_path):
    d = tmp_path / "folder.ply"
    d.mkdir()
    with pytest.raises(MeshError, match="directory"):
        load_mesh(d)


def test_fewer_vertices_than_k_names_the_file(tmp_path):
    s = icosphere(1)
    p = write_ply(tmp_path / "tiny.ply", s.vertices, s.faces)
    mesh = load_mesh(p)
    with pytest.raises(SpectrumError) as err:
        compute_spectrum(mesh, 100, cache=False)
    assert str(p) in str(err.value) and "42 vertices" in str(err.value)


def test_array_errors_say_what_is_wrong():
    with pytest.raises(MeshError, match=r"\(n, 3\)"):
        from_arrays(np.zeros((4, 2)), np.array([[0, 1, 2]]))
    with pytest.raises(MeshError, match="triangles"):
        from_arrays(np.zeros((4, 3)), np.array([[0, 1, 2, 3]]))
    with pytest.raises(MeshError, match="no faces"):
        from_arrays(np.eye(3), np.zeros((0, 3), dtype=int))
