"""Template studies (``--correspondence template``) against truths that do not come from them.

The sample cohort shares one topology per modality (vertex ``i`` is the same point in every
subject), so the identity is the true map of every pair and of every subject to the template:

- through identity template maps the study must give exactly the identity-map study's
  matrices, and its cohort fields must be exactly each row's descriptor field;
- through ZoomOut template maps, the fields and positions must be close to those truths and
  the matrix close to the identity-map study's;
- a template study resumed from its cache writes the same bytes, and a Dask cluster of two
  processes gives the serial result bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import spearmanr

from hwks_lab.cache import ArrayCache
from hwks_lab.correspondence import map_guard
from hwks_lab.errors import HwksError
from hwks_lab.studies import template_maps as tm
from hwks_lab.manifest import read_manifest
from stand_ins import flattened_ball

K = 100   # ZoomOut's k_final

OUTPUTS = ("skull_similarity.csv", "face_similarity.csv", "template_skull.ply",
           "template_face.ply", "fields/skull_hwks.npy", "fields/face_hwks.npy",
           "fields/skull_positions.npy", "fields/face_positions.npy")


def study(manifest, out=None, **kw):
    from hwks_lab.studies.runner import run_study

    from hwks_lab.studies.options import options_from_keywords

    kw = {"k": K, "correspondence": "template", "scheduler": "serial", "progress": False,
          "permutations": 99, "resamples": 99, **kw}
    own = ("descriptor", "presets", "weighted", "top", "force")  # run_study's own parameters
    return run_study(manifest, out, **options_from_keywords(own, **kw))


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    from hwks_lab.cohorts.samples import write_samples

    root = tmp_path_factory.mktemp("samples")
    write_samples(root, subjects=4, expression_subjects=1)
    return root / "manifest.csv"


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return ArrayCache(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="module")
def template_run(cohort, cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("template") / "out"
    return study(cohort, out, cache=cache)


@pytest.fixture(scope="module")
def identity_run(cohort, cache):
    return study(cohort, correspondence="identity", cache=cache)


def _direct_fields(manifest, modality, k=K):
    """Each row's HWKS field straight from its own mesh and spectrum (no map at all)."""
    from hwks_lab import descriptors
    from hwks_lab.measure import descriptor_field
    from hwks_lab.studies.tasks import study_options

    opts = study_options(k)
    plugin = descriptors.for_modality("hwks", modality)
    rows, verts = [], []
    for path in manifest.meshes[modality]:
        mesh = opts.mesh.load(path)
        spec = opts.spectrum.compute(mesh, False)
        rows.append(descriptor_field(plugin, spec, mesh)[:, 0])
        verts.append(mesh.vertices)
    return np.stack(rows), np.stack(verts)


def _kabsch_onto(points, target):
    from hwks_lab.geometry import kabsch as _kabsch

    tf = _kabsch(points, target)
    return points @ tf[:3, :3].T + tf[:3, 3]


def _off_diagonal(S):
    S = np.asarray(S)
    return S[~np.eye(len(S), dtype=bool)]


def test_identity_template_maps_give_the_identity_study_and_the_fields_exactly(
        cohort, identity_run, tmp_path, monkeypatch):
    monkeypatch.setattr(tm, "TEMPLATE_CORRESPONDENCE", "identity")
    res = study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), refine=0)
    manifest = read_manifest(cohort)
    for m in ("skull", "face"):
        np.testing.assert_array_equal(res.matrices[m].to_numpy(),
                                      identity_run.matrices[m].to_numpy())
        fields, verts = _direct_fields(manifest, m)
        np.testing.assert_allclose(np.load(tmp_path / "out" / "fields" / f"{m}_hwks.npy"),
                                   fields, rtol=1e-12, atol=0)
        pos = np.load(tmp_path / "out" / "fields" / f"{m}_positions.npy")
        template = res.templates[m]["template"].vertices
        for row, v in zip(pos, verts):
            np.testing.assert_allclose(row, _kabsch_onto(v, template), atol=1e-9)


def test_outputs_are_written_named_and_listed(template_run):
    import json

    out = template_run.out
    listed = json.loads((out / "study.json").read_text())["files"]
    n_rows = len(template_run.manifest)
    for name in OUTPUTS:
        assert (out / name).is_file() and name in listed
    from hwks_lab.mesh import load_mesh

    for m in ("skull", "face"):
        n_t = load_mesh(out / f"template_{m}.ply").n_vertices
        assert np.load(out / "fields" / f"{m}_hwks.npy").shape == (n_rows, n_t)
        assert np.load(out / "fields" / f"{m}_positions.npy").shape == (n_rows, n_t, 3)
    params = template_run.params["template"]
    assert params["face"]["kind"] == "auto" and params["face"]["flips"] == 0


def test_zoomout_template_fields_and_positions_are_close_to_the_truth(template_run):
    """Positions within 0.02 sqrt(area) of the truth on average (the bound of the template
    maps' own tests), fields within a third of their spread: a field this sharp changes
    that much when the map slides by about one vertex, as the skull vault does here (near a
    sphere, it slides under the rigid start and ZoomOut alike: measured at k = 100, S02-S04
    against S01, mean errors 3.9, 2.5 and 5.5 mm on the skulls, 1.8, 0.6 and 0.5 mm on the
    faces; the worst skull row here is at 0.27 of the spread)."""
    manifest = template_run.manifest
    for m in ("skull", "face"):
        fields, verts = _direct_fields(manifest, m)
        got = template_run.templates[m]["fields"]["hwks"]
        rel = np.sqrt(((got - fields) ** 2).mean(axis=1)) / fields.std()
        assert rel.max() < 1 / 3, (m, rel)
        # the template's own row is its field (its map is the identity; the spectra here are
        # solved without the study's thread policy, hence the last-bit tolerance)
        row_t = manifest.labels.index(template_run.params["template"][m]["row"])
        np.testing.assert_allclose(got[row_t], fields[row_t], rtol=1e-12, atol=0)
        template = template_run.templates[m]["template"]
        pos = template_run.templates[m]["positions"]
        for row, v in zip(pos, verts):
            err = np.linalg.norm(row - _kabsch_onto(v, template.vertices), axis=1)
            assert err.mean() < 0.02 * np.sqrt(template.area), (m, err.mean())


def test_matrix_is_close_to_the_identity_study(template_run, identity_run):
    for m in ("skull", "face"):
        a = _off_diagonal(template_run.matrices[m].to_numpy())
        b = _off_diagonal(identity_run.matrices[m].to_numpy())
        assert spearmanr(a, b).statistic > 0.9, m
        da, db = 1 / a - 1, 1 / b - 1     # D from D_cosine = 1 / (1 + D)
        # a third: the skull maps slide about one vertex (see the test above); measured 0.30
        assert np.abs(da - db).mean() < db.mean() / 3, m


def test_resume_from_the_cache_writes_the_same_bytes(cohort, cache, template_run, tmp_path):
    again = study(cohort, tmp_path / "out", cache=cache)
    for m in ("skull", "face"):
        assert again.cache[m]["pairs_computed"] == 0
        assert again.params["template"][m]["template_maps_from_cache"] >= 1
    for name in OUTPUTS:
        assert (tmp_path / "out" / name).read_bytes() == (template_run.out / name).read_bytes()


def test_dask_processes_give_the_serial_bits(cohort, template_run, tmp_path):
    res = study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"),
                scheduler="processes", workers=2)
    for name in OUTPUTS:
        assert (tmp_path / "out" / name).read_bytes() == (template_run.out / name).read_bytes()
    assert res.cache["face"]["pairs_computed"] == template_run.cache["face"]["pairs_computed"]


@pytest.mark.parametrize("kw, message", [
    ({"template": "auto", "correspondence": "zoomout"}, "correspondence='template'"),
    ({"refine": 2, "correspondence": "identity"}, "correspondence='template'"),
    ({"template": "no/such/mesh.ply"}, "no/such/mesh.ply"),
    ({"refine": -1}, "refine must be"),
    ({"refine": 1.5}, "refine must be"),
    # the subject maps' ZoomOut needs 100 eigenpairs (it failed inside the first map task)
    ({"k": 50, "descriptor": "hks"}, "needs 100 eigenpairs, -k is 50"),
    ({"k": 50, "descriptor": "hks", "distance": "template"}, "needs 100 eigenpairs"),
])
def test_bad_template_options_are_refused_before_any_work(cohort, tmp_path, kw, message):
    with pytest.raises(HwksError, match=message.replace("(", r"\(")):
        study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), **kw)
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


def test_study_verb_refuses_a_negative_refine_in_one_line(cohort, tmp_path, capsys):
    from hwks_lab.cli import main

    rc = main(["study", str(cohort), "--out", str(tmp_path / "out"), "--cache",
               str(tmp_path / "c"), "--correspondence", "template", "--refine", "-1"])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and "refine must be" in err and len(err.splitlines()) == 1


@pytest.fixture(scope="module")
def faces_only(tmp_path_factory):
    from hwks_lab.manifest import write_manifest
    from hwks_lab.cohorts.samples import write_samples

    root = tmp_path_factory.mktemp("faces")
    write_samples(root / "s", subjects=3, expression_subjects=0)
    rows = [{"subject": f"S0{i}", "face": f"s/faces/S0{i}.ply"} for i in (1, 2, 3)]
    return write_manifest(root / "manifest.csv", rows)


def _positions_near_truth(res, manifest):
    template = res.templates["face"]["template"]
    _, verts = _direct_fields(manifest, "face")
    for row, v in zip(res.templates["face"]["positions"], verts):
        err = np.linalg.norm(row - _kabsch_onto(v, template.vertices), axis=1)
        assert err.mean() < 0.02 * np.sqrt(template.area)
    return template, verts


def test_given_template_mesh(faces_only, tmp_path):
    manifest = read_manifest(faces_only)
    path = manifest.meshes["face"][1]
    res = study(faces_only, tmp_path / "out", cache=ArrayCache(tmp_path / "c"),
                template=str(path))
    assert res.params["template"]["face"]["kind"] == "given"
    template, verts = _positions_near_truth(res, manifest)
    np.testing.assert_array_equal(template.vertices, verts[1])


def test_mean_template_is_the_mean_shape_in_the_medoid_topology(faces_only, tmp_path):
    manifest = read_manifest(faces_only)
    res = study(faces_only, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), template="mean")
    info = res.params["template"]["face"]
    assert info["kind"] == "mean"
    template, verts = _positions_near_truth(res, manifest)
    medoid = verts[manifest.labels.index(info["row"])]
    truth = np.mean([_kabsch_onto(v, medoid) for v in verts], axis=0)   # shared topology
    err = np.linalg.norm(template.vertices - truth, axis=1)
    assert err.mean() < 0.02 * np.sqrt(template.area)
    assert not any(np.array_equal(template.vertices, v) for v in verts)


def test_one_template_mesh_for_two_modalities_is_refused(cohort, tmp_path):
    path = read_manifest(cohort).meshes["face"][0]
    with pytest.raises(HwksError, match="one per modality"):
        study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), template=str(path))
    with pytest.raises(HwksError, match="not among"):
        study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"),
              template=f"head={path}")


# ---------------------------------------------------------------------------------------
# template maps that look wrong are named (never silently used)
# ---------------------------------------------------------------------------------------
def test_map_residual_is_zero_for_a_similar_copy_and_large_for_a_scrambled_map():
    from scipy.spatial.transform import Rotation

    from hwks_lab.correspondence.template import TemplateMap, aligned_positions, map_residual
    from hwks_lab.mesh import Mesh
    from hwks_lab.mesh.shapes import icosphere

    sphere = icosphere(3)
    v, f = sphere.vertices, sphere.faces
    template = Mesh(v * np.array([1.0, 1.3, 0.8]), f)
    rot = Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix()
    copy = Mesh(2.7 * template.vertices @ rot.T + [5.0, -2.0, 1.0], f)   # scaled, turned, moved
    n = len(v)
    right = TemplateMap(np.arange(n), np.arange(n))
    assert map_residual(aligned_positions(copy, template, right), template) < 1e-10
    rolled = np.roll(np.arange(n), n // 3)   # every template vertex matched to another point
    wrong = TemplateMap(np.argsort(rolled), rolled)
    assert map_residual(aligned_positions(copy, template, wrong), template) > 0.3


def test_suspect_maps_rule():
    from hwks_lab.correspondence.template import SUSPECT_FACTOR, suspect_maps

    r = np.array([0.0, 0.05, 0.06, 0.04, 0.06 * SUSPECT_FACTOR * 1.01, 0.07])   # median 0.06
    assert suspect_maps(r).tolist() == [4]
    assert suspect_maps(np.array([0.0, 0.05, 0.9])).tolist() == []   # too few to judge
    assert suspect_maps(np.array([0.0, 0.05, 0.06, 0.04])).tolist() == []


def test_a_wrong_template_map_is_named_in_a_warning_and_in_study_json(
        cohort, cache, template_run, tmp_path, monkeypatch):
    import json

    assert all(template_run.params["template"][m]["suspect_maps"] == [] for m in ("skull", "face"))
    prepare = tm.TemplateMaps.prepare_mesh
    from hwks_lab.correspondence.template import TemplateMap

    spoiled = read_manifest(cohort).meshes["face"][2].resolve()   # the third row's face

    def spoil(self, md, cache_, **kw):
        out = prepare(self, md, cache_, **kw)
        if md.key != self.template_key and Path(out.mesh.source).resolve() == spoiled:
            rolled = np.roll(out.tmap.p2p_ts, len(out.tmap.p2p_ts) // 3)
            out.tmap = TemplateMap(out.tmap.p2p_st, rolled, dict(out.tmap.info))
        return out

    monkeypatch.setattr(tm.TemplateMaps, "prepare_mesh", spoil)
    with pytest.warns(UserWarning, match=r"face: the template maps of 1 file\(s\)") as rec:
        res = study(cohort, tmp_path / "out", cache=cache, distance="template")
    suspects = json.loads((tmp_path / "out" / "study.json").read_text())[
        "params"]["template"]["face"]["suspect_maps"]
    label = read_manifest(cohort).labels[2]
    assert [s["row"] for s in suspects] == [label]
    named = [str(w.message) for w in rec if "template maps of" in str(w.message)]
    assert suspects[0]["ratio"] > 3 and len(named) == 1 and label in named[0]
    assert res.params["template"]["skull"]["suspect_maps"] == []
    html = (tmp_path / "out" / "index.html").read_text()
    assert "Template maps that look wrong" in html and label in html
    assert label in res.summary() and "looks wrong" in res.summary()
    assert "look wrong" not in (template_run.out / "index.html").read_text()


# ---------------------------------------------------------------------------------------
# the cohort step (issue 28): a wrong map redone, or left out, never silently used
# ---------------------------------------------------------------------------------------
def _spoil_own_face_map(monkeypatch, cohort_manifest, row=2):
    """Scramble the ``row``-th face's own template map (what ZoomOut gave it), so that only
    the cohort step can find and redo it; returns that row's label."""
    from hwks_lab.correspondence.template import TemplateMap

    prepare = tm.TemplateMaps.prepare_mesh
    spoiled = read_manifest(cohort_manifest).meshes["face"][row].resolve()

    def spoil(self, md, cache_, cohort=True):
        out = prepare(self, md, cache_, cohort=cohort)
        own = not cohort or self.cohort is None   # the subject's own map, not the cohort's
        if own and md.key != self.template_key and \
                Path(out.mesh.source).resolve() == spoiled:
            rolled = np.roll(out.tmap.p2p_ts, len(out.tmap.p2p_ts) // 3)
            out.tmap = TemplateMap(out.tmap.p2p_st, rolled, dict(out.tmap.info))
        return out

    monkeypatch.setattr(tm.TemplateMaps, "prepare_mesh", spoil)
    return read_manifest(cohort_manifest).labels[row]


def _row_error(res, label, modality="face"):
    """Mean distance of a row's matched template points from the truth (shared topology),
    over sqrt(template area)."""
    manifest = res.manifest
    template = res.templates[modality]["template"]
    i = manifest.labels.index(label)
    v = opts_load(manifest.meshes[modality][i])
    err = np.linalg.norm(res.templates[modality]["positions"][i]
                         - _kabsch_onto(v, template.vertices), axis=1)
    return err.mean() / np.sqrt(template.area)


def opts_load(path):
    from hwks_lab.studies.tasks import study_options

    return study_options(K).mesh.load(path).vertices


def test_the_cohort_finds_and_redoes_a_wrong_map_that_its_pair_checks_would_use(
        cohort, cache, template_run, tmp_path, monkeypatch):
    import json

    # the unspoiled study: every map is within the cohort's range, none redone
    for m in ("skull", "face"):
        c = template_run.params["template"][m]["cohort_maps"]
        assert c["mode"] == "repair" and c["repaired"] == [] and c["still_suspect"] == []
        assert {s["status"] for s in c["subjects"]} == {"ok"}
    label = _spoil_own_face_map(monkeypatch, cohort)
    plain = study(cohort, cache=cache, distance="template", cohort="none")
    assert _row_error(plain, label) > 0.1          # the spoiled map, used as it is
    res = study(cohort, tmp_path / "out", cache=cache, distance="template")
    c = json.loads((tmp_path / "out" / "study.json").read_text())["params"]["template"][
        "face"]["cohort_maps"]
    assert c["repaired"] == [label] and c["still_suspect"] == [] and c["suspect_before"] == [label]
    entry = next(s for s in c["subjects"] if s["row"] == label)
    assert entry["status"] == "repaired"
    assert entry["misfit_before"] > c["factor"] * c["median_misfit_before"]
    assert entry["misfit_after"] <= c["factor"] * c["median_misfit_after"]
    # the truth: the redone map is as near the true map as the others' (the bound of the
    # maps' own tests), and the other rows are untouched by the repair
    assert _row_error(res, label) < 0.02
    for other in res.manifest.labels:
        if other != label:
            i = res.manifest.labels.index(other)
            np.testing.assert_array_equal(res.templates["face"]["positions"][i],
                                          plain.templates["face"]["positions"][i])
    html = (tmp_path / "out" / "index.html").read_text()
    assert "Template map quality" in html and "repaired" in html
    assert "redone by the cohort step" in res.summary() and label in res.summary()


def test_a_map_the_repair_cannot_mend_stays_suspect_or_leaves_the_study(
        cohort, cache, tmp_path, monkeypatch):
    from hwks_lab.correspondence import map_repair

    label = _spoil_own_face_map(monkeypatch, cohort)
    monkeypatch.setattr(map_repair, "redo_map", lambda v, area, mean, mean_area, tmap, *a, **k:
                        tmap)   # a redo that gives the wrong map back
    kept = study(cohort, cache=cache, distance="template")
    c = kept.params["template"]["face"]["cohort_maps"]
    assert c["still_suspect"] == [label] and c["repaired"] == []
    assert label in kept.matrices["face"].index
    assert "still suspect" in kept.summary()
    left = study(cohort, tmp_path / "out", cache=cache, distance="template",
                 leave_out_suspect=True)
    assert label not in left.matrices["face"].index and label not in left.matrices["skull"].index
    (s,) = left.skipped
    assert s["subject"] == read_manifest(cohort).subjects[2] and "still suspect" in s["reason"]
    # the rows that stay compare as they did: the same distances, without the bad row
    for m in ("skull", "face"):
        rows = list(left.matrices[m].index)
        np.testing.assert_allclose(left.matrices[m].to_numpy(),
                                   kept.matrices[m].loc[rows, rows].to_numpy(), rtol=0,
                                   atol=1e-12)
    assert "Rows left out (1)" in (tmp_path / "out" / "index.html").read_text()
    csv_rows = (tmp_path / "out" / "skipped.csv").read_text().splitlines()
    assert len(csv_rows) == 2 and "still suspect" in csv_rows[1]
    assert "left out" in left.summary()


@pytest.mark.parametrize("mode", ["zoomout", "smoother"])
def test_pair_maps_per_modality_and_nearer_the_truth(cohort, cache, template_run,
                                                     identity_run, tmp_path, mode):
    run = study(cohort, tmp_path / "out", cache=cache, pair_maps=f"face={mode}")
    t = run.params["template"]
    assert (t["face"]["pair_maps"], t["skull"]["pair_maps"]) == (mode, "composed")
    assert t["face"]["refine"] == (0 if mode == "zoomout" else 1) and t["skull"]["refine"] == 1
    # per modality: the skulls' pairs are the default study's, bit for bit
    np.testing.assert_array_equal(run.matrices["skull"].to_numpy(),
                                  template_run.matrices["skull"].to_numpy())
    # the faces' pair maps are other maps (a cache key of their own) and nearer the truth:
    # mean abs(dD) against the identity study measured 0.0059 (zoomout) and 0.0060 (smoother)
    # against 0.0063 composed
    truth = 1 / _off_diagonal(identity_run.matrices["face"].to_numpy()) - 1

    def off(res):
        return np.abs(1 / _off_diagonal(res.matrices["face"].to_numpy()) - 1 - truth).mean()

    assert run.cache["face"]["pairs_computed"] > 0
    assert off(run) < off(template_run), (off(run), off(template_run))


@pytest.mark.parametrize("kw, message", [
    ({"pair_maps": "direct"}, "pair_maps must be one of composed, zoomout"),
    ({"pair_maps": "face=zoomout,face=composed"}, "face given twice"),
    ({"pair_maps": "brain=zoomout"}, "brain not among the manifest's modalities"),
    ({"pair_maps": "zoomout", "refine": 2}, "leave refine out"),
    ({"pair_maps": "skull=zoomout,face=zoomout", "refine": 2}, "leave refine out"),
    ({"pair_maps": "zoomout", "distance": "template"}, "leave pair_maps out"),
    ({"pair_maps": "zoomout", "correspondence": "zoomout"}, "correspondence='template'"),
])
def test_bad_pair_maps_options_are_refused_before_any_work(cohort, tmp_path, kw, message):
    with pytest.raises(HwksError, match=message):
        study(cohort, tmp_path / "out", cache=tmp_path / "c", **kw)
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


@pytest.mark.parametrize("kw, message", [
    ({"cohort": "always"}, "cohort must be one of repair, consistent, none"),
    ({"cohort": "none", "leave_out_suspect": True}, "needs cohort 'repair' or 'consistent'"),
    ({"correspondence": "zoomout", "cohort": "repair"}, "act on a template study"),
    ({"correspondence": "zoomout", "leave_out_suspect": True}, "act on a template study"),
    ({"leave_out_suspect": "yes"}, "must be True or False"),
    ({"cohort": "skull=consistent,face"}, "each part must be MODALITY=MODE"),
    ({"cohort": "skull=repair,skull=none"}, "skull given twice"),
    ({"cohort": "skull=sometimes"}, "cohort must be one of"),
    ({"cohort": "brain=repair"}, "brain not among the manifest's modalities"),
    ({"cohort": {"skull": "none", "face": "none"}, "leave_out_suspect": True},
     "needs cohort 'repair' or 'consistent'"),
    ({"leave_out_poorly_fitted": True}, "give cohort 'consistent'"),
    ({"cohort": "skull=repair,face=none", "leave_out_poorly_fitted": True},
     "give cohort 'consistent'"),
    ({"correspondence": "zoomout", "leave_out_poorly_fitted": True}, "act on a template study"),
    ({"cohort": "consistent", "leave_out_poorly_fitted": 1}, "must be True or False"),
])
def test_bad_cohort_options_are_refused_before_any_work(cohort, tmp_path, kw, message):
    with pytest.raises(HwksError, match=message):
        study(cohort, tmp_path / "out", cache=tmp_path / "c", **kw)
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


def test_leaving_out_poorly_fitted_rows_needs_consistent_maps_on_the_command_line(
        cohort, tmp_path, capsys):
    from hwks_lab.cli import main

    rc = main(["study", str(cohort), "--correspondence", "template", "--cohort-maps",
               "skull=repair", "--leave-out-poorly-fitted", "--out", str(tmp_path / "out"),
               "--cache", str(tmp_path / "c"), "--scheduler", "serial", "-k", str(K),
               "--no-progress"])
    err = capsys.readouterr().err
    assert rc != 0 and "leave_out_poorly_fitted" in err and "give cohort 'consistent'" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "c").exists()


def test_consistent_maps_of_too_few_files_are_refused_before_any_task(cohort, tmp_path, capsys):
    from hwks_lab.cli import main

    rc = main(["study", str(cohort), "--correspondence", "template", "--cohort-maps",
               "consistent", "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "c"),
               "--scheduler", "serial", "-k", str(K), "--no-progress"])
    err = capsys.readouterr().err
    assert rc != 0 and "needs at least 8 distinct skull files" in err
    assert not (tmp_path / "c" / "spectra").exists()


def test_the_cohort_step_per_modality(cohort, cache):
    """``skull=none``: the skull maps are each subject's own, the faces still repaired."""
    res = study(cohort, cache=cache, distance="template", cohort="skull=none")
    assert "cohort_maps" not in res.params["template"]["skull"]
    assert res.params["template"]["face"]["cohort_maps"]["mode"] == "repair"


@pytest.fixture(scope="module")
def skulls8(tmp_path_factory):
    from hwks_lab.cohorts.samples import write_samples
    from hwks_lab.manifest import write_manifest

    root = tmp_path_factory.mktemp("skulls8")
    write_samples(root / "s", subjects=8, expression_subjects=0)
    rows = [{"subject": f"S0{i}", "skull": f"s/skulls/S0{i}.ply"} for i in range(1, 9)]
    return write_manifest(root / "manifest.csv", rows)


def test_consistent_maps_use_refined_maps_by_the_cohorts_guard(skulls8, tmp_path):
    """The guard of the consistent mode, from what the study wrote: where the cohort's median
    leak ratio (refined / own) is within the bound, a refined map is used up to the
    tolerance times its own map's leak, otherwise only where it is not above it; a kept
    subject's positions are exactly those of the study without the step, a used refined
    map's differ."""
    cache = ArrayCache(tmp_path / "cache")
    own = study(skulls8, cache=cache, distance="template", cohort="none")
    res = study(skulls8, tmp_path / "out", cache=cache, distance="template",
                cohort="consistent")
    c = res.params["template"]["skull"]["cohort_maps"]
    labels = res.manifest.labels
    statuses = {s["row"]: s for s in c["subjects"]}
    assert c["mode"] == "consistent" and c["refined"] + len(c["kept"]) == 7   # all but T
    judged = [s for s in statuses.values() if s["status"] in ("refined", "kept")]
    ratio = np.median([s["leak_refined"] / s["leak_own"] for s in judged])
    assert c["guard"]["median_leak_ratio"] == pytest.approx(ratio)
    tol = c["guard"]["tolerance"]
    assert tol == (map_guard.LEAK_TOLERANCE if ratio <= c["guard"]["bound"] else 1.0)
    for label, s in statuses.items():
        i = labels.index(label)
        a, b = res.templates["skull"]["positions"][i], own.templates["skull"]["positions"][i]
        if s["status"] == "kept":
            assert s["leak_refined"] > tol * s["leak_own"]
            np.testing.assert_array_equal(a, b)
        elif s["status"] == "refined":
            assert s["leak_refined"] <= tol * s["leak_own"]
            assert not np.array_equal(a, b)
    assert set(c["poorly_fitted"]) <= set(c["searched_again"]) <= set(statuses)
    assert "Template map quality" in (tmp_path / "out" / "index.html").read_text()


def test_a_subject_the_shape_model_cannot_fit_is_reported_poorly_fitted(skulls8, tmp_path):
    """A ball in a skull's place in a consistent study of 8: ``study.json`` lists it as
    searched again and poorly fitted, and the report's warnings and its map-quality table
    name it."""
    from hwks_lab.manifest import write_manifest
    from hwks_lab.mesh import load_mesh, write_ply

    root = Path(skulls8).parent
    rows = [{"subject": f"S0{i}", "skull": str(root / f"s/skulls/S0{i}.ply")} for i in range(1, 9)]
    m = load_mesh(rows[4]["skull"])
    write_ply(tmp_path / "ball.ply", flattened_ball(m.vertices), m.faces)
    rows[4]["skull"] = str(tmp_path / "ball.ply")
    manifest = write_manifest(tmp_path / "manifest.csv", rows)
    res = study(manifest, tmp_path / "out", cache=ArrayCache(tmp_path / "c"),
                distance="template", cohort="consistent")
    c = res.params["template"]["skull"]["cohort_maps"]
    ball = rows[4]["subject"]
    assert ball in c["searched_again"] and ball in c["poorly_fitted"]
    html = (tmp_path / "out" / "index.html").read_text()
    assert f"still fits worst after a second search (over {c['second_factor']:g}x" in html
    assert f"<td>{ball}</td>" in html and "poorly fitted</td>" in html
    # by option, the poorly fitted rows leave the study; the rows that stay compare as they did
    left = study(manifest, tmp_path / "left", cache=ArrayCache(tmp_path / "c"),
                 distance="template", cohort="consistent", leave_out_poorly_fitted=True)
    assert {s["subject"] for s in left.skipped} == set(c["poorly_fitted"])
    assert all("poorly fitted" in s["reason"] for s in left.skipped)
    rows = list(left.matrices["skull"].index)
    assert ball not in rows and len(rows) == 8 - len(c["poorly_fitted"])
    np.testing.assert_allclose(left.matrices["skull"].to_numpy(),
                               res.matrices["skull"].loc[rows, rows].to_numpy(), rtol=0,
                               atol=1e-12)
    assert f"Rows left out ({len(left.skipped)})" in (tmp_path / "left" / "index.html").read_text()


def test_a_cohort_of_rougher_refined_maps_keeps_the_smoother_map_of_each(skulls8, tmp_path,
                                                                        monkeypatch):
    """The guard's other branch in a study: with the bound below every ratio, each refined
    map rougher than its own map is kept as the own map, exactly the study's without the
    step, and the others are used."""
    from hwks_lab.studies import cohort_maps

    monkeypatch.setattr(cohort_maps, "COHORT_LEAK_RATIO", 0.0)
    cache = ArrayCache(tmp_path / "cache")
    own = study(skulls8, cache=cache, distance="template", cohort="none")
    res = study(skulls8, cache=cache, distance="template", cohort="consistent")
    c = res.params["template"]["skull"]["cohort_maps"]
    assert c["guard"]["rule"] == "the smoother map of each subject"
    labels = res.manifest.labels
    kept = 0
    for s in c["subjects"]:
        if s["status"] not in ("refined", "kept"):
            continue
        i = labels.index(s["row"])
        a, b = res.templates["skull"]["positions"][i], own.templates["skull"]["positions"][i]
        assert (s["status"] == "kept") == (s["leak_refined"] > s["leak_own"])
        assert np.array_equal(a, b) == (s["status"] == "kept")
        kept += s["status"] == "kept"
    assert 0 < kept < 7


@pytest.mark.parametrize("kw", [{"cohort": "consistent", "block": 2}, {"template": "mean"}],
                         ids=["consistent-2-row-tiles", "mean-template"])
def test_a_template_study_solves_each_mesh_once_at_its_k(skulls8, tmp_path, monkeypatch, kw):
    """One spectrum per mesh, shared by the template choice (shape-DNA), the subject maps
    (k 100), the cohort step, the fields and every tile that reads the mesh again: as many
    solves as distinct meshes (the mean template is one more mesh), each at the study's k,
    and none when the study runs again on its cache."""
    from hwks_lab import spectral

    solves = []
    solve = spectral.eigenpairs
    monkeypatch.setattr(spectral, "eigenpairs",
                        lambda W, M, k, **o: solves.append((W.shape[0], k)) or solve(W, M, k, **o))
    k = 120  # above the subject maps' 100: a second, smaller spectrum would show
    res = study(skulls8, cache=ArrayCache(tmp_path / "c"), k=k, **kw)
    assert res.cache["skull"]["tile_meshes_read"] >= 8
    assert len(solves) == 8 + (kw.get("template") == "mean")
    assert {kk for _, kk in solves} == {k}
    solves.clear()
    study(skulls8, tmp_path / "again", cache=ArrayCache(tmp_path / "c"), k=k, **kw)
    assert solves == []


def test_cohort_maps_are_finished_once_whatever_reads_them(skulls8, tmp_path, monkeypatch):
    """The redone and refined maps are finished (ZoomOut steps, the guard) once per study, in
    the cohort step: the field tasks and every pair tile read them finished. Tiles of 2 rows
    read each file in up to 4 tiles; the matrix is that of one tile for all pairs."""
    from hwks_lab.studies import cohort_maps

    calls = []
    polish = cohort_maps.cm.polish
    monkeypatch.setattr(cohort_maps.cm, "polish",
                        lambda *a, **k: calls.append(1) or polish(*a, **k))
    res = study(skulls8, cache=ArrayCache(tmp_path / "c1"), cohort="consistent", block=2)
    c = res.params["template"]["skull"]["cohort_maps"]
    assert res.cache["skull"]["tile_meshes_read"] > 8          # files read again by the tiles
    assert len(calls) == c["refined"] + len(c["kept"]) == 7       # every subject but T, once
    one = study(skulls8, cache=ArrayCache(tmp_path / "c2"), cohort="consistent", block=8)
    np.testing.assert_array_equal(res.matrices["skull"].to_numpy(),
                                  one.matrices["skull"].to_numpy())
