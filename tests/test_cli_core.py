"""The command-line contract of ``hwks-lab info`` and ``hwks-lab spectrum``, run as a user
would: a subprocess, JSON on stdout, one-line errors on stderr."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hwks_lab.mesh import write_obj
from hwks_lab.mesh.shapes import icosphere, torus

INFO_KEYS = {"vertices", "faces", "components", "boundary_loops", "non_manifold_edges",
             "euler_characteristic", "area", "cleanup_actions", "bbox_min", "bbox_max"}


def hwks_lab(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "hwks_lab.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def messy_obj(tmp_path_factory):
    """A torus (Euler 0) with a duplicated vertex, a repeated-vertex face and a small extra
    sphere: clean-up has something to report."""
    t, s = torus(24, 12), icosphere(1)
    n = t.n_vertices
    v = np.vstack([t.vertices, t.vertices[:1], s.vertices * 0.1 + [3.0, 0, 0]])
    f = np.vstack([t.faces, [[0, 0, 1]], s.faces + n + 1])
    return write_obj(tmp_path_factory.mktemp("cli") / "messy torus.obj", v, f)


def test_info_json_contract(messy_obj):
    r = hwks_lab("info", messy_obj, "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert INFO_KEYS <= set(rep)
    assert rep["vertices"] == 24 * 12 + 1 + 42 and rep["components"] == 2
    assert rep["euler_characteristic"] == 0 + 1 + 2  # torus + the lone duplicate vertex + sphere
    actions = {a["action"]: a["count"] for a in rep["cleanup_actions"]}
    assert actions["removed_degenerate_faces"] == 1
    assert actions["dropped_components"] == 1
    after = rep["after_cleanup"]
    assert after["vertices"] == 24 * 12 and after["components"] == 1
    assert after["euler_characteristic"] == 0
    assert np.isclose(after["area"], torus(24, 12).area)
    assert "dropped 1 component" in r.stderr  # the warning names what was dropped


def test_info_human_output(messy_obj):
    r = hwks_lab("info", messy_obj)
    assert r.returncode == 0, r.stderr
    for word in ("vertices", "after clean-up", "euler_characteristic", "bbox", "dropped_components"):
        assert word in r.stdout


def test_spectrum_json_and_npz(tmp_path):
    mesh = torus(60, 30, bumps=0.4)  # 1800 vertices: the lanczos solver
    path = write_obj(tmp_path / "t.obj", mesh.vertices, mesh.faces)
    out = tmp_path / "spec.npz"
    r = hwks_lab("spectrum", path, "-k", 24, "--json", "--out", out, "--cache", tmp_path / "cache")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert len(rep["eigenvalues"]) == 24 and rep["seconds"] > 0
    assert rep["from_cache"] is False and rep["solver"] == "lanczos" and rep["zero_eigenvalues"] == 1
    assert rep["max_residual"] < 1e-8
    with np.load(out) as z:
        assert z["eigenvalues"].shape == (24,)
        assert z["eigenvectors"].shape == (mesh.n_vertices, 24)
        assert z["mass"].shape == (mesh.n_vertices,)
        assert np.allclose(z["eigenvalues"], rep["eigenvalues"])
        phi, m = z["eigenvectors"], z["mass"]
        assert np.abs(phi.T @ (m[:, None] * phi) - np.eye(24)).max() < 1e-8
    again = json.loads(hwks_lab("spectrum", path, "-k", 24, "--json", "--cache", tmp_path / "cache").stdout)
    assert again["from_cache"] is True and again["eigenvalues"] == rep["eigenvalues"]
    assert again["compute_seconds"] == rep["compute_seconds"]  # the stored computation's time


def test_spectrum_human_output_has_time_and_cleanup(messy_obj, tmp_path):
    r = hwks_lab("spectrum", messy_obj, "-k", 10, "--no-cache")
    assert r.returncode == 0, r.stderr
    assert " s (" in r.stdout and "clean-up:" in r.stdout and "removed_degenerate_faces" in r.stdout


@pytest.mark.parametrize("args, words", [
    (["info", "{d}/missing.ply"], ["missing.ply", "no such file"]),
    (["spectrum", "{d}/notes.ply", "-k", "5"], ["notes.ply", "not a PLY"]),
    (["spectrum", "{d}/sphere.obj", "-k", "500", "--no-cache"], ["sphere.obj", "162 vertices"]),
])
def test_errors_are_one_line_without_traceback(tmp_path, args, words):
    (tmp_path / "notes.ply").write_text("hello\n")
    s = icosphere(2)
    write_obj(tmp_path / "sphere.obj", s.vertices, s.faces)
    args = [a.format(d=tmp_path) for a in args]
    r = hwks_lab(*args)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("hwks-lab: error:")
    assert "Traceback" not in r.stderr and r.stdout == ""
    for w in words:
        assert w in lines[0]
    debug = hwks_lab("--debug", *args)
    assert debug.returncode != 0 and "Traceback" in debug.stderr
