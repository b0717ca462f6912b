"""Correspondence plugins: registry, conformance, functional-map identities, accuracy on
meshes with ground truth (real data, skipped where absent), flips, and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from importlib.metadata import EntryPoint

import numpy as np
import pytest

import hwks_lab.plugins
from hwks_lab import correspondence as corr
from hwks_lab.correspondence import groundtruth as gt
from hwks_lab.correspondence.evaluation import (edge_graph, geodesic_errors, mean_geodesic_error,
                                                orientation_score)
from hwks_lab.correspondence.fmaps import (fit_descriptors, fmap_to_p2p, local_nearest, nearest,
                                           p2p_to_fmap)
from hwks_lab.errors import PluginError
from hwks_lab.mesh import from_arrays, load_mesh, shapes, write_ply
from hwks_lab.spectral import compute_spectrum

from conftest import requires_real

K = 40  # ZoomOut size in the real-data tests (k 30 only ties nearest point: 0.0139 vs 0.0148)

# error bounds: the values measured with these settings (k_final 40), with a margin; the
# benchmark (benchmarks/README.md, k_final 100) measures 0.0088 on both pairs
BOUND_EXPRESSION = 0.013      # measured 0.0107 (goast neutral -> smile); nearest point 0.0148
BOUND_ROTATED = 0.013         # measured 0.0106 (the same, B turned 90 degrees and permuted)


# -- registry -------------------------------------------------------------------------------

def test_builtins_listed_with_explicit_params():
    assert corr.available()[:2] == ["zoomout", "nearest"]
    z = corr.get("zoomout", k_final=50)
    assert z.k_final == 50 and z.get_params()["init"] == "auto"
    assert eval(repr(z), {"ZoomOut": type(z)}) == z
    assert z.set_params(step=2).step == 2 and z.step == 1


def test_unknown_name_and_bad_params_list_what_exists():
    with pytest.raises(PluginError, match="zoomout"):
        corr.get("no-such-method")
    with pytest.raises(PluginError, match="k_final"):
        corr.get("zoomout", kfinal=3)


class _Identity(corr.Correspondence):
    name = "identity_test"
    needs_spectra = False

    def __init__(self, offset: int = 0):
        self.offset = offset

    def match(self, mesh_a, spectrum_a, mesh_b, spectrum_b):
        n = min(mesh_a.n_vertices, mesh_b.n_vertices)
        return corr.PointMap(np.arange(mesh_a.n_vertices) % n, np.arange(mesh_b.n_vertices) % n)


def test_entry_points_broken_duplicate_and_runtime(monkeypatch):
    eps = [EntryPoint("identity_test", f"{__name__}:_Identity", "hwks_lab.correspondences"),
           EntryPoint("broken", "no_such_module_xyz:Thing", "hwks_lab.correspondences"),
           EntryPoint("zoomout", f"{__name__}:_Identity", "hwks_lab.correspondences")]
    monkeypatch.setattr(hwks_lab.plugins, "_entry_points", lambda group: eps)
    corr.refresh()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            names = corr.available()
        text = " ".join(str(w.message) for w in caught)
        assert "identity_test" in names and "broken" not in names
        assert "could not be loaded" in text and "already taken" in text
        assert corr.get_class("zoomout").__module__ == "hwks_lab.correspondence.zoomout"
    finally:
        monkeypatch.undo()
        corr.refresh()
    assert "identity_test" not in corr.available()
    corr.register(_Identity)
    try:
        assert "identity_test" in corr.available()
        with pytest.raises(PluginError):
            corr.register(_Identity, name="nearest")
    finally:
        corr.unregister("identity_test")


def test_import_stays_light():
    code = ("import sys, hwks_lab.correspondence as c; c.available(); "
            "print(any(m.startswith(('open3d', 'pyFM', 'sklearn')) for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- arrays: identities that do not depend on the code ----------------------------------------

@pytest.fixture(scope="session")
def ellipsoid():
    mesh = shapes.ellipsoid(1.0, 0.8, 0.6, subdivisions=3)
    return mesh, compute_spectrum(mesh, 20)


def test_identity_point_map_gives_identity_functional_map(ellipsoid):
    mesh, spec = ellipsoid
    ident = np.arange(mesh.n_vertices)
    fmap = p2p_to_fmap(ident, spec.eigenvectors, spec.eigenvectors, spec.mass)
    np.testing.assert_allclose(fmap, np.eye(spec.k), atol=1e-8)      # Phi^T M Phi = I
    assert np.array_equal(fmap_to_p2p(fmap, spec.eigenvectors, spec.eigenvectors), ident)
    # least squares on a subsample gives the same map
    sub = np.arange(0, mesh.n_vertices, 2)
    fmap_sub = p2p_to_fmap(sub, spec.eigenvectors, spec.eigenvectors[sub], None)
    np.testing.assert_allclose(fmap_sub, np.eye(spec.k), atol=1e-8)


def test_descriptor_fit_of_a_shape_with_itself_is_near_identity(ellipsoid):
    from hwks_lab import descriptors

    mesh, spec = ellipsoid
    d = descriptors.get("wks", energies=40).compute(spec)
    k = 6
    fmap = fit_descriptors(d, d, spec.eigenvalues[:k], spec.eigenvalues[:k],
                           spec.eigenvectors[:, :k], spec.eigenvectors[:, :k], spec.mass,
                           spec.mass)
    assert abs(fmap[0, 0]) > 0.99 and np.abs(np.diag(fmap)).min() > 0.9


@pytest.mark.parametrize("dim", [3, 40])
def test_nearest_tree_and_blocked_search_agree_with_brute_force(dim, rng):
    pts, qs = rng.normal(size=(500, dim)), rng.normal(size=(300, dim))
    brute = np.argmin(((qs[:, None, :] - pts[None]) ** 2).sum(-1), axis=1)
    dist, idx = nearest(pts, qs)
    assert np.array_equal(idx, brute)
    np.testing.assert_allclose(dist, np.linalg.norm(pts[idx] - qs, axis=1))


def test_local_search_finds_the_nearest_from_a_near_start():
    from scipy.spatial import cKDTree

    mesh = shapes.rectangle(1.0, 1.0, nx=30, ny=30)
    v = mesh.vertices
    neighbours = cKDTree(v).query(v, k=8)[1]
    queries = v[::7] + 1e-4
    start = cKDTree(v).query(queries + np.array([0.1, 0.05, 0.0]))[1]   # a few cells off
    found = local_nearest(v, queries, start, neighbours)
    assert np.array_equal(found, cKDTree(v).query(queries)[1])


def test_geodesic_error_zero_for_truth_and_graph_distances_on_a_grid():
    mesh = shapes.rectangle(1.0, 1.0, nx=10, ny=10)
    ident = np.arange(mesh.n_vertices)
    assert mean_geodesic_error(mesh, ident, ident, n_samples=None) == 0.0
    g = edge_graph(mesh)
    assert g.nnz == 2 * len({tuple(sorted(e)) for f in mesh.faces for e in
                             ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))})
    # a map moved by one vertex along the rows: one edge of length 0.1 on a unit square
    moved = np.minimum(ident + 1, mesh.n_vertices - 1)
    err = geodesic_errors(mesh, moved, ident, n_samples=None)
    np.testing.assert_allclose(np.median(err), 0.1)


# -- conformance: every plugin on a small rigid, permuted pair ---------------------------------

@pytest.fixture(scope="session")
def small_pair():
    a = shapes.ellipsoid(1.0, 0.8, 0.6, subdivisions=3)
    b, truth = gt.rigid_permuted(a, np.arange(a.n_vertices), seed=3)
    return a, b, truth, compute_spectrum(a, 31), compute_spectrum(b, 31)


@pytest.mark.parametrize("name", ["zoomout", "nearest"])
def test_plugin_conformance(name, small_pair):
    a, b, truth, sa, sb = small_pair
    plugin = corr.get(name, **({"k_final": 30} if name == "zoomout" else {}))
    assert plugin.clone() == plugin and hash(plugin) == hash(plugin.clone())
    pm = plugin.match(a, sa if plugin.needs_spectra else None, b,
                      sb if plugin.needs_spectra else None)
    assert pm.p2p_ab.shape == (a.n_vertices,) and pm.p2p_ba.shape == (b.n_vertices,)
    assert pm.p2p_ab.dtype.kind == "i" and pm.p2p_ab.min() >= 0 and pm.p2p_ab.max() < b.n_vertices
    assert pm.info["method"] == name and "seconds" in pm.info and "params" in pm.info
    if name == "nearest":  # same positions: exact
        assert np.array_equal(pm.p2p_ab, truth)
    else:
        assert pm.fmap_ab.shape == (30, 30)
        assert mean_geodesic_error(b, pm.p2p_ab, truth, n_samples=None) < 0.05


def test_subsampled_iterations_still_map_every_vertex(small_pair):
    a, b, truth, sa, sb = small_pair
    pm = corr.get("zoomout", k_final=30, n_samples=300).match(a, sa, b, sb)
    assert pm.info["n_samples"] == 300 and pm.p2p_ab.shape == (a.n_vertices,)
    assert mean_geodesic_error(b, pm.p2p_ab, truth, n_samples=None) < 0.05


def test_auto_samples_only_large_meshes():
    from hwks_lab.correspondence.zoomout import AUTO_ABOVE, AUTO_SAMPLES

    z = corr.get("zoomout")
    assert z.n_samples == "auto"
    assert z._n_samples(20000) == AUTO_SAMPLES and z._n_samples(AUTO_ABOVE) is None
    assert corr.get("zoomout", n_samples=None)._n_samples(20000) is None
    assert corr.get("zoomout", n_samples=500)._n_samples(400) is None


def test_icp_recovers_a_rotation():
    from hwks_lab.correspondence.nearest import icp

    pts = np.random.default_rng(0).normal(size=(500, 3)) * [3.0, 2.0, 1.0]
    c, s = np.cos(0.2), np.sin(0.2)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    tf = icp(pts, pts @ rot.T + [0.1, 0, 0], 2.0, np.eye(4), max_iteration=50)
    assert np.allclose(tf[:3, :3], rot, atol=1e-6) and np.allclose(tf[:3, 3], [0.1, 0, 0])


# -- real data: accuracy against ground truth ---------------------------------------------------

@pytest.fixture(scope="session")
def goast():
    a = load_mesh(requires_real("faces", "goast", "neutral.ply"))
    b = load_mesh(requires_real("faces", "goast", "smile.ply"))
    truth = gt.shared_topology_truth(a, b)
    rot, truth_rot = gt.rigid_permuted(b, truth, gt.rotation("y", 90), shift=(50.0, 0, 0))
    spec = {m.name: compute_spectrum(m, K) for m in (a, b, rot)}
    return {"a": a, "b": b, "truth": truth, "rot": rot, "truth_rot": truth_rot, "spec": spec}


def _inverse(truth):
    inv = np.empty_like(truth)
    inv[truth] = np.arange(len(truth))
    return inv


@pytest.fixture(scope="session")
def goast_maps(goast):
    a, s = goast["a"], goast["spec"]
    out = {}
    for key, b in (("expr", goast["b"]), ("rot", goast["rot"])):
        out[key, "nearest"] = corr.get("nearest").match(a, None, b, None)
        out[key, "zoomout"] = corr.get("zoomout", k_final=K).match(a, s[a.name], b, s[b.name])
    return out


@pytest.mark.parametrize("pair,bound", [("expr", BOUND_EXPRESSION), ("rot", BOUND_ROTATED)])
def test_zoomout_beats_nearest_point_within_bound(goast, goast_maps, pair, bound):
    b = goast["b"] if pair == "expr" else goast["rot"]
    truth = goast["truth"] if pair == "expr" else goast["truth_rot"]
    e_zo = mean_geodesic_error(b, goast_maps[pair, "zoomout"].p2p_ab, truth)
    e_nn = mean_geodesic_error(b, goast_maps[pair, "nearest"].p2p_ab, truth)
    assert e_zo < bound
    assert e_zo < e_nn
    info = goast_maps[pair, "zoomout"].info
    assert info["init"].startswith("auto") and not info["flip_detected"]
    if pair == "rot":  # the default found the rotation
        assert abs(info["alignment"]["angle_degrees"] - 90) < 5


def test_both_directions_consistent(goast, goast_maps):
    a, b, truth = goast["a"], goast["rot"], goast["truth_rot"]
    pm = goast_maps["rot", "zoomout"]
    e_ab = mean_geodesic_error(b, pm.p2p_ab, truth)
    e_ba = mean_geodesic_error(a, pm.p2p_ba, _inverse(truth))
    assert e_ba < BOUND_ROTATED and abs(e_ab - e_ba) < 0.3 * max(e_ab, e_ba)
    # going A -> B -> A lands near where it started
    round_trip = mean_geodesic_error(a, pm.p2p_ba[pm.p2p_ab], np.arange(a.n_vertices))
    assert round_trip < 2 * BOUND_ROTATED
    np.testing.assert_allclose(pm.fmap_ba, pm.fmap_ab.T)


def test_orientation_score_tells_a_mirror_map(goast):
    a = goast["a"]
    assert orientation_score(a, a, np.arange(a.n_vertices)) > 0.99
    # the face's left-right mirror: reflect across the plane through the centroid normal to
    # each principal axis, keep the reflection that fits the face best (its symmetry plane)
    v = a.vertices - a.vertices.mean(axis=0)
    axes = np.linalg.svd(v, full_matrices=False)[2]
    best = None
    for axis in axes:
        mirrored = v - 2 * np.outer(v @ axis, axis)
        dist, p2p = nearest(v, mirrored)
        if best is None or dist.mean() < best[0]:
            best = (dist.mean(), p2p)
    assert orientation_score(a, a, best[1]) < -0.5


def test_flip_from_a_plain_nearest_start_is_detected_and_replaced(goast):
    a, b, truth = goast["a"], goast["rot"], goast["truth_rot"]
    s = goast["spec"]
    plugin = corr.get("zoomout", init="nearest", k_final=K)
    with pytest.warns(RuntimeWarning, match="flip"):
        pm = plugin.match(a, s[a.name], b, s[b.name])
    assert pm.info["flip_detected"] and pm.info["fallback_from"]["orientation_score"] < 0
    assert mean_geodesic_error(b, pm.p2p_ab, truth) < BOUND_ROTATED
    off = plugin.set_params(flip_check="off").match(a, s[a.name], b, s[b.name])
    assert mean_geodesic_error(b, off.p2p_ab, truth) > 0.1   # what the check protects from


def test_descriptor_start_flip_on_ict_identities_is_caught():
    """ICT identity 0 -> 1 from a k = 20 descriptor start locks into a left-right flip
    (orientation -0.63, error 0.22 at k_final 40, flip check off); the check falls back to the aligned map."""
    a = load_mesh(requires_real("faces", "ict", "ict_id0_neutral.ply"))
    b = load_mesh(requires_real("faces", "ict", "ict_id1_neutral.ply"))
    truth = gt.shared_topology_truth(a, b)
    sa, sb = compute_spectrum(a, K), compute_spectrum(b, K)
    plugin = corr.get("zoomout", init="descriptors", k_final=K)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        pm = plugin.match(a, sa, b, sb)
    if pm.info["flip_detected"]:
        assert pm.info["fallback_from"]["orientation_score"] < 0.5
    assert pm.info["orientation_score"] > 0.9
    assert mean_geodesic_error(b, pm.p2p_ab, truth) < 0.02


def test_holes_and_remeshing_stay_accurate(goast):
    a, s = goast["a"], goast["spec"]
    for b, truth in (gt.with_holes(goast["b"], goast["truth"], n_holes=3, radius=0.05),
                     gt.decimated(goast["b"], goast["truth"], 7000)):
        assert (truth < 0).any() or b.n_vertices < a.n_vertices
        pm = corr.match(a, b, k_final=K, spectra=(s[a.name], compute_spectrum(b, K)))
        e = mean_geodesic_error(b, pm.p2p_ab, truth)
        e_nn = mean_geodesic_error(b, corr.match(a, b, "nearest").p2p_ab, truth)
        assert e < 0.02 and e < 1.5 * e_nn, (b.name, e, e_nn)


# -- CLI ------------------------------------------------------------------------------------

def test_cli_correspond_out_json_transfer(tmp_path):
    from hwks_lab.cli import main

    m = shapes.ellipsoid(1.0, 0.8, 0.6, subdivisions=2)
    # file A gets one unreferenced vertex that clean-up removes: its entry must be -1
    va = np.vstack([m.vertices, [[5.0, 5.0, 5.0]]])
    write_ply(tmp_path / "a.ply", va, m.faces)
    perm = np.random.default_rng(0).permutation(m.n_vertices)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    write_ply(tmp_path / "b.ply", m.vertices[perm], inv[m.faces])
    out = tmp_path / "map.npy"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["correspond", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"), "--method",
                   "zoomout", "-p", "k_final=20", "--out", str(out), "--json",
                   "--transfer", str(tmp_path / "t.ply"), "--cache", str(tmp_path / "c")])
    assert rc == 0
    rep = json.loads(buf.getvalue())
    assert rep["method"] == "zoomout" and rep["seconds"] > 0 and rep["params"]["k_final"] == 20
    p2p = np.load(out)
    assert p2p.dtype.kind == "i" and p2p.shape == (len(va),) and p2p[-1] == -1
    mesh_b = load_mesh(tmp_path / "b.ply")
    assert mean_geodesic_error(mesh_b, p2p[:-1], inv, n_samples=None) < 0.05
    t = load_mesh(tmp_path / "t.ply", cleanup=False)
    assert t.n_vertices == m.n_vertices

