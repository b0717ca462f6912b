"""Maps through a template: composition, refinement, template choice, pulled-back fields.

Truths that do not come from the code: meshes sharing one topology (a bumpy torus bent by
smooth non-rigid deformations, vertex i the same point in all), rigid motions and vertex
permutations we made (``groundtruth.rigid_permuted``), the ICT faces' shared topology.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hwks_lab.correspondence import groundtruth as gt
from hwks_lab.correspondence import template as tp
from hwks_lab.correspondence.evaluation import mean_geodesic_error
from hwks_lab.errors import HwksError
from hwks_lab.mesh import Mesh, load_mesh, shapes, write_ply
from hwks_lab.spectral import compute_spectrum

from conftest import requires_real

K, K_FINAL = 40, 30
N_MINOR = 20   # the base torus' rings of vertices: vertex i is on major ring i // N_MINOR
ZO = {"k_final": K_FINAL}


def deformed(mesh: Mesh, amount: float, seed: int = 0, name: str | None = None) -> Mesh:
    """``mesh`` bent by a smooth, non-rigid displacement field (same topology)."""
    v = mesh.vertices
    rng = np.random.default_rng(seed)
    freq, phase = rng.uniform(0.8, 1.6, 3), rng.uniform(0, 2 * np.pi, 3)
    disp = np.stack([np.sin(freq[0] * v[:, 1] + phase[0]),
                     np.sin(freq[1] * v[:, 2] + phase[1]),
                     np.sin(freq[2] * v[:, 0] + phase[2])], axis=1)
    return Mesh(v + 0.12 * amount * disp, mesh.faces, name=name or f"{mesh.name}-{amount:+.2f}")


@pytest.fixture(scope="module")
def base():
    # stretched along x: a torus of revolution is nearly symmetric about its axis, which
    # leaves a rigid alignment (and so any map) free to turn about it
    t = shapes.torus(40, N_MINOR, bumps=1.0, seed=3)
    return Mesh(t.vertices * [1.6, 1.0, 1.0], t.faces, name="torus")


@pytest.fixture(scope="module")
def trio(base):
    """A, B (bent differently, B rotated and renumbered) and a template T (bent, moved)."""
    ident = np.arange(base.n_vertices)
    a = deformed(base, 0.6, seed=1, name="A")
    b, truth_ab = gt.rigid_permuted(deformed(base, 0.8, seed=2, name="B"), ident,
                                    gt.rotation("y", 70), shift=(2.0, 0.0, 0.0), seed=4)
    t, truth_at = gt.rigid_permuted(deformed(base, 0.3, seed=3, name="T"), ident,
                                    gt.rotation("x", 35), seed=5)
    spec = {m.name: compute_spectrum(m, K) for m in (a, b, t)}
    return {"a": a, "b": b, "t": t, "truth_ab": truth_ab, "truth_at": truth_at, "spec": spec}


def _maps(trio):
    s = trio["spec"]
    a, b, t = trio["a"], trio["b"], trio["t"]
    return (tp.map_to_template(a, s[a.name], t, s[t.name], **ZO),
            tp.map_to_template(b, s[b.name], t, s[t.name], **ZO))


def test_composition_of_exact_maps_is_exact(base):
    # rigid, renumbered copies: every map is the known permutation, so is the composition
    ident = np.arange(base.n_vertices)
    t, truth_at = gt.rigid_permuted(base, ident, gt.rotation("y", 50), seed=1)
    b, truth_ab = gt.rigid_permuted(base, ident, gt.rotation("z", 120), shift=(3, 0, 0), seed=2)
    sa, sb, st = (compute_spectrum(m, K) for m in (base, b, t))
    ma = tp.map_to_template(base, sa, t, st, **ZO)
    mb = tp.map_to_template(b, sb, t, st, **ZO)
    assert np.array_equal(ma.p2p_st, truth_at)
    pm = tp.compose(ma, mb)
    assert np.array_equal(pm.p2p_ab, truth_ab)
    inverse = np.empty_like(truth_ab)
    inverse[truth_ab] = ident
    assert np.array_equal(pm.p2p_ba, inverse)
    # refining an exact map keeps it
    refined = tp.refine_composed(pm, base, sa, b, sb, steps=2)
    assert np.array_equal(refined.p2p_ab, truth_ab) and refined.info["refine"] == 2


def test_composed_map_close_to_truth_and_to_direct(trio):
    from hwks_lab import correspondence as corr

    a, b, s = trio["a"], trio["b"], trio["spec"]
    ma, mb = _maps(trio)
    direct = corr.get("zoomout", **ZO).match(a, s["A"], b, s[b.name])
    e_direct = mean_geodesic_error(b, direct.p2p_ab, trio["truth_ab"], n_samples=None)
    for refine in (0, 3):
        pm = tp.composed_map(ma, mb, a, s["A"], b, s[b.name], refine=refine)
        e = mean_geodesic_error(b, pm.p2p_ab, trio["truth_ab"], n_samples=None)
        assert e < 0.03, (refine, e)
        assert e <= 1.25 * e_direct + 0.005, (refine, e, e_direct)
        assert pm.info["orientation_score"] > 0.9


def test_compose_checks_its_input(trio, base):
    ma, _ = _maps(trio)
    small = tp.identity_template_map(shapes.torus(10, 8))
    with pytest.raises(HwksError, match="different templates"):
        tp.compose(ma, small)
    with pytest.raises(HwksError, match="needs both meshes"):
        tp.composed_map(ma, ma, refine=1)
    with pytest.raises(HwksError, match="from 0 to 50"):
        tp.refine_composed(tp.compose(ma, ma), base, None, base, None, steps=-1)
    with pytest.raises(HwksError, match="rows"):
        tp.pull_back(np.zeros(3), ma)


def test_pull_back_and_aligned_positions_of_moved_copies(base):
    # T itself moved and renumbered: pulled-back fields and positions are T's own
    ident = np.arange(base.n_vertices)
    s, truth_ts = gt.rigid_permuted(base, ident, gt.rotation("x", 80), shift=(0, 5, 0), seed=9)
    tmap = tp.map_to_template(s, compute_spectrum(s, K), base, compute_spectrum(base, K), **ZO)
    assert np.array_equal(tmap.p2p_ts, truth_ts)
    field = np.stack([s.vertices[:, 0], np.arange(s.n_vertices)], axis=1)      # (n_s, 2)
    back = tp.pull_back(field, tmap)
    assert back.shape == (base.n_vertices, 2) and np.array_equal(back[:, 1], truth_ts)
    np.testing.assert_allclose(tp.aligned_positions(s, base, tmap), base.vertices, atol=1e-9)


def _cohort(base, amounts):
    return [deformed(base, a, seed=11, name=f"s{a:+.2f}") for a in amounts]


def test_template_choice_is_the_middle_of_a_one_parameter_family(base):
    amounts = [-1.0, -0.5, 0.0, 0.5, 1.0]
    meshes = _cohort(base, amounts)
    choice = tp.choose_template(meshes, [compute_spectrum(m, K) for m in meshes])
    assert choice.name == "s+0.00"
    assert np.allclose(choice.distances, choice.distances.T) and np.all(np.diag(choice.distances) == 0)


def test_template_choice_invariant_to_rigid_motion_renumbering_scale_and_order(base):
    amounts = [-1.0, -0.4, 0.1, 0.7, 1.0]
    meshes = _cohort(base, amounts)
    first = tp.choose_template(meshes, [compute_spectrum(m, K) for m in meshes])
    moved = []
    for i, m in enumerate(meshes):
        mm, _ = gt.rigid_permuted(m, np.arange(m.n_vertices), gt.rotation("xyz"[i % 3], 40 * i),
                                  shift=(i, 0, 0), seed=i)
        moved.append(Mesh(mm.vertices * (1 + i), mm.faces, name=m.name))   # and rescaled
    order = [3, 0, 4, 1, 2]
    second = tp.choose_template([moved[i] for i in order],
                                [compute_spectrum(moved[i], K) for i in order])
    assert second.name == first.name
    np.testing.assert_allclose(second.scores, first.scores[order], rtol=1e-4, atol=1e-6)


def test_build_template_auto_and_mean(base):
    amounts = [-0.5, -0.2, 0.0, 0.2, 0.5]   # symmetric: the mean shape is the undeformed one
    meshes = _cohort(base, amounts)
    spectra = [compute_spectrum(m, K) for m in meshes]
    auto = tp.build_template(meshes, spectra, "auto", progress=False, **ZO)
    assert auto.template.name == "s+0.00" and auto.maps[2].info["method"] == "identity"
    ident = np.arange(base.n_vertices)
    for mesh, tmap in zip(meshes, auto.maps):   # shared topology: the truth is the identity
        assert mean_geodesic_error(mesh, tmap.p2p_ts, ident, n_samples=None) < 0.02
    mean = tp.build_template(meshes, spectra, "mean", progress=False, **ZO)
    assert mean.info["rounds"] == 2 and mean.template.n_vertices == base.n_vertices
    spread = np.linalg.norm(meshes[0].vertices - meshes[-1].vertices, axis=1).mean()
    off = np.linalg.norm(mean.template.vertices - meshes[2].vertices, axis=1).mean()
    assert off < 0.05 * spread, (off, spread)
    with pytest.raises(HwksError, match="template must be"):
        tp.build_template(meshes, spectra, "medoid")
    with pytest.raises(HwksError, match="one spectrum per mesh"):
        tp.build_template(meshes, spectra[:2])


def test_given_template_mesh(base, tmp_path):
    meshes = _cohort(base, [-0.5, 0.5])
    spectra = [compute_spectrum(m, K) for m in meshes]
    write_ply(tmp_path / "t.ply", base.vertices, base.faces)
    cohort = tp.build_template(meshes, spectra, tmp_path / "t.ply", progress=False, **ZO)
    assert cohort.info["kind"] == "given" and cohort.choice is None
    for tmap in cohort.maps:
        assert mean_geodesic_error(base, tmap.p2p_st, np.arange(base.n_vertices),
                                   n_samples=None) < 0.02


def _slid(trio, tmap, shift=3):
    """``tmap`` (B's map to T) with a quarter of the torus slid ``shift`` rings along its
    major circle, both directions: a local error of one subject map, the rest untouched."""
    n = trio["a"].n_vertices
    ident = np.arange(n)
    rings, minor = np.divmod(ident, N_MINOR)
    n_major = n // N_MINOR
    region = ident[(rings >= n_major // 8) & (rings < n_major // 8 + n_major // 4)]
    slid = ((rings + shift) % n_major) * N_MINOR + minor
    ts, st = tmap.p2p_ts.copy(), tmap.p2p_st.copy()
    ts[trio["truth_at"][region]] = trio["truth_ab"][slid[region]]
    st[trio["truth_ab"][slid[region]]] = trio["truth_at"][region]
    return tp.TemplateMap(st, ts, dict(tmap.info))


def test_a_zoomout_run_from_the_composed_map_mends_a_slid_region_that_refinement_keeps(trio):
    from hwks_lab import correspondence as corr

    a, b, s = trio["a"], trio["b"], trio["spec"]
    ma, mb = _maps(trio)
    zo = corr.get("zoomout", **ZO)

    def error(tmap_b, **kw):
        pm = tp.composed_map(ma, tmap_b, a, s["A"], b, s[b.name], zoomout=zo, **kw)
        return mean_geodesic_error(b, pm.p2p_ab, trio["truth_ab"], n_samples=None), pm

    e_direct = mean_geodesic_error(b, zo.match(a, s["A"], b, s[b.name]).p2p_ab,
                                   trio["truth_ab"], n_samples=None)
    slid = _slid(trio, mb)
    # refinement steps are local searches from the map before them: the slid quarter stays
    # (measured 0.037, 0.037, 0.032 with 0, 1 and 3 steps)
    for refine in (0, 1, 3):
        assert error(slid, refine=refine)[0] > 0.02, refine
    # the run from the composed map's small functional map leaves it (measured 0.0)
    e_run, pm = error(slid, pair_maps="zoomout")
    assert e_run <= e_direct + 0.002 and e_run < 0.005, (e_run, e_direct)
    assert pm.info["pair_maps"] == "zoomout" and pm.info["start_k"] == tp.ZOOMOUT_START_K
    assert pm.info["k_final"] == K_FINAL          # the given ZoomOut's parameters
    # the smoother of the two maps: the slide's edges make the composed map rough
    e_smoother, pm = error(slid, pair_maps="smoother")
    leak = pm.info["leaks"]
    assert pm.info["kept"] == "zoomout" and leak["zoomout"] < leak["composed"], leak
    assert e_smoother == e_run and pm.info["pair_maps"] == "smoother"
    # from the unspoiled maps both modes stay as good
    assert error(mb, pair_maps="zoomout")[0] <= e_direct + 0.002
    assert error(mb, pair_maps="smoother")[0] <= e_direct + 0.002
    with pytest.raises(HwksError, match="pair_maps must be one of composed, zoomout"):
        tp.composed_map(ma, mb, a, s["A"], b, s[b.name], pair_maps="direct")
    for mode in ("zoomout", "smoother"):
        with pytest.raises(HwksError, match=f"pair_maps {mode} needs both meshes"):
            tp.composed_map(ma, mb, pair_maps=mode)


def test_zoomout_steps_keep_the_identity_of_a_mesh_with_itself(base):
    from scipy.spatial import cKDTree

    from hwks_lab.correspondence.zoomout import zoomout_steps

    s = compute_spectrum(base, K)
    ident = np.arange(base.n_vertices)
    nb = cKDTree(base.vertices).query(base.vertices, k=16)[1]
    fmap, p2p = zoomout_steps(ident, s.eigenvectors, s.eigenvectors, s.mass, nb, 2)
    assert np.array_equal(p2p, ident)
    np.testing.assert_allclose(fmap, np.eye(K), atol=1e-8)


# -- real data: ICT faces share a topology ------------------------------------------------------

def test_ict_composed_identity_pair_within_bound_of_direct():
    from hwks_lab import correspondence as corr

    names = ("ict_id1_neutral", "ict_id2_neutral", "ict_id3_neutral")
    a, b, t = (load_mesh(requires_real("faces", "ict", f"{n}.ply")) for n in names)
    sa, sb, st = (compute_spectrum(m, 100) for m in (a, b, t))
    truth = gt.shared_topology_truth(a, b)
    ma = tp.map_to_template(a, sa, t, st)
    mb = tp.map_to_template(b, sb, t, st)
    e_direct = mean_geodesic_error(b, corr.get("zoomout").match(a, sa, b, sb).p2p_ab, truth)
    pm = tp.composed_map(ma, mb, a, sa, b, sb)
    e = mean_geodesic_error(b, pm.p2p_ab, truth)
    assert e < 0.02 and e <= 1.25 * e_direct, (e, e_direct)


# -- CLI ------------------------------------------------------------------------------------

def test_cli_correspond_via_template(tmp_path, trio):
    import contextlib
    import io

    from hwks_lab.cli import main

    a, b, t = trio["a"], trio["b"], trio["t"]
    # file A gets one unreferenced vertex that clean-up removes: its entry must be -1
    write_ply(tmp_path / "a.ply", np.vstack([a.vertices, [[9.0, 9.0, 9.0]]]), a.faces)
    write_ply(tmp_path / "b.ply", b.vertices, b.faces)
    write_ply(tmp_path / "t.ply", t.vertices, t.faces)
    out = tmp_path / "map.npy"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["correspond", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"), "--via",
                   str(tmp_path / "t.ply"), "-p", f"k_final={K_FINAL}", "--refine", "1",
                   "--out", str(out), "--json", "--cache", str(tmp_path / "c")])
    assert rc == 0
    rep = json.loads(buf.getvalue())
    assert rep["info"]["refine"] == 1 and rep["info"]["via"] == str(tmp_path / "t.ply")
    p2p = np.load(out)
    assert p2p.dtype.kind == "i" and p2p.shape == (a.n_vertices + 1,) and p2p[-1] == -1
    assert mean_geodesic_error(b, p2p[:-1], trio["truth_ab"], n_samples=None) < 0.03
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["correspond", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"), "--via",
                   str(tmp_path / "t.ply"), "-p", f"k_final={K_FINAL}", "--pair-maps",
                   "zoomout", "--json", "--cache", str(tmp_path / "c")])
    info = json.loads(buf.getvalue())["info"]
    assert rc == 0 and info["pair_maps"] == "zoomout" and info["k_final"] == K_FINAL
    before = out.read_bytes()
    via = ["--via", str(tmp_path / "t.ply")]
    for bad in (["--via", str(tmp_path / "missing.ply")], ["--refine", "2"],
                [*via, "--refine", "-1"], ["--pair-maps", "zoomout"],
                [*via, "--pair-maps", "zoomout", "--refine", "1"],
                [*via, "--pair-maps", "sideways"]):
        assert main(["correspond", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"), *bad,
                     "--cache", str(tmp_path / "c")]) == 2
    assert out.read_bytes() == before
