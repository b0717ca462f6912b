"""The working grid of a CT extraction (hwks_lab.mesh.ct.grid): its rule, its resampling, and
a fine phantom giving the coarse one's skull (both against the analytic ellipsoid)."""

from __future__ import annotations

import numpy as np
import pytest

import ct_phantoms as P
from hwks_lab.mesh.ct import CtOptions, Volume, extract
from hwks_lab.mesh.ct.grid import MAX_WORK_VOXELS, WORK_VOXEL_MM, to_working_grid, working_spacing


def test_a_coarse_scan_keeps_its_grid():
    # headsq: 3.2 x 3.2 x 1.5 mm, every axis at or above the 1.5 mm default
    assert working_spacing((3.2, 3.2, 1.5), (64, 64, 93)) == ((64, 64, 93), (3.2, 3.2, 1.5))
    assert working_spacing([0.4, 0.4, 0.5], [512, 512, 300], 0) == \
        ((512, 512, 300), (0.4, 0.4, 0.5))                       # 0: the scan's own grid


def test_a_clinical_scan_is_resampled_to_the_working_voxel():
    shape, sp = working_spacing((0.45, 0.45, 0.5), (512, 512, 300))
    # 511 x 0.45 mm = 229.95 mm over round(229.95 / 1.5) = 153 steps; 299 x 0.5 / 1.5 -> 100
    assert shape == (154, 154, 101)
    np.testing.assert_allclose(sp, (229.95 / 153, 229.95 / 153, 149.5 / 100))
    # the first and last voxel centres stay where they were
    np.testing.assert_allclose(np.subtract(shape, 1) * sp, (229.95, 229.95, 149.5))
    # an axis coarser than the working voxel (thick slices) is kept as it is
    shape, sp = working_spacing((0.5, 0.5, 3.0), (512, 512, 60))
    assert shape[2] == 60 and sp[2] == 3.0 and abs(sp[0] - 1.5) < 0.01


def test_a_large_field_of_view_gets_a_coarser_working_voxel():
    shape, sp = working_spacing((0.5, 0.5, 0.5), (1024, 1024, 1024))
    assert np.prod(shape) <= MAX_WORK_VOXELS
    assert min(sp) > WORK_VOXEL_MM and max(sp) - min(sp) < 1e-9     # raised alike on each axis
    # without the cap it would have held more
    assert np.prod(working_spacing((0.5,) * 3, (1024,) * 3, max_voxels=10 ** 12)[0]) > MAX_WORK_VOXELS


def test_the_rule_is_a_function_of_voxel_size_and_shape_only():
    a = working_spacing((0.45, 0.45, 0.5), (512, 512, 300))
    assert working_spacing(np.array([0.45, 0.45, 0.5]), np.array([512, 512, 300])) == a
    assert working_spacing([0.45, 0.45, 0.5], (512, 512, 300), 1.5, MAX_WORK_VOXELS) == a
    # the same extent at a finer voxel lands on the same working grid
    b = working_spacing((0.225, 0.225, 0.25), (1023, 1023, 599))
    assert b[0] == a[0]
    np.testing.assert_allclose(b[1], a[1])


def test_resampling_a_linear_field_is_exact():
    # linear interpolation reproduces a linear function; the first/last centres are kept
    sp = (0.5, 0.4, 2.0)
    idx = np.indices((61, 76, 9), dtype=float)
    data = 3 * idx[0] * sp[0] - 2 * idx[1] * sp[1] + 0.5 * idx[2] * sp[2]
    field, wsp, rep = to_working_grid(data, sp, 0.0, 1.5)
    assert rep["resampled"] and field.dtype == np.float32 and field.shape[2] == 9
    w = np.indices(field.shape, dtype=float)
    truth = 3 * w[0] * wsp[0] - 2 * w[1] * wsp[1] + 0.5 * w[2] * wsp[2]
    np.testing.assert_allclose(field, truth, atol=1e-3)


def test_work_voxel_is_validated():
    with pytest.raises(ValueError, match="work_voxel"):
        CtOptions(work_voxel=-1.0)
    with pytest.raises(ValueError, match="work_voxel"):
        CtOptions(work_voxel=float("nan"))


def _skull(voxel: float):
    data = P.phantom(voxel=voxel, blur=0.7 * P.VOXEL / voxel)   # the same blur in mm
    meshes, rep = extract(Volume(data, (voxel,) * 3, "phantom", units="HU"),
                          CtOptions(bone_iso=P.BONE_ISO, skin_iso=P.SKIN_ISO, vertices=4000))
    s = meshes["skull"]
    return s.area, P.enclosed_volume(s.vertices, s.faces), meshes["face"].area, rep


def test_a_fine_phantom_gives_the_coarse_skull():
    """At 0.8 mm (resampled to the 1.5 mm working grid) the outer table's area and volume are
    the analytic ellipsoid's within 1.5 %, and the 2 mm phantom's (its own grid) within 1 %."""
    area, volume = P.ellipsoid_area(*P.SHELL), 4 / 3 * np.pi * np.prod(P.SHELL)
    fine, coarse = _skull(0.8), _skull(P.VOXEL)
    assert fine[3]["working_grid"]["resampled"] and not coarse[3]["working_grid"]["resampled"]
    for a, v, face, _ in (fine, coarse):
        assert abs(a / area - 1) < 0.015 and abs(v / volume - 1) < 0.015
        assert abs(face / P.ellipsoid_area(*P.HEAD) - 1) < 0.015
    assert abs(fine[0] / coarse[0] - 1) < 0.01 and abs(fine[1] / coarse[1] - 1) < 0.01


def test_cli_refuses_a_negative_work_voxel_before_any_work(tmp_path, capsys):
    from hwks_lab.cli import main

    out = tmp_path / "out"
    assert main(["ct", str(tmp_path / "missing.nrrd"), "--out", str(out), "--work-voxel", "-1"]) == 2
    assert "work_voxel" in capsys.readouterr().err and not out.exists()
