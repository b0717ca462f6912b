"""Issue 27, trust: no p-value without a statistic, no interval without distinct resamples,
a header that names each column once, no invented unit, one writer per output folder, no
file replaced that the toolkit did not make, no hang on a file that is not a regular file."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hwks_lab.manifest import ManifestError, read_manifest, write_manifest
from hwks_lab.stats import covariation as cv
from hwks_lab.stats import mantel as stats

from test_study import make_cohort, study


def _cli(*args, cwd=None, env=None, timeout=180):
    return subprocess.run([sys.executable, "-m", "hwks_lab.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          env={**os.environ, **(env or {})})


# ---------------------------------------------------------------------------------------
# (1) an undefined statistic has an undefined p
# ---------------------------------------------------------------------------------------
def test_a_correlation_of_constant_values_has_no_p():
    rng = np.random.default_rng(0)
    A = rng.random((6, 6))
    A = (A + A.T) / 2
    flat = np.full((6, 6), 0.7)  # every face the same file: every pair equally similar
    subjects = [f"s{i}" for i in range(6)]
    for method in ("pearson", "spearman"):
        m = stats.mantel(A, flat, subjects, permutations=99, method=method)
        assert np.isnan(m["r"]) and np.isnan(m["p"]), method  # was p = 0.01
    C = stats.group_matrix(list("ababab"))
    assert np.isnan(stats.partial_mantel(A, flat, C, subjects, permutations=19)["p"])
    rel = stats.relationship(A, flat, subjects, permutations=19, resamples=99)
    assert rel["mantel_p"] is None or np.isnan(rel["mantel_p"])
    assert np.isnan(rel["bootstrap_low"]) and np.isnan(rel["bootstrap_high"])
    assert "face similarity" in rel["undefined"]["correlation"]
    assert "bootstrap" in rel["undefined"]


def test_covariation_statistics_of_a_constant_block_have_no_p():
    rng = np.random.default_rng(1)
    Kx = rng.normal(size=(12, 4))
    Ky = np.zeros((12, 3))  # a block that does not vary
    with np.errstate(all="ignore"):
        rv = cv.rv(Kx, Ky, permutations=19)
        pls = cv.pls(Kx, Ky, axes=2, permutations=19)
    assert np.isnan(rv["value"]) and np.isnan(rv["p"])
    assert all(np.isnan(a["r"]) and np.isnan(a["p"]) for a in pls["axes"])


def test_a_study_whose_faces_are_one_file_reports_no_p_and_says_why(tmp_path):
    manifest = make_cohort(tmp_path, n=8)
    lines = manifest.read_text().splitlines()
    col = lines[0].split(",").index("face")
    rows = [ln.split(",") for ln in lines[1:]]
    for r in rows:
        r[col] = "face_0.ply"
    manifest.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    out = tmp_path / "out"
    res = study(manifest, out, permutations=99, resamples=99, cache=tmp_path / "c")
    rel = json.loads((out / "relationship.json").read_text())
    assert rel["mantel_r"] is None and rel["mantel_p"] is None  # was mantel_p 0.01
    assert rel["mantel_spearman_p"] is None
    assert rel["bootstrap_low"] is None and rel["bootstrap_high"] is None
    assert "face similarity" in rel["undefined"]["correlation"]
    assert set(rel["per_group"]) == {"F", "M"}
    for g in rel["per_group"].values():
        assert g["mantel_p"] is None and "correlation" in g["undefined"]
    summary = res.summary()
    assert "p = undefined" in summary and "correlation undefined" in summary
    html = (out / "index.html").read_text()
    assert "undefined" in html and "nan" not in html.lower().replace("nanm", "")


# ---------------------------------------------------------------------------------------
# (4) a bootstrap interval only where enough distinct resamples exist
# ---------------------------------------------------------------------------------------
def _similarity(n, rng):
    X = rng.normal(size=(n, 3))
    return 1 / (1 + np.linalg.norm(X[:, None] - X[None], axis=-1))


@pytest.mark.parametrize("n", [3, 4])
def test_a_bootstrap_of_three_or_four_subjects_gives_no_interval(n):
    rng = np.random.default_rng(5)
    A, B = _similarity(n, rng), _similarity(n, rng)
    subjects = [f"s{i}" for i in range(n)]
    b = stats.bootstrap(A, B, subjects, resamples=999, level=0.95)
    # 3 subjects: the one usable draw is the cohort itself (a point interval before the fix)
    assert b["distinct"] == {3: 1, 4: 13}[n]
    assert np.isnan(b["low"]) and np.isnan(b["high"])
    assert "distinct usable resamples" in b["reason"] and "at least 40" in b["reason"]
    rel = stats.relationship(A, B, subjects, permutations=19, resamples=999)
    assert "bootstrap" in rel["undefined"] and "correlation" not in rel["undefined"]


def test_a_bootstrap_of_a_larger_cohort_still_gives_its_interval():
    rng = np.random.default_rng(6)
    A, B = _similarity(12, rng), _similarity(12, rng)
    b = stats.bootstrap(A, B, [f"s{i}" for i in range(12)], resamples=300, level=0.95)
    assert b["reason"] is None and b["distinct"] >= 40 and b["low"] < b["high"]
    assert stats.min_distinct_resamples(0.95) == 40 and stats.min_distinct_resamples(0.5) == 20


# ---------------------------------------------------------------------------------------
# (2) a header names each column once; rows agree with the header and with each other
# ---------------------------------------------------------------------------------------
def _edit_manifest(path, edit):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")
    return path


@pytest.mark.parametrize("column", ["face", "subject"])
def test_a_header_that_names_a_column_twice_is_refused(tmp_path, column):
    m = make_cohort(tmp_path, n=3)

    def twice(lines):  # the copy's cells point at another subject's mesh (or name)
        out = [lines[0] + f",{column}"]
        for i, ln in enumerate(lines[1:]):
            other = ln.split(",")[lines[0].split(",").index(column)]
            out.append(ln + "," + (other if column == "subject" else f"face_{(i + 1) % 3}.ply"))
        return out

    _edit_manifest(m, twice)
    with pytest.raises(ManifestError, match=rf"manifest.csv, line 1: .*'{column}' \(columns \d+, \d+\)"):
        read_manifest(m)  # was read with the last copy, silently


def test_a_row_with_an_extra_cell_is_refused_and_a_trailing_empty_one_is_not(tmp_path):
    m = make_cohort(tmp_path, n=3)
    _edit_manifest(m, lambda lines: lines[:2] + [lines[2] + ","] + [lines[3] + ",face_0.ply"])
    with pytest.raises(ManifestError, match=r"line 4: 5 cells, the header has 4 columns.*'face_0.ply'"):
        read_manifest(m)
    _edit_manifest(m, lambda lines: lines[:3] + [lines[3].rsplit(",", 1)[0]])
    assert read_manifest(m).subjects == ["S00", "S01", "S02"]


@pytest.mark.parametrize("what", ["group", "skull"])
def test_a_subject_whose_rows_disagree_is_refused(tmp_path, what):
    m = read_manifest(make_cohort(tmp_path, n=3, expressions=("smile",)))
    rows = [{"subject": s, "group": g, "skull": str(sk), "face": str(f), "expression": e}
            for s, g, sk, f, e in zip(m.subjects, m.groups, m.meshes["skull"], m.meshes["face"],
                                      m.expressions)]
    rows[1][what] = "X" if what == "group" else str(m.meshes["skull"][2])  # S00/smile
    write_manifest(tmp_path / "bad.csv", rows)
    with pytest.raises(ManifestError, match=rf"bad.csv, line 3: subject S00 has {what} .* line 2"):
        read_manifest(tmp_path / "bad.csv")


def test_line_numbers_count_quoted_line_breaks(tmp_path):
    m = make_cohort(tmp_path, n=3)
    _edit_manifest(m, lambda lines: [lines[0], lines[1].replace(",F,", ',"F\nF",', 1)]
                   + lines[2:] + [""] + ["S09,M,nothing.ply,face_0.ply"])
    with pytest.raises(ManifestError, match=r"line 7 \(subject S09\): skull mesh 'nothing.ply'"):
        read_manifest(m)


# ---------------------------------------------------------------------------------------
# (3) a unit is never invented: a volume without a usable voxel size is refused
# ---------------------------------------------------------------------------------------
def _headsq_header(tmp_path, spacings="spacings: 3.2 3.2 1.5", name="h.nhdr"):
    from conftest import requires_real

    real = requires_real("ct", "headsq", "quarter.nhdr")
    text = real.read_text().replace("spacings: 3.2 3.2 1.5\n", spacings + "\n" if spacings else "")
    text = text.replace("data file: quarter.%d", f"data file: {real.parent}/quarter.%d")
    (tmp_path / name).write_text(text)
    return tmp_path / name


@pytest.mark.parametrize("spacings", ["spacings: 0 3.2 1.5", "spacings: -3.2 3.2 1.5",
                                      "spacings: nan 3.2 1.5", ""])
def test_an_nrrd_without_a_usable_spacing_is_refused_unless_a_voxel_size_is_given(tmp_path, spacings):
    from hwks_lab.mesh.ct import VolumeError, read_volume

    h = _headsq_header(tmp_path, spacings)
    with pytest.raises(VolumeError, match=r"h.nhdr: the header.*not assumed to be 1 mm.*--voxel-size"):
        read_volume(h)  # was read at 1 mm per voxel, silently
    vol = read_volume(h, spacing=(3.2, 3.2, 1.5))
    assert vol.spacing == (3.2, 3.2, 1.5) and vol.meta["spacing_from"] == "option"
    assert read_volume(_headsq_header(tmp_path, name="ok.nhdr")).meta["spacing_from"] == "file"


def test_a_raw_volume_needs_its_voxel_size(tmp_path):
    from hwks_lab.mesh.ct import VolumeError, read_volume

    (tmp_path / "v.raw").write_bytes(np.zeros((4, 5, 6), "<i2").tobytes())
    with pytest.raises(VolumeError, match="a raw file has no header.*--voxel-size"):
        read_volume(tmp_path / "v.raw", shape=(4, 5, 6))
    assert read_volume(tmp_path / "v.raw", shape=(4, 5, 6), spacing=(1, 2, 3)).spacing == (1, 2, 3)


def test_ct_verb_refuses_a_zero_spacing_and_takes_voxel_size(tmp_path):
    h = _headsq_header(tmp_path, "spacings: 0 0 0")
    r = _cli("ct", h, "--out", tmp_path / "bad", "--vertices", 3000)
    assert r.returncode != 0 and "--voxel-size" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "bad" / "skull.ply").exists()
    r = _cli("ct", h, "--out", tmp_path / "ok", "--vertices", 3000, "--voxel-size", 3.2, 3.2, 1.5,
             "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["spacing_mm"] == [3.2, 3.2, 1.5] and rep["spacing_from"] == "option"
    assert 80_000 < rep["skull"]["area"] < 90_000  # 40,269 mm^2 at the invented 1 mm


def test_ct_cohort_refuses_a_volume_without_spacing_and_takes_voxel_size(tmp_path):
    import nrrd

    import ct_phantoms as P

    scans = tmp_path / "scans"
    scans.mkdir()
    nrrd.write(str(scans / "anna.nrrd"), P.phantom(scale=0.6, seed=4), {"spacings": [0, 0, 0]},
               index_order="F")
    iso = ["--bone-iso", P.BONE_ISO, "--skin-iso", P.SKIN_ISO, "--vertices", 600]
    r = _cli("ct-cohort", scans, "--out", tmp_path / "out", *iso, "--jobs", 1)
    assert r.returncode != 0 and "not assumed to be 1 mm" in r.stderr
    rep = json.loads((tmp_path / "out" / "ct_report.json").read_text())
    assert rep["subjects"][0]["status"] == "failed"
    r = _cli("ct-cohort", scans, "--out", tmp_path / "out", *iso, "--jobs", 1,
             "--voxel-size", P.VOXEL, P.VOXEL, P.VOXEL)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "out" / "ct_report.json").read_text())
    assert rep["subjects"][0]["status"] == "done"
    assert rep["options"]["voxel_size"] == [P.VOXEL] * 3


# ---------------------------------------------------------------------------------------
# (5) one writer per output folder
# ---------------------------------------------------------------------------------------
def _holder(out):
    """Another process that has taken ``out`` for a study and keeps writing it."""
    code = ("import sys, time\nfrom hwks_lab.outdir import prepare_out\n"
            f"prepare_out({str(out)!r}, 'study', 'study.json', 'x')\n"
            "print('holding', flush=True)\ntime.sleep(120)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "holding"
    return proc


def test_a_second_study_into_a_folder_being_written_is_refused_at_once(tmp_path):
    import time

    manifest = make_cohort(tmp_path, n=3)
    out = tmp_path / "out"
    proc = _holder(out)
    try:
        t0 = time.perf_counter()
        r = _cli("study", manifest, "--out", out, "-k", 20, "--correspondence", "identity",
                 "--scheduler", "serial", "--permutations", 9, "--resamples", 9, "--cache",
                 tmp_path / "c", "--no-progress")
        assert r.returncode != 0  # both exited 0 before, the folder mixing the two runs
        assert f"pid {proc.pid}" in r.stderr and ".hwks-lab.lock" in r.stderr
        assert time.perf_counter() - t0 < 60
        assert not (out / "study.json").exists()
    finally:
        proc.kill()
        proc.wait()
    # killed -9: its lock file stays, and the next run takes it over
    assert (out / ".hwks-lab.lock").exists()
    r = _cli("study", manifest, "--out", out, "-k", 20, "--correspondence", "identity",
             "--scheduler", "serial", "--permutations", 9, "--resamples", 9, "--cache",
             tmp_path / "c", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert (out / "study.json").exists() and not (out / ".hwks-lab.lock").exists()


def test_the_lock_is_reentrant_in_one_process_and_a_refused_run_leaves_no_folder(tmp_path):
    from hwks_lab import outdir

    out = tmp_path / "o"
    outdir.lock_folder(out, "study")
    outdir.lock_folder(out, "study")  # the same process (a notebook running it again)
    assert "pid" in (out / outdir.LOCK).read_text()
    outdir.release(out)
    assert not out.exists()  # made for the lock only, nothing written: removed again


# ---------------------------------------------------------------------------------------
# (6) no verb writes over a file it did not make, inputs never
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_meshes(tmp_path_factory):
    from hwks_lab.mesh import write_ply
    from hwks_lab.mesh.shapes import icosphere

    root = tmp_path_factory.mktemp("meshes")
    s = icosphere(2)
    write_ply(root / "a.ply", s.vertices, s.faces)
    write_ply(root / "b.ply", s.vertices * [1.0, 1.2, 0.9], s.faces)
    return root / "a.ply", root / "b.ply"


def _verbs(a, b, out):
    return {"describe": ("describe", a, "-k", 20, "--no-cache", "--out", out),
            "spectrum": ("spectrum", a, "-k", 10, "--no-cache", "--out", out),
            "correspond": ("correspond", a, b, "--method", "nearest", "--transfer", out)}


@pytest.mark.parametrize("verb", ["describe", "spectrum", "correspond"])
def test_a_verb_refuses_to_replace_an_existing_file_without_force(two_meshes, tmp_path, verb):
    a, b = two_meshes
    out = tmp_path / {"describe": "v.npy", "spectrum": "s.npz", "correspond": "t.ply"}[verb]
    out.write_bytes(b"my own file")
    r = _cli(*_verbs(a, b, out)[verb])
    assert r.returncode == 2 and "the file exists" in r.stderr and "--force" in r.stderr
    assert out.read_bytes() == b"my own file"  # replaced before
    r = _cli(*_verbs(a, b, out)[verb], "--force")
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() != b"my own file"


@pytest.mark.parametrize("verb", ["describe", "correspond"])
def test_an_input_mesh_is_never_replaced_not_even_with_force(two_meshes, tmp_path, verb):
    a, b = (tmp_path / "a.ply", tmp_path / "b.ply")
    for src, dst in zip(two_meshes, (a, b)):
        dst.write_bytes(src.read_bytes())
    before = (a.read_bytes(), b.read_bytes())
    target = a if verb == "describe" else b  # describe A --out A; correspond A B --transfer B
    link = tmp_path / "link.ply"
    link.symlink_to(target)
    for out in (target, link):
        r = _cli(*_verbs(a, b, out)[verb], "--force")
        assert r.returncode == 2 and "is an input of this command" in r.stderr, r.stderr
    assert (a.read_bytes(), b.read_bytes()) == before


# ---------------------------------------------------------------------------------------
# (8, 12) a file that is not a regular file: a clear error at once, never a hang
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("verb", ["info", "study", "ct"])
def test_a_fifo_given_as_an_input_is_refused_at_once(tmp_path, verb):
    name = {"info": "mesh.ply", "study": "manifest.csv", "ct": "volume.nrrd"}[verb]
    fifo = tmp_path / name
    os.mkfifo(fifo)
    args = {"info": ("info", fifo), "study": ("study", fifo, "--out", tmp_path / "o"),
            "ct": ("ct", fifo, "--out", tmp_path / "o")}[verb]
    r = _cli(*args, timeout=60)  # blocked forever before (info)
    assert r.returncode == 2 and "FIFO" in r.stderr and name in r.stderr, r.stderr


def test_a_link_loop_and_a_folder_are_named_for_what_they_are(tmp_path):
    from hwks_lab.errors import MeshError
    from hwks_lab.mesh import load_mesh

    loop = tmp_path / "loop.ply"
    loop.symlink_to(loop)
    with pytest.raises(MeshError, match="symbolic link loop"):
        load_mesh(loop)  # was "no such file"
    m = make_cohort(tmp_path, n=3)
    (tmp_path / "adir.ply").mkdir()
    _edit_manifest(m, lambda lines: lines[:2] + [lines[2].replace("face_1.ply", "adir.ply")] + lines[3:])
    with pytest.raises(ManifestError, match=r"line 3 .*face mesh 'adir.ply' is a folder"):
        read_manifest(m)  # was "not found"


# ---------------------------------------------------------------------------------------
# (9) every loop a user can size has a bound; options accepted silently before
# ---------------------------------------------------------------------------------------
def test_refine_permutations_and_resamples_have_a_bound(tmp_path, monkeypatch):
    from hwks_lab.correspondence.template import MAX_REFINE, check_refine
    from hwks_lab.errors import HwksError
    from hwks_lab.stats.options import MAX_DRAWS

    manifest = make_cohort(tmp_path, n=3)
    import hwks_lab.studies.runner as runner

    monkeypatch.setattr(runner, "plan_modality", lambda *a, **k: pytest.fail("work started"))
    with pytest.raises(HwksError, match=rf"--refine must be an integer from 0 to {MAX_REFINE}"):
        study(manifest, correspondence="template", refine=1_000_000)  # ran a million steps
    for opt in ("permutations", "resamples"):
        with pytest.raises(HwksError, match=rf"--{opt} must be an integer from 1 to {MAX_DRAWS}"):
            study(manifest, **{opt: MAX_DRAWS + 1})
    assert check_refine(MAX_REFINE) == MAX_REFINE
    r = _cli("correspond", manifest.parent / "face_0.ply", manifest.parent / "face_1.ply",
             "--via", manifest.parent / "face_2.ply", "--refine", 1_000_000, "--no-cache")
    assert r.returncode == 2 and "--refine must be an integer from 0 to" in r.stderr


def test_refine_steps_stop_at_a_fixed_point():
    from hwks_lab.correspondence.zoomout import zoomout_steps
    from hwks_lab.correspondence.fmaps import neighbour_graph
    from hwks_lab.mesh.shapes import icosphere
    from hwks_lab.spectral import compute_spectrum

    s = icosphere(2)
    spec = compute_spectrum(s, k=20, cache=False)
    nb = neighbour_graph(s.vertices, 8)
    ident = np.arange(s.n_vertices)
    calls = []
    import hwks_lab.correspondence.zoomout as zo

    real = zo.local_nearest

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    zo.local_nearest = counting
    try:
        fmap, p2p = zoomout_steps(ident, spec.eigenvectors, spec.eigenvectors, spec.mass, nb, 10_000)
    finally:
        zo.local_nearest = real
    np.testing.assert_array_equal(p2p, ident)  # the identity is a fixed point of a mesh on itself
    assert len(calls) == 1


def test_template_given_twice_distance_template_with_refine_and_trailing_comma_are_refused(tmp_path):
    from hwks_lab.errors import HwksError

    manifest = make_cohort(tmp_path, n=3)
    with pytest.raises(HwksError, match="skull given twice"):
        study(manifest, correspondence="template", template="skull=auto,skull=mean")
    with pytest.raises(HwksError, match="MODALITY=CHOICE"):
        study(manifest, correspondence="template", template="skull=auto,face")
    with pytest.raises(HwksError, match="distance 'template' maps no pair"):
        study(manifest, correspondence="template", distance="template", refine=2)
    for text in ("hwks,", "hwks,,hks"):
        with pytest.raises(HwksError, match="an empty descriptor name"):
            study(manifest, descriptor=text)


# ---------------------------------------------------------------------------------------
# (7) ct-cohort run again on its folder with another option: redone, consistent
# ---------------------------------------------------------------------------------------
def test_ct_cohort_rerun_with_a_changed_option_redoes_its_subjects_consistently(tmp_path):
    import csv

    import nrrd

    import ct_phantoms as P
    from hwks_lab.mesh import load_mesh

    scans = tmp_path / "scans"
    scans.mkdir()
    nrrd.write(str(scans / "anna.nrrd"), P.phantom(scale=0.6, seed=4),
               {"spacings": [P.VOXEL] * 3}, index_order="F")
    out = tmp_path / "out"
    iso = ["--bone-iso", P.BONE_ISO, "--skin-iso", P.SKIN_ISO, "--jobs", 1]
    assert _cli("ct-cohort", scans, "--out", out, *iso, "--vertices", 800).returncode == 0
    r = _cli("ct-cohort", scans, "--out", out, *iso, "--vertices", 500)
    assert r.returncode == 0, r.stderr  # every subject failed on its own surfaces.png before
    assert "1 extracted (0 reused), 0 failed" in r.stdout
    sub = json.loads((out / "subjects" / "anna" / "ct_report.json").read_text())
    top = json.loads((out / "ct_report.json").read_text())
    assert sub["options"]["vertices"] == top["options"]["vertices"] == 500
    assert abs(load_mesh(out / "subjects" / "anna" / "face.ply").n_vertices - 500) <= 10
    # a volume that now fails leaves no earlier mesh nor manifest row behind
    (scans / "anna.nrrd").write_text("not a volume any more\n")
    r = _cli("ct-cohort", scans, "--out", out, *iso, "--vertices", 500)
    assert r.returncode == 1 and "anna: failed" in r.stderr
    assert not (out / "manifest.csv").exists()
    assert not (out / "subjects" / "anna" / "face.ply").exists()
    assert json.loads((out / "ct_report.json").read_text())["subjects"][0]["status"] == "failed"


# ---------------------------------------------------------------------------------------
# (12) encodings and layouts: CR-only OBJ, UTF-8 BOM, NRRD byte skip / line skip, dimension
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["cr", "bom", "bom+crlf"])
def test_obj_with_classic_mac_line_ends_or_a_bom_reads_as_the_plain_file(tmp_path, variant):
    from hwks_lab.mesh import load_mesh, write_mesh
    from hwks_lab.mesh.shapes import icosphere

    s = icosphere(1)
    write_mesh(tmp_path / "plain.obj", s.vertices, s.faces)
    text = (tmp_path / "plain.obj").read_bytes()
    if "cr" in variant:
        text = text.replace(b"\n", b"\r\n" if "crlf" in variant else b"\r")
    if "bom" in variant:
        text = b"\xef\xbb\xbf" + text
    (tmp_path / "odd.obj").write_bytes(text)
    a, b = load_mesh(tmp_path / "plain.obj"), load_mesh(tmp_path / "odd.obj")
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)


def _series(tmp_path, head: bytes, extra: str):
    vol = (np.arange(4 * 5 * 3).reshape((4, 5, 3), order="F") * 7).astype("<i2")
    for k in range(3):
        (tmp_path / f"s.{k + 1}").write_bytes(head + vol[:, :, k].tobytes(order="F"))
    (tmp_path / "v.nhdr").write_text(
        "NRRD0004\ndimension: 3\nsizes: 4 5 3\nspacings: 1 1 2\ntype: short\nendian: little\n"
        f"encoding: raw\n{extra}data file: s.%d 1 3 1\n\n")
    return vol, tmp_path / "v.nhdr"


@pytest.mark.parametrize("head, extra", [(b"\x00" * 512, "byte skip: 512\n"),
                                         (b"junk line\nmore junk\n", "line skip: 2\n"),
                                         (b"\x01" * 10, "byte skip: -1\n")])
def test_nrrd_byte_skip_and_line_skip_are_honoured(tmp_path, head, extra):
    from hwks_lab.mesh.ct import read_volume

    vol, h = _series(tmp_path, head, extra)
    np.testing.assert_array_equal(read_volume(h).data, vol)  # refused with a count error before


def test_nrrd_dimension_that_contradicts_its_sizes_is_refused(tmp_path):
    from hwks_lab.mesh.ct import VolumeError, read_volume

    _, h = _series(tmp_path, b"", "")
    h.write_text(h.read_text().replace("dimension: 3", "dimension: 2"))
    with pytest.raises(VolumeError, match="dimension 2 but gives 3 sizes"):
        read_volume(h)


# ---------------------------------------------------------------------------------------
# (14) huge coordinates: refused, never nan with rc 0
# ---------------------------------------------------------------------------------------
def test_coordinates_near_1e200_are_refused_without_overflow_warnings(tmp_path):
    from hwks_lab.mesh import write_mesh
    from hwks_lab.mesh.shapes import icosphere

    s = icosphere(1)  # OBJ: double precision text (a PLY holds float32)
    write_mesh(tmp_path / "huge.obj", s.vertices * 1e200, s.faces)
    r = _cli("info", tmp_path / "huge.obj", "--json")
    assert r.returncode == 2 and "overflow double precision" in r.stderr, (r.returncode, r.stderr)
    assert "RuntimeWarning" not in r.stderr and "nan" not in r.stdout
    write_mesh(tmp_path / "big.obj", s.vertices * 1e50, s.faces)  # large, but computable
    r = _cli("info", tmp_path / "big.obj", "--json")
    assert r.returncode == 0 and "RuntimeWarning" not in r.stderr
    area = json.loads(r.stdout)["area"]
    assert area is not None and 0.9 * 4 * np.pi * 1e100 < area < 4 * np.pi * 1e100


# ---------------------------------------------------------------------------------------
# (10) an error names the input at fault, before any work
# ---------------------------------------------------------------------------------------
def test_k_1_and_a_too_coarse_template_are_refused_before_any_work_and_named(tmp_path, monkeypatch):
    from hwks_lab.errors import HwksError
    from hwks_lab.mesh import write_ply
    from hwks_lab.mesh.shapes import icosphere

    import hwks_lab.studies.runner as runner

    manifest = make_cohort(tmp_path, n=3)
    coarse = icosphere(0)  # 12 vertices
    write_ply(tmp_path / "tiny.ply", coarse.vertices, coarse.faces)
    monkeypatch.setattr(runner, "plan_modality", lambda *a, **k: pytest.fail("work started"))
    monkeypatch.setattr(runner, "screen_rows", lambda *a, **k: pytest.fail("work started"),
                        raising=False)
    with pytest.raises(HwksError, match=r"needs 3 eigenpairs, -k is 1") as err:
        study(manifest, k=1)  # was blamed on manifest line 4
    assert "line" not in str(err.value)
    # k = 100: what the subject maps' ZoomOut needs (a smaller k is refused before this)
    with pytest.raises(HwksError, match=r"--template .*tiny.ply \(skull template\): the mesh has "
                                        r"12 vertices, fewer than the 100 eigenpairs") as err:
        study(manifest, k=100, correspondence="template",
              template=f"skull={tmp_path / 'tiny.ply'}", on_error="skip")
    assert "manifest" not in str(err.value) and "--on-error" not in str(err.value)


# ---------------------------------------------------------------------------------------
# (11) a cache whose layout was changed by hand: a clear error naming the path
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("damage", ["entry is a folder", "subfolder is a file"])
def test_a_cache_entry_replaced_by_a_folder_or_a_subfolder_by_a_file_is_named(two_meshes,
                                                                               tmp_path, damage):
    from hwks_lab.cache import ArrayCache
    from hwks_lab.errors import CacheError

    a, _ = two_meshes
    cache = tmp_path / "c"
    r = _cli("spectrum", a, "-k", 10, "--cache", cache)
    assert r.returncode == 0, r.stderr
    entry = next(cache.rglob("*.npz"))
    entry.unlink()
    if damage == "entry is a folder":
        entry.mkdir()
        want = "is a folder, not a cache file"
    else:
        folder = entry.parent
        for p in folder.iterdir():
            p.unlink()
        folder.rmdir()
        folder.write_text("not a folder")
        want = "is a file, where the cache needs a folder"
    r = _cli("spectrum", a, "-k", 10, "--cache", cache)
    assert r.returncode == 2 and want in r.stderr, r.stderr  # raw Errno 21 / NotADirectoryError
    assert "Errno" not in r.stderr and "internal" not in r.stderr.lower()
    store = ArrayCache(cache)
    with pytest.raises(CacheError, match=want):
        store.put(entry.parent.parent.name, entry.stem, {"x": np.zeros(2)})


# ---------------------------------------------------------------------------------------
# (13) an optional step that fails leaves the main results written and says what it skipped
# ---------------------------------------------------------------------------------------
def test_a_failing_covariation_leaves_the_matrices_written_and_says_so(tmp_path, monkeypatch):
    from hwks_lab.errors import HwksError
    import hwks_lab.studies.runner as runner

    def constant_block(*a, **k):
        raise HwksError("pls: the face block does not vary across subjects")

    monkeypatch.setattr(runner, "study_covariation", constant_block)
    manifest = make_cohort(tmp_path, n=5)
    out = tmp_path / "out"
    with pytest.warns(RuntimeWarning, match="covariation skipped: pls: the face block"):
        res = study(manifest, out, permutations=19, resamples=19, cache=tmp_path / "c",
                    correspondence="template", k=120, refine=0)
    for name in ("skull_similarity.csv", "face_similarity.csv", "relationship.json", "index.html"):
        assert (out / name).exists(), name  # nothing was written before (rc 2 at the very end)
    meta = json.loads((out / "study.json").read_text())
    assert "face block does not vary" in meta["params"]["skipped_steps"]["covariation"]
    assert "covariation skipped" in res.summary()
    assert "covariation skipped" in (out / "index.html").read_text()


# ---------------------------------------------------------------------------------------
# stale outputs of an earlier run into the same folder are removed
# ---------------------------------------------------------------------------------------
def test_a_rerun_removes_the_outputs_of_the_earlier_run_it_does_not_write(tmp_path):
    both = make_cohort(tmp_path, n=4)
    m = read_manifest(both)
    rows = [{"subject": s, "face": str(f)} for s, f in zip(m.subjects, m.meshes["face"])]
    faces_only = write_manifest(tmp_path / "faces.csv", rows)
    out = tmp_path / "out"
    study(both, out, permutations=9, resamples=9, cache=tmp_path / "c")
    first = set(json.loads((out / "study.json").read_text())["files"])
    assert "relationship.json" in first and "skull_similarity.csv" in first
    (out / "notes.txt").write_text("mine")
    study(faces_only, out, permutations=9, resamples=9, cache=tmp_path / "c", force=True)
    now = set(json.loads((out / "study.json").read_text())["files"])
    left = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert left == now | {"notes.txt"}  # relationship.json, the skull CSV and figures were kept
    assert not (out / "relationship.json").exists() and (out / "notes.txt").read_text() == "mine"


def test_dask_scratch_of_a_killed_run_is_removed_at_the_next_start(tmp_path):
    from hwks_lab.studies.scheduling import SCRATCH_PREFIX, remove_dead_scratch

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    (tmp_path / f"{SCRATCH_PREFIX}{dead}-abc123" / "dask-scratch-space").mkdir(parents=True)
    (tmp_path / f"{SCRATCH_PREFIX}{os.getpid()}-live99").mkdir()  # a run still going
    (tmp_path / f"{SCRATCH_PREFIX}someone").mkdir()  # not ours to judge: no pid in the name
    assert remove_dead_scratch(tmp_path) == [f"{SCRATCH_PREFIX}{dead}-abc123"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        f"{SCRATCH_PREFIX}{os.getpid()}-live99", f"{SCRATCH_PREFIX}someone"]
