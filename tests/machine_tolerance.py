"""Comparisons of results computed on this machine with files computed on another.

Floating-point results depend in their last bits on the machine (BLAS kernels, SIMD paths of
transcendental functions, ray casting in float32), so a file committed from one machine is not
byte for byte what another machine computes. Tests that hold a computation against such a file
use these helpers: integers (topology, indices, counts) must be equal, floats within a stated
tolerance, and a failure names the file, the array and the largest difference with its place.
Bit-for-bit equality stays where it is a property of the toolkit on one machine (same seed,
same bytes; resume, serial and Dask giving the same bits): those tests compare bytes directly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hwks_lab.mesh import read_raw

#: Sample cohort vertex positions (mm). The generator rounds coordinates to 1e-4 mm
#: (``cohort.json``: ``coordinates_rounded_to_mm``); two machines of one kind were measured to
#: differ by one rounding step (at most 1.07e-4 mm, on skulls 185-248 mm across). 1e-3 mm is
#: ten rounding steps and about 1/5000 of the meshes' mean edge length: far below anything a
#: descriptor or a study can see, far above the machine noise.
SAMPLE_VERTEX_ATOL_MM = 1e-3

#: JSON numbers written rounded to 6 decimals (the cohort's coefficients): one rounding step.
JSON_ATOL = 1e-6


def largest_difference(name: str, a: np.ndarray, b: np.ndarray) -> tuple[float, str]:
    """(largest |a - b|, where) for two float arrays of one shape."""
    d = np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))
    if d.size == 0:
        return 0.0, name
    i = np.unravel_index(int(np.nanargmax(d)), d.shape)
    return float(d[i]), f"{name}{list(map(int, i))}: {float(np.asarray(a)[i])!r} vs {float(np.asarray(b)[i])!r}"


def assert_arrays_close(name: str, expected: np.ndarray, got: np.ndarray, *, atol=0.0,
                        ulps: int = 0) -> float:
    """Shapes, dtypes and non-float entries equal; floats within ``atol`` or, given ``ulps``,
    within that many steps of their own dtype at the larger magnitude (a value computed in
    float64 and stored rounded may round either way on another machine). Returns the largest
    difference."""
    expected, got = np.asarray(expected), np.asarray(got)
    assert expected.shape == got.shape, f"{name}: shape {got.shape}, expected {expected.shape}"
    assert expected.dtype == got.dtype, f"{name}: dtype {got.dtype}, expected {expected.dtype}"
    if not np.issubdtype(expected.dtype, np.floating):
        bad = np.flatnonzero(expected.ravel() != got.ravel())
        assert not len(bad), f"{name}: {len(bad)} of {expected.size} entries differ (first at {bad[0]})"
        return 0.0
    worst, where = largest_difference(name, expected, got)
    if ulps:
        step = ulps * np.spacing(np.maximum(np.abs(expected), np.abs(got))).astype(np.float64)
        over = np.abs(expected.astype(np.float64) - got.astype(np.float64)) > step
        assert not over.any(), (f"{name}: {int(over.sum())} entries differ by more than {ulps} "
                                f"{expected.dtype} step(s); largest {worst:.3g} at {where}")
    else:
        assert worst <= atol, f"{name}: largest difference {worst:.3g} > {atol:g} at {where}"
    return worst


def assert_json_close(name: str, expected, got, atol: float = JSON_ATOL, path: str = "") -> None:
    """Equal JSON values, numbers within ``atol``; names the first key that differs."""
    where = f"{name}:{path or '/'}"
    if isinstance(expected, dict):
        assert isinstance(got, dict) and list(expected) == list(got), f"{where}: keys differ"
        for k in expected:
            assert_json_close(name, expected[k], got[k], atol, f"{path}/{k}")
    elif isinstance(expected, list):
        assert isinstance(got, list) and len(expected) == len(got), f"{where}: lengths differ"
        for i, (e, g) in enumerate(zip(expected, got)):
            assert_json_close(name, e, g, atol, f"{path}/{i}")
    elif isinstance(expected, float) or isinstance(got, float):
        assert isinstance(got, (int, float)) and not isinstance(got, bool), f"{where}: {got!r}"
        assert abs(expected - got) <= atol, f"{where}: {got!r}, expected {expected!r} (atol {atol:g})"
    else:
        assert expected == got, f"{where}: {got!r}, expected {expected!r}"


def assert_mesh_folders_close(expected: Path, got: Path, vertex_atol: float) -> float:
    """Two generated folders hold the same files: meshes with equal faces and vertices within
    ``vertex_atol``, JSON equal up to :data:`JSON_ATOL`, every other file byte for byte.
    Returns the largest vertex difference over all meshes."""
    files = lambda d: sorted(p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file())
    assert files(expected) == files(got), f"{got} does not hold the files of {expected}"
    worst = 0.0
    for rel in files(expected):
        a, b = expected / rel, got / rel
        if a.suffix.lower() in (".ply", ".obj", ".off", ".stl"):
            va, fa, _ = read_raw(a)
            vb, fb, _ = read_raw(b)
            assert_arrays_close(f"{rel} faces", fa, fb)
            worst = max(worst, assert_arrays_close(f"{rel} vertices", va, vb, atol=vertex_atol))
        elif a.suffix == ".json":
            assert_json_close(rel, json.loads(a.read_text()), json.loads(b.read_text()))
        else:
            assert a.read_bytes() == b.read_bytes(), f"{rel} differs"
    return worst
