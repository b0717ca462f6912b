"""The skull to face panel on stand-in study folders: held-out faces, error colours, depth."""

import json

import numpy as np
import pytest

pytest.importorskip("pythreejs")

from test_prediction_study import _apply, stand_in  # noqa: E402

from hwks_lab.geometry import kabsch  # noqa: E402
from hwks_lab.mesh.io import write_ply  # noqa: E402
from hwks_lab.studies import prediction as sp  # noqa: E402

N = 12


def _folder(tmp_path, n=N, seed=3):
    """A study folder with a face model: stand-in fields, the face template, row labels."""
    manifest, raw_s, raw_f = stand_in(tmp_path, n=n, seed=seed)
    sp.write_prediction(tmp_path, manifest, permutations=9)
    v = np.load(tmp_path / "fields" / "face_positions.npy")[0]
    fan = [(0, i, i + 1) for i in range(1, len(v) - 1)]  # any triangles: the template's
    write_ply(tmp_path / "template_face.ply", v, fan)
    labels = manifest.subjects
    for m in ("skull", "face"):
        rows = "\n".join(f"{s}," + ",".join("1" for _ in labels) for s in labels)
        header = "subject," + ",".join(labels)
        (tmp_path / f"{m}_similarity.csv").write_text(f"{header}\n{rows}\n")
    return manifest, raw_s, raw_f


def test_the_error_colours_are_the_distance_between_the_faces_shown(tmp_path):
    from hwks_lab.widgets import PredictionPanel
    from hwks_lab.widgets.colors import scalar_to_rgb

    _, raw_s, raw_f = _folder(tmp_path)
    doc = json.loads((tmp_path / "prediction.json").read_text())
    panel = PredictionPanel(tmp_path)
    assert panel.message.value == "", panel.message.value
    assert list(panel.subject.options) == [f"S{i:02d}" for i in range(N)]
    assert [v for _, v in panel.colour.options] == ["error"]  # no tissue_depth.npz
    S = np.load(tmp_path / "fields" / "skull_positions.npy")
    errors = []
    for i in (0, 5, N - 1):
        panel.subject.value = f"S{i:02d}"
        pred, actual = panel.views.viewers
        assert len(panel.views.links) == 3  # the cameras are linked
        # the actual face, as the raw head moved so that its skull lies on the template
        T = kabsch(raw_s[i], S[i])
        np.testing.assert_allclose(actual._vertices, _apply(T, raw_f[i]), atol=1e-3)
        # the colours: the per-vertex distance between the two faces the views draw
        d = np.linalg.norm(pred._vertices.astype(float) - actual._vertices, axis=1)
        np.testing.assert_allclose(panel.values()["predicted"], d, atol=1e-3)
        np.testing.assert_array_equal(panel.values()["actual"], panel.values()["predicted"])
        hi = np.percentile(np.r_[d, d], 99)
        assert (pred.vmin, pred.vmax) == (0.0, pytest.approx(hi, abs=1e-3))
        rgb = scalar_to_rgb(panel.values()["predicted"], 0.0, pred.vmax, sp.ERROR_CMAP)
        np.testing.assert_array_equal(pred.colors, rgb)
        np.testing.assert_array_equal(actual.colors, rgb)
        # held out: the study's own cross-validated error of this subject
        assert d.mean() == pytest.approx(doc["per_subject"][i]["error_mean"], rel=1e-4)
        assert f"{d.mean():.3g} mesh units" in panel.info.value
        assert "mesh units" in panel.views.colorbar.value
        errors.append(d.mean())
    np.testing.assert_allclose(panel.faces["error"].mean(axis=0),
                               np.load(tmp_path / "prediction" / "face_error.npy"), atol=1e-9)
    # the fit of the whole cohort (which saw every subject) misses its subjects by less
    with np.load(tmp_path / sp.MODEL) as m:
        x = S.reshape(N, -1)
        fitted = m["y_mean"] + ((x - m["x_mean"]) @ m["A"]) @ m["B"].T
    fitted = fitted.reshape(panel.faces["actual"].shape)
    seen = np.linalg.norm(fitted - panel.faces["actual"], axis=2).mean(axis=1)
    assert seen.mean() < panel.faces["error"].mean()
    assert "better than the mean face" in panel.summary.value


def test_tissue_depth_colours_the_faces_when_the_study_has_it(tmp_path):
    from hwks_lab.widgets import PredictionPanel

    _folder(tmp_path)
    depth = np.linspace(2.0, 14.0, 25)
    np.savez(tmp_path / "tissue_depth.npz", mean=depth, sd=np.ones(25), count=np.full(25, N))
    panel = PredictionPanel(tmp_path)
    assert [v for _, v in panel.colour.options] == ["error", "depth"]
    panel.subject.value = "S04"
    panel.colour.value = "depth"
    np.testing.assert_array_equal(panel.values()["actual"], depth)
    assert "tissue depth" in panel.views.colorbar.value
    panel.colour.value = "error"
    assert panel.values()["actual"].mean() == pytest.approx(panel.faces["error"][4].mean())
    np.savez(tmp_path / "tissue_depth.npz", mean=depth[:20])  # not the template's vertices
    panel.load(tmp_path)
    assert "hwks-error" in panel.message.value and "20 depths" in panel.message.value


def test_no_prediction_says_why_and_a_damaged_one_is_shown(tmp_path):
    from hwks_lab.widgets import CohortDashboard, PredictionPanel

    panel = PredictionPanel(tmp_path)
    assert "no prediction.json" in panel.message.value and "hwks-error" not in panel.message.value
    assert panel.views is None and panel.controls.layout.display == "none"
    panel.predict("skull.ply")  # nothing loaded: says so
    assert "load a study" in panel.message.value
    _folder(tmp_path)
    dash = CohortDashboard(tmp_path)
    assert dash.prediction in dash.children and dash.prediction.views is not None
    (tmp_path / "prediction.json").write_text("{not json")
    panel.load(tmp_path)  # shown, never raised
    assert "hwks-error" in panel.message.value and panel.views is None
