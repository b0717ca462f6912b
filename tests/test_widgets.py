"""The widgets built without a browser: assertions on their traits (what would be sent)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("ipywidgets")
pytest.importorskip("pythreejs")

from hwks_lab import descriptors  # noqa: E402
from hwks_lab.correspondence.base import PointMap  # noqa: E402
from hwks_lab.mesh import Mesh  # noqa: E402
from hwks_lab.mesh.shapes import icosphere, torus  # noqa: E402
from hwks_lab.spectral import compute_spectrum  # noqa: E402
from hwks_lab.widgets.colors import colormap_lut, scalar_to_rgb, value_range  # noqa: E402


@pytest.fixture(scope="module")
def bumpy():
    return torus(40, 20, bumps=0.4, seed=3)  # 800 vertices, no symmetry


@pytest.fixture(scope="module")
def bumpy_spectrum(bumpy):
    return compute_spectrum(bumpy, 40, cache=False)


def test_import_hwks_lab_does_not_load_widget_libraries():
    code = ("import sys, hwks_lab, hwks_lab.widgets; hwks_lab.mesh; hwks_lab.descriptors; "
            "print([m for m in ('ipywidgets', 'pythreejs') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# -- colours --------------------------------------------------------------------------
def test_colour_map_ends_and_missing_values():
    lut = colormap_lut("viridis")
    rgb = scalar_to_rgb([0.0, 1.0, -5.0, 9.0, np.nan], 0.0, 1.0, "viridis")
    assert rgb.dtype == np.uint8 and rgb.shape == (5, 3)
    np.testing.assert_array_equal(rgb[0], lut[0])
    np.testing.assert_array_equal(rgb[1], lut[-1])
    np.testing.assert_array_equal(rgb[2], lut[0])      # clipped below
    np.testing.assert_array_equal(rgb[3], lut[-1])     # clipped above
    np.testing.assert_array_equal(rgb[4], [128, 128, 128])


def test_value_range_is_robust_and_never_empty():
    v = np.r_[np.linspace(0, 1, 1000), 1e9]
    lo, hi = value_range(v)
    assert lo == pytest.approx(np.percentile(v, 1)) and hi < 2.0
    assert value_range(np.ones(10)) == (1.0, 2.0)
    assert value_range(v, vmin=-1, vmax=3) == (-1.0, 3.0)


# -- mesh viewer ----------------------------------------------------------------------
def test_viewer_geometry_and_colour_buffer_match_the_mesh(bumpy):
    from hwks_lab.widgets import MeshViewer

    values = bumpy.vertices[:, 2]
    v = MeshViewer(bumpy, values, cmap="magma")
    attrs = v.geometry.attributes
    np.testing.assert_allclose(attrs["position"].array, bumpy.vertices, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(attrs["index"].array.reshape(-1, 3), bumpy.faces)
    assert attrs["color"].normalized and v.colors.dtype == np.uint8
    lo, hi = value_range(values)
    np.testing.assert_array_equal(v.colors, scalar_to_rgb(values, lo, hi, "magma"))
    np.testing.assert_allclose(np.linalg.norm(attrs["normal"].array, axis=1), 1.0, atol=1e-5)
    assert f"{lo:.4g}" in v.colorbar.value and f"{hi:.4g}" in v.colorbar.value
    assert v.material.vertexColors == "VertexColors"
    # no light is a child of the camera ("t.on is not a function" in pythreejs 2.4)
    assert not v.camera.children


def test_viewer_recolour_sends_only_new_colours(bumpy):
    from hwks_lab.widgets import MeshViewer

    v = MeshViewer(bumpy, bumpy.vertices[:, 0])
    position = v.geometry.attributes["position"].array
    before = v.colors.copy()
    v.set_values(bumpy.vertices[:, 1])
    assert (v.colors != before).any()
    assert v.geometry.attributes["position"].array is position  # geometry not rebuilt
    with pytest.raises(ValueError, match="one value per vertex"):
        v.set_values(np.zeros(3))


def test_fit_view_frames_the_bounding_sphere():
    from hwks_lab.widgets import MeshViewer

    s = icosphere(2, radius=3.0)
    mesh = Mesh(s.vertices + [10.0, -4.0, 2.0], s.faces, name="moved")
    v = MeshViewer(mesh)
    target = np.array(v.controls.target)
    # the mesh is drawn moved by mesh_object.position: the camera looks at its centre
    np.testing.assert_allclose(target - v.mesh_object.position, [10.0, -4.0, 2.0], atol=0.05)
    dist = np.linalg.norm(np.array(v.camera.position) - target)
    half_fov = np.radians(v.camera.fov) / 2
    assert 3.0 / np.sin(half_fov) <= dist <= 1.2 * 3.0 / np.sin(half_fov)


def test_first_camera_looks_at_a_face_from_its_front():
    """The widgets' first view follows the rule of every picture: a face-like cap turned to
    look along +x (either winding) is seen from +x, with +y up."""
    from hwks_lab.widgets import MeshViewer

    s = icosphere(3)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    keep = v[:, 2] > 0.3
    tri = f[keep[f].all(axis=1)]
    used = np.unique(tri)
    new = -np.ones(len(v), dtype=int)
    new[used] = np.arange(len(used))
    turned = v[used] @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]]).T     # +z -> +x
    for faces in (new[tri], new[tri][:, ::-1]):
        view = MeshViewer(Mesh(turned * 50.0, faces))
        eye = np.array(view.camera.position) - np.array(view.controls.target)
        np.testing.assert_allclose(eye / np.linalg.norm(eye), (1, 0, 0), atol=1e-6)
        np.testing.assert_allclose(view.camera.up, (0, 1, 0))


def test_viewer_is_shaded_in_its_shader_without_light_objects(bumpy):
    """Light objects fail with ipywidgets 8 (pythreejs issue 388): the shader lights."""
    import pythreejs as p3
    from hwks_lab.widgets import MeshViewer
    from hwks_lab.widgets.shading import headlight_material

    v = MeshViewer(bumpy, bumpy.vertices[:, 2])
    m = v.material
    assert isinstance(m, p3.ShaderMaterial) and m.side == "DoubleSide" and not m.lights
    assert m.vertexColors == "VertexColors"          # the colour buffer reaches the shader
    assert "gl_FrontFacing" in m.fragmentShader      # back faces are told apart
    assert "morphtarget_vertex" in m.vertexShader
    assert not [c for c in v.scene.children if isinstance(c, p3.Light)]
    assert not v.wireframe.value and not m.wireframe
    v.wireframe.value = True
    assert m.wireframe
    with pytest.raises(ValueError, match="unknown shading parameter"):
        headlight_material(glossiness=2.0)


def test_viewer_shows_the_outside_as_front_whatever_the_winding():
    """On a unit sphere the outward normal at a vertex is the vertex itself."""
    from hwks_lab.widgets import MeshViewer

    s = icosphere(3)
    for faces in (s.faces, s.faces[:, ::-1]):            # wound outwards, then inwards
        v = MeshViewer(Mesh(s.vertices, faces))
        sent = v.geometry.attributes["index"].array.reshape(-1, 3).astype(np.int64)
        p = s.vertices[sent]                              # (m, 3, 3)
        winding = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        assert (np.sum(winding * p.mean(axis=1), axis=1) > 0).all()
        normals = v.geometry.attributes["normal"].array
        np.testing.assert_allclose(normals, s.vertices / np.linalg.norm(s.vertices, axis=1,
                                                                         keepdims=True), atol=0.02)


def _browser_pick(viewer, vertex, face):
    """Set the picker's traits as pythreejs does for a hit near ``vertex`` on ``face``."""
    world = viewer._vertices[vertex] + np.asarray(viewer.mesh_object.position)
    others = viewer._vertices[[f for f in face if f != vertex]].mean(axis=0) \
        + np.asarray(viewer.mesh_object.position)
    hit = 0.8 * world + 0.2 * others  # inside the triangle, nearest to ``vertex``
    with viewer.picker.hold_trait_notifications():
        viewer.picker.distance = 1.0
        viewer.picker.face = tuple(int(f) for f in face)
        viewer.picker.point = tuple(float(x) for x in hit)


def test_picking_reports_the_vertex_and_its_value(bumpy):
    from hwks_lab.widgets import MeshViewer

    values = bumpy.vertices[:, 0] * 10
    v = MeshViewer(bumpy, values, label="x10")
    face = bumpy.faces[123]
    _browser_pick(v, int(face[2]), face)
    assert v.picked == face[2]
    assert f"data-vertex='{face[2]}'" in v.pick_info.value
    assert f"{values[face[2]]:.5g}" in v.pick_info.value
    # the marker sits where the vertex is drawn
    np.testing.assert_allclose(np.asarray(v.marker.position) - v.mesh_object.position,
                               bumpy.vertices[face[2]], atol=1e-5)
    assert v.marker.visible
    with v.picker.hold_trait_notifications():  # a click beside the mesh picks nothing
        v.picker.distance = None
        v.picker.point = (0.0, 0.0, 0.0)
    assert v.picked == face[2]
    with pytest.raises(ValueError, match="not on this mesh"):
        v.pick(bumpy.n_vertices)


def test_linked_views_share_a_frame_links_and_one_colour_scale():
    from hwks_lab.widgets import LinkedViews, MeshViewer
    from hwks_lab.widgets.colors import scalar_to_rgb

    small = icosphere(2)
    big = Mesh(icosphere(3).vertices * 3.0 + [5.0, 0.0, 0.0], icosphere(3).faces, name="big")
    a, b = MeshViewer(small), MeshViewer(big)
    va, vb = small.vertices[:, 2], big.vertices[:, 2]   # b's values span 3x a's
    views = LinkedViews([a, b], [va, vb], label="z")
    linked = {(l.source[0], l.source[1], l.target[0], l.target[1]) for l in views.links}
    assert (a.camera, "position", b.camera, "position") in linked
    assert (a.camera, "quaternion", b.camera, "quaternion") in linked
    assert (a.controls, "target", b.controls, "target") in linked
    # one pose frames both: the same camera, the larger bounding sphere
    np.testing.assert_allclose(a.camera.position, b.camera.position)
    assert a._view_radius == b._view_radius == pytest.approx(3.0, rel=1e-3)
    lo, hi = value_range(np.r_[va, vb])
    np.testing.assert_array_equal(a.colors, scalar_to_rgb(va, lo, hi, "viridis"))
    np.testing.assert_array_equal(b.colors, scalar_to_rgb(vb, lo, hi, "viridis"))
    assert (a.vmin, a.vmax) == (b.vmin, b.vmax) == (lo, hi)
    assert f"{lo:.4g}" in views.colorbar.value and a.colorbar.layout.display == "none"
    with pytest.raises(ValueError, match="fields for 2 viewers"):
        views.set_values([va])


def test_screenshot_writes_a_new_png_and_never_overwrites(tmp_path):
    from hwks_lab.widgets import ScreenshotButton

    png = b"\x89PNG\r\n\x1a\n" + bytes(range(40))
    mine = tmp_path / "S01-001.png"
    mine.write_bytes(b"the user's own file")
    button = ScreenshotButton(folder=tmp_path, stem="S01")
    button._on_msg(button, {"png": True, "width": 2, "height": 2}, [memoryview(png)])
    assert mine.read_bytes() == b"the user's own file"
    assert button.last_path == str(tmp_path / "S01-002.png")
    assert (tmp_path / "S01-002.png").read_bytes() == png
    assert button.save(png) == tmp_path / "S01-003.png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["S01-001.png", "S01-002.png",
                                                          "S01-003.png"]  # no temporary left
    with pytest.raises(ValueError, match="not a PNG"):
        button.save(b"GIF89a")
    with pytest.raises(ValueError, match="stem"):
        ScreenshotButton(stem="../up")


# -- descriptor explorer ----------------------------------------------------------------
def test_explorer_hwks_sliders_recolour_from_the_spectrum(bumpy, bumpy_spectrum):
    from hwks_lab.widgets import DescriptorExplorer

    ex = DescriptorExplorer(bumpy, bumpy_spectrum, descriptor="hwks", preset="face")
    H, L = ex.controls["H"], ex.controls["L"]
    assert (H.value, L.value) == (80, 30) and H.max == 100 and H.min == 1
    expected = descriptors.get("hwks", H=80, L=30).compute(bumpy_spectrum)[:, 0]
    np.testing.assert_allclose(ex.values, expected)
    colours, plot = ex.viewer.colors.copy(), ex.filter_plot.value
    H.value = 50
    expected = descriptors.get("hwks", H=50, L=30).compute(bumpy_spectrum)[:, 0]
    np.testing.assert_allclose(ex.values, expected)
    lo, hi = value_range(expected)
    np.testing.assert_array_equal(ex.viewer.colors, scalar_to_rgb(expected, lo, hi, "viridis"))
    assert (ex.viewer.colors != colours).any()
    assert ex.filter_plot.value != plot  # the filter plot follows the slider
    assert "hwks-error" not in ex.status.value
    ex.preset_menu.value = "skull"
    assert (ex.controls["H"].value, ex.controls["L"].value) == (60, 10)


def test_explorer_hks_time_and_wks_energy_become_sliders(bumpy, bumpy_spectrum):
    from hwks_lab.widgets import DescriptorExplorer

    ex = DescriptorExplorer(bumpy, bumpy_spectrum, descriptor="hks")
    t = ex.controls["time_index"]
    t.value = 10
    np.testing.assert_allclose(
        ex.values, descriptors.get("hks", time_index=10).compute(bumpy_spectrum)[:, 0])
    ex.plugin_menu.value = "wks"
    e = ex.controls["energy_index"]
    e.value = 77
    np.testing.assert_allclose(
        ex.values, descriptors.get("wks", energy_index=77).compute(bumpy_spectrum)[:, 0])
    ex.controls["energies"].value = 20  # a coarser grid: the index slider follows
    assert e.max == 20


def test_explorer_shows_a_plugin_error_instead_of_raising(bumpy, bumpy_spectrum):
    from hwks_lab.widgets import DescriptorExplorer

    ex = DescriptorExplorer(bumpy, bumpy_spectrum, descriptor="hwks")
    ex.controls["energies"].value = 5        # H=60 is now off the grid
    ex.controls["energies"].max = 10_000
    ex._updating = True
    ex.controls["H"].max, ex.controls["H"].value = 100, 60
    ex._updating = False
    ex.update()
    assert "hwks-error" in ex.status.value


# -- spectral filters -------------------------------------------------------------------
def test_filters_are_the_heat_and_wave_kernels(bumpy_spectrum):
    from hwks_lab.widgets.filters import spectral_filters

    evals, curves = spectral_filters(descriptors.get("hks", time_index=30), bumpy_spectrum)
    (t,) = descriptors.get("hks", time_index=30).resolve(bumpy_spectrum)["times"]
    np.testing.assert_allclose(next(iter(curves.values())), np.exp(-evals * t))
    hw = descriptors.get("hwks", H=70, L=20)
    r = hw.resolve(bumpy_spectrum)
    _, curves = spectral_filters(hw, bumpy_spectrum, at=np.exp([r["e_high"], r["e_low"]]))
    # each band-pass filter peaks (weight 1) at its own energy
    high, low = curves.values()
    assert high[0] == pytest.approx(1.0) and low[1] == pytest.approx(1.0)


def test_filters_probe_an_unknown_plugin(bumpy_spectrum):
    from hwks_lab.descriptors.base import Descriptor
    from hwks_lab.widgets.filters import spectral_filters

    class Fifth(Descriptor):
        """phi_5(x)^2 alone: its filter is 1 at the fifth non-zero eigenvalue, 0 elsewhere."""
        name = "fifth"

        def __init__(self):
            pass

        def compute(self, spectrum):
            return np.square(spectrum.nonzero()[1][:, 4:5])

    evals, curves = spectral_filters(Fifth(), bumpy_spectrum)
    (w,) = curves.values()
    expected = np.zeros(len(evals))
    expected[4] = 1.0
    np.testing.assert_allclose(w, expected)


# -- correspondence view ----------------------------------------------------------------
def test_correspondence_view_carries_colours_through_the_map(bumpy):
    """B is A with its vertices shuffled: the true map recovers A's colours on B exactly."""
    from hwks_lab.widgets import CorrespondenceView
    from hwks_lab.widgets.correspondence_view import position_colors

    rng = np.random.default_rng(0)
    perm = rng.permutation(bumpy.n_vertices)          # vertex j of B is vertex perm[j] of A
    inv = np.argsort(perm)
    b = Mesh(bumpy.vertices[perm], inv[bumpy.faces], name="shuffled")
    pm = PointMap(p2p_ab=inv, p2p_ba=perm, info={"method": "ground truth"})
    view = CorrespondenceView(bumpy, b, pm)
    # the colour of a point depends on where it is, not on its index
    np.testing.assert_array_equal(view.viewer_b.colors, position_colors(b.vertices))
    np.testing.assert_array_equal(view.viewer_a.colors, position_colors(bumpy.vertices))
    values = bumpy.vertices[:, 0] ** 2
    view = CorrespondenceView(bumpy, b, pm, values_a=values)
    np.testing.assert_array_equal(view.viewer_b.colors, view.viewer_a.colors[perm])
    with pytest.raises(ValueError, match="p2p_ba"):
        CorrespondenceView(bumpy, b, PointMap(inv[:5], perm[:5]))


def test_correspondence_view_marks_the_matched_vertex(bumpy):
    """With the true map of a shuffled copy, a picked vertex's match is the same point."""
    from hwks_lab.widgets import CorrespondenceView

    perm = np.random.default_rng(1).permutation(bumpy.n_vertices)
    inv = np.argsort(perm)
    b = Mesh(bumpy.vertices[perm], inv[bumpy.faces], name="shuffled")
    view = CorrespondenceView(bumpy, b, PointMap(p2p_ab=inv, p2p_ba=perm), values_a=bumpy.vertices[:, 1])
    face = bumpy.faces[40]
    _browser_pick(view.viewer_a, int(face[0]), face)
    assert view.viewer_a.picked == face[0]
    np.testing.assert_array_equal(b.vertices[view.viewer_b.picked], bumpy.vertices[face[0]])
    assert view.viewer_b.marker.visible and "match of vertex" in view.viewer_b.pick_info.value
    face_b = b.faces[77]
    _browser_pick(view.viewer_b, int(face_b[1]), face_b)
    np.testing.assert_array_equal(bumpy.vertices[view.viewer_a.picked], b.vertices[face_b[1]])
    np.testing.assert_allclose(view.viewer_a.camera.position, view.viewer_b.camera.position)


# -- morph ------------------------------------------------------------------------------
def test_morph_targets_reproduce_every_step(bumpy):
    """three.js r97: shown = base + sum_i w_i (target_i - base), w from the keyframe tracks."""
    from hwks_lab.widgets.morph_studio import morph_viewer, set_step

    end = bumpy.with_vertices(bumpy.vertices * [1.3, 0.8, 1.1], name="end")
    steps = [bumpy.with_vertices((1 - a) * bumpy.vertices + a * end.vertices, name=f"M{i}")
             for i, a in enumerate(np.linspace(0, 1, 6))]
    viewer, action = morph_viewer(steps)
    targets = viewer.geometry.morphAttributes["position"]
    assert len(targets) == 5 and viewer.material.morphTargets
    assert len(viewer.mesh_object.morphTargetInfluences) == 5
    tracks = action.clip.tracks
    base = viewer.geometry.attributes["position"].array.astype(np.float64)
    for time in range(6):
        w = [np.interp(time, tr.times, tr.values) for tr in tracks]
        shown = base + sum(wi * (t.array - base) for wi, t in zip(w, targets))
        np.testing.assert_allclose(shown, steps[time].vertices, atol=1e-5)
    set_step(viewer, 3)
    assert viewer.mesh_object.morphTargetInfluences == [0.0, 0.0, 1.0, 0.0, 0.0]
    assert action.mixer.rootObject is viewer.mesh_object


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    from hwks_lab.cohorts.samples import write_samples

    out = tmp_path_factory.mktemp("samples")
    write_samples(out, subjects=4, expression_subjects=1)
    return out


def test_morph_studio_generates_and_plots(samples):
    from hwks_lab.widgets import MorphStudio

    studio = MorphStudio(samples / "manifest.csv", "S01", "S02", modality="face",
                         methods=["hwks"], steps=3, k=30)
    assert "hwks-error" not in studio.status.value, studio.status.value
    assert studio.subject_a.value == "S01/neutral"
    assert len(studio.viewer.geometry.morphAttributes["position"]) == 4
    assert set(studio.curves["method"]) == {"theoretical", "hwks"}
    assert studio.curves_plot.value[:4] == b"\x89PNG"
    assert studio.step.max == 4
    studio.step.value = 2
    assert studio.viewer.mesh_object.morphTargetInfluences[1] == 1.0
    # S1 beside the morph, on one colour scale, cameras linked
    assert studio.views.viewers == [studio.first_viewer, studio.viewer]
    np.testing.assert_array_equal(studio.first_viewer.colors, studio.viewer.colors)
    assert len(studio.views.links) == 3


# -- cohort dashboard -------------------------------------------------------------------
def test_dashboard_ranks_by_face_similarity(tmp_path):
    import pandas as pd

    from hwks_lab.widgets import CohortDashboard

    names = ["A", "B", "C", "D"]
    face = pd.DataFrame([[1, .9, .7, .8], [.9, 1, .6, .5], [.7, .6, 1, .4], [.8, .5, .4, 1]],
                        index=names, columns=names)
    skull = pd.DataFrame([[1, .8, .75, .7], [.8, 1, .5, .6], [.75, .5, 1, .3], [.7, .6, .3, 1]],
                         index=names, columns=names)
    face.to_csv(tmp_path / "face_similarity.csv")
    skull.to_csv(tmp_path / "skull_similarity.csv")
    (tmp_path / "relationship.json").write_text(json.dumps(
        {"pearson": 0.81, "spearman": 0.77, "mantel_r": 0.81, "mantel_p": 0.012}))
    dash = CohortDashboard(tmp_path, reference="A")
    table = dash.ranking_frame()
    assert list(table.index) == ["B", "D", "C"]                     # by face similarity
    assert list(table["skull_rank"]) == [1, 3, 2]
    assert dash.heatmaps.value[:4] == b"\x89PNG"
    assert "mantel" in dash.relationship.value and "significant" in dash.relationship.value
    dash.reference.value = "C"
    assert list(dash.ranking_frame().index) == ["A", "B", "D"]
    from hwks_lab.widgets.dashboard import ranking_table
    labels = ["S1/neutral", "S1/smile", "S2"]
    m = pd.DataFrame(np.eye(3) + 0.5, index=labels, columns=labels)
    assert list(ranking_table(m, m, "S1/neutral").index) == ["S2"]  # not its own expression
    assert len(ranking_table(m, m, "S1/neutral", same_subject=True)) == 2
    assert ">B<" in dash.ranking.value or "B</th>" in dash.ranking.value


def test_dashboard_reports_a_missing_study(tmp_path):
    from hwks_lab.widgets import CohortDashboard

    dash = CohortDashboard(tmp_path / "nowhere")
    dash.load()
    assert "hwks-error" in dash.status.value and "not found" in dash.status.value


def test_dashboard_runs_the_study_then_shows_it(tmp_path, monkeypatch):
    import pandas as pd

    from hwks_lab.studies import runner
    from hwks_lab.widgets import CohortDashboard

    calls = []

    def fake_run_study(manifest, out, **kwargs):
        calls.append((manifest, out, kwargs))
        names = ["P", "Q"]
        for what in ("skull", "face"):
            pd.DataFrame([[1, .5], [.5, 1]], index=names, columns=names).to_csv(
                out / f"{what}_similarity.csv")

    monkeypatch.setattr(runner, "run_study", fake_run_study)
    dash = CohortDashboard(tmp_path, "cohort/manifest.csv", run=True, run_kwargs={"k": 50})
    assert calls == [("cohort/manifest.csv", tmp_path, {"k": 50})]
    assert dash.reference.options == ("P", "Q") and "2 subjects" in dash.status.value
    assert "no relationship.json" in dash.relationship.value


def test_explorer_picks_up_a_plugin_registered_later(bumpy, bumpy_spectrum):
    from hwks_lab.descriptors.base import Descriptor
    from hwks_lab.widgets import DescriptorExplorer

    class Height(Descriptor):
        name = "height_test"
        scalar = True
        tunable = {"power": "exponent"}

        def __init__(self, power: int = 1):
            self.power = power

        def compute(self, spectrum):
            return (np.arange(spectrum.n_vertices, dtype=float) ** self.power)[:, None]

    ex = DescriptorExplorer(bumpy, bumpy_spectrum, descriptor="hks")
    descriptors.register(Height)
    try:
        ex.refresh_plugins()
        ex.plugin_menu.value = "height_test"
        assert isinstance(ex.controls["power"].value, int)
        ex.controls["power"].value = 2
        np.testing.assert_allclose(ex.values, np.arange(bumpy.n_vertices) ** 2.0)
    finally:
        descriptors.unregister("height_test")
