"""CT volume to skull and face meshes: readers (NRRD, detached NRRD series, MetaImage, raw,
DICOM series), surface extraction, the real headsq volume, and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import requires_real
from hwks_lab.errors import HwksError
from hwks_lab.mesh import load_mesh
from hwks_lab.mesh.ct import VolumeError, ct_to_meshes, find_front, read_volume

SPACING = (2.0, 2.5, 3.0)


def _phantom(shape=(40, 44, 36)) -> np.ndarray:
    """A 'head' (x, y, z) in mm: skin ellipsoid 600, a bone shell 1500, brain 1000 inside,
    and an air pocket (a 'nasal cavity') in front (-y) of the centre."""
    idx = np.indices(shape).astype(float)
    pos = [(idx[i] - (shape[i] - 1) / 2) * SPACING[i] for i in range(3)]
    r = np.sqrt((pos[0] / 34) ** 2 + (pos[1] / 44) ** 2 + (pos[2] / 44) ** 2)
    vol = np.zeros(shape, dtype=np.int16)
    vol[r < 1.0] = 600
    vol[r < 0.85] = 1500
    vol[r < 0.72] = 1000
    air = ((pos[0] / 8) ** 2 + ((pos[1] + 30) / 6) ** 2 + (pos[2] / 12) ** 2) < 1
    vol[air & (r < 1.0)] = 0
    return vol


def _write_dicom_series(folder, vol, spacing, intercept=-1024):
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    folder.mkdir()
    series = generate_uid()
    order = np.random.default_rng(0).permutation(vol.shape[2])   # files out of slice order
    for n, k in enumerate(order):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.SeriesInstanceUID = series
        ds.Modality = "CT"
        ds.Rows, ds.Columns = vol.shape[1], vol.shape[0]
        ds.PixelSpacing = [spacing[1], spacing[0]]
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.ImagePositionPatient = [0.0, 0.0, float(k * spacing[2])]
        ds.InstanceNumber = int(n + 1)
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated = ds.BitsStored = 16
        ds.HighBit = 15
        ds.PixelRepresentation = 1
        ds.RescaleSlope = 1
        ds.RescaleIntercept = intercept
        ds.PixelData = (vol[:, :, k].T.astype(np.int16) - intercept).astype(np.int16).tobytes()
        ds.save_as(folder / f"IM{n:04d}", enforce_file_format=True)
    (folder / "README.txt").write_text("not a DICOM file: skipped")


@pytest.fixture(scope="module")
def phantom():
    return _phantom()


def test_readers_agree(tmp_path, phantom):
    import nrrd

    nrrd.write(str(tmp_path / "v.nrrd"), phantom, {"spacings": list(SPACING)}, index_order="F")
    # detached header with a numbered series of raw slices, like headsq
    for k in range(phantom.shape[2]):
        (tmp_path / f"sl.{k + 1}").write_bytes(phantom[:, :, k].astype("<i2").tobytes(order="F"))
    sizes = " ".join(map(str, phantom.shape))
    (tmp_path / "v.nhdr").write_text(
        f"NRRD0004\ndimension: 3\nsizes: {sizes}\nspacings: {' '.join(map(str, SPACING))}\n"
        f"type: short\nendian: little\nencoding: raw\ndata file: sl.%d 1 {phantom.shape[2]} 1\n\n")
    (tmp_path / "v.raw").write_bytes(phantom.astype("<i2").tobytes(order="F"))
    (tmp_path / "v.mhd").write_text(
        f"ObjectType = Image\nNDims = 3\nDimSize = {sizes}\nElementType = MET_SHORT\n"
        f"ElementSpacing = {' '.join(map(str, SPACING))}\nBinaryDataByteOrderMSB = False\n"
        "ElementDataFile = v.raw\n")
    _write_dicom_series(tmp_path / "dicom", phantom, SPACING)
    vols = {
        "nrrd": read_volume(tmp_path / "v.nrrd"),
        "nhdr": read_volume(tmp_path / "v.nhdr"),
        "mhd": read_volume(tmp_path / "v.mhd"),
        "raw": read_volume(tmp_path / "v.raw", shape=phantom.shape, dtype="int16", spacing=SPACING),
        "dicom": read_volume(tmp_path / "dicom"),
    }
    for kind, vol in vols.items():
        np.testing.assert_array_equal(vol.data, phantom, err_msg=kind)
        np.testing.assert_allclose(vol.spacing, SPACING, err_msg=kind)
    assert vols["dicom"].meta["slices"] == phantom.shape[2]


def test_phantom_surfaces(tmp_path, phantom):
    from hwks_lab.mesh.ct import Volume

    vol = Volume(phantom, SPACING, "phantom")
    assert find_front(vol, 500) == "-y"
    rep = ct_to_meshes(vol, tmp_path / "out", bone_iso=1150, skin_iso=300, faces=2000,
                       face_crop="front")
    skull, face = load_mesh(tmp_path / "out" / "skull.ply"), load_mesh(tmp_path / "out" / "face.ply")
    assert not skull.report.changed and not face.report.changed
    assert abs(skull.n_faces - 2000) <= 100 and abs(face.n_faces - 2000) <= 100
    assert rep["front"] == {"direction": "-y", "found": True}
    # the cropped face is the front half of the skin: all of it in front of the centre
    assert face.vertices[:, 1].max() < phantom.shape[1] * SPACING[1] / 2 + SPACING[1]
    assert face.vertices[:, 1].min() < skull.vertices[:, 1].min()
    report = json.loads((tmp_path / "out" / "ct_report.json").read_text())
    assert report["skull"]["faces"] == skull.n_faces


def test_cli_ct(tmp_path, phantom, capsys):
    import nrrd

    from hwks_lab.cli import main

    nrrd.write(str(tmp_path / "v.nrrd"), phantom, {"spacings": list(SPACING)}, index_order="F")
    assert main(["ct", str(tmp_path / "v.nrrd"), "--out", str(tmp_path / "out"), "--skin-iso",
                 "300", "--faces", "1000", "--face-crop", "front", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["front"]["direction"] == "-y" and abs(rep["face"]["faces"] - 1000) <= 50
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["ct_report.json", "face.ply",
                                                                    "skull.ply"]


def test_headsq(tmp_path):
    from scipy.spatial import ConvexHull

    nhdr = requires_real("ct", "headsq", "quarter.nhdr")
    rep = ct_to_meshes(nhdr, tmp_path / "full", faces=8000)
    skull = load_mesh(tmp_path / "full" / "skull.ply")
    skin = load_mesh(tmp_path / "full" / "face.ply")
    assert rep["shape"] == [64, 64, 93] and rep["spacing_mm"] == [3.2, 3.2, 1.5]
    for m in (skull, skin):
        assert not m.report.changed
        assert abs(m.n_faces - 8000) <= 400
        assert len(np.unique(m.faces)) == m.n_vertices
    # the skin encloses the skull: nearly every skull vertex lies inside the skin's box, and
    # the skull's convex hull is the smaller one (the bone surface itself has both tables of
    # the vault, the skull base and the vertebrae: its own area is larger than the skin's)
    lo, hi = skin.vertices.min(0), skin.vertices.max(0)
    inside = ((skull.vertices >= lo) & (skull.vertices <= hi)).all(axis=1)
    assert inside.mean() > 0.99
    assert ConvexHull(skull.vertices).area < ConvexHull(skin.vertices).area
    assert ConvexHull(skull.vertices).volume < 0.8 * ConvexHull(skin.vertices).volume

    rep = ct_to_meshes(nhdr, tmp_path / "front", faces=8000, face_crop="front")
    face = load_mesh(tmp_path / "front" / "face.ply")
    assert rep["front"]["direction"] == "-y"          # the nose points to -y in headsq
    assert abs(face.n_faces - 8000) <= 400
    assert face.vertices[:, 1].max() < 0.5 * (lo[1] + hi[1]) + 3.2
    assert face.area < skin.area


def test_bad_input(tmp_path, phantom, capsys):
    from hwks_lab.cli import main

    with pytest.raises(VolumeError, match="no such file"):
        read_volume(tmp_path / "missing.nrrd")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(VolumeError, match="not a volume"):
        read_volume(tmp_path / "notes.txt")
    (tmp_path / "bad.nrrd").write_text("this is not nrrd\n")
    with pytest.raises(VolumeError, match="NRRD"):
        read_volume(tmp_path / "bad.nrrd")
    two = tmp_path / "two_series"
    _write_dicom_series(two, phantom[:, :, :3], SPACING)
    _write_dicom_series(tmp_path / "other", phantom[:, :, 3:6], SPACING)
    for f in (tmp_path / "other").glob("IM*"):
        f.rename(two / f"B{f.name}")
    with pytest.raises(VolumeError, match="2 DICOM series"):
        read_volume(two)
    (tmp_path / "empty").mkdir()
    with pytest.raises(VolumeError, match="without DICOM"):
        read_volume(tmp_path / "empty")
    (tmp_path / "short.raw").write_bytes(b"\0" * 100)
    with pytest.raises(VolumeError, match="too few"):
        read_volume(tmp_path / "short.raw", shape=(10, 10, 10))
    from hwks_lab.mesh.ct import Volume

    with pytest.raises(VolumeError, match="outside the volume's values"):
        ct_to_meshes(Volume(phantom, SPACING, "phantom"), tmp_path / "o", bone_iso=5000)
    with pytest.raises(ValueError, match="below the bone"):
        ct_to_meshes(Volume(phantom, SPACING, "phantom"), tmp_path / "o", bone_iso=400)
    assert issubclass(VolumeError, HwksError)
    assert main(["ct", str(tmp_path / "missing.nhdr"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "missing.nhdr: no such file" in err and "Traceback" not in err
    assert main(["ct", str(tmp_path / "notes.txt"), "--out", str(tmp_path / "o")]) == 2
    assert "not a volume" in capsys.readouterr().err
