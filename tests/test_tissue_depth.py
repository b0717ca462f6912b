"""Soft-tissue depth against analytic truths: a parallel surface of an ellipsoid lies at the
same distance g along every normal and from every nearest point."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from hwks_lab.geometry import vertex_normals
from hwks_lab.mesh.depth import tissue_depth
from hwks_lab.mesh.shapes import ellipsoid


def _shell(gap, open_front=False, flip=False):
    bone = ellipsoid(60.0, 50.0, 40.0, subdivisions=5)
    n = vertex_normals(bone.vertices, bone.faces)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    if np.mean(np.sum(n * bone.vertices, axis=1)) < 0:
        n = -n
    skin_v = bone.vertices + gap * n            # the parallel surface at distance gap
    faces = bone.faces
    if open_front:  # an open face mesh: the front half only
        faces = faces[(skin_v[faces][:, :, 2] > 0).all(axis=1)]
    if flip:
        faces = faces[:, ::-1]
    return SimpleNamespace(vertices=skin_v, faces=faces), bone


@pytest.mark.parametrize("open_front,flip", [(False, False), (True, False), (True, True)])
def test_depth_of_a_parallel_ellipsoid_is_the_gap(open_front, flip):
    gap = 6.0
    skin, bone = _shell(gap, open_front, flip)
    used = np.unique(skin.faces)
    along, nearest = tissue_depth(skin, bone)
    along, nearest = along[used], nearest[used]
    assert np.isfinite(along).all()
    assert np.median(np.abs(along - gap)) < 0.01 * gap
    assert np.percentile(np.abs(along - gap), 95) < 0.05 * gap
    assert np.percentile(np.abs(nearest - gap), 95) < 0.05 * gap


def test_a_ray_that_meets_no_bone_is_nan():
    skin, bone = _shell(6.0)
    far = SimpleNamespace(vertices=skin.vertices + [500.0, 0, 0], faces=skin.faces)
    along, nearest = tissue_depth(far, bone)
    assert np.isnan(along).mean() > 0.3 and np.all(nearest > 300)


def test_sample_generator_depths_agree_with_the_t_table(real_data):
    """Every depth of the sample generator's table lies within the T-table's SD of its
    published adult mean (the closest published landmark, SAMPLE_TO_TTABLE)."""
    from hwks_lab.cohorts.samples_head import TISSUE_DEPTHS, VAULT_DEPTH
    from hwks_lab.studies.tissue_depth import SAMPLE_TO_TTABLE, read_t_table

    table = read_t_table(real_data / "tissue-depth" / "t-table-2023.csv")
    rows = [(name, depth, SAMPLE_TO_TTABLE[name]) for name, _, _, depth in TISSUE_DEPTHS]
    rows.append(("vault", VAULT_DEPTH, "vertex"))
    departures = [(n, d, ref, *table[ref]) for n, d, ref in rows
                  if abs(d - table[ref][0]) > table[ref][1]]
    assert not departures, departures


def test_cohort_depth_of_parallel_shells_and_the_landmark_table(tmp_path):
    from hwks_lab.studies.tissue_depth import cohort_depth, landmark_table

    skins, bones = zip(*[_shell(g) for g in (5.0, 6.0, 7.0)])
    d = cohort_depth(np.array([b.vertices for b in bones]), np.array([s.vertices for s in skins]),
                     bones[0].faces, skins[0].faces)
    assert np.median(d["mean"]) == pytest.approx(6.0, rel=0.01)
    assert np.median(d["sd"]) == pytest.approx(1.0, rel=0.05)
    assert (d["count"] == 3).all()
    text = landmark_table(d, {"glabella": 0}, {"glabella": (5.5, 1.0)})
    assert text.splitlines()[1].split(",")[6:] == ["glabella", "5.5", "1.0"]


def test_a_ray_through_an_opening_is_not_a_depth():
    """A hole in the bone under the skin: the ray meets the far side, not a depth."""
    skin, bone = _shell(6.0)
    keep = ~(bone.vertices[bone.faces][:, :, 2] > 30).any(axis=1)   # a hole at the front pole
    holed = SimpleNamespace(vertices=bone.vertices, faces=bone.faces[keep])
    along, nearest = tissue_depth(skin, holed)
    pole = np.argmax(skin.vertices[:, 2])
    assert np.isnan(along[pole]) and nearest[pole] > 6.0
    assert np.nanmax(along) < 2 * nearest.max()
