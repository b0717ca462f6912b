"""``weighted=True`` (area-weighted z-scores, SPEC section 5) reaches every result.

Each path (the similarity verb, a study's matrices, morph curves, tune's sweep) must give what
:func:`hwks_lab.measure.similarity` gives with the same option, and on meshes whose vertex
areas vary that differs from the plain z-score; ignoring the option fails here.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hwks_lab import morph
from hwks_lab.cache import ArrayCache
from hwks_lab.measure import similarity
from hwks_lab.mesh import write_ply
from hwks_lab.mesh.shapes import ellipsoid
from test_study import K, make_cohort

# the stretched ellipsoids of the icosphere have vertex areas that vary severalfold
PAIR = (ellipsoid(1.0, 0.8, 0.6, subdivisions=3), ellipsoid(1.6, 0.7, 0.4, subdivisions=3))


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    return make_cohort(tmp_path_factory.mktemp("wcohort"), n=4, modalities=("face",))


def _by_hand(manifest, i, j, weighted, correspondence="identity"):
    m = manifest.meshes["face"]
    return similarity(m[i], m[j], "hwks", correspondence, preset="face", k=K, cache=False,
                      weighted=weighted).similarity


@pytest.mark.parametrize("correspondence", ["identity", "nearest"])
def test_study_matrices_use_the_weighted_zscore(cohort, tmp_path, correspondence):
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.studies.runner import run_study

    res = {w: run_study(cohort, None, weighted=w, **options_from_keywords(
        k=K, correspondence=correspondence, scheduler="serial", progress=False,
        permutations=9, resamples=9, cache=ArrayCache(tmp_path / "c"))) for w in (False, True)}
    S = {w: r.matrices["face"].to_numpy() for w, r in res.items()}
    assert np.abs(S[True] - S[False]).max() > 1e-4
    manifest = res[True].manifest
    for i, j in ((0, 1), (1, 3)):
        for w in (False, True):
            assert S[w][i, j] == pytest.approx(_by_hand(manifest, i, j, w, correspondence), abs=1e-12)


def test_morph_curves_use_the_weighted_zscore():
    a, b = PAIR
    seq = morph.morph_sequence(a, b, steps=2)
    curves = {w: morph.morph_curves(seq, ["hks"], k=K, cache=False, weighted=w) for w in (False, True)}
    meshes = seq.meshes()
    for w, c in curves.items():
        got = c[c["method"] == "hks"].sort_values("step")["similarity"].to_numpy()
        want = [1.0] + [similarity(a, m, "hks", "identity", k=K, cache=False, weighted=w).similarity
                        for m in meshes[1:]]
        assert got == pytest.approx(want, abs=1e-12)
    diff = curves[True]["similarity"].to_numpy() - curves[False]["similarity"].to_numpy()
    assert np.abs(diff).max() > 1e-4


def test_tune_sweeps_with_the_weighted_zscore(cohort, tmp_path):
    from hwks_lab.manifest import read_manifest, write_manifest
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.tuning import tune

    # two rows per subject, so that every fold can score a retrieval
    manifest = write_manifest(cohort.parent / "paired.csv", [
        {"subject": f"P{i // 2}", "expression": "ab"[i % 2], "face": f"face_{i}.ply"} for i in range(4)])
    grid = [{"H": 80, "L": 30}, {"H": 40, "L": 10}]
    res = {w: tune(manifest, "hwks", "face", grid=grid, criterion="top1", folds=2, weighted=w,
                   **options_from_keywords(k=K, correspondence="identity", scheduler="serial",
                                           cache=ArrayCache(tmp_path / "c"), progress=False))
           for w in (False, True)}
    key = json.dumps({"H": 40, "L": 10}, sort_keys=True)
    m = read_manifest(manifest).meshes["face"]
    for w, r in res.items():
        want = similarity(m[0], m[2], "hwks", "identity", k=K, cache=False, weighted=w,
                          descriptor_params={"H": 40, "L": 10}).similarity
        assert r.matrices[key][0, 2] == pytest.approx(want, abs=1e-9)
    assert np.abs(res[True].matrices[key] - res[False].matrices[key]).max() > 1e-4


def test_similarity_verb_passes_weighted(tmp_path):
    a, b = PAIR
    write_ply(tmp_path / "a.ply", a.vertices, a.faces)
    write_ply(tmp_path / "b.ply", b.vertices, b.faces)
    out = {}
    for flag in ([], ["--weighted"]):
        r = subprocess.run([sys.executable, "-m", "hwks_lab.cli", "similarity", str(tmp_path / "a.ply"),
                            str(tmp_path / "b.ply"), "--descriptor", "hks", "--correspondence",
                            "identity", "-k", str(K), "--no-cache", "--json", *flag],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        out[bool(flag)] = json.loads(r.stdout)
    for w in (False, True):
        want = similarity(tmp_path / "a.ply", tmp_path / "b.ply", "hks", "identity", k=K, cache=False,
                          weighted=w)
        assert out[w]["weighted"] is w
        assert out[w]["similarity"] == pytest.approx(want.similarity, abs=1e-9)
    assert abs(out[True]["similarity"] - out[False]["similarity"]) > 1e-4
