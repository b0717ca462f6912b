"""covariation.json and its figures from a study folder's cohort fields (planted coupling)."""

import json
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from hwks_lab.errors import HwksError
from hwks_lab.mesh.io import write_mesh
from hwks_lab.studies import covariation_study as cs
from hwks_lab.studies.covariation_report import html_section, write_covariation


def _grid(nu=14, nv=12):
    """A dome (nu x nv vertices) with its triangles; the template of both modalities."""
    u, v = np.meshgrid(np.linspace(0, np.pi, nu), np.linspace(0.2, np.pi / 2, nv), indexing="ij")
    P = np.stack([np.cos(u) * np.cos(v), np.sin(v), np.sin(u) * np.cos(v)], axis=-1).reshape(-1, 3)
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return P, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _study(tmp_path, n=24, coupled=True, seed=0, groups=True):
    """A study folder: fields and positions where only the face's region follows the skull."""
    rng = np.random.default_rng(seed)
    P, F = _grid()
    V = len(P)
    region = np.flatnonzero(P[:, 1] > 0.93)  # the top cap
    z = rng.normal(size=(n, 2))
    skull = z @ rng.normal(size=(2, V * 2)) + 0.4 * rng.normal(size=(n, V * 2))
    face = rng.normal(size=(n, V, 2))
    follow = (z if coupled else rng.normal(size=(n, 2))) @ rng.normal(size=(2, len(region) * 2))
    face[:, region] = 2 * follow.reshape(n, len(region), 2) + 0.2 * rng.normal(size=(n, len(region), 2))
    # subject s0 has a second row (an expression) whose face is noise: the neutral row is used
    subjects = [f"s{i}" for i in range(n)] + ["s0"]
    expressions = ["neutral"] * n + ["smile"]
    skull_rows = np.concatenate([skull.reshape(n, V, 2), skull.reshape(n, V, 2)[:1]])
    face_rows = np.concatenate([face, rng.normal(size=(1, V, 2)) * 50])
    pos_s = P + 0.01 * rng.normal(size=(n + 1, V, 3))
    pos_f = P + 0.01 * rng.normal(size=(n + 1, V, 3))
    fields = tmp_path / "fields"
    fields.mkdir(parents=True)
    np.save(fields / "skull_hwks.npy", skull_rows)
    np.save(fields / "face_hwks.npy", face_rows)
    np.save(fields / "skull_positions.npy", pos_s)
    np.save(fields / "face_positions.npy", pos_f)
    for m in ("skull", "face"):
        write_mesh(fields / f"{m}_template.ply", P, F)
    S_sk = np.corrcoef(skull_rows.reshape(n + 1, -1))
    S_fa = np.corrcoef(face_rows.reshape(n + 1, -1))
    manifest = SimpleNamespace(subjects=subjects, expressions=expressions,
                               groups=(["f", "m"] * n)[:n] + ["f"] if groups else [""] * (n + 1))
    labels = subjects[:n] + ["s0/smile"]
    matrices = {"skull": pd.DataFrame(S_sk, labels, labels), "face": pd.DataFrame(S_fa, labels, labels)}
    return manifest, matrices, region


def test_neutral_rows():
    assert cs.neutral_rows(["a", "b", "a"], ["smile", "", "neutral"]) == [2, 1]
    assert cs.neutral_rows(["a", "a"], ["smile", "frown"]) == [0]
    assert cs.neutral_rows(["a", "b"]) == [0, 1]


def test_field_block_is_zscored_per_subject():
    F = np.random.default_rng(0).normal(size=(3, 10, 2)) * 5 + 7
    B = cs.field_block(F).reshape(3, 10, 2)
    assert np.allclose(B.mean(axis=1), 0) and np.allclose(B.std(axis=1), 1)


def test_shape_block_ignores_where_and_how_each_head_lies():
    rng = np.random.default_rng(4)
    P = _grid()[0] + 0.05 * rng.normal(size=(6, 168, 3))
    moved = []
    for k, x in enumerate(P):
        Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
        Q = Q * np.sign(np.diag(R))
        Q = Q if np.linalg.det(Q) > 0 else -Q
        moved.append((1 + k) * x @ Q.T + rng.normal(size=3))
    a, b = cs.shape_block(P), cs.shape_block(np.stack(moved))
    ga, gb = (np.corrcoef(z) for z in (a, b))  # subjects' shape similarity: placement-free
    assert np.allclose(ga, gb, atol=1e-8)
    assert not np.allclose(np.corrcoef(np.stack(moved).reshape(6, -1)), ga, atol=1e-3)


def test_planted_coupling_study(tmp_path):
    manifest, matrices, region = _study(tmp_path)
    files, doc = write_covariation(tmp_path, manifest, matrices, permutations=199,
                                   identification_permutations=49)
    assert set(files) == {"covariation.json", "covariation_loadings.npz", "figures/pls_skull.png",
                          "figures/pls_face.png", "figures/cmc.png"}
    on_disk = json.loads((tmp_path / "covariation.json").read_text(),
                         parse_constant=lambda c: pytest.fail(f"non-strict JSON: {c}"))
    assert on_disk == doc
    f = doc["fields"]
    assert set(f) >= {"pls", "rv", "cca", "identification"}
    assert set(f["pls"][0]) == {"singular_value", "covariance_fraction", "r", "p", "z"}
    assert f["pls"][0]["p"] < 0.01 and f["rv"]["p"] < 0.01
    assert f["identification"]["rank1"] >= 3 * f["identification"]["chance"]
    assert f["identification"]["p"] <= 0.05
    assert len(f["identification"]["cmc"]) == 12  # 2 folds of 12 unseen faces
    assert f["identification"]["chance"] == pytest.approx(1 / 12)
    assert doc["subjects"] == 24  # s0 entered once
    sim = doc["similarity_identification"]
    assert sim["chance"] == pytest.approx(1 / 24) and len(sim["cmc"]) == 24
    assert sim["rank1"] > 5 / 24 and sim["p"] <= 0.05
    assert set(doc["shape"]) >= {"pls", "rv", "cca", "identification"}
    assert doc["shape"]["pls"][0]["p"] > 0.01  # the positions are independent noise
    assert doc["partial_mantel"]["control"] == "group"
    assert set(doc["per_group"]) == {"f", "m"}
    assert doc["per_group"]["f"]["subjects"] == 12 and "pls" in doc["per_group"]["m"]["fields"]
    # where: the face's first-axis loadings are largest in the planted region
    _, loadings = cs.covariation({"fields": cs_blocks(tmp_path, manifest)}, manifest.subjects[:24],
                                 permutations=0, identification_permutations=0)
    per_vertex = cs._per_vertex(loadings["fields"]["face"][:, 0], 14 * 12)
    top = np.argsort(per_vertex)[::-1][:len(per_vertex) // 10]
    assert np.isin(top, region).mean() > 0.8
    assert "covary more than by chance" in html_section(doc)


def cs_blocks(folder, manifest):
    rows = cs.neutral_rows(manifest.subjects, manifest.expressions)
    return tuple(cs.field_block(np.load(folder / "fields" / f"{m}_hwks.npy")[rows])
                 for m in ("skull", "face"))


def test_independent_study_is_not_significant(tmp_path):
    manifest, matrices, _ = _study(tmp_path, coupled=False, seed=3, groups=False)
    _, doc = write_covariation(tmp_path, manifest, matrices, permutations=199,
                               identification_permutations=19)
    assert doc["fields"]["pls"][0]["p"] > 0.01
    assert "partial_mantel" not in doc  # no groups
    assert "show no covariation" in html_section(doc)


def test_no_fields_no_covariation(tmp_path):
    assert write_covariation(tmp_path, SimpleNamespace(subjects=[]), {"skull": 0, "face": 0}) == ([], None)
    assert html_section(None) == ""


def test_wrong_number_of_rows_is_named(tmp_path):
    manifest, matrices, _ = _study(tmp_path, n=8)
    np.save(tmp_path / "fields" / "face_hwks.npy", np.zeros((3, 168, 2)))
    with pytest.raises(HwksError, match="face_hwks.npy: 3 rows"):
        write_covariation(tmp_path, manifest, matrices, permutations=9)


class _Manifest(SimpleNamespace):
    def __len__(self):
        return len(self.subjects)


def test_study_outputs_include_the_covariation(tmp_path):
    from pathlib import Path

    from hwks_lab.stats import mantel as stats
    import re

    from hwks_lab.studies.outputs import STUDY_NAMES, write_outputs
    from hwks_lab.studies.runner import StudyResult

    manifest, matrices, _ = _study(tmp_path, n=12)
    labels = list(matrices["skull"].index)
    m = _Manifest(**vars(manifest), labels=labels, path=Path(tmp_path / "manifest.csv"),
                  modalities=[], meshes={})   # no mesh files: no cohort picture
    rel = stats.relationship(matrices["skull"].to_numpy(), matrices["face"].to_numpy(),
                             m.subjects, 19, 0, 19)
    params = {"descriptor": {"skull": "hwks", "face": "hwks"}, "correspondence": "template",
              "k": 30, "permutations": 19, "seed": 0, "scheduler": "serial"}
    result = StudyResult(matrices, rel, {}, {}, m, tmp_path, [], params)
    files = write_outputs(result)
    assert {"covariation.json", "figures/cmc.png", "figures/pls_face.png"} <= set(files)
    assert all(re.fullmatch(STUDY_NAMES, f) for f in files)
    page = (tmp_path / "index.html").read_text()
    assert "Where and how strongly skull and face covary" in page
    assert f"{result.covariation['fields']['pls'][0]['r']:.3f}" in page
    assert json.loads((tmp_path / "covariation.json").read_text())["permutations"] == 19


def reference_loadings(folder, n, kind="fields"):
    """Loadings straight from the full (p, q) cross-covariance: numpy's SVD, no subject space.

    The blocks of the first n rows (the neutral ones of ``_study``): fields z-scored per
    subject and column by hand, positions through the study's GPA (its own truths are tested
    above). Returns ``{modality: (axes, vertices, c)}`` of the left and right singular vectors,
    and the singular values of the cross-covariance matrix.
    """
    if kind == "fields":
        blocks = []
        for m in ("skull", "face"):
            F = np.load(folder / "fields" / f"{m}_hwks.npy")[:n]  # (n, V, c)
            blocks.append(((F - F.mean(axis=1, keepdims=True)) / F.std(axis=1, keepdims=True)))
    else:
        blocks = [cs.shape_block(np.load(folder / "fields" / f"{m}_positions.npy")[:n]).reshape(n, -1, 3)
                  for m in ("skull", "face")]
    shapes = [B.shape[1:] for B in blocks]
    X, Y = (B.reshape(n, -1) - B.reshape(n, -1).mean(axis=0) for B in blocks)
    U, d, Vt = np.linalg.svd(X.T @ Y / (n - 1))  # (p, p), (min,), (q, q)
    return ({"skull": U.T.reshape(-1, *shapes[0]), "face": Vt.reshape(-1, *shapes[1])}, d)


def test_saved_loadings_are_the_singular_vectors_of_the_cross_covariance(tmp_path):
    from hwks_lab.studies.covariation_report import LOADINGS, vertex_loadings

    n = 10
    manifest, matrices, _ = _study(tmp_path, n=n)
    _, doc = write_covariation(tmp_path, manifest, matrices, permutations=9,
                               identification_permutations=9)
    with np.load(tmp_path / LOADINGS) as z:
        saved = {k: z[k] for k in z.files}
    assert set(saved) == {"fields_skull", "fields_face", "shape_skull", "shape_face"}
    for kind in ("fields", "shape"):
        ref, d = reference_loadings(tmp_path, n, kind)
        axes = len(doc[kind]["pls"])
        np.testing.assert_allclose([a["singular_value"] for a in doc[kind]["pls"]], d[:axes],
                                   rtol=1e-8)
        for m in ("skull", "face"):
            A = saved[f"{kind}_{m}"]
            assert A.shape == (axes, 168, 2 if kind == "fields" else 3)
            for k in range(axes):
                sign = np.sign(np.sum(A[k] * ref[m][k]))  # the SVD's sign is arbitrary
                np.testing.assert_allclose(A[k], sign * ref[m][k], atol=1e-8)
                np.testing.assert_allclose(vertex_loadings(A, k),
                                           np.linalg.norm(ref[m][k], axis=1), atol=1e-8)
    with pytest.raises(HwksError, match="PLS axis 6 asked for, 5 saved"):
        vertex_loadings(saved["fields_face"], 5)


def test_the_study_covariation_from_memory_is_the_folder_covariation(tmp_path):
    """run_study computes covariation.json from the fields its tasks just gave (no disk):
    the same document as read back from the folder those fields are written to."""
    from hwks_lab.mesh import load_mesh
    from hwks_lab.stats.options import StatsOptions
    from hwks_lab.studies.covariation_report import study_covariation

    manifest, matrices, _ = _study(tmp_path, n=12)
    fields = tmp_path / "fields"
    templates = {m: {"fields": {"hwks": np.load(fields / f"{m}_hwks.npy")},
                     "positions": np.load(fields / f"{m}_positions.npy"),
                     "template": load_mesh(fields / f"{m}_template.ply", cleanup=False)}
                 for m in ("skull", "face")}
    doc, loadings = study_covariation(manifest, matrices, templates, "hwks",
                                      StatsOptions(permutations=19, seed=2))
    _, on_disk = write_covariation(tmp_path, manifest, matrices, permutations=19, seed=2)
    assert doc["descriptor"] == on_disk["descriptor"] == "hwks"
    assert json.dumps(doc) == json.dumps({k: v for k, v in on_disk.items() if k != "figures"})
    with np.load(tmp_path / "covariation_loadings.npz") as z:
        assert sorted(z.files) == sorted(loadings)
        assert all(np.array_equal(z[k], loadings[k]) for k in z.files)
    assert study_covariation(manifest, matrices, {"face": templates["face"]}, "hwks",
                             StatsOptions()) == (None, {})
