"""The study step of the skull -> face prediction on stand-in study folders: the frame carried
from the skull, planted and null cohorts, too few subjects, the manifest's frame column."""

from __future__ import annotations

import json
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from hwks_lab.geometry import kabsch as _kabsch
from hwks_lab.errors import HwksError
from hwks_lab.studies import prediction as sp


def _rotation(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _apply(T, P):
    return P @ T[:3, :3].T + T[:3, 3]


def stand_in(tmp_path, n=16, coupled=True, seed=0, frame="shared"):
    """A study folder: one latent shape per subject moves skull and face (or each its own),
    each head is scanned in a random pose, then each part aligned onto its template."""
    rng = np.random.default_rng(seed)
    Ts, Tf = rng.normal(size=(30, 3)) * 50, rng.normal(size=(25, 3)) * 40 + [0, 0, 60]
    Ps, Pf = rng.normal(size=(2, 30, 3)), rng.normal(size=(2, 25, 3))
    zs = rng.normal(size=(n, 2)) * 4
    zf = zs if coupled else rng.normal(size=(n, 2)) * 4
    raw_s = Ts + np.einsum("nk,kvj->nvj", zs, Ps) + 0.1 * rng.normal(size=(n, 30, 3))
    raw_f = Tf + np.einsum("nk,kvj->nvj", zf, Pf) + 0.1 * rng.normal(size=(n, 25, 3))
    pos, mot = {"skull": [], "face": []}, {"skull": [], "face": []}
    for i in range(n):
        G = np.eye(4)
        G[:3, :3], G[:3, 3] = _rotation(rng), rng.normal(size=3) * 100  # the scan's pose
        for m, raw, T in (("skull", raw_s[i], Ts), ("face", raw_f[i], Tf)):
            scanned = _apply(G, raw)
            M = _kabsch(scanned, T)
            pos[m].append(_apply(M, scanned))
            mot[m].append(M)
    (tmp_path / "fields").mkdir(parents=True, exist_ok=True)
    for m in ("skull", "face"):
        np.save(tmp_path / "fields" / f"{m}_positions.npy", np.array(pos[m]))
        np.save(tmp_path / "fields" / f"motion_{m}.npy", np.array(mot[m]))
    manifest = SimpleNamespace(subjects=[f"S{i:02d}" for i in range(n)], expressions=[""] * n,
                               extra={"frame": [frame] * n}, path=tmp_path / "manifest.csv")
    return manifest, raw_s, raw_f


def test_the_face_is_carried_into_its_skulls_frame(tmp_path):
    manifest, raw_s, raw_f = stand_in(tmp_path, n=6)
    S, F = sp.cohort_blocks(tmp_path, list(range(6)), "skull")
    for i in range(6):  # the truth: the raw head moved so that its skull lies on the template
        T = _kabsch(raw_s[i], S[i])
        assert np.allclose(S[i], _apply(T, raw_s[i]), atol=1e-9)
        assert np.allclose(F[i], _apply(T, raw_f[i]), atol=1e-9)


def test_frame_comes_from_the_manifest_or_the_option(tmp_path):
    manifest, _, _ = stand_in(tmp_path, n=6)
    assert sp.cohort_frame(manifest) == "skull"
    manifest.extra["frame"][2] = ""
    assert sp.cohort_frame(manifest) == "face"   # one row not shared: never guessed
    assert sp.cohort_frame(SimpleNamespace(extra={}), None) == "face"
    assert sp.cohort_frame(manifest, "skull") == "skull"
    with pytest.raises(HwksError, match="frame must be one of"):
        sp.cohort_frame(manifest, "head")


@pytest.mark.parametrize("coupled", [True, False])
def test_planted_and_null_cohorts(tmp_path, coupled):
    manifest, _, _ = stand_in(tmp_path, n=20, coupled=coupled, seed=3)
    files, doc = sp.write_prediction(tmp_path, manifest, permutations=9)
    got = json.loads((tmp_path / "prediction.json").read_text())
    assert got["frame"] == "skull" and got["units"] == "mesh units"
    assert got["cv"]["improvement"] == pytest.approx(doc["cv"]["improvement"])
    if coupled:
        assert got["cv"]["improvement"] > 0.5
        assert got["cv"]["face_error"]["mean"] < got["cv"]["baseline_error"]["mean"]
    else:
        assert abs(got["cv"]["improvement"]) < 0.15
    words = sp.html_section(got)   # the report says it with the numbers and the baseline
    assert f"{100 * got['cv']['improvement']:.0f}% better than the mean face" in words
    assert f"{got['cv']['baseline_error']['mean']:.3g} mesh units" in words
    err = np.load(tmp_path / "prediction" / "face_error.npy")
    assert err.shape == (25,)
    assert np.mean([r["error_mean"] for r in got["per_subject"]]) == \
        pytest.approx(got["cv"]["face_error"]["mean"])


def test_too_few_subjects_says_why_in_one_line(tmp_path):
    manifest, _, _ = stand_in(tmp_path, n=5)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert sp.write_prediction(tmp_path, manifest) == ([], None)
    assert any("at least 6 subjects" in str(x.message) for x in w)
    assert not (tmp_path / "prediction.json").exists()
