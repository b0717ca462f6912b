"""The cohort dashboard's covariation panel: the study's loadings, its numbers, or why none."""

import json
import re
import warnings

import numpy as np
import pytest

pytest.importorskip("pythreejs")

from test_covariation_study import _study, reference_loadings  # noqa: E402

from hwks_lab.studies.covariation_report import (LOADINGS, LOADINGS_CMAP,  # noqa: E402
                                                write_covariation)

N = 10


def _folder(tmp_path, n=N, covariation=True):
    """A template-study folder: similarity CSVs, study.json, cohort fields, templates."""
    manifest, matrices, _ = _study(tmp_path, n=n)
    for m in ("skull", "face"):
        matrices[m].rename_axis("subject").to_csv(tmp_path / f"{m}_similarity.csv")
    (tmp_path / "study.json").write_text(json.dumps({"params": {"correspondence": "template"}}))
    doc = None
    if covariation:
        _, doc = write_covariation(tmp_path, manifest, matrices, permutations=19,
                                   identification_permutations=9)
    return doc


def test_panel_colours_the_studys_loadings(tmp_path):
    from hwks_lab.widgets import CovariationPanel
    from hwks_lab.widgets.colors import scalar_to_rgb

    _folder(tmp_path)
    panel = CovariationPanel(tmp_path)
    assert panel.message.value == ""
    assert list(panel.kind.options) == [("fields (hwks)", "fields"), ("shape", "shape")]
    assert [v for _, v in panel.axis.options] == [0, 1, 2, 3, 4]
    views = panel.views
    assert len(views.links) == 3  # position, quaternion, target: cameras linked
    assert views.colorbar.layout.display == "none"  # one colour bar per mesh instead
    for kind, axis in (("fields", 0), ("fields", 2), ("shape", 1)):
        panel.kind.value = kind
        panel.axis.value = axis
        ref, _ = reference_loadings(tmp_path, N, kind)
        for m, viewer in zip(("skull", "face"), views.viewers):
            expected = np.linalg.norm(ref[m][axis], axis=1)  # (168,) size per vertex
            np.testing.assert_allclose(panel.values()[m], expected, atol=1e-8)
            hi = np.percentile(expected, 99)
            assert (viewer.vmin, viewer.vmax) == (0.0, pytest.approx(hi))
            np.testing.assert_array_equal(viewer.colors, scalar_to_rgb(expected, 0.0, hi, LOADINGS_CMAP))
            assert viewer.colorbar.layout.display is None and f"axis {axis + 1}" in viewer.colorbar.value
        assert f"PLS axis {axis + 1} of the {kind}" in panel.axis_info.value
    # the face's first axis is not its second: the choice reaches the colours
    panel.kind.value, panel.axis.value = "fields", 0
    first = views.viewers[1].colors.copy()
    panel.axis.value = 1
    assert not np.array_equal(first, views.viewers[1].colors)


def _cells(table_html):
    return [re.findall(r"<td>([^<]*)</td>", row) for row in re.findall(r"<tr>(.*?)</tr>", table_html)
            if "<td>" in row]


def test_panel_numbers_are_covariation_json(tmp_path):
    from hwks_lab.widgets import CovariationPanel

    _folder(tmp_path)
    doc = json.loads((tmp_path / "covariation.json").read_text())
    panel = CovariationPanel(tmp_path)
    text = panel.summary.value
    tables = dict(re.findall(r"<table class='hwks-pls-axes' data-kind='(\w+)'>(.*?)</table>", text))
    assert sorted(tables) == ["fields", "shape"]
    for kind, table in tables.items():
        rows = _cells(table)
        assert len(rows) == len(doc[kind]["pls"])
        for k, (row, a) in enumerate(zip(rows, doc[kind]["pls"])):
            assert int(row[0]) == k + 1
            shown = [float(x) for x in row[1:]]
            want = [a[key] for key in ("singular_value", "covariance_fraction", "r", "p", "z")]
            np.testing.assert_allclose(shown, want, rtol=5e-4)  # 4 significant digits
        d = doc[kind]
        assert f"RV = {d['rv']['value']:.3f}" in text
        assert f"first for {100 * d['identification']['rank1']:.0f}% of the subjects" in text
    assert f"r = {doc['partial_mantel']['r']:.3g}" in text
    assert "<img" not in text and "href" not in text  # the panel draws its own, no dead links
    for kind in ("shape", "fields"):
        panel.kind.value = kind
        for axis, a in enumerate(doc[kind]["pls"]):
            panel.axis.value = axis
            assert f"r-PLS = {a['r']:.3f} (p = {a['p']:.3g}" in panel.axis_info.value
            assert f"holds {100 * a['covariance_fraction']:.1f}%" in panel.axis_info.value
    assert panel.cmc.value[:4] == b"\x89PNG" and panel.cmc.layout.display is None


def test_dashboard_shows_the_covariation_of_a_template_study(tmp_path):
    from hwks_lab.widgets import CohortDashboard

    _folder(tmp_path)
    dash = CohortDashboard(tmp_path)
    assert dash.covariation in dash.children
    assert dash.covariation.views is not None and "covary" in dash.covariation.summary.value
    assert "hwks-error" not in dash.status.value + dash.covariation.message.value


def _reason(panel):
    assert "hwks-error" not in panel.message.value, panel.message.value
    assert panel.views is None and panel.summary.value == ""
    assert panel.controls.layout.display == "none"
    return panel.message.value


def test_no_covariation_says_why(tmp_path):
    from hwks_lab.widgets import CohortDashboard, CovariationPanel

    # a pairwise study: similarity matrices, no cohort fields
    _folder(tmp_path / "pairwise", covariation=False)
    for p in (tmp_path / "pairwise" / "fields").iterdir():
        p.unlink()
    (tmp_path / "pairwise" / "study.json").write_text(json.dumps({"params": {"correspondence": "zoomout"}}))
    dash = CohortDashboard(tmp_path / "pairwise")
    text = _reason(dash.covariation)
    assert "pairwise study" in text and "--correspondence template" in text
    # a template study of 4 subjects: the same words as the warning of the study itself
    manifest, matrices, _ = _study(tmp_path / "few", n=4)
    for m in ("skull", "face"):
        matrices[m].rename_axis("subject").to_csv(tmp_path / "few" / f"{m}_similarity.csv")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert write_covariation(tmp_path / "few", manifest, matrices) == ([], None)
    said = str(caught[-1].message).split("not written: ")[1]
    text = _reason(CovariationPanel(tmp_path / "few"))
    assert "at least 5 subjects" in text and "has 4" in text and said in text
    # skulls only
    (tmp_path / "few" / "face_similarity.csv").unlink()
    assert "no face similarity" in _reason(CovariationPanel(tmp_path / "few"))


def test_panel_with_parts_missing_or_damaged(tmp_path):
    from hwks_lab.widgets import CovariationPanel

    doc = _folder(tmp_path)
    (tmp_path / LOADINGS).unlink()  # a study written before the loadings were saved
    panel = CovariationPanel(tmp_path)
    assert panel.views is None and LOADINGS in panel.message.value
    assert f"{doc['fields']['pls'][0]['r']:.3f}" in panel.summary.value  # the numbers still
    assert f"{doc['fields']['pls'][0]['r']:.3f}" in panel.axis_info.value
    (tmp_path / "covariation.json").write_text("{not json")
    panel.load(tmp_path)  # shown, never raised
    assert "hwks-error" in panel.message.value and panel.summary.value == ""
