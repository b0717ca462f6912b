"""No silent wrong results, nothing of the user's overwritten: strict JSON, output folders,
refusals before any work (one-subject studies, bad options, unreadable manifests)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hwks_lab import _json as strict_json
from hwks_lab.cache import ArrayCache
from hwks_lab.errors import HwksError
from hwks_lab.manifest import ManifestError, write_manifest

from test_study import K, make_cohort, study


def _strict(text: str):
    """json.loads that refuses NaN / Infinity (what strict JSON readers do)."""
    def bad(c):
        raise ValueError(f"not JSON: {c}")
    return json.loads(text, parse_constant=bad)


def _cli(*args, cwd=None, env=None, timeout=180):
    return subprocess.run([sys.executable, "-m", "hwks_lab.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          env={**os.environ, **(env or {})})


def _no_work(monkeypatch):
    """Make any spectrum or pair planning fail loudly: a refusal must come before it."""
    import hwks_lab.studies.runner as runner

    def boom(*a, **k):
        raise AssertionError("work started before the refusal")

    monkeypatch.setattr(runner, "plan_modality", boom)


# ---------------------------------------------------------------------------------------
# strict JSON
# ---------------------------------------------------------------------------------------
def test_strict_json_writes_null_for_nan_and_inf():
    obj = {"a": float("nan"), "b": [1.0, float("inf"), -np.inf], "c": np.float64("nan"),
           "d": np.array([1.5, np.nan]), "e": (np.int64(3), Path("x")), np.int64(4): True}
    text = strict_json.dumps(obj)
    back = _strict(text)
    assert back == {"a": None, "b": [1.0, None, None], "c": None, "d": [1.5, None],
                    "e": [3, "x"], "4": True}


@pytest.fixture(scope="module")
def two_subjects(tmp_path_factory):
    """Two subjects: one between-subject pair, so correlations over pairs are undefined."""
    root = tmp_path_factory.mktemp("two")
    return make_cohort(root, n=2)


def test_every_json_the_cli_writes_is_strict(two_subjects, tmp_path):
    out = tmp_path / "out"
    r = _cli("study", two_subjects, "--out", out, "-k", K, "--correspondence", "identity",
             "--scheduler", "serial", "--permutations", 99, "--resamples", 19, "--cache",
             tmp_path / "c", "--json", "--no-progress")
    assert r.returncode == 0, r.stderr
    printed = [_strict(r.stdout)]
    rel = printed[0]["relationship"]
    assert rel["pearson"] is None or math.isfinite(rel["pearson"])  # NaN became null
    mesh = two_subjects.parent / "face_0.ply"
    for args in (("info", mesh, "--json"), ("spectrum", mesh, "-k", 5, "--json", "--cache",
                                             tmp_path / "c")):
        r = _cli(*args)
        assert r.returncode == 0, r.stderr
        printed.append(_strict(r.stdout))
    files = sorted(out.rglob("*.json"))
    assert {p.name for p in files} >= {"study.json", "relationship.json"}
    for p in files:
        _strict(p.read_text())  # raises on NaN / Infinity


# ---------------------------------------------------------------------------------------
# output folders: --force replaces only what the toolkit wrote
# ---------------------------------------------------------------------------------------
def test_force_never_replaces_a_users_file_with_an_output_name(two_subjects, tmp_path,
                                                               monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "index.html").write_text("my own page")
    (out / "rankings.csv").write_text("my,own\n")
    _no_work(monkeypatch)
    with pytest.raises(HwksError, match="index.html, rankings.csv would be replaced"):
        study(two_subjects, out, cache=ArrayCache(tmp_path / "c"), force=True)
    assert (out / "index.html").read_text() == "my own page"
    assert sorted(p.name for p in out.iterdir()) == ["index.html", "rankings.csv"]


def test_force_writes_beside_other_files_and_a_rerun_replaces_its_own(two_subjects, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    cache = ArrayCache(tmp_path / "c")
    study(two_subjects, out, cache=cache, force=True)
    listed = _strict((out / "study.json").read_text())
    assert listed["written_by"] == "hwks-lab study" and listed["pending"] is False
    assert "notes.txt" not in listed["files"] and "index.html" in listed["files"]
    assert (out / "notes.txt").read_text() == "mine"
    # the files of the earlier run are its own: replaced (with --force, notes.txt stays)
    (out / "index.html").write_text("stale")
    study(two_subjects, out, cache=cache, force=True)
    assert "stale" not in (out / "index.html").read_text()
    assert (out / "notes.txt").read_text() == "mine"


def test_a_file_added_to_a_finished_study_folder_is_foreign(two_subjects, tmp_path):
    out = tmp_path / "out"
    cache = ArrayCache(tmp_path / "c")
    study(two_subjects, out, cache=cache)
    (out / "figures" / "mine.png").write_bytes(b"not the toolkit's")
    with pytest.raises(HwksError, match="figures/mine.png"):
        study(two_subjects, out, cache=cache)
    with pytest.raises(HwksError, match="would be replaced"):
        study(two_subjects, out, cache=cache, force=True)


def test_out_that_is_a_file_or_read_only_is_refused_before_any_work(two_subjects, tmp_path,
                                                                    monkeypatch):
    _no_work(monkeypatch)
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(HwksError, match="a_file: exists and is not a folder"):
        study(two_subjects, f, cache=ArrayCache(tmp_path / "c"))
    if os.geteuid() == 0:
        pytest.skip("running as root: a read-only folder is still writable")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(HwksError, match=r"cannot write in .*ro"):
            study(two_subjects, ro / "out", cache=ArrayCache(tmp_path / "c"))
    finally:
        ro.chmod(0o700)


@pytest.mark.parametrize("verb", ["tune", "morph"])
def test_tune_and_morph_refuse_a_foreign_folder_and_a_file_before_computing(two_subjects,
                                                                            tmp_path, verb):
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.csv" if verb == "tune" else out / "similarity.csv").write_text("mine")
    d = two_subjects.parent
    args = (["tune", two_subjects, "--grid", '[{"H": 8, "L": 3}]', "-k", K]
            if verb == "tune" else ["morph", d / "face_0.ply", d / "face_1.ply", "-k", K])
    for extra in ([], ["--force"]):
        r = _cli(*args, "--out", out, *extra, timeout=60)
        assert r.returncode == 2 and str(out) in r.stderr, r.stderr
        assert ("would be replaced" if extra else "no earlier hwks-lab") in r.stderr
        assert r.stderr.count("\n") == 1 and "part" not in r.stderr
    assert sorted(p.name for p in out.iterdir()) == [("sweep.csv" if verb == "tune"
                                                       else "similarity.csv")]
    r = _cli(*args, "--out", two_subjects, timeout=60)  # a file
    assert r.returncode == 2 and "not a folder" in r.stderr, r.stderr


def test_morph_lists_its_files_and_writes_its_folder_again(two_subjects, tmp_path):
    d = two_subjects.parent
    out = tmp_path / "m"
    for _ in range(2):
        r = _cli("morph", d / "face_0.ply", d / "face_1.ply", "-k", K, "--steps", 2,
                 "--methods", "hks", "--correspondence", "identity", "--out", out, "--no-cache")
        assert r.returncode == 0, r.stderr
    rec = _strict((out / "morph.json").read_text())
    assert rec["pending"] is False
    assert set(rec["files"]) == {p.relative_to(out).as_posix() for p in out.rglob("*")
                                 if p.is_file()}


# ---------------------------------------------------------------------------------------
# refusals before any work
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("rows", [1, 2])
def test_a_one_subject_study_is_refused_before_computing(tmp_path, monkeypatch, rows):
    m = make_cohort(tmp_path, n=1, expressions=("smile",) if rows == 2 else ())
    _no_work(monkeypatch)
    out = tmp_path / "out"
    with pytest.raises(ManifestError, match="needs at least 2 subjects"):
        study(m, out, cache=ArrayCache(tmp_path / "c"))
    assert not out.exists()


def test_a_latin1_manifest_names_the_file_and_line(tmp_path):
    make_cohort(tmp_path, n=2)
    p = tmp_path / "latin.csv"
    p.write_bytes("subject,face\nS00,face_0.ply\nRen\xe9,face_1.ply\n".encode("latin-1"))
    from hwks_lab.manifest import read_manifest

    with pytest.raises(ManifestError, match=r"latin.csv, line 3: not UTF-8"):
        read_manifest(p)


def test_bad_cmap_and_workers_are_clear_errors(two_subjects, tmp_path):
    mesh = two_subjects.parent / "face_0.ply"
    r = _cli("describe", mesh, "-k", 10, "--cmap", "nosuch", "--out", tmp_path / "x.ply")
    assert r.returncode == 2 and "'nosuch' is not a colormap" in r.stderr and "viridis" in r.stderr
    assert not (tmp_path / "x.ply").exists()
    r = _cli("study", two_subjects, "--out", tmp_path / "o", "--workers", -2)
    assert r.returncode == 2 and "--workers must be a positive" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_processes_scheduler_leaves_no_dask_scratch_space(two_subjects, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = _cli("study", two_subjects, "--out", tmp_path / "o", "-k", K, "--correspondence",
             "identity", "--scheduler", "processes", "--workers", 1, "--permutations", 9,
             "--resamples", 9, "--cache", tmp_path / "c", "--no-progress",
             cwd=tmp_path, env={"TMPDIR": str(tmp)}, timeout=300)
    assert r.returncode == 0, r.stderr
    left = [p for p in list(tmp.rglob("*")) + list(tmp_path.glob("dask-*"))]
    assert not left, left


def test_file_outputs_are_checked_before_any_work(two_subjects, tmp_path):
    mesh = two_subjects.parent / "face_0.ply"
    cases = [("spectrum", mesh, "-k", 5, "--out", tmp_path),               # a folder
             ("spectrum", mesh, "-k", 5, "--out", tmp_path / "s.txt"),     # wrong ending
             ("spectrum", mesh, "-k", 5, "--out", two_subjects / "s.npz"),  # inside a file
             ("correspond", mesh, mesh, "--method", "nearest", "--out", tmp_path / "m.txt")]
    for args in cases:
        r = _cli(*args, "--cache", tmp_path / "c")
        assert r.returncode == 2 and "--out" in r.stderr, (args, r.stderr)
        assert r.stderr.count("\n") == 1
    assert not (tmp_path / "c").exists()  # nothing was computed (no spectrum cached)


@pytest.mark.parametrize("name", ["gps", "hks", "wks", "hwks"])
def test_descriptors_of_a_spectrum_without_non_zero_eigenvalues_are_refused(name):
    """k=1: only the zero eigenvalue. GPS used to give an (n, 0) array with exit 0."""
    from hwks_lab import descriptors
    from hwks_lab.mesh.shapes import icosphere
    from hwks_lab.spectral import compute_spectrum

    spec = compute_spectrum(icosphere(2), 1, cache=False)
    with pytest.raises(ValueError, match="ask for a larger k"):
        descriptors.compute(spec, name)
