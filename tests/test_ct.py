"""CT volume to skull and face meshes: readers (NRRD, detached NRRD series, MetaImage, raw,
DICOM series in HU), the outer skin and the skull of analytic phantoms, the real headsq
volume, and clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import requires_real
from hwks_lab.errors import HwksError
from hwks_lab.mesh import load_mesh
import ct_phantoms as P
from ct_phantoms import write_dicom_series
from hwks_lab.mesh.ct import CtOptions, Volume, VolumeError, ct_to_meshes, extract, read_volume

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
    write_dicom_series(tmp_path / "dicom", phantom, SPACING)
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


@pytest.fixture(scope="module")
def head():
    """The analytic head phantom in HU, extracted once with the outer and the full skull."""
    vol = Volume(P.phantom(), (P.VOXEL,) * 3, "phantom", units="HU")
    opts = dict(bone_iso=P.BONE_ISO, skin_iso=P.SKIN_ISO, vertices=4000)
    outer, rep = extract(vol, CtOptions(**opts))
    full, rep_full = extract(vol, CtOptions(**opts, skull="full"))
    return vol, outer, rep, full, rep_full


def test_phantom_outer_skin(head):
    from skimage.measure import marching_cubes

    vol, meshes, rep, _, _ = head
    face = meshes["face"]
    # the output frame: the head's centre at the origin, +z up, the face toward -y
    np.testing.assert_allclose(rep["frame"]["up"], [0, 0, 1])
    assert rep["frame"]["front"][1] < -0.99
    assert rep["face"]["components"] == 1 and rep["face"]["boundary_loops"] == 0
    # area and enclosed volume of the analytic ellipsoid (the sealed channel's mouth aside)
    area, volume = P.ellipsoid_area(*P.HEAD), 4 / 3 * np.pi * np.prod(P.HEAD)
    assert abs(face.area / area - 1) < 0.02
    assert abs(P.enclosed_volume(face.vertices, face.faces) / volume - 1) < 0.02
    # on the skin within a voxel, and nothing inside the envelope
    dist = np.abs(P.ellipsoid_distance(face.vertices, P.HEAD))
    assert np.percentile(dist, 99) < P.VOXEL and dist.max() < 2 * P.VOXEL
    assert len(P.hidden_vertices(face.vertices, face.faces)) == 0
    (cx, cy, cz), axes = P.CAVITY
    assert P.ellipsoid_distance(face.vertices, np.add(axes, P.VOXEL), (cx, cy, cz)).min() > 0
    # the plain skin isosurface does have the cavity's walls, seen from nowhere outside
    v, f, _, _ = marching_cubes(vol.data.astype(np.float32), P.SKIN_ISO, spacing=vol.spacing)
    v -= np.array(vol.shape) // 2 * P.VOXEL
    assert (np.abs(P.ellipsoid_distance(v, axes, (cx, cy, cz))) < P.VOXEL).sum() > 100
    assert len(P.hidden_vertices(v, f)) > 100


def test_phantom_skull(head):
    _, outer, rep, full, rep_full = head
    shell_out = np.array(P.SHELL)
    shell_in = shell_out - P.SHELL_T
    centre = (0.0, 0.0, P.SHELL_Z)
    (vx, vy), vr, (z0, z1) = P.VERTEBRA
    for meshes in (outer, full):
        v = meshes["skull"].vertices
        near_vertebra = (np.hypot(v[:, 0] - vx, v[:, 1] - vy) < vr + P.VOXEL) & \
            (v[:, 2] > z0 - P.VOXEL) & (v[:, 2] < z1 + P.VOXEL)
        assert not near_vertebra.any()                       # the 'vertebra' is gone
        assert P.ellipsoid_distance(v, shell_out, centre).max() < P.VOXEL
    removed = rep["skull_parts"]["removed"]
    spine = [r for r in removed if r["reason"] == "cervical spine"]
    cyl = np.pi * vr ** 2 * (z1 - z0)
    assert len(spine) == 1 and abs(spine[0]["volume_mm3"] / cyl - 1) < 0.3
    # outer: the outer table only, every vertex on it and seen from outside
    v = outer["skull"].vertices
    assert np.abs(P.ellipsoid_distance(v, shell_out, centre)).max() < P.VOXEL
    assert len(P.hidden_vertices(v, outer["skull"].faces)) == 0
    # full: both tables, the inner one hidden inside the outer
    v = full["skull"].vertices
    inner = np.abs(P.ellipsoid_distance(v, shell_in, centre)) < P.VOXEL
    assert 0.3 < inner.mean() < 0.7
    assert len(P.hidden_vertices(v, full["skull"].faces)) > 0.25 * len(v)
    assert rep_full["skull"]["area"] > 1.5 * rep["skull"]["area"]


def test_phantom_face_crop_and_size(tmp_path):
    vol = Volume(P.phantom(noise=0), (P.VOXEL,) * 3, "phantom", units="HU")
    rep = ct_to_meshes(vol, tmp_path / "out", bone_iso=P.BONE_ISO, skin_iso=P.SKIN_ISO,
                       vertices=1500, face_crop="front")
    face, skull = (load_mesh(tmp_path / "out" / f"{n}.ply", components="all") for n in ("face", "skull"))
    assert abs(skull.n_vertices - 1500) <= 30 and abs(face.n_vertices - 1500) <= 30
    # the crop plane lies FACE_DEPTH of the head's depth behind the nose tip
    nose_y = rep["frame"]["nose_tip_mm"][1]
    assert abs(nose_y + P.HEAD[1]) < 2 * P.VOXEL      # voxel-level: the mask's boundary
    assert face.vertices[:, 1].min() < -P.HEAD[1] + P.VOXEL
    assert face.vertices[:, 1].max() <= rep["face_crop"]["plane_y_mm"] + 1e-6
    assert abs(rep["face_crop"]["plane_y_mm"] - (-P.HEAD[1] + 0.6 * 2 * P.HEAD[1])) < 2 * P.VOXEL
    assert rep["face"]["boundary_loops"] == 1
    report = json.loads((tmp_path / "out" / "ct_report.json").read_text())
    assert report["skull"]["vertices"] == skull.n_vertices


def test_dicom_in_hu_equals_nrrd_with_converted_thresholds(tmp_path):
    import nrrd

    hu = np.round(P.phantom(scale=0.6, seed=3)).astype(np.int16)
    slope, intercept = 2.0, -1024.0
    stored = np.round((hu - intercept) / slope).astype(np.int16)
    write_dicom_series(tmp_path / "dicom", stored * slope + intercept, (P.VOXEL,) * 3,
                        intercept=intercept, slope=slope)
    nrrd.write(str(tmp_path / "v.nrrd"), stored, {"spacings": [P.VOXEL] * 3}, index_order="F")
    dcm = read_volume(tmp_path / "dicom")
    assert dcm.units == "HU"
    np.testing.assert_allclose(dcm.data, stored * slope + intercept)
    a = ct_to_meshes(tmp_path / "dicom", tmp_path / "a", vertices=None)   # default HU thresholds
    bone, skin = a["thresholds"]["bone"], a["thresholds"]["skin"]
    assert (bone, skin) == (300.0, -300.0)
    b = ct_to_meshes(tmp_path / "v.nrrd", tmp_path / "b", vertices=None,
                     bone_iso=(bone - intercept) / slope, skin_iso=(skin - intercept) / slope)
    for name in ("skull", "face"):
        ma, mb = (load_mesh(tmp_path / d / f"{name}.ply", components="all") for d in ("a", "b"))
        # the same surface (float32 rounding may split a sliver differently: compare geometry)
        from scipy.spatial import cKDTree

        assert abs(ma.n_vertices - mb.n_vertices) <= 2 and ma.n_vertices > 500
        assert abs(ma.area / mb.area - 1) < 1e-4
        for p, q in ((ma, mb), (mb, ma)):
            assert cKDTree(q.vertices).query(p.vertices)[0].max() < 0.05 * P.VOXEL


def test_threshold_check_suggests_from_the_histogram():
    from hwks_lab.mesh.ct import check_thresholds

    vol = P.phantom()
    good = check_thresholds(vol, P.BONE_ISO, P.SKIN_ISO)
    assert good["ok"], good["problems"]
    sug = good["suggested"]
    assert abs(sug["skin_iso"] - P.SKIN_ISO) < 100 and P.SOFT < sug["bone_iso"] < P.BONE
    shifted = check_thresholds(vol + 1024, P.BONE_ISO, P.SKIN_ISO)   # stored values, not HU
    assert not shifted["ok"] and shifted["problems"]
    assert abs(shifted["suggested"]["skin_iso"] - (P.SKIN_ISO + 1024)) < 100


def test_cli_ct(tmp_path, capsys):
    import nrrd

    from hwks_lab.cli import main

    nrrd.write(str(tmp_path / "v.nrrd"), P.phantom(scale=0.6), {"spacings": [P.VOXEL] * 3},
               index_order="F")
    assert main(["ct", str(tmp_path / "v.nrrd"), "--out", str(tmp_path / "out"), "--skin-iso",
                 str(P.SKIN_ISO), "--bone-iso", str(P.BONE_ISO), "--vertices", "800",
                 "--face-crop", "front", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert abs(rep["face"]["vertices"] - 800) <= 16 and rep["options"]["skull"] == "outer"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["ct_report.json", "face.ply",
                                                                    "skull.ply"]
    # defaults (1150 / 500, the headsq scale) are wrong for this HU volume: said, with a suggestion
    assert main(["ct", str(tmp_path / "v.nrrd"), "--out", str(tmp_path / "o2"), "--skin-iso",
                 "-480", "--bone-iso", "1150", "--vertices", "800"]) == 0
    out = capsys.readouterr().out
    assert "thresholds look wrong" in out and "suggested: --bone-iso" in out


def test_headsq(tmp_path):
    nhdr = requires_real("ct", "headsq", "quarter.nhdr")
    rep = ct_to_meshes(nhdr, tmp_path / "out", vertices=6000)
    assert rep["shape"] == [64, 64, 93] and rep["spacing_mm"] == [3.2, 3.2, 1.5]
    assert rep["threshold_check"]["ok"]
    face = load_mesh(tmp_path / "out" / "face.ply", components="all")
    skull = load_mesh(tmp_path / "out" / "skull.ply", components="all")
    assert abs(face.n_vertices - 6000) <= 60 and abs(skull.n_vertices - 6000) <= 60
    # the face: one component, no vertex inside the envelope (airway, sinuses, mouth gone)
    assert rep["face"]["components"] == 1
    assert len(P.hidden_vertices(face.vertices, face.faces)) == 0
    # headsq's slices run from the vault down (z index grows downward), the nose toward -y:
    # in the output frame up is +z and the face looks to -y
    assert rep["frame"]["up"] == [0.0, 0.0, -1.0] and rep["frame"]["front"][1] < -0.95
    # the cervical spine (C2-C4, read off the slices: voxels x 22-40, y 36-54, z 40-92) is
    # removed; the plain bone isosurface has it
    from hwks_lab.mesh.ct.anatomy import rotation

    fr = {k: np.asarray(rep["frame"][k]) for k in ("up", "front")}
    to_voxels = skull.vertices @ rotation(fr) + np.asarray(rep["frame"]["centre_mm"])
    lo, hi = np.array([22, 36, 40]) * [3.2, 3.2, 1.5], np.array([40, 54, 92]) * [3.2, 3.2, 1.5]
    in_spine = ((to_voxels > lo) & (to_voxels < hi)).all(axis=1)
    assert not in_spine.any()
    plain = read_volume(nhdr)
    from skimage.measure import marching_cubes

    v, _, _, _ = marching_cubes(plain.data.astype(np.float32), 1150.0, spacing=plain.spacing)
    assert ((v > lo) & (v < hi)).all(axis=1).sum() > 200
    # the outer skull: the outer table, nearly all of it seen from outside (the full bone
    # isosurface of headsq hides its inner table, sinuses and spinal canal)
    assert len(P.hidden_vertices(skull.vertices, skull.faces)) < 0.02 * skull.n_vertices
    # no skull component wholly below the skull base but in front of the head's centre
    from hwks_lab.mesh.topology import vertex_components

    base_z = -(rep["skull_parts"]["skull_base"]["slice"] * 1.5 - rep["frame"]["centre_mm"][2])
    n, comp = vertex_components(skull.n_vertices, skull.faces)
    below = [c for c in range(n) if skull.vertices[comp == c, 2].max() < base_z]
    assert all(skull.vertices[comp == c, 1].mean() < 0 for c in below)
    assert any(r["reason"] == "cervical spine" and r["volume_mm3"] > 50000
               for r in rep["skull_parts"]["removed"])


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
    write_dicom_series(two, phantom[:, :, :3], SPACING)
    write_dicom_series(tmp_path / "other", phantom[:, :, 3:6], SPACING)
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
