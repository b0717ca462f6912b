"""The sample cohort generator: determinism, the committed data_samples, topology, and the
truths the generator promises (relationship strength, groups, expressions)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from hwks_lab.errors import HwksError
from hwks_lab.mesh import load_mesh, read_raw, topology_summary
from hwks_lab.cohorts.samples import (make_cohort, relationship_rho, rms_distances,
                                      write_samples)

from machine_tolerance import (SAMPLE_VERTEX_ATOL_MM, assert_arrays_close,
                               assert_mesh_folders_close)

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "data_samples"


def _files(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def default_samples(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "data_samples"
    write_samples(out)
    return out


def _rows(folder: Path) -> list[dict]:
    with open(folder / "manifest.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_same_seed_same_bytes(default_samples, tmp_path):
    again = tmp_path / "data_samples"
    write_samples(again)
    assert _files(again) == _files(default_samples)
    other = tmp_path / "other" / "data_samples"
    write_samples(other, seed=1)
    a, b = _files(other), _files(default_samples)
    assert a.keys() == b.keys()
    assert a["skulls/S01.ply"] != b["skulls/S01.ply"]


def test_committed_data_samples_is_what_the_generator_writes(default_samples):
    """``data_samples/`` was written on one machine; this one regenerates it. Topology, the
    manifest, the README and cohort.json must match exactly; vertex positions within
    :data:`SAMPLE_VERTEX_ATOL_MM` (their last bits depend on the machine: see
    ``tests/machine_tolerance.py``). On one machine the bytes are the same
    (:func:`test_same_seed_same_bytes`)."""
    if not (COMMITTED / "cohort.json").exists():
        pytest.fail("data_samples/ is missing: run `hwks-lab samples --out data_samples`")
    assert_mesh_folders_close(COMMITTED, default_samples, SAMPLE_VERTEX_ATOL_MM)
    assert sum(p.stat().st_size for p in COMMITTED.rglob("*") if p.is_file()) < 4_000_000


def test_the_cross_machine_comparison_tells_noise_from_change(tmp_path):
    """The tolerance of the committed-data test passes another machine's rounding (one step of
    1e-4 mm on a tenth of the vertices, as measured) and fails a real change: a vertex moved by
    2e-3 mm, a face rewired, a manifest cell edited."""
    import shutil

    from hwks_lab.mesh import write_ply

    def copy_with(edit):
        out = tmp_path / f"copy{len(list(tmp_path.iterdir()))}"
        shutil.copytree(COMMITTED, out)
        V, F, _ = read_raw(out / "skulls" / "S03.ply")
        edit(out, V, F)
        return out

    def noise(out, V, F):
        rows = np.random.default_rng(0).choice(len(V), len(V) // 10, replace=False)
        V[rows] += 1.07e-4 * np.sign(np.random.default_rng(1).normal(size=(len(rows), 3)))
        write_ply(out / "skulls" / "S03.ply", V, F)

    worst = assert_mesh_folders_close(COMMITTED, copy_with(noise), SAMPLE_VERTEX_ATOL_MM)
    assert 5e-5 < worst < 2e-4

    def moved(out, V, F):
        V[123, 1] += 2e-3
        write_ply(out / "skulls" / "S03.ply", V, F)

    def rewired(out, V, F):
        F[7] = F[7][[0, 2, 1]]
        write_ply(out / "skulls" / "S03.ply", V, F)

    def edited(out, V, F):
        m = out / "manifest.csv"
        m.write_text(m.read_text().replace("S03,M,", "S03,F,"))

    with pytest.raises(AssertionError, match=r"skulls/S03.ply vertices\[123, 1\]"):
        assert_mesh_folders_close(COMMITTED, copy_with(moved), SAMPLE_VERTEX_ATOL_MM)
    with pytest.raises(AssertionError, match="S03.ply faces"):
        assert_mesh_folders_close(COMMITTED, copy_with(rewired), SAMPLE_VERTEX_ATOL_MM)
    with pytest.raises(AssertionError, match="manifest.csv differs"):
        assert_mesh_folders_close(COMMITTED, copy_with(edited), SAMPLE_VERTEX_ATOL_MM)


def test_manifest_contract(default_samples):
    rows = _rows(default_samples)
    assert list(rows[0]) == ["subject", "group", "skull", "face", "expression", "frame"]
    assert {r["frame"] for r in rows} == {"shared"}   # skull and face of one head: one frame
    subjects = {r["subject"] for r in rows}
    assert len(subjects) >= 8
    assert {r["group"] for r in rows} == {"F", "M"}
    expr = [r for r in rows if r["expression"] != "neutral"]
    assert {r["expression"] for r in expr} == {"smile", "jaw_open"}
    assert all(sum(1 for r in rows if r["subject"] == s and r["expression"] == "neutral") == 1
               for s in subjects)
    for r in rows:
        assert (default_samples / r["skull"]).is_file() and (default_samples / r["face"]).is_file()
    meta = json.loads((default_samples / "cohort.json").read_text())
    assert meta["seed"] == 0 and meta["relationship"] == "strong" and meta["rho"] == 0.9
    assert meta["command"] == ("hwks-lab samples --out data_samples --subjects 8 --seed 0 "
                               "--relationship strong")
    assert "hwks-lab samples --out data_samples" in (default_samples / "README.md").read_text()


def test_meshes_load_unchanged_with_shared_topology(default_samples):
    rows = _rows(default_samples)
    tri = {}
    for r in rows:
        for col in ("skull", "face"):
            path = default_samples / r[col]
            mesh = load_mesh(path)
            assert not mesh.report.changed, f"{path}: {mesh.report}"
            v, f, _ = read_raw(path)
            np.testing.assert_array_equal(mesh.faces, f)
            np.testing.assert_array_equal(mesh.vertices, v)
            assert 2000 <= mesh.n_vertices <= 4000
            if col in tri:
                np.testing.assert_array_equal(tri[col], f)   # one topology per modality
            tri[col] = f
    skull = topology_summary(*read_raw(default_samples / rows[0]["skull"])[:2])
    face = topology_summary(*read_raw(default_samples / rows[0]["face"])[:2])
    assert skull["components"] == 1 and skull["boundary_loops"] >= 4
    assert skull["non_manifold_edges"] == 0 and skull["euler_characteristic"] == 2 - skull["boundary_loops"]
    assert face["components"] == 1 and face["boundary_loops"] >= 1
    assert face["non_manifold_edges"] == 0 and face["euler_characteristic"] == 2 - face["boundary_loops"]
    # the face lies in front of the skull's centre (the origin) and covers its front
    face_v = read_raw(default_samples / rows[0]["face"])[0]
    assert face_v[:, 2].mean() > 20.0 and face["bbox_max"][2] > skull["bbox_max"][2]


def _distance_correlation(relationship, seed, n=40):
    c = make_cohort(n, seed, relationship, expression_subjects=0)
    iu = np.triu_indices(n, 1)
    return float(np.corrcoef(rms_distances(c.skulls)[iu], rms_distances(c.faces)[iu])[0, 1])


def test_relationship_strength_knob():
    strong = [_distance_correlation("strong", s) for s in range(3)]
    none = [_distance_correlation("none", s) for s in range(3)]
    half = [_distance_correlation(0.5, s) for s in range(3)]
    assert min(strong) > 0.5, strong
    assert abs(np.mean(none)) < 0.15 and max(abs(x) for x in none) < 0.25, none
    assert np.mean(none) < np.mean(half) < np.mean(strong), (none, half, strong)


def test_face_coefficients_follow_rho():
    c = make_cohort(400, 3, 0.6, expression_subjects=0)
    r = [np.corrcoef(c.skull_coefficients[:, k], c.face_coefficients[:, k])[0, 1]
         for k in range(c.skull_coefficients.shape[1])]
    assert abs(np.mean(r) - 0.6) < 0.06
    c0 = make_cohort(400, 3, "none", expression_subjects=0)
    r0 = [np.corrcoef(c0.skull_coefficients[:, k], c0.face_coefficients[:, k])[0, 1]
          for k in range(c0.skull_coefficients.shape[1])]
    assert abs(np.mean(r0)) < 0.06


def test_group_effect():
    c = make_cohort(60, 4, "strong", expression_subjects=0)
    g = np.array(c.groups)
    assert (g == "M").sum() == (g == "F").sum() == 30
    size = np.linalg.norm(c.skulls, axis=2).mean(axis=1)
    face_size = np.linalg.norm(c.faces, axis=2).mean(axis=1)
    assert size[g == "M"].mean() > size[g == "F"].mean() + 1.0      # mm
    assert face_size[g == "M"].mean() > face_size[g == "F"].mean()


def test_expressions_are_local_and_near_isometric():
    c = make_cohort(8, 0, "strong")
    neutral = c.faces[0]
    e = np.unique(np.sort(np.concatenate([c.face_faces[:, [0, 1]], c.face_faces[:, [1, 2]],
                                          c.face_faces[:, [2, 0]]]), axis=1), axis=0)
    length = np.linalg.norm(neutral[e[:, 0]] - neutral[e[:, 1]], axis=1)
    upper = neutral[:, 1] > 20.0        # forehead, above the eyes
    for name in ("smile", "jaw_open"):
        v = c.expressions[(0, name)]
        moved = np.linalg.norm(v - neutral, axis=1)
        assert moved.max() > 4.0, name                       # it is an expression
        assert moved[upper].max() < 0.5, name                # around the mouth only
        # near-isometric: most edges keep their length; the jaw stretches the cheeks some
        strain = np.abs(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1) / length - 1)
        assert np.median(strain) < 0.01 and np.percentile(strain, 90) < 0.15, name
        area = [np.linalg.norm(np.cross(x[c.face_faces[:, 1]] - x[c.face_faces[:, 0]],
                                                    x[c.face_faces[:, 2]] - x[c.face_faces[:, 0]]),
                                           axis=1).sum() for x in (neutral, v)]
        assert abs(area[1] / area[0] - 1) < 0.1, name


def test_refuses_foreign_folder_and_cleans_its_own(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(HwksError, match="no earlier hwks-lab samples run wrote"):
        write_samples(foreign, subjects=3)
    write_samples(foreign, subjects=3, force=True)
    assert (foreign / "notes.txt").read_text() == "keep me"

    out = tmp_path / "cohort"
    write_samples(out, subjects=10, expression_subjects=1)
    assert (out / "skulls" / "S10.ply").exists()
    write_samples(out, subjects=8, expression_subjects=1)   # its own folder: rewritten
    assert not (out / "skulls" / "S10.ply").exists()
    assert len(_rows(out)) == 8 + 2


def test_relationship_parsing():
    assert relationship_rho("strong") == 0.9
    assert relationship_rho("none") == 0.0
    assert relationship_rho("0.3") == 0.3
    for bad in ("weak", "1.5", -0.1):
        with pytest.raises(ValueError):
            relationship_rho(bad)


def test_cli_samples(tmp_path, capsys):
    from hwks_lab.cli import main

    assert main(["samples", "--out", str(tmp_path / "c"), "--subjects", "4", "--seed", "2",
                 "--relationship", "0.5"]) == 0
    meta = json.loads((tmp_path / "c" / "cohort.json").read_text())
    assert meta["rho"] == 0.5 and meta["subjects"] == 4 and meta["seed"] == 2
    assert main(["samples", "--out", str(tmp_path / "d"), "--relationship", "lots"]) == 2
    assert "relationship" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------
# planted coupling (--coupling REGION)
# ---------------------------------------------------------------------------------------
def _nearest_skull_vertex(c):
    """For every face vertex, the skull vertex in the nearest direction (template space)."""
    from scipy.spatial import cKDTree

    ds = c.skulls[0] / np.linalg.norm(c.skulls[0], axis=1, keepdims=True)
    df = c.faces[0] / np.linalg.norm(c.faces[0], axis=1, keepdims=True)
    return cKDTree(ds).query(df)[1]


def _radius_correlation(c, face_idx, skull_idx):
    """Mean over vertex pairs of the across-subject correlation of log radii."""
    rs = np.log(np.linalg.norm(c.skulls[:, skull_idx], axis=2))
    rf = np.log(np.linalg.norm(c.faces[:, face_idx], axis=2))
    rs, rf = rs - rs.mean(0), rf - rf.mean(0)
    r = (rs * rf).sum(0) / np.sqrt((rs ** 2).sum(0) * (rf ** 2).sum(0))
    return float(r.mean())


def test_coupling_region_is_where_it_says():
    c = make_cohort(3, 0, coupling="nose", expression_subjects=0)
    ms, mf = c.coupling["skull_mask"], c.coupling["face_mask"]
    for verts, m in ((c.skulls[0], ms), (c.faces[0], mf)):
        d = verts / np.linalg.norm(verts, axis=1, keepdims=True)
        inside = d[m >= 0.5]
        assert len(inside) >= 10
        # front and middle: in front of the centre, near the midline, below the eyes
        assert inside[:, 2].min() > 0.85 and np.abs(inside[:, 0]).max() < 0.25
        assert -0.55 < inside[:, 1].min() and inside[:, 1].max() < 0.1
        assert (m[(d[:, 2] < 0.5)] == 0).all()           # nothing behind
        # smooth: a fade, not a step (some vertices strictly between 0 and 1)
        assert ((m > 0.05) & (m < 0.95)).any()
    jaw = make_cohort(3, 0, coupling="jaw", expression_subjects=0).coupling["face_mask"]
    fy = c.faces[0][:, 1] / np.linalg.norm(c.faces[0], axis=1)
    assert fy[jaw >= 0.5].mean() < fy[mf >= 0.5].mean() - 0.3    # the jaw lies below the nose
    with pytest.raises(HwksError, match="--coupling"):
        make_cohort(3, coupling="ears")


def test_coupling_only_inside_the_region():
    c = make_cohort(60, 1, "strong", expression_subjects=0, coupling="jaw")
    near = _nearest_skull_vertex(c)
    mf, ms = c.coupling["face_mask"], c.coupling["skull_mask"]
    inside = (mf > 0.99) & (ms[near] > 0.99)
    outside = (mf < 0.01) & (ms[near] < 0.01)
    assert inside.sum() >= 20 and outside.sum() >= 500
    r_in = _radius_correlation(c, np.flatnonzero(inside), near[inside])
    r_out = _radius_correlation(c, np.flatnonzero(outside), near[outside])
    assert r_in > 0.6, r_in                 # rho 0.9, diluted by the independent soft tissue
    assert abs(r_out) < 0.2, r_out
    # without the coupling the same pairs covary everywhere
    full = make_cohort(60, 1, "strong", expression_subjects=0)
    assert _radius_correlation(full, np.flatnonzero(outside), near[outside]) > 0.5
    # and with relationship none nowhere (the region's vertices share a few modes: the
    # mean correlation has about the spread of one correlation over 60 subjects, 0.13)
    none = make_cohort(60, 1, "none", expression_subjects=0, coupling="jaw")
    assert abs(_radius_correlation(none, np.flatnonzero(inside), near[inside])) < 0.35


def test_planted_coupling_is_found_by_the_covariation_blocks():
    from hwks_lab.studies.covariation_study import block_statistics, shape_block

    found = {}
    for rel in ("strong", "none"):
        c = make_cohort(30, 0, rel, expression_subjects=0, coupling="jaw")
        entry, load = block_statistics(shape_block(c.skulls), shape_block(c.faces),
                                       permutations=499, identification_permutations=99)
        frac = {}
        for name, verts, m in (("skull", c.skulls[0], c.coupling["skull_mask"]),
                               ("face", c.faces[0], c.coupling["face_mask"])):
            per_vertex = np.linalg.norm(load[name][:, 0].reshape(len(verts), 3), axis=1)
            region = m >= 0.5
            # the top decile, or the region's size where the region is smaller
            top = np.argsort(-per_vertex)[:min(len(verts) // 10, int(region.sum()))]
            frac[name] = region[top].mean()
        found[rel] = (entry["pls"][0]["p"], frac, entry["identification"])
    p, frac, _ = found["strong"]
    assert p < 0.01 and frac["skull"] > 0.6 and frac["face"] > 0.6, found
    # a skull picks out its own face well above chance (the fold's gallery) when the whole
    # head covaries; the jaw alone is too little of it among the heads' other, independent
    # variation (measured: rank-1 0.17 against chance 0.10, p 0.64)
    whole = make_cohort(30, 0, "strong", expression_subjects=0)
    ident = block_statistics(shape_block(whole.skulls), shape_block(whole.faces),
                             permutations=99, identification_permutations=99)[0]["identification"]
    assert ident["rank1"] > 2 * ident["chance"] and ident["p"] < 0.05, ident
    # without a relationship nothing is found; the loadings of a chance axis may still lie
    # in the jaw (the region with the most shape variance), so only the p-value is asserted
    assert found["none"][0] > 0.05, found


def test_coupling_json_written_and_listed(tmp_path):
    out = tmp_path / "c"
    meta = write_samples(out, subjects=3, expression_subjects=0, coupling="Orbits")
    rec = json.loads((out / "coupling.json").read_text())
    assert rec["region"] == "orbits" and rec["rho"] == 0.9 and "independent" in rec["meaning"]
    assert "coupling.json" in meta["files"] and meta["coupling"] == "orbits"
    assert "--coupling orbits" in meta["command"]
    assert "coupling.json" in (out / "README.md").read_text()
    skull = load_mesh(out / "skulls" / "S01.ply").vertices
    sx = skull[rec["skull_vertices"], 0]
    assert (sx > 0).any() and (sx < 0).any()            # both orbits
    # rewriting the folder without coupling removes the file it wrote
    write_samples(out, subjects=3, expression_subjects=0)
    assert not (out / "coupling.json").exists()


# ---------------------------------------------------------------------------------------
# sizes (--face-vertices, --skull-vertices)
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("face_v,skull_v", [(1200, 1300), (3000, 7000), (9000, 15000)])
def test_sizes_within_tolerance_with_the_same_openings(face_v, skull_v):
    from hwks_lab.cohorts.samples import SIZE_TOLERANCE

    c = make_cohort(3, 0, expression_subjects=1, face_vertices=face_v, skull_vertices=skull_v)
    assert abs(c.skulls.shape[1] / skull_v - 1) <= SIZE_TOLERANCE
    assert abs(c.faces.shape[1] / face_v - 1) <= SIZE_TOLERANCE
    skull = topology_summary(c.skulls[1], c.skull_faces)
    face = topology_summary(c.faces[2], c.face_faces)
    assert skull["components"] == 1 and skull["boundary_loops"] == 4     # the four openings
    assert skull["non_manifold_edges"] == 0 and skull["euler_characteristic"] == -2
    assert face["components"] == 1 and face["boundary_loops"] == 4       # outline, eyes, mouth
    assert face["non_manifold_edges"] == 0 and face["euler_characteristic"] == -2
    # the same anatomy: the extents agree with the default meshes' to the coarser mesh's
    # mean edge length (a sparse sampling can miss a sharp point such as the chin's)
    default = make_cohort(3, 0, expression_subjects=0)
    for a, fa, b, fb in ((c.skulls[1], c.skull_faces, default.skulls[1], default.skull_faces),
                         (c.faces[2], c.face_faces, default.faces[2], default.face_faces)):
        edge = max(np.linalg.norm(x[t[:, 0]] - x[t[:, 1]], axis=1).mean()
                   for x, t in ((a, fa), (b, fb)))
        np.testing.assert_allclose(a.min(0), b.min(0), atol=edge)
        np.testing.assert_allclose(a.max(0), b.max(0), atol=edge)


def test_relationship_holds_at_other_sizes():
    iu = np.triu_indices(20, 1)
    r = {}
    for rel in ("strong", "none"):
        c = make_cohort(20, 5, rel, expression_subjects=0, face_vertices=4000, skull_vertices=6000)
        r[rel] = np.corrcoef(rms_distances(c.skulls)[iu], rms_distances(c.faces)[iu])[0, 1]
    assert r["strong"] > 0.5 and abs(r["none"]) < 0.3, r


def test_bad_sizes_and_regions_are_refused_before_any_work(tmp_path):
    from hwks_lab.cli import main

    for args, option in ((["--face-vertices", "10"], "--face-vertices"),
                         (["--skull-vertices", "9000000"], "--skull-vertices"),
                         (["--coupling", "ears"], "--coupling")):
        out = tmp_path / option.strip("-")
        assert main(["samples", "--out", str(out), "--subjects", "3", *args]) == 2
        assert not out.exists(), option                 # nothing made
    with pytest.raises(HwksError, match="--skull-vertices"):
        make_cohort(3, skull_vertices=2000.0)


def test_cli_region_names_agree_with_the_regions():
    from hwks_lab.cli.sample_verbs import COUPLING_REGIONS
    from hwks_lab.cohorts.sample_regions import REGIONS

    assert sorted(COUPLING_REGIONS) == sorted(REGIONS)


def test_cli_sizes_and_coupling(tmp_path, capsys):
    from hwks_lab.cli import main

    out = tmp_path / "big"
    assert main(["samples", "--out", str(out), "--subjects", "2", "--expression-subjects", "0",
                 "--face-vertices", "5000", "--skull-vertices", "6000", "--coupling", "mouth"]) == 0
    meta = json.loads((out / "cohort.json").read_text())
    assert meta["face_vertices"] == 5000 and meta["skull_vertices"] == 6000
    assert "--face-vertices 5000 --skull-vertices 6000" in meta["command"]
    assert abs(meta["face_topology"]["vertices"] / 5000 - 1) < 0.03
    assert "planted coupling: mouth" in capsys.readouterr().out
    rec = json.loads((out / "coupling.json").read_text())
    assert max(rec["face_vertices"]) < meta["face_topology"]["vertices"]


# ---------------------------------------------------------------------------------------
# the head model: expressions against a change of person, tissue depths, openings, no overlap
# ---------------------------------------------------------------------------------------
def test_expression_rows_stay_nearest_their_own_face_in_hwks(default_samples, tmp_path):
    """The expressions must not hide the skull-face relationship: in the spectral study an
    expression moves a face less than a change of person typically does (its distance to its
    own neutral face is below the median distance between two subjects' neutral faces; at
    the ICT blendshapes' full weight, seed 1, a smile's was 6 times that median, an open
    jaw's 3 times)."""
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.studies.runner import run_study

    res = run_study(default_samples / "manifest.csv", None, **options_from_keywords(
        k=80, correspondence="identity", scheduler="serial", progress=False,
        cache=tmp_path / "c", permutations=9, resamples=9))
    F = res.matrices["face"]
    names = list(F.index)
    D = 1.0 - F.to_numpy()
    neutral = {n.split("/")[0]: i for i, n in enumerate(names)
               if "/" not in n or n.endswith("/neutral")}
    expr = [i for i, n in enumerate(names) if "/" in n and not n.endswith("/neutral")]
    assert len(expr) == 4
    idx = list(neutral.values())
    between = D[np.ix_(idx, idx)][np.triu_indices(len(idx), 1)]
    for i in expr:
        own = D[i, neutral[names[i].split("/")[0]]]
        assert own < np.median(between), (names[i], own, np.median(between))


def _depth_along_normal(face, face_faces, skull, skull_faces, vertices):
    """Distance from face vertices inward along the face normal to the skull (ray cast);
    inf where the ray meets no bone."""
    import open3d as o3d

    from hwks_lab.geometry import outward_vertex_normals

    fa = np.asarray(face, dtype=np.float64)
    vn = outward_vertex_normals(fa, face_faces, np.zeros(3))   # away from the origin
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(skull, np.float32)),
                        o3d.core.Tensor(np.asarray(skull_faces, np.uint32)))
    rays = np.concatenate([fa[vertices], -vn[vertices]], axis=1).astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()


def test_tissue_depth_between_face_and_skull_follows_the_table():
    """rho = 1: the face is the head the skull was cut from, so the skin-to-bone distance
    along the skin normal at each landmark is that subject's depth there; across landmarks
    it varies as the forensic table says (thin over the brow and nose, thick on the cheeks)."""
    from scipy.stats import spearmanr

    from hwks_lab.cohorts.samples_head import TISSUE_DEPTHS

    c = make_cohort(4, 0, 1.0, expression_subjects=0)
    table = {n: d for n, _, _, d in TISSUE_DEPTHS}
    sites = [k for k in c.face_landmarks if not k.startswith("infraorbital")]  # over the orbit
    errors, measured = [], {}
    for i in range(4):
        t = _depth_along_normal(c.faces[i], c.face_faces, c.skulls[i], c.skull_faces,
                                [c.face_landmarks[k] for k in sites])
        errors.append(np.abs(t - np.array([c.tissue_depths[k][i] for k in sites])))
        for k, v in zip(sites, t):
            measured.setdefault(k, []).append(v)
    errors = np.concatenate(errors)
    # a ray that leaves through an opening (next to the orbits, the nasal aperture) meets
    # no bone: rare, and left out
    assert np.isfinite(errors).mean() > 0.9
    assert np.median(errors[np.isfinite(errors)]) < 2.0, np.median(errors)
    m = {k: np.median(v) for k, v in measured.items()}
    assert spearmanr([table[k] for k in sites], [m[k] for k in sites]).statistic > 0.5
    assert m["glabella"] < 9 and m["nasion"] < 9 and min(m["supra_m2_r"], m["supra_m2_l"]) > 15


def test_skull_openings_are_boundary_loops_at_the_eyes_nose_and_foramen():
    import scipy.sparse as sps
    from scipy.sparse.csgraph import connected_components

    from hwks_lab.cohorts import samples_head as sh

    c = make_cohort(2, 0, "strong", expression_subjects=0)
    v, f = c.skulls[0], c.skull_faces
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    boundary = uniq[counts == 1]
    g = sps.csr_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])),
                       shape=(len(v),) * 2)
    _, lab = connected_components(g, directed=False)
    loops = [np.unique(boundary[lab[boundary[:, 0]] == k]) for k in np.unique(lab[boundary[:, 0]])]
    assert len(loops) == 4
    # each loop surrounds one opening's direction from the skull's centre (the origin)
    centres = [v[loop].mean(0) for loop in loops]
    for name, d, _ in sh.openings(sh.load_basis()):
        assert max(c_ @ d / np.linalg.norm(c_) for c_ in centres) > 0.97, name
    # the orbits lie behind the face's eyes, the foramen magnum at the bottom, under the chin
    b = sh.load_basis()
    lm = b.face_mean[b.landmarks] - sh.CENTRE
    ys = sorted(np.mean(v[loop, 1]) for loop in loops)
    assert ys[0] < lm[8, 1] + 60 and ys[-1] > lm[33, 1]


def test_the_face_covers_the_skull_when_it_is_the_skulls_own_head():
    """rho = 1: the face is the head the skull was cut from, so it lies outside the skull
    along every direction from the skull's centre that meets bone (at the default sizes and
    at others), by at least half a millimetre (the thinnest tissue is 1 mm); except within 15 mm of the face's
    openings, where the inner rims of the lips and the eyelids curl inwards (up to 13 mm
    inside the skull's surface at the lips). With rho < 1 skull and face are two draws,
    and an unrelated face may cross its skull: a null model, not anatomy."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    from hwks_lab.mesh.topology import edges_with_counts

    for kw in ({}, {"face_vertices": 6000, "skull_vertices": 8000},
               {"face_vertices": 1200, "skull_vertices": 1300}):
        c = make_cohort(12 if not kw else 3, 3, 1.0, expression_subjects=0, **kw)
        e, counts, _ = edges_with_counts(c.face_faces)
        rim = np.unique(e[counts == 1])
        for f, s in zip(c.faces, c.skulls):
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(s.astype(np.float32)),
                                o3d.core.Tensor(c.skull_faces.astype(np.uint32)))
            r = np.linalg.norm(f, axis=1)
            rays = np.concatenate([np.zeros_like(f), f / r[:, None]], 1).astype(np.float32)
            t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
            away = np.isfinite(t) & (cKDTree(f[rim]).query(f)[0] > 15.0)
            assert away.mean() > 0.2, kw
            assert (r[away] - t[away]).min() > 0.5, (kw, (r[away] - t[away]).min())


def test_the_committed_head_basis_is_what_its_derivation_writes(real_data, tmp_path):
    """The basis shipped in the package is re-derived from the ICT FaceKit model in the real
    data (``python -m hwks_lab.cohorts.samples_derive``): the same arrays, floats within one
    step of their stored dtype (the basis may have been written on another machine)."""
    from hwks_lab.cohorts.samples_derive import main as derive
    from hwks_lab.cohorts.samples_head import BASIS_PATH

    model = real_data / "faces" / "ict-model" / "ict_head_model.npz"
    if not model.is_file():
        pytest.skip(f"{model}: the ICT FaceKit model is not in the real data")
    assert derive([str(model), "--out", str(tmp_path / "basis.npz")]) == 0
    with np.load(BASIS_PATH) as committed, np.load(tmp_path / "basis.npz") as fresh:
        assert sorted(committed.files) == sorted(fresh.files)
        for name in committed.files:
            # integers and names (topology, landmarks) exactly; the stored floats (float32
            # means, float16 modes) within one step of their dtype: their float64 computation
            # differs in its last bits between machines, and a value close to a rounding
            # boundary of the stored type may round either way
            assert_arrays_close(f"basis {name}", committed[name], fresh[name], ulps=1)
