"""Descriptors: the conformance suite over every registered one, analytic truths, identities,
the pyFM reference, and the ``describe`` / ``gallery`` verbs."""

from __future__ import annotations

import numpy as np
import pytest

from hwks_lab import descriptors
from hwks_lab.descriptors.grids import energy_grid, heat_times, log_filters
from hwks_lab.descriptors.hks import hks
from hwks_lab.descriptors.hwks import hwks, hwks_levels, log_hwks_factor
from hwks_lab.descriptors.wks import wks
from hwks_lab.mesh import Mesh, shapes
from hwks_lab.spectral import Spectrum, compute_spectrum

K_SMALL = 60


def _spectrum(mesh, k=K_SMALL):
    return compute_spectrum(mesh, k, cache=False)


@pytest.fixture(scope="session")
def torus():
    """A bumpy torus without symmetries: simple eigenvalues, so eigenvectors are defined."""
    return shapes.torus(40, 20, bumps=0.6, seed=1)


@pytest.fixture(scope="session")
def torus_spec(torus):
    return _spectrum(torus)


@pytest.fixture(scope="session")
def moved_spec(torus):
    """The same torus after a rotation and a translation."""
    q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    return _spectrum(torus.with_vertices(torus.vertices @ q.T + [3.0, -1.0, 2.0]))


@pytest.fixture(scope="session")
def permuted(torus):
    """(perm, spectrum) of the torus with its vertices renumbered: row i is old vertex perm[i]."""
    perm = np.random.default_rng(4).permutation(torus.n_vertices)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    return perm, _spectrum(Mesh(torus.vertices[perm], inv[torus.faces]))


@pytest.fixture(scope="session")
def sphere_specs():
    """Icospheres 3 and 4 with k = 100 = (9+1)^2: every eigenspace l <= 9 complete."""
    return [compute_spectrum(shapes.icosphere(s), 100, cache=False) for s in (3, 4)]


def _close_up_to_scale(a, b, rtol):
    scale = np.maximum(np.abs(a).max(axis=0), 1e-300)
    return np.max(np.abs(a - b) / scale) < rtol


def _align_signs(a, ref):
    return a * np.where(np.sum(a * ref, axis=0) < 0, -1.0, 1.0)[None, :]


# -- conformance suite: every registered descriptor -----------------------------------------

@pytest.fixture(params=descriptors.available())
def desc(request):
    return descriptors.get_class(request.param)()


def test_finite_documented_shape_and_dtype(desc, torus_spec):
    values = desc.compute(torus_spec)
    assert isinstance(values, np.ndarray) and values.dtype == np.float64
    assert values.ndim == 2 and values.shape[0] == torus_spec.n_vertices
    assert np.all(np.isfinite(values))
    if desc.scalar:
        assert values.shape[1] == 1
    if desc.dim(torus_spec) is not None:
        assert values.shape[1] == desc.dim(torus_spec)


def test_deterministic(desc, torus_spec):
    np.testing.assert_array_equal(desc.compute(torus_spec), desc.compute(torus_spec))


def test_invariant_to_rigid_motion(desc, torus_spec, moved_spec):
    a, b = desc.compute(torus_spec), desc.compute(moved_spec)
    if not desc.sign_invariant:  # GPS: eigenvector signs are a convention, compare up to them
        b = _align_signs(b, a)
    assert _close_up_to_scale(a, b, 1e-6)


def test_invariant_to_vertex_permutation(desc, torus_spec, permuted):
    perm, spec = permuted
    a, b = desc.compute(torus_spec)[perm], desc.compute(spec)
    if not desc.sign_invariant:
        b = _align_signs(b, a)
    assert _close_up_to_scale(a, b, 1e-6)


def test_parameters_round_trip(desc):
    namespace = {type(desc).__name__: type(desc)}
    again = eval(repr(desc), namespace)  # noqa: S307 - the repr is the constructor call
    assert again == desc and hash(again) == hash(desc)
    twin = desc.clone()
    assert twin == desc and twin is not desc
    assert twin.get_params() == desc.get_params()
    for preset, params in type(desc).presets.items():
        built = descriptors.get(desc.name, preset=preset)
        assert all(getattr(built, k) == v for k, v in params.items())


def test_gps_depends_on_eigenvector_signs(torus_spec):
    """SPEC: GPS is not comparable across shapes as it is; HKS, WKS, HWKS do not care."""
    flipped_vecs = np.array(torus_spec.eigenvectors)
    flipped_vecs[:, 3] *= -1
    flipped = Spectrum(torus_spec.eigenvalues, flipped_vecs, torus_spec.mass, torus_spec.zero_tol)
    g0, g1 = descriptors.compute(torus_spec, "gps"), descriptors.compute(flipped, "gps")
    np.testing.assert_allclose(g1[:, 2], -g0[:, 2])
    for name in ("hks", "wks", "hwks"):
        np.testing.assert_allclose(descriptors.compute(flipped, name),
                                   descriptors.compute(torus_spec, name), rtol=1e-12)


def test_zero_eigenvalues_do_not_enter(torus_spec):
    """A second component adds a zero eigenvalue; descriptors must not see it."""
    n = torus_spec.n_vertices
    extra = np.full((n, 1), 1.0 / np.sqrt(torus_spec.mass.sum()))
    two = Spectrum(np.concatenate([[0.0], torus_spec.eigenvalues]),
                   np.hstack([extra, torus_spec.eigenvectors]), torus_spec.mass,
                   torus_spec.zero_tol)
    assert two.n_zero == 2
    for name in ("gps", "hks", "wks", "hwks"):
        np.testing.assert_array_equal(descriptors.compute(two, name),
                                      descriptors.compute(torus_spec, name))


def test_kernels_match_the_plain_product(torus_spec):
    from hwks_lab.descriptors.kernels import nonzero_pairs, squared_matmul

    evals, evecs = nonzero_pairs(torus_spec)
    ref_evals, ref_evecs = torus_spec.nonzero()
    np.testing.assert_array_equal(evecs, ref_evecs)
    assert np.shares_memory(evecs, torus_spec.eigenvectors)  # a view, not a copy
    odd = Spectrum(np.array([1.0, 0.0, 2.0]), np.eye(3), np.ones(3), 1e-8)  # not ascending
    np.testing.assert_array_equal(nonzero_pairs(odd)[1], odd.nonzero()[1])
    w = np.random.default_rng(1).random((evecs.shape[1], 7))
    w[0, 0] = 1e-310  # subnormal: flushed to zero, far below rounding of the sum
    np.testing.assert_allclose(squared_matmul(evecs, w, block_rows=97), evecs**2 @ w,
                               rtol=1e-13)


# -- analytic truths -----------------------------------------------------------------------

@pytest.mark.parametrize("name,bound", [("hks", 0.02), ("wks", 0.06), ("hwks", 0.03)])
def test_constant_on_sphere_up_to_discretisation(sphere_specs, name, bound):
    """On a sphere every descriptor but GPS is constant: the error shrinks with refinement."""
    spreads = []
    for spec in sphere_specs:
        v = descriptors.compute(spec, name)
        spreads.append(np.max((v.max(axis=0) - v.min(axis=0)) / np.abs(v.mean(axis=0))))
    assert spreads[1] < bound
    assert spreads[1] < 0.5 * spreads[0]


def test_hks_small_time_tracks_gaussian_curvature():
    """Sun et al.: HKS(x, t) = 1/(4 pi t) + K(x)/(12 pi) + O(t), on an ellipsoid."""
    a, b, c = 1.0, 0.8, 0.6
    mesh = shapes.ellipsoid(a, b, c, subdivisions=4)
    spec = compute_spectrum(mesh, 100, cache=False)
    x, y, z = mesh.vertices.T
    gauss = 1.0 / (a * a * b * b * c * c * (x * x / a**4 + y * y / b**4 + z * z / c**4) ** 2)
    evals, evecs = spec.nonzero()
    t = heat_times(evals, 10)[0]
    # the zero eigenpair (1/area) is left out of HKS: add it back to compare with the expansion
    rest = hks(evals, evecs, [t])[:, 0] + 1.0 / mesh.area - 1.0 / (4 * np.pi * t)
    assert np.corrcoef(rest, gauss)[0, 1] > 0.97
    slope = np.polyfit(gauss, rest, 1)[0]
    assert 0.6 < slope * 12 * np.pi < 1.2  # measured 0.83 (O(t) terms, k = 100)


def test_paper_grid_matches_eq_12():
    """SPEC's grid equals the printed closed forms of eq. 12 with q = c."""
    rng = np.random.default_rng(0)
    evals = np.sort(rng.uniform(0.3, 500.0, 300))
    n, c = 100, 7.0
    e, sigma = energy_grid(evals, n, "paper", c)
    la, lb = np.log(evals.min()), np.log(evals.max())
    e_min = (n + 2 * c) / (n + 4 * c) * la + 2 * c / (n + 4 * c) * lb
    e_max = 2 * c / (n + 4 * c) * la + (n + 2 * c) / (n + 4 * c) * lb
    diff = n / ((n - 1) * (n + 4 * c)) * (lb - la)
    np.testing.assert_allclose(e, e_min + np.arange(n) * diff, rtol=1e-13)
    assert np.isclose(e[-1], e_max) and np.isclose(sigma, c * (e_max - e_min) / n)


def test_wks_scale_invariance_depends_on_grid(torus_spec):
    """Scaling a mesh by s: lambda -> lambda/s^2, phi -> phi/s. WKS*s^2 is unchanged on the
    paper's and pyFM's grids, not on Aubry's (log lambda_K / 1.02)."""
    s = 3.0
    big = Spectrum(torus_spec.eigenvalues / s**2, torus_spec.eigenvectors / s,
                   torus_spec.mass * s**2, torus_spec.zero_tol / s**2)
    for grid in ("paper", "pyfm"):
        np.testing.assert_allclose(descriptors.compute(big, "wks", grid=grid) * s**2,
                                   descriptors.compute(torus_spec, "wks", grid=grid), rtol=1e-9)
    assert not np.allclose(descriptors.compute(big, "wks", grid="aubry") * s**2,
                           descriptors.compute(torus_spec, "wks", grid="aubry"), rtol=1e-3)


# -- identities ------------------------------------------------------------------------------

def test_hwks_factor_is_sum_of_filter_ratios(torus_spec):
    evals, evecs = torus_spec.nonzero()
    for H, L in ((60, 10), (80, 30), (30, 80)):
        e_h, e_l, sigma = hwks_levels(evals, H, L)
        log_g = log_filters(evals, [e_h, e_l], sigma)  # (2, K)
        ratio_sum = np.sum(np.exp(log_g[0]) / np.exp(log_g[1]))
        assert np.isclose(np.exp(log_hwks_factor(evals, e_h, e_l, sigma)), ratio_sum, rtol=1e-12)
        w = wks(evals, evecs, [e_h, e_l], sigma)  # (n, 2), eq. 11
        np.testing.assert_allclose(hwks(evals, evecs, e_h, e_l, sigma),
                                   ratio_sum * w[:, 0] / w[:, 1], rtol=1e-10)


def test_hwks_log_domain_does_not_overflow(torus_spec):
    """A small variance factor makes H_e overflow float64; the log form stays finite."""
    evals, _ = torus_spec.nonzero()
    e_h, e_l, sigma = hwks_levels(evals, 95, 5, variance=0.5)
    with np.errstate(over="ignore"):
        naive = np.sum(np.exp((e_h - e_l) * (2 * np.log(evals) - e_h - e_l) / (2 * sigma**2)))
    assert np.isinf(naive)
    logged = descriptors.compute(torus_spec, "hwks", H=95, L=5, variance=0.5, log=True)
    assert np.all(np.isfinite(logged)) and logged.max() > 710
    with pytest.raises(ValueError, match="log=True"):
        descriptors.compute(torus_spec, "hwks", H=95, L=5, variance=0.5)
    np.testing.assert_allclose(descriptors.compute(torus_spec, "hwks", log=True),
                               np.log(descriptors.compute(torus_spec, "hwks")), rtol=1e-12)


def test_single_energy_and_single_time_are_scalar(torus_spec):
    full = descriptors.compute(torus_spec, "wks")
    one = descriptors.get("wks", energy_index=37)
    assert one.scalar and not descriptors.get("wks").scalar
    np.testing.assert_allclose(one.compute(torus_spec)[:, 0], full[:, 36], rtol=1e-13)
    h = descriptors.get("hks", time_index=5)
    assert h.scalar
    np.testing.assert_allclose(h.compute(torus_spec)[:, 0],
                               descriptors.compute(torus_spec, "hks")[:, 4], rtol=1e-13)
    explicit = descriptors.compute(torus_spec, "wks", energies=[1.5, 2.5], sigma=0.2)
    evals, evecs = torus_spec.nonzero()
    np.testing.assert_allclose(explicit, wks(evals, evecs, [1.5, 2.5], 0.2), rtol=1e-13)


def test_bad_parameters_raise_readable_errors():
    for name, params in (("hwks", {"H": 0}), ("hwks", {"H": 101}), ("wks", {"grid": "x"}),
                         ("wks", {"energies": 0}), ("hks", {"time_index": 200}),
                         ("gps", {"n_eigen": -1})):
        with pytest.raises(ValueError, match=name):
            descriptors.get(name, **params)


# -- reference: pyFM from the same eigenpairs ----------------------------------------------

@pytest.fixture(scope="module")
def pyfm_signatures():
    return pytest.importorskip("pyFM.signatures")


def test_wks_matches_pyfm_on_its_grid(pyfm_signatures, torus_spec):
    ref = pyfm_signatures.auto_WKS(torus_spec.eigenvalues, torus_spec.eigenvectors, 100,
                                   scaled=True)
    ours = descriptors.compute(torus_spec, "wks", grid="pyfm")
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=0)
    evals, evecs = torus_spec.nonzero()
    e, sigma = energy_grid(evals, 100, "paper")  # the array layer on the paper's grid
    for scaled in (True, False):
        np.testing.assert_allclose(wks(evals, evecs, e, sigma, scaled=scaled),
                                   pyfm_signatures.WKS(evals, evecs, e, sigma, scaled=scaled),
                                   rtol=1e-10, atol=0)


def test_hks_matches_pyfm(pyfm_signatures, torus_spec):
    evals, evecs = torus_spec.nonzero()
    t = heat_times(evals, 50)
    for scaled in (True, False):
        np.testing.assert_allclose(hks(evals, evecs, t, scaled=scaled),
                                   pyfm_signatures.HKS(evals, evecs, t, scaled=scaled),
                                   rtol=1e-10, atol=0)
    # pyFM's auto_HKS keeps the zero eigenpair (a constant phi_0^2 = 1/area); same time grid
    ref = pyfm_signatures.auto_HKS(torus_spec.eigenvalues, torus_spec.eigenvectors, 50,
                                   scaled=False)
    phi0_sq = torus_spec.eigenvectors[:, :1] ** 2
    np.testing.assert_allclose(descriptors.compute(torus_spec, "hks", times=50) + phi0_sq, ref,
                               rtol=1e-10, atol=0)


# -- command line ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def torus_file(tmp_path_factory, torus):
    """A PLY of the torus plus one unreferenced vertex that clean-up removes (file vertex n)."""
    from hwks_lab.mesh import write_ply

    path = tmp_path_factory.mktemp("describe") / "torus.ply"
    write_ply(path, np.vstack([torus.vertices, [[5.0, 5.0, 5.0]]]), torus.faces)
    return path


def _cli(*argv):
    from hwks_lab.cli import main

    return main([str(a) for a in argv])


def test_describe_npy_is_in_file_order_with_nan_rows(torus_file, tmp_path, capsys):
    from hwks_lab.mesh import load_mesh

    mesh = load_mesh(torus_file)  # float32 coordinates, as written
    out = tmp_path / "hwks.npy"
    assert _cli("describe", torus_file, "--preset", "skull", "--param", "H=60", "--param", "L=10",
                "-k", K_SMALL, "--out", out) == 0
    arr = np.load(out)
    n = mesh.n_vertices
    assert arr.shape == (n + 1, 1) and arr.dtype == np.float64
    assert np.all(np.isnan(arr[n])) and np.all(np.isfinite(arr[:n]))
    # the file's vertices are the mesh's here (same order), so the rows are the same values
    expected = descriptors.compute(_spectrum(mesh), "hwks", preset="skull")
    np.testing.assert_allclose(arr[:n], expected, rtol=1e-8)
    assert "HWKS(H=60, L=10" in capsys.readouterr().out


def test_describe_csv_ply_and_json(torus_file, tmp_path, capsys):
    import json

    csv = tmp_path / "wks.csv"
    assert _cli("describe", torus_file, "--descriptor", "wks", "--param", "energies=4",
                "-k", K_SMALL, "--out", csv, "--json") == 0
    report = json.loads(capsys.readouterr().out)
    assert report["columns"] == 4 and report["params"]["energies"] == 4
    lines = csv.read_text().splitlines()
    assert lines[0] == "vertex,wks_1,wks_2,wks_3,wks_4"
    assert len(lines) == 1 + report["file_vertices"] and lines[-1].endswith("nan")
    ply = tmp_path / "hks.ply"
    assert _cli("describe", torus_file, "--descriptor", "hks", "--param", "times=3",
                "--column", 2, "-k", K_SMALL, "--out", ply) == 0
    header = ply.read_bytes().split(b"end_header")[0].decode()
    for prop in ("property uchar red", "property uchar blue", "property float hks_2"):
        assert prop in header


def test_param_values_are_python_literals():
    from hwks_lab.cli.descriptor_verbs import parse_params

    assert parse_params(["H=60", "grid=pyfm", "energies=[1.5, 2.0]", "variance=none",
                         "log=True", "sigma=0.25"]) == {
        "H": 60, "grid": "pyfm", "energies": [1.5, 2.0], "variance": None, "log": True,
        "sigma": 0.25}
    with pytest.raises(ValueError, match="NAME=VALUE"):
        parse_params(["H60"])


@pytest.mark.parametrize("argv,message", [
    (["--descriptor", "nope"], "installed: gps, hks, wks, hwks"),
    (["--param", "H=500"], "1..100"),
    (["--param", "bogus=1"], "parameters:"),
    (["--preset", "giraffe"], "presets:"),
    (["--out", "x.txt"], ".npy, .csv, .ply"),
])
def test_describe_errors_are_one_line(torus_file, capsys, argv, message):
    assert _cli("describe", torus_file, "-k", K_SMALL, *argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hwks-lab: error:") and "\n" not in err and message in err


def test_gallery_writes_pictures(tmp_path, capsys):
    from hwks_lab.mesh import write_ply

    skull, face = tmp_path / "skull.ply", tmp_path / "face.ply"
    s = shapes.torus(24, 12, bumps=0.6, seed=2)
    write_ply(skull, s.vertices, s.faces)
    f = shapes.rectangle(1.0, 1.2, 14, 14)
    write_ply(face, f.vertices + [0, 0, 0.1] * np.sin(f.vertices[:, :1] * 3), f.faces)
    out = tmp_path / "gallery"
    assert _cli("gallery", skull, face, "--out", out, "-k", 40, "--no-cache") == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["comparison.png", "gallery.json", "gps.png", "hks.png", "hwks.png", "wks.png"]
    for p in out.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


def test_render_mesh_colours_by_values():
    from hwks_lab.render import render_grid, render_mesh

    s = shapes.icosphere(2)
    ax = render_mesh(s, s.vertices[:, 2], view="front", title="z")
    assert ax.get_title() == "z" and len(ax.figure.axes) == 2  # the mesh and its colour bar
    coll = ax.collections[0]
    assert len(coll.get_paths()) == s.n_faces
    fig = render_grid([(s, s.vertices[:, 0], "x"), (s, np.full(s.n_vertices, np.nan), None)],
                      ncols=1, view=(30, 40))
    assert len(fig.axes) == 4
    with pytest.raises(ValueError, match="values for"):
        render_mesh(s, np.zeros(3))


def test_describe_real_face(tmp_path):
    from conftest import requires_real

    path = requires_real("faces", "goast", "neutral.ply")
    out = tmp_path / "face.npy"
    assert _cli("describe", path, "--preset", "face", "-k", 50, "--no-cache", "--out", out) == 0
    arr = np.load(out)
    assert arr.ndim == 2 and arr.shape[1] == 1 and np.isfinite(arr).mean() > 0.99
