"""``hwks-lab ct-cohort``: a folder of phantom CT volumes (NRRD files, DICOM series) to a
manifest that ``hwks-lab study`` runs on; failures reported and skipped; resumable."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

import ct_phantoms as P
from ct_phantoms import write_dicom_series
from hwks_lab.mesh import load_mesh

ISO = ["--bone-iso", str(P.BONE_ISO), "--skin-iso", str(P.SKIN_ISO)]


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    import nrrd

    root = tmp_path_factory.mktemp("scans")
    for name, scale in (("anna", 0.6), ("ben", 0.7)):
        nrrd.write(str(root / f"{name}.nrrd"), P.phantom(scale=scale, seed=len(name)),
                   {"spacings": [P.VOXEL] * 3}, index_order="F")
    # one subfolder, two DICOM series (grouped by series UID): two subjects
    write_dicom_series(root / "carl", np.round(P.phantom(scale=0.65, seed=5)), (P.VOXEL,) * 3,
                       prefix="A", number=3)
    write_dicom_series(root / "carl", np.round(P.phantom(scale=0.75, seed=6)), (P.VOXEL,) * 3,
                       prefix="B", number=4)
    (root / "broken.nrrd").write_text("not a volume\n")
    (root / "notes.txt").write_text("not a volume either: not listed\n")
    return root


def test_find_volumes(scans):
    from hwks_lab.cohorts.ct import find_volumes

    vols = find_volumes(scans)
    assert [v["subject"] for v in vols] == ["anna", "ben", "broken", "carl-s3", "carl-s4"]
    z = [P.grid(scale)[2].shape[2] for scale in (0.65, 0.75)]   # slices of each series
    assert [len(vols[3]["files"]), len(vols[4]["files"])] == z


def test_cohort_to_study(scans, tmp_path, capsys):
    from hwks_lab.cli import main
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.studies.runner import run_study

    out = tmp_path / "cohort"
    args = ["ct-cohort", str(scans), "--out", str(out), *ISO, "--vertices", "600", "--jobs", "2"]
    assert main(args) == 1  # one volume failed: the others are written, the exit says so
    cap = capsys.readouterr()
    failed = [ln for ln in cap.err.splitlines() if "failed:" in ln]
    assert len(failed) == 1 and failed[0].startswith("broken: failed:") and "NRRD" in failed[0]
    assert "4 extracted (0 reused), 1 failed" in cap.out
    rows = list(csv.DictReader((out / "manifest.csv").open()))
    assert [r["subject"] for r in rows] == ["anna", "ben", "carl-s3", "carl-s4"]
    assert {r["frame"] for r in rows} == {"shared"}  # one scan: skull and face in one frame
    report = json.loads((out / "ct_report.json").read_text())
    status = {s["subject"]: s["status"] for s in report["subjects"]}
    assert status == {"anna": "done", "ben": "done", "broken": "failed", "carl-s3": "done",
                      "carl-s4": "done"}
    html = (out / "ct_report.html").read_text()
    for r in rows:
        assert f"subjects/{r['subject']}/surfaces.png" in html
        assert (out / "subjects" / r["subject"] / "surfaces.png").stat().st_size > 1000
        face = load_mesh(out / r["face"])
        assert abs(face.n_vertices - 600) <= 12
    # sizes follow the phantoms' scales (mm preserved): ben (0.7) is larger than anna (0.6)
    area = {s["subject"]: s["face"]["area"] for s in report["subjects"] if "face" in s}
    assert abs(area["ben"] / area["anna"] - (0.7 / 0.6) ** 2) < 0.05
    # the DICOM series are in HU: the same thresholds, and no threshold warning
    assert all(s["threshold_check"]["ok"] for s in report["subjects"] if "threshold_check" in s)

    # resumable: a second run reuses every finished volume and leaves its files alone
    before = (out / "subjects" / "anna" / "face.ply").stat().st_mtime_ns
    assert main(args) == 1
    assert "4 extracted (4 reused), 1 failed" in capsys.readouterr().out
    assert (out / "subjects" / "anna" / "face.ply").stat().st_mtime_ns == before

    # the manifest is ready for a study
    res = run_study(out / "manifest.csv", tmp_path / "study", **options_from_keywords(
        k=12, correspondence="nearest", scheduler="serial", progress=False, permutations=99,
        resamples=49, cache=tmp_path / "cache"))
    assert (tmp_path / "study" / "face_similarity.csv").is_file()
    assert (tmp_path / "study" / "skull_similarity.csv").is_file()
    assert res is not None


def test_cohort_refuses_and_validates(scans, tmp_path, capsys):
    from hwks_lab.cli import main

    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "mine.txt").write_text("the user's")
    assert main(["ct-cohort", str(scans), "--out", str(busy), *ISO]) == 2
    assert "not a ct-cohort output folder" in capsys.readouterr().err
    assert (busy / "mine.txt").read_text() == "the user's"
    assert main(["ct-cohort", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["ct-cohort", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "no CT volumes found" in capsys.readouterr().err
    assert main(["ct-cohort", str(scans), "--out", str(tmp_path / "o"), "--jobs", "0"]) == 2
    assert "jobs" in capsys.readouterr().err
    assert main(["ct-cohort", str(scans), "--out", str(tmp_path / "o"), "--vertices", "50"]) == 2
    assert "vertices must be at least 100" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["ct-cohort", str(scans), "--out", str(tmp_path / "o"), "--skull", "half"])
    assert not (tmp_path / "o").exists()


def test_cohort_real_headsq(tmp_path):
    from conftest import real_data_dir, requires_real

    requires_real("ct", "headsq", "quarter.nhdr")
    from hwks_lab.cohorts.ct import ct_cohort

    s = ct_cohort(real_data_dir() / "ct", tmp_path / "out", progress=False, jobs=1)
    assert s["done"] == 1 and s["failed"] == 0
    rows = list(csv.DictReader(open(s["manifest"])))
    assert rows == [{"subject": "headsq", "skull": "subjects/headsq/skull.ply",
                     "face": "subjects/headsq/face.ply", "frame": "shared", "units": "mm"}]


def test_help_names_the_real_defaults():
    from hwks_lab.cli.sample_verbs import _ISO_HELP, _WORK_VOXEL_HELP
    from hwks_lab.mesh.ct import DEFAULT_ISO
    from hwks_lab.mesh.ct.grid import WORK_VOXEL_MM

    assert _ISO_HELP == DEFAULT_ISO
    assert _WORK_VOXEL_HELP == WORK_VOXEL_MM


def test_jobs_are_bounded_by_cores_memory_and_volumes():
    from hwks_lab.cohorts.ct import VOLUME_PEAK_BYTES, available_memory, choose_jobs

    gb = VOLUME_PEAK_BYTES
    assert choose_jobs(10, cores=8, available_bytes=100 * gb) == 8        # cores bound
    assert choose_jobs(10, cores=8, available_bytes=3 * gb + gb // 2) == 3   # memory bound
    assert choose_jobs(2, cores=8, available_bytes=100 * gb) == 2         # volumes bound
    assert choose_jobs(10, cores=8, available_bytes=gb // 2) == 1         # never 0
    assert choose_jobs(10, cores=4, available_bytes=None) == 4            # no meminfo: cores
    mem = available_memory()   # this machine's, as /proc/meminfo says (Linux)
    assert mem is None or 0 < mem <= 2 ** 50
    assert 1 <= choose_jobs(5) <= 5
