"""Consistent refinement and repair of a cohort's template maps, against ground truth.

Truth that does not come from the code: the sample generator's skulls share one topology
(vertex i is the same anatomical point in every subject); each subject is renumbered and
moved here (``groundtruth.rigid_permuted``), so the true map is known and hidden from the
code. Maps start from the truth spoiled in ways we made: local noise (each vertex sent to a
random near neighbour), a whole-map rotation, a mirror image.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hwks_lab.correspondence import consistent as cs
from hwks_lab.correspondence import groundtruth as gt
from hwks_lab.correspondence import map_guard, map_repair
from hwks_lab.correspondence.fmaps import nearest, neighbour_graph
from hwks_lab.correspondence.template import TemplateMap, identity_template_map
from hwks_lab.errors import HwksError
from hwks_lab.mesh import Mesh
from hwks_lab.cohorts.samples import make_cohort
from stand_ins import flattened_ball

N = 10


@pytest.fixture(scope="module")
def cohort():
    """Renumbered, rotated sample skulls; subject 0 is the template; true maps to it."""
    return _renumbered_cohort(N)


def _renumbered_cohort(n):
    c = make_cohort(subjects=n, seed=3)
    meshes, true_st, true_ts = [], [], []
    for i in range(n):
        m = Mesh(c.skulls[i], c.skull_faces, name=c.subjects[i])
        ident = np.arange(m.n_vertices)
        moved, new_of_old = (m, ident) if i == 0 else gt.rigid_permuted(
            m, ident, gt.rotation("y", 8.0 * i), shift=(3.0 * i, 0.0, 0.0), seed=10 + i)
        meshes.append(moved)
        old_of_new = np.argsort(new_of_old)
        true_st.append(old_of_new)          # subject vertex -> template vertex (same number)
        true_ts.append(new_of_old)          # template vertex j -> subject vertex
    return {"meshes": meshes, "st": true_st, "ts": true_ts, "t": meshes[0]}


def _error_mm(cohort, maps):
    """(N,) mean distance on the template between each map's image and the true one."""
    v = cohort["t"].vertices
    return np.array([np.linalg.norm(v[m.p2p_st] - v[t], axis=1).mean()
                     for m, t in zip(maps, cohort["st"])])


def _noisy(cohort, share=0.4, seed=0):
    """True maps with ``share`` of each direction's matches sent to a random 3D neighbour
    among the 8 nearest vertices (template side for p2p_st, subject side for p2p_ts)."""
    rng = np.random.default_rng(seed)
    nb_t = neighbour_graph(cohort["t"].vertices, 8)
    maps = [identity_template_map(cohort["t"])]
    for m, st, ts in list(zip(cohort["meshes"], cohort["st"], cohort["ts"]))[1:]:
        nb_s = neighbour_graph(m.vertices, 8)
        st, ts = st.copy(), ts.copy()
        for p2p, nb in ((st, nb_t), (ts, nb_s)):
            hit = rng.random(len(p2p)) < share
            p2p[hit] = nb[p2p[hit], rng.integers(1, 8, hit.sum())]
        maps.append(TemplateMap(st, ts))
    return maps


def _spoiled(cohort, i, how):
    """Subject ``i``'s true map composed with a rotation (90 degrees about the vertical
    axis) or a left-right mirror of the template: every match sent to the template vertex
    nearest the turned or mirrored position of the right one."""
    t = cohort["t"].vertices
    c = t.mean(axis=0)
    moved = (t - c) @ (gt.rotation("y", 90.0).T if how == "rotated" else np.diag([-1.0, 1, 1])) + c
    other = nearest(t, moved)[1]           # template vertex j -> its turned/mirrored vertex
    maps = [identity_template_map(cohort["t"])] + [
        TemplateMap(st.copy(), ts.copy()) for st, ts in list(zip(cohort["st"], cohort["ts"]))[1:]]
    maps[i] = TemplateMap(other[cohort["st"][i]], cohort["ts"][i][other])
    return maps


def _slid(cohort, degrees=5.0, seed=0):
    """True maps composed with a small turn of each subject's surface (a random axis,
    ``degrees``): every match moves to the template vertex nearest the turned position of
    the right one. The failure of today's template maps: the whole map slides."""
    rng = np.random.default_rng(seed)
    t = cohort["t"].vertices
    c = t.mean(axis=0)
    maps = [identity_template_map(cohort["t"])]
    for st, ts in list(zip(cohort["st"], cohort["ts"]))[1:]:
        axis = rng.normal(size=3)
        rot = Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis))
        other = nearest(t, (t - c) @ rot.as_matrix().T + c)[1]
        inverse = nearest(t, (t - c) @ rot.as_matrix() + c)[1]
        maps.append(TemplateMap(other[st], ts[inverse]))
    return maps


@pytest.mark.parametrize("spoil", ["slid", "noisy"])
def test_refinement_lowers_the_error_against_the_truth(cohort, spoil):
    maps = _slid(cohort) if spoil == "slid" else _noisy(cohort)
    before = _error_mm(cohort, maps)
    ref = cs.refine_maps(cohort["meshes"], maps, cohort["t"], rounds=2, skip=0,
                         polish_steps=0)     # the groupwise step alone (no spectra)
    after = _error_mm(cohort, ref.maps)
    assert after[0] == 0 and ref.maps[0] is maps[0]           # the template's own map kept
    assert after[1:].mean() < 0.5 * before[1:].mean()
    assert after[1:].max() < before[1:].max()
    # the score it reports fell with the error
    assert ref.score_after[1:].mean() < ref.score_before[1:].mean()


def test_true_maps_score_better_than_slid_ones(cohort):
    """The groupwise criterion itself: the true maps' leave-one-out model error is lower,
    subject by subject, than that of the same maps slid by 5 degrees."""
    mean = cs.cohort_mean([m.vertices for m in cohort["meshes"]],
                          [TemplateMap(st, ts) for st, ts in zip(cohort["st"], cohort["ts"])],
                          cohort["t"].vertices)
    verts = [m.vertices for m in cohort["meshes"]]
    true = cs.model_scores(cs._pose_rows(verts, cohort["ts"], mean), 4)
    slid = cs.model_scores(cs._pose_rows(verts, [m.p2p_ts for m in _slid(cohort)], mean), 4)
    assert np.all(true[1:] < slid[1:])


def test_mean_of_true_maps_is_the_generators_mean_shape(cohort):
    """With the true maps, the cohort mean is the mean of the subjects' posed vertices,
    which is (up to a similarity) the mean of the generated skulls in their own frame."""
    true = [TemplateMap(st, ts) for st, ts in zip(cohort["st"], cohort["ts"])]
    mean = cs.cohort_mean([m.vertices for m in cohort["meshes"]], true, cohort["t"].vertices)
    own = make_cohort(subjects=N, seed=3).skulls.mean(axis=0)
    size = np.sqrt(((own - own.mean(0)) ** 2).sum(1).mean())
    rot, scale, shift = cs.pose(own, mean)
    assert np.sqrt(((scale * own @ rot.T + shift - mean) ** 2).sum(1).mean()) < 0.01 * size


@pytest.mark.parametrize("how", ["rotated", "mirrored"])
def test_spoiled_map_is_found_and_repaired(cohort, how):
    bad = 3
    maps = _spoiled(cohort, bad, how)
    err = _error_mm(cohort, maps)
    assert err[bad] > 20 and err[np.arange(N) != bad].max() == 0
    rep = map_repair.repair_maps(cohort["meshes"], maps, cohort["t"], skip=0)
    assert rep.suspect_before == [bad] and rep.repaired == [bad] and rep.still_suspect == []
    fixed = _error_mm(cohort, rep.maps)
    # the redone map is as good as its rigid start onto the mean (a few mm on these smooth
    # skulls, about 180 mm long), far from the spoiled one
    assert fixed[bad] < min(8.0, 0.1 * err[bad])
    assert all(rep.maps[i] is maps[i] for i in range(N) if i != bad)


def test_a_map_that_cannot_be_redone_stays_suspect(cohort):
    """A subject that is not a skull (a ball in its place) cannot fit the cohort: flagged,
    not replaced."""
    bad = 2
    meshes = list(cohort["meshes"])
    meshes[bad] = Mesh(flattened_ball(meshes[bad].vertices), meshes[bad].faces, name="ball")
    maps = [TemplateMap(st, ts) for st, ts in zip(cohort["st"], cohort["ts"])]
    rep = map_repair.repair_maps(meshes, maps, cohort["t"], skip=0)
    assert rep.still_suspect == [bad] and rep.repaired == []
    assert rep.maps[bad] is maps[bad]


def test_refine_checks_its_input(cohort):
    with pytest.raises(HwksError, match="one map per subject"):
        cs.refine_maps(cohort["meshes"], [], cohort["t"], polish_steps=0)
    few = _noisy(cohort)[:3]
    with pytest.raises(HwksError, match="at least 4 subjects"):
        cs.refine_maps(cohort["meshes"][:3], few, cohort["t"])
    with pytest.raises(HwksError, match="spectra"):
        cs.refine_maps(cohort["meshes"], _noisy(cohort), cohort["t"])   # polish needs them


def test_smoothness_leak_tells_a_rough_map_from_a_smooth_one():
    """The guard of refined maps (:func:`map_guard.smoothness_leak`) against maps whose
    smoothness we made: the identity, a rigid turn of a sphere (smooth, though wrong), and
    the identity with every vertex sent to a random neighbour (rough, though near)."""
    from hwks_lab.mesh.shapes import icosphere
    from hwks_lab.spectral import compute_spectrum

    sphere = icosphere(4)
    spec = compute_spectrum(sphere, 100, cache=False)
    n = sphere.n_vertices
    identity = map_guard.smoothness_leak(np.arange(n), spec, spec)
    turned_points = sphere.vertices @ Rotation.from_euler("y", 20, degrees=True).as_matrix().T
    turned = map_guard.smoothness_leak(nearest(sphere.vertices, turned_points)[1], spec, spec)
    rng = np.random.default_rng(0)
    nb = neighbour_graph(sphere.vertices, 6)
    jittered = nb[np.arange(n), rng.integers(1, 6, n)]
    rough = map_guard.smoothness_leak(jittered, spec, spec)
    assert identity < 1e-10
    assert turned < 0.02            # a rotation keeps each eigenspace: only the sampling leaks
    assert rough > 5 * max(turned, 1e-3)


def test_the_best_fitting_subjects_correct_the_slid_ones():
    """Half the cohort right, half slid by 5 degrees: the shape model is made of the
    subjects that fit best (the right ones), so the slid maps come back and the right ones
    stay right. A model of the worst-fitting subjects would be a model of the slides."""
    c20 = _renumbered_cohort(20)
    right = [identity_template_map(c20["t"])] + [
        TemplateMap(st.copy(), ts.copy()) for st, ts in list(zip(c20["st"], c20["ts"]))[1:]]
    slid = _slid(c20)
    maps = right[:10] + slid[10:]
    before = _error_mm(c20, maps)
    ref = cs.refine_maps(c20["meshes"], maps, c20["t"], rounds=2, skip=0, polish_steps=0)
    after = _error_mm(c20, ref.maps)
    assert before[1:10].max() == 0 and before[10:].mean() > 1.0
    assert after[10:].mean() < 0.4 * before[10:].mean()
    assert after[1:10].mean() < 0.4 * before[10:].mean()


def test_a_second_search_from_turned_starts_mends_a_slid_map_the_rounds_leave():
    """8 right maps, 3 slid by 5 degrees and one turned by 25 in a cohort of 12: the rounds
    bring the turned one back but leave one slid map over 5 mm, which the model of the
    others fits worst; searched again from turned starts (:func:`consistent.search_again`)
    it comes right. Without the second search (``second_factor`` inf) it stays wrong."""
    c12 = _renumbered_cohort(12)
    right = [identity_template_map(c12["t"])] + [
        TemplateMap(st.copy(), ts.copy()) for st, ts in list(zip(c12["st"], c12["ts"]))[1:]]
    maps = right[:8] + _slid(c12)[8:11] + [_slid(c12, degrees=25.0, seed=1)[11]]
    kw = dict(rounds=2, skip=0, polish_steps=0)
    without = _error_mm(c12, cs.refine_maps(c12["meshes"], maps, c12["t"], **kw,
                                            second_factor=np.inf).maps)
    ref = cs.refine_maps(c12["meshes"], maps, c12["t"], **kw)
    after = _error_mm(c12, ref.maps)
    wrong = int(np.argmax(without))
    assert without[wrong] > 5.0 and wrong in ref.searched_again
    assert after[wrong] < 1.0 and after.max() < 1.0
    assert ref.poorly_fitted == []
    assert cs.refine_maps(c12["meshes"], maps, c12["t"], **kw,
                          second_factor=np.inf).searched_again == []


@pytest.mark.parametrize("subject", [3, 6])
def test_the_pose_search_mends_a_map_slid_by_a_shift(cohort, subject):
    """A map slid by 8 mm along x (every match moved to the template vertex nearest its
    right one shifted): :func:`consistent.fit_pose` with the model of the others' true maps
    finds a pose with a shift, and the map comes back under 0.5 mm (5 mm before)."""
    verts = [m.vertices for m in cohort["meshes"]]
    true = [TemplateMap(st, ts) for st, ts in zip(cohort["st"], cohort["ts"])]
    mean = cs.cohort_mean(verts, true, cohort["t"].vertices)
    rows = cs._pose_rows(verts, cohort["ts"], mean)
    tv = cohort["t"].vertices
    shift = np.array([8.0, 0.0, 0.0])
    other, inverse = nearest(tv, tv + shift)[1], nearest(tv, tv - shift)[1]
    start = TemplateMap(other[cohort["st"][subject]], cohort["ts"][subject][inverse])
    found, _ = cs.fit_pose(verts[subject], start.p2p_ts, mean,
                           cs.shape_model(np.delete(rows, subject, 0), cs.MODES))
    before, after = (_error_mm(cohort, [m] * N)[subject] for m in (start, found))
    assert before > 4.0 and after < 0.5
    assert np.abs(found.info["pose_search"]["shift"]).max() > 1.0


def test_a_subject_the_model_cannot_fit_is_poorly_fitted():
    """A ball in a skull's place: the second search finds no pose that the cohort's shape
    model fits, so it is listed as poorly fitted, and it is the worst-fitted subject. The
    list is a warning, not a verdict: a right map of a skull far from the others may be
    on it too (here one of the 10 others)."""
    c12 = _renumbered_cohort(12)
    meshes = list(c12["meshes"])
    meshes[5] = Mesh(flattened_ball(meshes[5].vertices), meshes[5].faces, name="ball")
    maps = [TemplateMap(st, ts) for st, ts in zip(c12["st"], c12["ts"])]
    ref = cs.refine_maps(meshes, maps, c12["t"], rounds=1, skip=0, polish_steps=0)
    assert 5 in ref.poorly_fitted and 5 in ref.searched_again and len(ref.poorly_fitted) <= 2
    assert int(np.argmax(ref.score_after)) == 5


def test_the_cohort_guard_tolerates_a_little_roughness_only_where_the_cohort_is_smooth():
    """:func:`map_guard.cohort_guard`: at a median leak ratio up to the bound a refined map
    is used up to the tolerance times its own map's leak; above the bound only where it is
    not above it."""
    own = np.array([1.0, 1.0, 1.0, 1.0, 1.0])
    near = np.array([0.8, 0.9, 1.05, 1.3, 2.0])      # median 1.05
    use, ratio, tol = map_guard.cohort_guard(near, own, ratio=1.1, tolerance=1.2)
    assert ratio == pytest.approx(1.05) and tol == 1.2
    np.testing.assert_array_equal(use, [True, True, True, False, False])
    rough = np.array([0.8, 1.15, 1.3, 1.0, 2.0])     # median 1.15
    use, ratio, tol = map_guard.cohort_guard(rough, own, ratio=1.1, tolerance=1.2)
    assert ratio == pytest.approx(1.15) and tol == 1.0
    np.testing.assert_array_equal(use, [True, False, False, True, False])
    use, _, _ = map_guard.cohort_guard(rough, own, ratio=1.2, tolerance=1.2)
    np.testing.assert_array_equal(use, [True, True, False, True, False])
    with pytest.raises(ValueError, match="4 refined and 5 own"):
        map_guard.cohort_guard(rough[:4], own)


@pytest.mark.parametrize("renew", [0.0, 0.5, 1.01])
def test_moving_nearest_is_the_trees_answer(renew):
    """The pose search's nearest points from candidate lists are the KD tree's, exactly,
    for queries moved a little and far (rotations up to 12 degrees, shifts of a few units,
    the points being about 4.6 apart), for queries on the cloud and off it, whether the
    anchor moves often (``renew`` 0), sometimes, or never (1.01: the tree answers the
    rest). Checked against a brute-force argmin over all rows."""
    rng = np.random.default_rng(1)
    u = rng.normal(size=(1500, 3))
    points = 50.0 * u / np.linalg.norm(u, axis=1, keepdims=True)
    points *= 1 + 0.05 * rng.random((1500, 1))
    w = rng.normal(size=(800, 3))
    queries = 50.0 * w / np.linalg.norm(w, axis=1, keepdims=True) * rng.uniform(0.0, 2.0, (800, 1))

    def brute(q):
        return np.argmin(((points[None, :, :] - q[:, None, :]) ** 2).sum(axis=2), axis=1)

    nearest_rows = cs.MovingNearest(cKDTree(points), queries, renew=renew)
    at_rest, changed = brute(queries), 0
    for deg in (0.0, 0.25, 1.0, 3.0, 12.0, 0.5, 6.0):
        for axis in "xyz":
            q = queries @ Rotation.from_euler(axis, deg, degrees=True).as_matrix().T
            q = q + rng.normal(scale=2.0, size=3) * deg / 12.0
            got = nearest_rows.query(q)
            np.testing.assert_array_equal(got, brute(q))
            changed += int((got != at_rest).sum())
    assert changed > 1000    # the moves change many answers: the first ones would be wrong
