"""Every option checked before any work, and rows that fail left out (--on-error skip).

Each refusal is checked to come before any planning (the planner is made to fail loudly)
and to leave no output folder behind.
"""

from __future__ import annotations

import socket

import numpy as np
import pytest

from hwks_lab.cache import ArrayCache
from hwks_lab.errors import HwksError

from test_safety import _cli, _no_work
from test_study import make_cohort, study


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("cohort")
    return make_cohort(root, n=4, modalities=("face",))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


BAD_STUDY = [
    ({"scheduler": "nosuch"}, "unknown scheduler 'nosuch'"),
    ({"scheduler": "tcp://nohost"}, "not a Dask scheduler address"),
    ({"resamples": 0}, "--resamples must be an integer from 1 to 100000, got 0"),
    ({"resamples": -5}, "--resamples must be an integer from 1 to 100000, got -5"),
    ({"resamples": 9.5}, "--resamples must be an integer from 1 to 100000, got 9.5"),
    ({"permutations": 0}, "--permutations must be an integer from 1 to 100000"),
    ({"seed": -1}, "--seed must be an integer >= 0"),
    ({"top": 0}, "--top must be a positive integer"),
    ({"on_error": "ignore"}, "--on-error must be one of stop, skip"),
]


@pytest.mark.parametrize("kw,message", BAD_STUDY)
def test_a_bad_study_option_is_refused_before_any_work(cohort, tmp_path, monkeypatch, kw,
                                                       message):
    cache = ArrayCache(tmp_path / "c")
    study(cohort, None, cache=cache)  # the cache now holds every pair
    _no_work(monkeypatch)
    out = tmp_path / "out"
    with pytest.raises(HwksError, match=message.replace("(", r"\(").replace(".", r"\.")):
        study(cohort, out, cache=cache, **kw)
    assert not out.exists()


def test_an_unreachable_scheduler_is_refused_even_when_the_cache_holds_everything(
        cohort, tmp_path, monkeypatch):
    cache = ArrayCache(tmp_path / "c")
    study(cohort, None, cache=cache)
    _no_work(monkeypatch)
    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(HwksError, match="cannot reach the Dask scheduler"):
        study(cohort, tmp_path / "out", cache=cache, scheduler=address)
    assert not (tmp_path / "out").exists()


def test_a_setting_that_needs_more_eigenpairs_than_k_is_refused(cohort, tmp_path, monkeypatch):
    from hwks_lab import descriptors

    _no_work(monkeypatch)
    gps = descriptors.get("gps", n_eigen=25)
    with pytest.raises(HwksError, match=r"GPS\(n_eigen=25\) needs 26 eigenpairs, -k is 20"):
        study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), descriptor=gps, k=20)
    from hwks_lab.correspondence import get

    with pytest.raises(HwksError, match="needs 40 eigenpairs, -k is 20"):
        study(cohort, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), k=20,
              correspondence=get("zoomout", k_init=10, k_final=40))
    assert not (tmp_path / "out").exists()


def test_gps_is_never_cut_silently_to_the_spectrum():
    from hwks_lab import descriptors
    from hwks_lab.mesh.shapes import icosphere
    from hwks_lab.spectral import compute_spectrum

    spec = compute_spectrum(icosphere(2), 10, cache=False)
    assert descriptors.get("gps", n_eigen=9).compute(spec).shape[1] == 9
    with pytest.raises(ValueError, match="n_eigen=12 needs 12 non-zero eigenpairs, the "
                                         "spectrum has 9"):
        descriptors.get("gps", n_eigen=12).compute(spec)


def test_the_cli_refuses_bad_values_with_one_line_and_no_folder(cohort, tmp_path):
    mesh = cohort.parent / "face_0.ply"
    cases = [
        ("study", cohort, "--out", tmp_path / "o", "--scheduler", "nosuch"),
        ("study", cohort, "--out", tmp_path / "o", "--resamples", 0),
        ("study", cohort, "--out", tmp_path / "o", "--on-error", "skip", "--top", -1),
        ("tune", cohort, "--out", tmp_path / "o", "--folds", 0),
        ("tune", cohort, "--out", tmp_path / "o", "--folds", 9),
        ("tune", cohort, "--out", tmp_path / "o", "--grid", "[]"),
        ("tune", cohort, "--out", tmp_path / "o", "--grid", "[1]"),
        ("tune", cohort, "--out", tmp_path / "o", "--grid", '[{"nosuch": 1}]'),
        ("tune", cohort, "--out", tmp_path / "o", "--grid", "nojson"),
        ("describe", mesh, "--descriptor", "gps", "--param", "n_eigen=500", "-k", 50),
    ]
    for args in cases:
        r = _cli(*args)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("hwks-lab: error: "), (args, r.stderr)
        assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------
# tune
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw,message", [
    ({"folds": 0}, "--folds must be an integer from 2 to 4, got 0"),
    ({"folds": 5}, "--folds must be an integer from 2 to 4, got 5"),
    ({"grid": []}, "--grid is empty"),
    ({"grid": [{"H": 500}]}, r"--grid entry 1 \{'H': 500\}: hwks: H must be"),
    ({"grid": [{"H": 60, "L": 10}, "x"]}, "--grid entry 2 must be an object"),
    ({"criterion": "best"}, "--criterion must be one of"),
    ({"scheduler": "nosuch"}, "unknown scheduler"),
])
def test_tune_refuses_bad_options_before_any_work(cohort, monkeypatch, kw, message):
    import hwks_lab.studies.engine as engine
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.tuning import tune

    def boom(*a, **k):
        raise AssertionError("work started before the refusal")

    monkeypatch.setattr(engine, "prepare_modality", boom)
    with pytest.raises(HwksError, match=message):
        tune(cohort, "hwks", "face", **options_from_keywords(
            ("grid", "criterion", "folds", "seed"), **kw))


def test_a_fold_without_a_query_is_not_scored_and_never_becomes_zero():
    from hwks_lab.tuning import cross_validate

    # A and B have two rows each, C one: the fold holding out C has no query
    subjects = ["A", "A", "B", "B", "C"]
    S = np.eye(5)
    S[0, 1] = S[1, 0] = 0.9      # A's rows find each other
    S[2, 4] = S[4, 2] = 0.9      # B's first row finds C, not B
    S[2, 3] = S[3, 2] = 0.5
    S[3, 0] = S[0, 3] = 0.8      # B's second row finds A (0.8 > 0.5)
    cv = cross_validate({"{}": S}, subjects, "top1", folds=3, seed=0)
    by_test = {tuple(r["test_subjects"]): r["test_score"] for r in cv["folds"]}
    assert np.isnan(by_test[("C",)])
    assert by_test[("A",)] == 1.0 and by_test[("B",)] == 0.0
    assert cv["scored_folds"] == 2 and cv["cv_score"] == 0.5
    # no fold with a query: undefined, not 0
    from hwks_lab.tuning import _fold_mean

    out = _fold_mean([np.nan, np.nan])
    assert np.isnan(out["cv_score"]) and out["scored_folds"] == 0


# ---------------------------------------------------------------------------------------
# --on-error
# ---------------------------------------------------------------------------------------
def _with_broken_row(cohort, tmp_path):
    import shutil

    root = cohort.parent
    data = (root / "face_3.ply").read_bytes()
    (root / "broken face.ply").write_bytes(data[: len(data) // 2])
    lines = cohort.read_text().rstrip("\n").splitlines()  # subject,group,face
    lines.insert(3, "SX,F,broken face.ply")
    m = root / "with_broken.csv"
    m.write_text("\n".join(lines) + "\n")
    shutil.rmtree(tmp_path / "out", ignore_errors=True)
    return m


def test_on_error_stop_names_the_line_subject_and_file(cohort, tmp_path):
    m = _with_broken_row(cohort, tmp_path)
    with pytest.raises(HwksError, match=r"with_broken.csv, line 4 \(subject SX, face mesh "
                                        r".*broken face.ply\)"):
        study(m, tmp_path / "out", cache=ArrayCache(tmp_path / "c"))


def test_on_error_skip_leaves_the_row_out_and_lists_it(cohort, tmp_path):
    import csv

    m = _with_broken_row(cohort, tmp_path)
    cache = ArrayCache(tmp_path / "c")
    res = study(m, tmp_path / "out", cache=cache, on_error="skip")
    ref = study(cohort, None, cache=cache)
    # the same matrix as the study without the row, bit for bit
    assert list(res.matrices["face"].index) == list(ref.matrices["face"].index)
    np.testing.assert_array_equal(res.matrices["face"].to_numpy(), ref.matrices["face"].to_numpy())
    rows = list(csv.DictReader(open(tmp_path / "out" / "skipped.csv")))
    assert [(r["line"], r["subject"], r["modality"]) for r in rows] == [("4", "SX", "face")]
    assert rows[0]["file"].endswith("broken face.ply") and "truncated" in rows[0]["reason"]
    assert "skipped.csv" in res.files
    html = (tmp_path / "out" / "index.html").read_text()
    assert "Rows left out (1" in html and "broken face.ply" in html


def test_on_error_skip_still_needs_two_subjects(tmp_path):
    m = make_cohort(tmp_path, n=2, modalities=("face",))
    (tmp_path / "face_1.ply").write_bytes((tmp_path / "face_1.ply").read_bytes()[:500])
    with pytest.raises(HwksError, match="after leaving out 1 row"):
        study(m, tmp_path / "out", cache=ArrayCache(tmp_path / "c"), on_error="skip")
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------------------
# hostile manifests
# ---------------------------------------------------------------------------------------
def test_a_manifest_that_is_a_folder_is_named_as_such(tmp_path):
    from hwks_lab.manifest import ManifestError, read_manifest

    (tmp_path / "m.csv").mkdir()
    with pytest.raises(ManifestError, match="m.csv: is a folder, not a manifest"):
        read_manifest(tmp_path / "m.csv")


def test_two_subjects_with_the_same_mesh_file_are_warned_about(cohort, tmp_path):
    root = cohort.parent
    m = root / "same.csv"
    m.write_text("subject,face\nS00,face_0.ply\nS01,face_1.ply\nS09,face_0.ply\n")
    with pytest.warns(UserWarning, match=r"same.csv, line 4 \(subject S09, face mesh .*\) has "
                                         "the same face mesh .* as subject S00"):
        res = study(m, None, cache=ArrayCache(tmp_path / "c"))
    assert res.matrices["face"].loc["S00", "S09"] == 1.0


def test_morph_samples_and_describe_refuse_bad_values_before_writing(cohort, tmp_path):
    a, b = cohort.parent / "face_0.ply", cohort.parent / "face_1.ply"
    broken = tmp_path / "broken.ply"
    broken.write_bytes(a.read_bytes()[:300])
    o = tmp_path / "o"
    cases = [
        (("morph", a, b, "--out", o, "-k", 20, "--steps", 0), "--steps must be a positive"),
        (("morph", a, b, "--out", o, "-k", 20, "--methods", "nosuch"), "unknown descriptor"),
        (("morph", a, b, "--out", o, "-k", 20, "--correspondence", "nosuch"),
         "unknown correspondence"),
        (("morph", a, broken, "--out", o, "-k", 20), "broken.ply"),
        (("samples", "--out", o, "--subjects", 1), "--subjects must be an integer >= 2"),
        (("samples", "--out", o, "--seed", -1), "--seed must be an integer >= 0"),
        (("samples", "--out", o, "--subjects", 4, "--expression-subjects", 9),
         "--expression-subjects must be an integer from 0 to 4, got 9"),
        (("samples", "--out", o, "--expression-subjects", -3), "--expression-subjects"),
        (("describe", a, "-k", 20, "--column", 0, "--out", tmp_path / "x.ply"),
         "--column must be a positive integer, got 0"),
    ]
    for args, message in cases:
        r = _cli(*args)
        assert r.returncode == 2 and message in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert not o.exists() and not (tmp_path / "x.ply").exists(), args


@pytest.mark.parametrize("params,message", [
    ({"k_final": -1}, "zoomout: k_final must be an integer >= 2, got -1"),
    ({"k_final": 50.5}, "zoomout: k_final must be an integer >= 2"),
    ({"k_init": 60, "k_final": 50}, "zoomout: k_init must be an integer from 1 to 50, got 60"),
    ({"step": 0}, "zoomout: step must be a positive integer"),
    ({"n_samples": 0}, "zoomout: n_samples must be a positive integer"),
    ({"n_jobs": 0}, "zoomout: n_jobs must be a positive integer, got 0 \\(or -1\\)"),
    ({"alpha": float("nan")}, "zoomout: alpha must be a finite number"),
    ({"init": "random"}, "zoomout: init must be one of"),
    ({"search": "fast"}, "zoomout: search must be one of local, exact"),
])
def test_zoomout_parameters_are_checked_when_it_is_made(params, message):
    from hwks_lab import correspondence as corr

    with pytest.raises(HwksError, match=message):
        corr.get("zoomout", **params)


def test_similarity_refuses_a_bad_correspondence_parameter(cohort):
    a, b = cohort.parent / "face_0.ply", cohort.parent / "face_1.ply"
    r = _cli("similarity", a, b, "-k", 20, "--corr-param", "k_final=-1")
    assert r.returncode == 2 and "zoomout: k_final must be an integer >= 2, got -1" in r.stderr


def test_a_cache_that_is_a_file_is_refused_before_any_work(cohort, tmp_path, monkeypatch):
    (tmp_path / "afile").write_text("mine\n")
    _no_work(monkeypatch)
    with pytest.raises(HwksError, match="--cache .*afile: exists and is not a folder"):
        study(cohort, tmp_path / "out", cache=tmp_path / "afile")
    assert not (tmp_path / "out").exists() and (tmp_path / "afile").read_text() == "mine\n"
    r = _cli("describe", cohort.parent / "face_0.ply", "-k", 10, "--cache", tmp_path / "afile")
    assert r.returncode == 2 and "exists and is not a folder" in r.stderr, r.stderr
