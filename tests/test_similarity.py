"""The paper's pipeline end to end (issue 5): similarity and morph experiments."""

import json
import subprocess
import sys

import numpy as np
import pytest

from hwks_lab import descriptors, morph
from hwks_lab.measure import similarity
from hwks_lab.mesh import write_ply
from hwks_lab.mesh.shapes import ellipsoid

from conftest import requires_real

K = 40


@pytest.fixture(scope="module")
def pair():
    """Two ellipsoids that share a topology (icosphere faces). Not a sphere: every descriptor
    is constant on a sphere, and the z-score of a constant field is noise."""
    a = ellipsoid(1.0, 0.8, 0.6, subdivisions=3)
    b = ellipsoid(1.3, 0.8, 0.45, subdivisions=3)
    return a, b


def rotation(seed=0):
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.mark.parametrize("name", ["hks", "wks", "hwks"])
def test_symmetric_and_identical_is_one(pair, name):
    a, b = pair
    ab = similarity(a, b, name, "identity", k=K)
    ba = similarity(b, a, name, "identity", k=K)
    assert ab.similarity == ba.similarity
    assert ab.distance_pq == ba.distance_qp
    assert 1 / 3 <= ab.similarity < 1.0
    assert similarity(b, b, name, "identity", k=K).similarity == 1.0
    # over the identity both directions are equal by construction; ZoomOut between meshes of
    # different topologies gives two maps that are not inverse bijections, and depends on
    # the order of the meshes: symmetry then comes from the canonical order alone
    c = ellipsoid(1.3, 0.8, 0.45, subdivisions=2)
    kw = dict(k=K, correspondence_params={"k_final": K}, cache=False)
    ac, ca = similarity(a, c, name, "zoomout", **kw), similarity(c, a, name, "zoomout", **kw)
    assert ac.distance_pq != ac.distance_qp
    assert ac.similarity == ca.similarity and ac.distance_pq == ca.distance_qp
    assert ac.distance == pytest.approx((ac.distance_pq + ac.distance_qp) / 2, abs=1e-15)


def test_rigid_motion_does_not_change_similarity(pair):
    a, b = pair
    moved = b.with_vertices(b.vertices @ rotation(3).T + np.array([5.0, -2.0, 1.0]), name="moved")
    s0 = similarity(a, b, "hwks", "identity", k=K).similarity
    s1 = similarity(a, moved, "hwks", "identity", k=K).similarity
    assert s1 == pytest.approx(s0, abs=1e-6)


def test_more_deformed_is_less_similar(pair):
    a, _ = pair
    for name in ("hks", "wks", "hwks"):
        sims = [similarity(a, ellipsoid(1.0 + e, 0.8, 0.6 - e / 2, subdivisions=3), name, "identity",
                           k=K).similarity for e in (0.02, 0.1, 0.3)]
        assert sims[0] > sims[1] > sims[2], name


def test_morph_sequence_is_the_linear_blend(pair):
    a, b = pair
    seq = morph.morph_sequence(a, b, steps=4)
    assert seq.mode == "vertex-wise" and seq.steps == 4
    for i, m in enumerate(seq.morphs, 1):
        assert np.allclose(m.vertices, (1 - i / 5) * a.vertices + (i / 5) * b.vertices)
        assert np.array_equal(m.faces, a.faces)


def test_morph_curves_decrease_on_synthetic_pair(pair):
    a, b = pair
    seq = morph.morph_sequence(a, b, steps=4)
    curves = morph.morph_curves(seq, ["hwks"], modality="face", k=K)
    assert set(curves.columns) >= {"step", "modality", "method", "similarity"}
    mono = morph.monotonicity(curves).set_index("method")
    assert mono.loc["theoretical", "kendall_tau"] == -1.0
    assert mono.loc["hwks", "kendall_tau"] == -1.0


def test_cli_similarity_and_morph(tmp_path, pair):
    a, b = pair
    pa, pb = tmp_path / "a.ply", tmp_path / "b.ply"
    write_ply(pa, a.vertices, a.faces)
    write_ply(pb, b.vertices, b.faces)
    out = subprocess.run([sys.executable, "-m", "hwks_lab.cli", "similarity", str(pa), str(pb),
                          "--descriptor", "hwks", "--preset", "face", "--correspondence", "identity",
                          "-k", str(K), "--json"], capture_output=True, text=True, check=True)
    res = json.loads(out.stdout)
    assert {"distance", "similarity", "points"} <= set(res)
    assert res["similarity"] == pytest.approx(1 / (1 + res["distance"]))
    assert res["points"] == 2 * a.n_vertices
    mdir = tmp_path / "morph"
    subprocess.run([sys.executable, "-m", "hwks_lab.cli", "morph", str(pa), str(pb), "--steps", "3",
                    "-k", str(K), "--out", str(mdir)], capture_output=True, text=True, check=True)
    import pandas as pd

    assert sorted(p.name for p in mdir.glob("M*.ply")) == ["M1.ply", "M2.ply", "M3.ply"]
    table = pd.read_csv(mdir / "similarity.csv")
    assert list(table.columns[:4]) == ["step", "modality", "method", "similarity"]
    assert set(table["method"]) == {"theoretical", "hks", "wks", "hwks"}
    assert sorted(table["step"].unique()) == [0, 1, 2, 3, 4]
    assert (mdir / "similarity.png").stat().st_size > 10_000


def test_cli_morph_refuses_bad_input(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hwks_lab.cli", "morph", str(tmp_path / "missing.ply"),
                        str(tmp_path / "other.ply"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr


# ---------------------------------------------------------------------------------------
# the paper's claims on real faces (skipped without the real data)
# ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_hwks_morph_curve_is_monotone_on_real_faces():
    a = requires_real("faces", "ict", "ict_id0_neutral.ply")
    b = requires_real("faces", "ict", "ict_id1_neutral.ply")
    seq = morph.morph_sequence(a, b)
    curves = morph.morph_curves(seq, ["hwks"], modality="face", k=100)
    mono = morph.monotonicity(curves).set_index("method")
    assert mono.loc["hwks", "kendall_tau"] == -1.0
    assert mono.loc["theoretical", "kendall_tau"] == -1.0


@pytest.mark.slow
def test_expression_robustness_on_real_faces():
    """A face is more similar to itself with another expression than to another identity."""
    from hwks_lab.mesh import load_mesh
    from hwks_lab.spectral import compute_spectrum
    from hwks_lab.stats.retrieval import retrieval
    from hwks_lab.measure import d_cosine, field_distance

    files = [requires_real("faces", "ict", f"ict_id{i}_{e}.ply")
             for i in range(5) for e in ("neutral", "jawOpen", "mouthSmile", "eyeBlink")]
    spectra = [compute_spectrum(load_mesh(f), 100) for f in files]
    subjects = np.repeat(np.arange(5), 4)
    plugin = descriptors.get("hwks", preset="face")
    fields = [plugin.compute(s) for s in spectra]
    n = len(files)
    idx = np.arange(spectra[0].n_vertices)
    S = np.eye(n)
    for i in range(n):
        for j in range(i + 1, n):
            S[i, j] = S[j, i] = d_cosine(field_distance(fields[i], fields[j], idx, idx)[0])
    assert retrieval(S, subjects)["top1"] >= 0.8


def test_procrustes_recovers_a_rigid_motion(rng):
    X = rng.standard_normal((200, 3))
    R_true = rotation(7)
    Y = 1.7 * X @ R_true.T + np.array([1.0, 2.0, 3.0])
    R, s, t = morph.procrustes(X, Y, scale=True)
    assert np.allclose(R, R_true) and s == pytest.approx(1.7) and np.allclose(s * X @ R.T + t, Y)
    R, s, t = morph.procrustes(X, Y / 1.7)
    assert s == 1.0 and np.allclose(R, R_true)


def test_morph_through_a_correspondence_aligns_the_frames(pair):
    """A rotated, remeshed S2 morphs onto S1's connectivity in S1's frame."""
    from hwks_lab.mesh import from_arrays

    a, b = pair
    perm = np.random.default_rng(0).permutation(b.n_vertices)
    inv = np.argsort(perm)
    moved = from_arrays(b.vertices[perm] @ rotation(5).T + 3.0, inv[b.faces], name="b_moved")
    seq = morph.morph_sequence(a, moved, steps=4, correspondence="zoomout", k=100)
    assert seq.mode == "through correspondence"
    assert np.array_equal(seq.end.faces, a.faces)
    # the pulled-back end is b (up to the map's error) in a's frame
    err = np.linalg.norm(seq.end.vertices - b.vertices, axis=1)
    assert np.median(err) < 0.05


def test_morph_curves_onto_a_coarser_mesh_use_the_real_end():
    """A finer S1 pulled onto a coarser S2 collapses triangles; the curves must still work
    and end with S1 against S2 itself."""
    from hwks_lab.measure import field_distance

    a = ellipsoid(1.0, 0.8, 0.6, subdivisions=4)
    b = ellipsoid(1.2, 0.8, 0.5, subdivisions=3)
    seq = morph.morph_sequence(a, b, steps=4, correspondence="zoomout", k=100)
    assert seq.mode == "through correspondence" and seq.original_end is b
    curves = morph.morph_curves(seq, ["hwks"], modality="face", k=100)
    last = curves[(curves["method"] == "hwks") & (curves["step"] == 5)]["similarity"].item()
    from hwks_lab.spectral import compute_spectrum

    plugin = descriptors.get("hwks", preset="face")
    d = field_distance(plugin.compute(compute_spectrum(a, 100)), plugin.compute(compute_spectrum(b, 100)),
                       seq.end_map.p2p_ab, seq.end_map.p2p_ba)[0]
    assert last == pytest.approx(1 / (1 + d))
    assert morph.monotonicity(curves).set_index("method").loc["theoretical", "kendall_tau"] == -1.0
