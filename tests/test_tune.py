"""Choosing energy levels from data (issue 9): criteria, leave-subjects-out choice, the verb."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from hwks_lab import tuning as T
from hwks_lab.stats import retrieval as R


def block_matrix(subjects, same=0.9, diff=0.5, noise=0.0, seed=0):
    subjects = np.asarray(subjects)
    S = np.where(subjects[:, None] == subjects[None, :], same, diff).astype(float)
    if noise:
        R = np.random.default_rng(seed).uniform(-noise, noise, S.shape)
        S = S + (R + R.T) / 2
    np.fill_diagonal(S, 1.0)
    return S


def test_retrieval_and_separation_by_hand():
    subjects = ["a", "a", "b", "b"]
    S = np.array([[1.0, 0.9, 0.5, 0.4],
                  [0.9, 1.0, 0.95, 0.3],   # row 1's nearest other row is of subject b
                  [0.5, 0.95, 1.0, 0.8],
                  [0.4, 0.3, 0.8, 1.0]])
    r = R.retrieval(S, subjects)
    # rows 0 and 3 retrieve their own subject first; rows 1 and 2 find the other one first
    assert r["top1"] == pytest.approx(2 / 4)
    assert r["mean_rank"] == pytest.approx((1 + 2 + 2 + 1) / 4)
    sep = R.separation(S, subjects)
    # same-subject pairs 0.9, 0.8; different 0.5, 0.4, 0.95, 0.3 -> 6 of 8 comparisons won
    assert sep["separation_auc"] == pytest.approx(6 / 8)


def test_perfect_blocks_score_perfectly():
    subjects = np.repeat(list("abcde"), 4)
    S = block_matrix(subjects, noise=0.05)
    r = R.retrieval(S, subjects)
    assert r["top1"] == 1.0 and r["mean_rank"] == 1.0
    assert R.separation(S, subjects)["separation_auc"] == 1.0


def test_morph_monotonicity():
    S = np.eye(4)
    S[0, 1:] = S[1:, 0] = [0.9, 0.8, 0.7]
    out = R.morph_monotonicity(S, np.array(["s"] * 4), np.arange(4))
    assert out["morph_tau"] == pytest.approx(-1.0)


def test_cross_validation_never_scores_a_subject_with_a_choice_made_on_it():
    """The choice of each fold must not change when the held-out subjects' rows change."""
    subjects = np.repeat(list("abcdef"), 3)
    rng = np.random.default_rng(1)
    settings = [{"H": h, "L": 10} for h in (20, 40, 60, 80)]
    mats = {T.setting_key(s): block_matrix(subjects, same=rng.uniform(0.55, 0.9), noise=0.3, seed=i)
            for i, s in enumerate(settings)}
    cv = T.cross_validate(mats, subjects, "top1")
    assert cv["n_folds"] == 6 and cv["n_subjects"] == 6
    for rec in cv["folds"]:
        assert not set(rec["test_subjects"]) & set(rec["train_subjects"])
        held = np.isin(subjects, rec["test_subjects"])
        # scramble everything that touches the held-out rows, in every setting
        scrambled = {}
        for key, S in mats.items():
            S2 = S.copy()
            R = rng.uniform(0, 1, S.shape)
            S2[held, :] = R[held, :]
            S2[:, held] = R[held, :].T
            scrambled[key] = S2
        cv2 = T.cross_validate(scrambled, subjects, "top1")
        rec2 = next(r for r in cv2["folds"] if r["test_subjects"] == rec["test_subjects"])
        assert rec2["chosen"] == rec["chosen"]
        assert rec2["train_score"] == rec["train_score"]


def test_cross_validation_picks_the_setting_that_generalises():
    subjects = np.repeat(list("abcde"), 4)
    good = block_matrix(subjects, same=0.9, diff=0.5, noise=0.1)
    bad = block_matrix(subjects, same=0.5, diff=0.5, noise=0.3, seed=3)
    mats = {T.setting_key({"H": 80, "L": 30}): bad, T.setting_key({"H": 50, "L": 20}): good}
    cv = T.cross_validate(mats, subjects, "top1")
    assert all(r["chosen"] == {"H": 50, "L": 20} for r in cv["folds"])
    assert cv["cv_score"] == 1.0
    assert T.cv_score_of(bad, subjects, "top1", cv) < 1.0


def test_default_grid_for_hwks():
    from hwks_lab import descriptors

    grid = T.default_grid(descriptors.get_class("hwks"))
    assert {"H": 80, "L": 30} in grid and {"H": 60, "L": 10} in grid
    assert all(g["H"] != g["L"] for g in grid)


# ---------------------------------------------------------------------------------------
# on the real ICT faces (5 identities x 4 expressions; skipped without the real data)
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ict_manifest(tmp_path_factory):
    from conftest import requires_real

    rows = []
    for i in range(5):
        for e in ("neutral", "jawOpen", "mouthSmile", "eyeBlink"):
            rows.append({"subject": f"id{i}", "expression": e,
                         "face": str(requires_real("faces", "ict", f"ict_id{i}_{e}.ply"))})
    path = tmp_path_factory.mktemp("ict") / "manifest.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


@pytest.mark.slow
def test_tune_verb_on_real_faces(ict_manifest, tmp_path):
    grid = [{"H": 80, "L": 30}, {"H": 60, "L": 10}, {"H": 30, "L": 80}, {"H": 10, "L": 40},
            {"H": 50, "L": 5}, {"H": 90, "L": 60}]
    out = tmp_path / "tune"
    r = subprocess.run([sys.executable, "-m", "hwks_lab.cli", "tune", str(ict_manifest),
                        "--descriptor", "hwks", "--modality", "face", "-k", "100",
                        "--correspondence", "identity", "--grid", json.dumps(grid),
                        "--out", str(out), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    sweep = pd.read_csv(out / "sweep.csv")
    assert {"H", "L", "setting", "criterion", "value"} <= set(sweep.columns)
    assert set(sweep["criterion"]) >= {"top1", "mean_rank", "separation_auc", "separation_d"}
    assert len(sweep[sweep["criterion"] == "top1"]) == len(grid)
    by = {c: g.set_index("setting")["value"] for c, g in sweep.groupby("criterion")}
    # each criterion in its own range: shares in [0, 1], ranks among the 19 other rows
    assert by["top1"].between(0, 1).all() and by["separation_auc"].between(0, 1).all()
    assert by["mean_rank"].between(1, 19).all() and np.isfinite(by["separation_d"]).all()
    # 20 queries: a top-1 share is a multiple of 1/20
    assert np.allclose(by["top1"] * 20, np.round(by["top1"] * 20))
    # a setting that separates subjects perfectly has top-1 1 and mean rank 1, and conversely
    assert ((by["separation_auc"] == 1) <= (by["top1"] == 1)).all()
    choice = json.loads((out / "choice.json").read_text())
    assert choice["folds"] == 5 and choice["subjects"] == 5 and choice["rows"] == 20
    assert choice["chosen"] in grid
    assert 0.0 <= choice["cross_validated_score"] <= 1.0
    assert choice["paper_defaults"] == {"H": 80, "L": 30}
    assert 0.0 <= choice["paper_defaults_cross_validated_score"] <= 1.0
    # in-sample, the choice is at least as good as the defaults by construction
    assert choice["chosen_in_sample_score"] >= choice["paper_defaults_in_sample_score"]
    # choice.json says what sweep.csv says: the chosen setting has the best top-1 of the sweep
    key = lambda p: json.dumps(p, sort_keys=True)  # noqa: E731
    assert choice["chosen_in_sample_score"] == pytest.approx(by["top1"].max())
    assert by["top1"][key(choice["chosen"])] == pytest.approx(choice["chosen_in_sample_score"])
    assert by["top1"][key({"H": 80, "L": 30})] == pytest.approx(choice["paper_defaults_in_sample_score"])
    assert (out / "sweep_heatmap.png").stat().st_size > 5000


def test_tabulated_hwks_equals_the_plugin():
    """The sweep's shared log-WKS table gives exactly the plugin's HWKS."""
    from hwks_lab import descriptors
    from hwks_lab.mesh.shapes import ellipsoid
    from hwks_lab.spectral import compute_spectrum

    spec = compute_spectrum(ellipsoid(1.0, 0.8, 0.6, subdivisions=3), 60)
    base = T.TabulatedHWKS(H=80, L=30)
    for H, L in [(80, 30), (10, 90), (55, 20)]:
        tab = base.set_params(H=H, L=L)
        tab.table = base.table
        ref = descriptors.get("hwks", H=H, L=L).compute(spec)
        assert np.allclose(tab.compute(spec), ref, rtol=1e-12, atol=0)
    assert len(base.table) == 1  # one table for the spectrum, shared by every setting


def test_ties_on_top1_are_broken_by_separation():
    subjects = np.repeat(list("abcd"), 3)
    # both retrieve perfectly (top-1 1.0) and separate perfectly (AUC 1): d' decides
    loose = block_matrix(subjects, same=0.7, diff=0.6, noise=0.04, seed=1)
    tight = block_matrix(subjects, same=0.9, diff=0.5, noise=0.04, seed=1)
    mats = {T.setting_key({"H": 80, "L": 30}): loose, T.setting_key({"H": 20, "L": 70}): tight}
    cv = T.cross_validate(mats, subjects, "top1")
    assert all(r["chosen"] == {"H": 20, "L": 70} for r in cv["folds"])
    assert T._order_key({"top1": 1.0, "separation_auc": np.nan}, "top1") > \
        T._order_key({"top1": 1.0, "separation_auc": 0.5}, "top1")
    assert T._order_key({"mean_rank": 1.5}, "mean_rank") < T._order_key({"mean_rank": 2.0}, "mean_rank")
