"""``hwks-lab predict`` and :func:`hwks_lab.predict_face` on a small template study: a training
skull gives its fitted face; a moved, renumbered copy gives the same face, moved with it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hwks_lab.errors import HwksError
from hwks_lab.mesh import load_mesh
from hwks_lab.mesh.io import write_ply

K = 100   # the template maps (ZoomOut k_final 100) need 100 eigenpairs
pytestmark = pytest.mark.slow  # one template study of 6 subjects (about 7 minutes at load 25)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from hwks_lab.cohorts.samples import write_samples
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.studies.runner import run_study

    root = tmp_path_factory.mktemp("samples")
    write_samples(root, subjects=6, expression_subjects=0)
    out = tmp_path_factory.mktemp("study") / "out"
    run_study(root / "manifest.csv", out, **options_from_keywords(
        k=K, correspondence="template", scheduler="serial", progress=False, permutations=19,
        resamples=19, cache=str(tmp_path_factory.mktemp("cache"))))
    return root, out


def _size(P):
    return float(np.sqrt(((P - P.mean(axis=0)) ** 2).sum(axis=1).mean()))


def test_the_study_wrote_a_model_in_the_skulls_frame(study):
    _, out = study
    doc = json.loads((out / "prediction.json").read_text())
    assert doc["frame"] == "skull" and doc["units"] == "mm" and doc["subjects"] == 6
    assert (out / "prediction" / "model.npz").is_file()
    assert "From a skull, its face" in (out / "index.html").read_text()


def test_a_training_skull_gives_its_fitted_face(study):
    from hwks_lab import predict_face

    root, out = study
    r = predict_face(out, root / "skulls" / "S03.ply", cache=False)
    with np.load(out / "prediction" / "model.npz") as m:   # the fit on the study's own row
        x = np.load(out / "fields" / "skull_positions.npy")[2].ravel()
        fitted = (m["y_mean"] + ((x - m["x_mean"]) @ m["A"]) @ m["B"].T).reshape(-1, 3)
    inv = np.linalg.inv(np.load(out / "fields" / "motion_skull.npy")[2])
    fitted = fitted @ inv[:3, :3].T + inv[:3, 3]                  # in the skull's own frame
    assert np.abs(r["face"] - fitted).max() < 1e-6 * _size(fitted)
    assert not r["suspect"]


def test_a_moved_renumbered_copy_gives_the_same_face_moved(study, tmp_path):
    from hwks_lab import predict_face

    root, out = study
    skull = load_mesh(root / "skulls" / "S05.ply", cleanup=False)
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    t = np.array([120.0, -40.0, 75.0])
    perm = rng.permutation(skull.n_vertices)                     # new vertex i = old perm[i]
    where = np.argsort(perm)
    write_ply(tmp_path / "moved.ply", skull.vertices[perm] @ R.T + t, where[skull.faces])
    a = predict_face(out, root / "skulls" / "S05.ply", cache=False)
    b = predict_face(out, tmp_path / "moved.ply", cache=False)
    moved = a["face"] @ R.T + t
    assert np.linalg.norm(b["face"] - moved, axis=1).mean() < 0.01 * _size(moved)
    assert b["map_residual"] == pytest.approx(a["map_residual"], rel=0.1, abs=1e-3)


def test_predict_verb_writes_faces_and_refuses_a_foreign_folder(study, tmp_path):
    from hwks_lab.cli import main

    root, out = study
    dest = tmp_path / "pred"
    assert main(["predict", str(out), str(root / "skulls" / "S01.ply"), "--out", str(dest),
                 "--no-cache", "--no-progress"]) == 0
    doc = json.loads((dest / "predict.json").read_text())
    entry = doc["predictions"][0]
    assert entry["frame"] == "skull" and entry["face"] == "S01_face.ply"
    face = load_mesh(dest / "S01_face.ply", cleanup=False)
    template = load_mesh(out / "template_face.ply", cleanup=False)
    assert np.array_equal(face.faces, template.faces)
    assert np.load(dest / "S01_face_sd.npy").shape == (template.n_vertices,)
    assert main(["predict", str(out), str(root / "skulls" / "S02.ply"), "--out", str(dest),
                 "--no-cache", "--no-progress"]) == 0     # again: its own folder, S01 kept
    files = json.loads((dest / "predict.json").read_text())["files"]
    assert {"S01_face.ply", "S02_face.ply"} <= set(files)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    assert main(["predict", str(out), str(root / "skulls" / "S01.ply"), "--out",
                 str(tmp_path / "mine"), "--no-cache", "--no-progress"]) == 2


def test_a_folder_without_a_model_is_a_clear_error(tmp_path):
    from hwks_lab import predict_face

    (tmp_path / "study.json").write_text("{}")
    with pytest.raises(HwksError, match="no face model"):
        predict_face(tmp_path, tmp_path / "skull.ply")
