"""The study runner: manifest checks, matrices, statistics, report and the ``study`` verb.

Cohorts are tiny (a few deformed icospheres sharing one topology, compared through the
identity correspondence, k = 30) so that the file runs in seconds.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hwks_lab.cache import ArrayCache
from hwks_lab.errors import HwksError
from hwks_lab.mesh import write_ply
from hwks_lab.mesh.shapes import icosphere
from hwks_lab.stats import mantel as stats
from hwks_lab.manifest import ManifestError, read_manifest, write_manifest

K = 30


def _shape(directions, c):
    d = directions
    r = (1 + 0.15 * c[0] * d[:, 0] ** 2 + 0.15 * c[1] * d[:, 1] ** 2 + 0.1 * c[2] * d[:, 0] * d[:, 1]
         + 0.1 * c[3] * d[:, 2] ** 3 + 0.08 * c[4] * d[:, 1] * d[:, 2])
    return d * r[:, None]


def make_cohort(root, n=6, related=True, seed=0, expressions=(), modalities=("skull", "face")):
    """Radial shapes over one icosphere; a related face follows its skull's coefficients.

    ``expressions``: extra face rows (a small bulge) for the first subject.
    """
    rng = np.random.default_rng(seed)
    sphere = icosphere(2)
    d = sphere.vertices
    rows = []
    for i in range(n):
        c = rng.normal(size=5)
        c_face = c + 0.2 * rng.normal(size=5) if related else rng.normal(size=5)
        row = {"subject": f"S{i:02d}", "group": "FM"[i % 2]}
        if "skull" in modalities:
            write_ply(root / f"skull_{i}.ply", _shape(d, c), sphere.faces)
            row["skull"] = f"skull_{i}.ply"
        if "face" in modalities:
            write_ply(root / f"face_{i}.ply", 1.1 * _shape(d, c_face), sphere.faces)
            row["face"] = f"face_{i}.ply"
        rows.append(row)
        if i == 0:
            for j, e in enumerate(expressions):
                bulge = 1.1 * _shape(d, c_face) * (1 + 0.05 * (j + 1) * np.maximum(d[:, 2], 0))[:, None]
                write_ply(root / f"face_{i}_{e}.ply", bulge, sphere.faces)
                rows.append({**row, "face": f"face_{i}_{e}.ply", "expression": e})
    if expressions:
        rows[0]["expression"] = "neutral"
    return write_manifest(root / "manifest.csv", rows)


def study(manifest, out=None, **kw):
    from hwks_lab.studies.runner import run_study

    from hwks_lab.studies.options import options_from_keywords

    kw = {"k": K, "correspondence": "identity", "scheduler": "serial", "progress": False,
          "permutations": 999, "resamples": 199, **kw}
    own = ("descriptor", "presets", "weighted", "top", "force")  # run_study's own parameters
    return run_study(manifest, out, **options_from_keywords(own, **kw))


# ---------------------------------------------------------------------------------------
# manifest
# ---------------------------------------------------------------------------------------
def test_manifest_labels_and_expressions(tmp_path):
    m = read_manifest(make_cohort(tmp_path, n=3, expressions=("smile",)))
    assert m.labels == ["S00/neutral", "S00/smile", "S01", "S02"]
    assert m.modalities == ["skull", "face"]
    assert m.meshes["skull"][0] == m.meshes["skull"][1]  # one skull, two faces
    assert m.meshes["face"][0].is_absolute()


def test_manifest_with_only_faces_is_valid(tmp_path):
    m = read_manifest(make_cohort(tmp_path, n=2, modalities=("face",)))
    assert m.modalities == ["face"] and len(m) == 2


@pytest.mark.parametrize("text, message", [
    ("name,skull\nA,a.ply\n", "missing column 'subject'"),
    ("subject,group\nA,F\n", "needs a 'skull' or a 'face' column"),
    ("subject,face\nA,a.ply\nB,missing.ply\n", "line 3 (subject B): face mesh 'missing.ply' not found"),
    ("subject,face\nA,a.ply\nA,a.ply\n", "line 2: subject A appears in 2 rows (lines 2, 3)"),
    ("subject,face,expression\nA,a.ply,x\nA,a.ply,x\n", "line 3: duplicate row, subject A with expression x is already on line 2"),
    ("subject,face\nA,\n", "line 2 (subject A): empty 'face' path"),
])
def test_manifest_errors_name_file_and_line(tmp_path, text, message):
    (tmp_path / "a.ply").write_bytes(b"")
    p = tmp_path / "m.csv"
    p.write_text(text)
    with pytest.raises(ManifestError) as exc:
        read_manifest(p)
    assert str(p) in str(exc.value) and message in str(exc.value)


# ---------------------------------------------------------------------------------------
# matrices
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("cohort")
    return make_cohort(root, n=6, expressions=("smile",))


@pytest.fixture(scope="module")
def result(cohort, tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "out"
    return study(cohort, out, cache=ArrayCache(tmp_path_factory.mktemp("cache")))


def test_matrices_are_square_symmetric_with_unit_diagonal(result):
    labels = read_manifest(result.manifest.path).labels
    for m in ("skull", "face"):
        S = result.matrices[m]
        assert list(S.index) == labels and list(S.columns) == labels
        A = S.to_numpy()
        assert np.array_equal(A, A.T)
        assert np.all(np.diag(A) == 1.0)
        assert np.all((A >= 1 / 3) & (A <= 1))
    # one skull for both of S00's rows: similarity exactly 1, and identical rows elsewhere
    sk = result.matrices["skull"].to_numpy()
    assert sk[0, 1] == 1.0 and np.array_equal(sk[0, 2:], sk[1, 2:])
    assert result.matrices["face"].to_numpy()[0, 1] < 1.0


def test_matrix_entries_are_the_pairwise_similarity(result):
    from hwks_lab.measure import similarity

    m = result.manifest
    got = similarity(m.meshes["face"][2], m.meshes["face"][4], "hwks", "identity", preset="face",
                     k=K, cache=False)
    assert result.matrices["face"].iloc[2, 4] == got.similarity


def test_prepared_modality_gives_the_same_matrix(result, tmp_path):
    from hwks_lab import descriptors
    from hwks_lab.studies.engine import prepare_modality, similarity_matrix
    from hwks_lab.studies.options import options_from_keywords

    prep = prepare_modality(result.manifest, "face", **options_from_keywords(
        k=K, correspondence="identity", cache=ArrayCache(tmp_path), progress=False))
    assert len(prep.maps) == len(prep.labels) * (len(prep.labels) - 1) // 2
    S = similarity_matrix(prep, descriptors.get("hwks", preset="face"))
    assert np.array_equal(S.to_numpy(), result.matrices["face"].to_numpy())
    # a sweep reuses the spectra and maps: another setting, no new spectra
    S2 = similarity_matrix(prep, descriptors.get("hwks", preset="face", H=40))
    assert np.all(np.diag(S2.to_numpy()) == 1.0) and not np.array_equal(S2.to_numpy(), S.to_numpy())


def test_outputs_on_disk(result):
    out = result.out
    for name in ("skull_similarity.csv", "face_similarity.csv", "relationship.json", "index.html",
                 "rankings.csv", "study.json", "figures/heatmap_difference.png"):
        assert (out / name).is_file(), name
    import pandas as pd

    S = pd.read_csv(out / "face_similarity.csv", index_col=0)
    assert np.array_equal(S.to_numpy(), result.matrices["face"].to_numpy())  # written exactly
    rel = json.loads((out / "relationship.json").read_text())
    assert {"pearson", "spearman", "mantel_r", "mantel_p", "permutations"} <= set(rel)
    assert rel["permutations"] == 999
    # the numbers are those of the written matrices, between different subjects only
    from scipy.stats import pearsonr, spearmanr

    sk = pd.read_csv(out / "skull_similarity.csv", index_col=0).to_numpy()
    subjects = np.asarray(result.manifest.subjects)
    iu, ju = np.triu_indices(len(subjects), 1)
    between = subjects[iu] != subjects[ju]
    x, y = sk[iu, ju][between], S.to_numpy()[iu, ju][between]
    assert rel["pearson"] == pytest.approx(pearsonr(x, y)[0], abs=1e-9)
    assert rel["mantel_r"] == pytest.approx(pearsonr(x, y)[0], abs=1e-9)
    assert rel["spearman"] == pytest.approx(spearmanr(x, y)[0], abs=1e-9)
    assert rel["mantel_spearman_r"] == pytest.approx(spearmanr(x, y)[0], abs=1e-9)
    assert (rel["pairs"], rel["subjects"], rel["rows"]) == (int(between.sum()), 6, 7)
    assert 1 / 1000 <= rel["mantel_p"] <= 1 and rel["bootstrap_low"] < rel["pearson"] < rel["bootstrap_high"]
    # rankings: every other row once per reference, by falling face similarity, as in the matrix
    rank = pd.read_csv(out / "rankings.csv")
    labels = list(S.index)
    for ref, block in rank.groupby("reference"):
        i = labels.index(ref)
        assert list(block["rank"]) == list(range(1, len(labels)))
        assert sorted(block["subject"]) == sorted(lab for lab in labels if lab != ref)
        assert np.all(np.diff(block["face_similarity"].to_numpy()) <= 1e-6)
        for _, row in block.iterrows():
            j = labels.index(row["subject"])
            assert row["face_similarity"] == pytest.approx(S.iloc[i, j], abs=1e-6)
            assert row["skull_similarity"] == pytest.approx(sk[i, j], abs=1e-6)
            assert row["same_subject"] == (subjects[i] == subjects[j])
    html = (out / "index.html").read_text()
    for f in json.loads((out / "study.json").read_text())["files"]:
        if f.endswith(".png"):
            assert f'src="{f}"' in html  # relative links to every figure
    assert "/" not in html.split('src="')[1].split('"')[0].replace("figures/", "")


def test_out_folder_with_foreign_files_is_refused(cohort, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(HwksError, match="no earlier hwks-lab study run wrote .*notes.txt"):
        study(cohort, out, cache=ArrayCache(tmp_path / "c"))
    res = study(cohort, out, cache=ArrayCache(tmp_path / "c"), force=True)
    assert (out / "notes.txt").read_text() == "mine" and (out / "index.html").is_file()
    # a folder a study wrote is written again without --force
    out2 = tmp_path / "out2"
    study(cohort, out2, cache=ArrayCache(tmp_path / "c"))
    res = study(cohort, out2, cache=ArrayCache(tmp_path / "c"))
    assert res.cache["face"]["pairs_computed"] == 0


def test_resume_reads_the_cache_and_no_resume_recomputes(tmp_path):
    manifest = make_cohort(tmp_path, n=3, modalities=("face",))
    cache = ArrayCache(tmp_path / "c")
    first = study(manifest, cache=cache).cache["face"]
    again = study(manifest, cache=cache).cache["face"]
    fresh = study(manifest, cache=cache, resume=False).cache["face"]
    assert (first["pairs_computed"], first["spectra_computed"]) == (3, 3)
    assert (again["pairs_from_cache"], again["pairs_computed"], again["meshes_read"]) == (3, 0, 0)
    assert (fresh["pairs_computed"], fresh["spectra_computed"]) == (3, 3)


def test_unknown_scheduler_is_refused(tmp_path):
    with pytest.raises(HwksError, match="unknown scheduler 'gpu'"):
        study(make_cohort(tmp_path, n=2, modalities=("face",)), cache=ArrayCache(tmp_path / "c"),
              scheduler="gpu")


def test_faces_only_study_has_no_relationship(tmp_path):
    res = study(make_cohort(tmp_path, n=3, modalities=("face",)), tmp_path / "out",
                cache=ArrayCache(tmp_path / "c"))
    assert list(res.matrices) == ["face"] and res.relationship is None
    assert not (tmp_path / "out" / "relationship.json").exists()
    assert (tmp_path / "out" / "index.html").is_file()


# ---------------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------------
def _random_similarity(n, rng):
    X = rng.normal(size=(n, 4))
    D = np.linalg.norm(X[:, None] - X[None], axis=-1)
    return 1 / (1 + D)


def test_correlations_match_scipy(rng):
    from scipy.stats import pearsonr, spearmanr

    A, B = _random_similarity(9, rng), _random_similarity(9, rng)
    subjects = [f"s{i}" for i in range(9)]
    iu, ju = np.triu_indices(9, 1)
    assert stats.pearson(A, B, subjects) == pytest.approx(pearsonr(A[iu, ju], B[iu, ju])[0], abs=1e-12)
    assert stats.spearman(A, B, subjects) == pytest.approx(spearmanr(A[iu, ju], B[iu, ju])[0], abs=1e-12)


def test_mantel_of_a_matrix_with_itself_has_the_smallest_p(rng):
    A = _random_similarity(10, rng)
    m = stats.mantel(A, A, list(range(10)), permutations=999, seed=1)
    assert m["r"] == pytest.approx(1.0) and m["p"] == pytest.approx(1 / 1000)


def test_mantel_p_is_uniform_under_independence():
    # under the null the one-sided p-value is uniform: about 5% of independent pairs below 0.05
    rng = np.random.default_rng(7)
    ps = [stats.mantel(_random_similarity(8, rng), _random_similarity(8, rng), list(range(8)),
                       permutations=199, seed=s)["p"] for s in range(60)]
    assert 0.0 <= np.mean(np.asarray(ps) < 0.05) <= 0.2 and 0.35 < np.mean(ps) < 0.65


def test_subject_permutation_moves_whole_subjects():
    subjects = ["a", "a", "b", "c", "c", "d"]
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = stats.subject_permutation(subjects, rng)
        assert sorted(p) == list(range(6))
        moved = [subjects[i] for i in p]
        # rows of one subject go to rows of one subject, in order
        assert moved[0] == moved[1] and moved[3] == moved[4]


def test_within_subject_pairs_are_left_out():
    iu, ju = stats.pair_index(["a", "a", "b"])
    assert list(zip(iu, ju)) == [(0, 2), (1, 2)]


def _two_cohorts(tmp_path):
    """A strongly related and an independent cohort: the sample generator's when it is there."""
    try:
        from hwks_lab.cohorts.samples import write_samples
    except ImportError:
        return (make_cohort(tmp_path / "r", n=8, related=True, seed=3),
                make_cohort(tmp_path / "i", n=8, related=False, seed=3), K)
    for name, rel in (("r", "strong"), ("i", "none")):
        write_samples(tmp_path / name, subjects=10, seed=0, relationship=rel, expression_subjects=0)
    # the generated meshes have a few thousand vertices: HWKS needs more eigenpairs on them
    return tmp_path / "r" / "manifest.csv", tmp_path / "i" / "manifest.csv", 80


def test_related_cohort_gives_a_significant_mantel_and_an_independent_one_none(tmp_path):
    strong, none, k = _two_cohorts(tmp_path)
    related = study(strong, cache=ArrayCache(tmp_path / "c"), k=k).relationship
    independent = study(none, cache=ArrayCache(tmp_path / "c"), k=k).relationship
    assert related["mantel_r"] > 0.3 and related["mantel_p"] < 0.05
    assert related["bootstrap_low"] > 0
    assert independent["mantel_p"] > 0.05


# ---------------------------------------------------------------------------------------
# the verb
# ---------------------------------------------------------------------------------------
def test_study_verb_writes_the_report(cohort, tmp_path):
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "hwks_lab.cli", "study", str(cohort), "--out", str(out),
                        "-k", str(K), "--correspondence", "identity", "--scheduler", "serial",
                        "--permutations", "999", "--cache", str(tmp_path / "c")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Mantel r" in r.stdout and "pairs" in r.stdout
    assert "study: spectra and pairs" in r.stderr  # the progress bar
    assert (out / "skull_similarity.csv").is_file() and (out / "index.html").is_file()


def test_study_verb_errors_are_one_line(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("name,face\nA,a.ply\n")
    r = subprocess.run([sys.executable, "-m", "hwks_lab.cli", "study", str(p), "--out",
                        str(tmp_path / "o"), "--scheduler", "serial"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "missing column 'subject'" in r.stderr


def test_the_report_shows_the_cohort_seen_from_the_front(result):
    """``figures/cohort.png`` is in the report (the front of each face is found by
    :func:`hwks_lab.geometry.front_direction`, tested in ``test_geometry.py``)."""
    assert (result.out / "figures" / "cohort.png").is_file()
    assert 'src="figures/cohort.png"' in (result.out / "index.html").read_text()
