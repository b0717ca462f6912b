"""The content-addressed spectrum cache: hits cost a file read, corruption is recomputed,
writes are atomic."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hwks_lab import cache as cache_module
from hwks_lab.cache import ArrayCache, make_key, resolve
from hwks_lab.mesh.shapes import icosphere, torus
from hwks_lab.spectral import compute_spectrum


@pytest.fixture
def store(tmp_path):
    return ArrayCache(tmp_path / "cache")


def entries(store):
    """The cache's files, less the index of each mesh's cached k (``spectra-k``)."""
    return sorted(p for p in store.root.rglob("*")
                  if p.is_file() and "spectra-k" not in p.relative_to(store.root).parts)


def test_second_call_reads_the_file(store, monkeypatch):
    mesh = torus(40, 20, bumps=0.4)
    first = compute_spectrum(mesh, 12, cache=store)
    assert first.info["from_cache"] is False
    assert len(entries(store)) == 1

    # a hit must not build a Laplacian or call a solver
    import hwks_lab.spectral as spectral

    def boom(*a, **k):
        raise AssertionError("recomputed instead of reading the cache")

    monkeypatch.setattr(spectral, "laplacian", boom)
    monkeypatch.setattr(spectral, "eigenpairs", boom)
    second = compute_spectrum(mesh, 12, cache=store)
    assert second.info["from_cache"] is True
    assert second.info["read_seconds"] < 5
    for name in ("eigenvalues", "eigenvectors", "mass"):
        assert np.array_equal(getattr(second, name), getattr(first, name))
        assert not getattr(second, name).flags.writeable
    assert second.zero_tol == first.zero_tol
    assert store.hits == 1


def test_a_smaller_k_reads_the_larger_spectrum_and_solves_nothing(store, monkeypatch):
    """One spectrum per mesh serves every smaller k: the first eigenpairs of the cached one,
    equal to a solve at that k (the truth here) to the solver's accuracy."""
    mesh = torus(60, 30, bumps=0.4)  # 1800 vertices: the block Lanczos solver
    big = compute_spectrum(mesh, 60, cache=store)
    truth = compute_spectrum(mesh, 25, cache=False)
    import hwks_lab.spectral as spectral

    def boom(*a, **k):
        raise AssertionError("solved again instead of reading the larger spectrum")

    with monkeypatch.context() as m:
        m.setattr(spectral, "eigenpairs", boom)
        small = compute_spectrum(mesh, 25, cache=store)
    assert small.k == 25 and small.info["from_cache"] is True
    assert small.info["truncated_from"] == 60 and small.info["k"] == 25
    assert np.array_equal(small.eigenvalues, big.eigenvalues[:25])
    scale = truth.eigenvalues[1]
    assert np.abs(small.eigenvalues - truth.eigenvalues).max() < 1e-10 * scale * 100
    # eigenvectors agree with the direct solve's where the eigenvalue is simple
    ev = truth.eigenvalues
    gaps = np.minimum(np.diff(ev, prepend=-np.inf), np.diff(ev, append=np.inf))
    simple = np.flatnonzero(gaps > 1e-3 * ev[-1])
    assert len(simple) > 5
    dots = np.abs(np.einsum("i,ik,ik->k", truth.mass, truth.eigenvectors[:, simple],
                            small.eigenvectors[:, simple]))
    assert np.abs(dots - 1).max() < 1e-6
    assert small.n_zero == truth.n_zero == 1
    # a larger k than any cached one is solved (and then serves its own smaller ones)
    assert compute_spectrum(mesh, 61, cache=store).info["from_cache"] is False
    assert compute_spectrum(mesh, 61, cache=store).info["from_cache"] is True
    assert compute_spectrum(mesh, 59, cache=store).info["truncated_from"] == 60
    # another operator is not a larger spectrum of this one
    assert compute_spectrum(mesh, 25, mass="voronoi", cache=store).info["from_cache"] is False


def test_same_content_other_object_hits(store):
    a = icosphere(2)
    compute_spectrum(a, 8, cache=store)
    b = icosphere(2)  # equal arrays, a new Mesh
    assert compute_spectrum(b, 8, cache=store).info["from_cache"] is True


def test_key_depends_on_geometry_and_parameters(store):
    mesh = icosphere(2)
    compute_spectrum(mesh, 8, cache=store)
    moved = mesh.with_vertices(mesh.vertices * 1.01)
    assert compute_spectrum(moved, 8, cache=store).info["from_cache"] is False
    assert compute_spectrum(mesh, 9, cache=store).info["from_cache"] is False
    assert compute_spectrum(mesh, 8, mass="voronoi", cache=store).info["from_cache"] is False
    assert len(entries(store)) == 4
    assert make_key("a", np.arange(3)) != make_key("a", np.arange(3.0))


@pytest.mark.parametrize("damage", ["garbage", "truncated", "flipped byte"])
def test_corrupted_entry_warns_and_is_recomputed(store, damage):
    mesh = icosphere(2)
    good = compute_spectrum(mesh, 8, cache=store)
    (path,) = entries(store)
    data = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"not an npz file at all")
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    else:  # inside the eigenvector array: the zip stays readable, the checksum does not match
        i = len(data) // 2
        path.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:])
    with pytest.warns(RuntimeWarning, match="corrupted"):
        again = compute_spectrum(mesh, 8, cache=store)
    assert again.info["from_cache"] is False
    assert np.allclose(again.eigenvalues, good.eigenvalues)
    # the entry was written again, whole
    assert compute_spectrum(mesh, 8, cache=store).info["from_cache"] is True


def test_writes_are_atomic(store, monkeypatch):
    """A write that fails half-way leaves neither a partial entry nor a temporary file."""
    arrays = {"x": np.arange(1000.0)}
    p = store.put("ns", "ab" * 32, arrays, {"n": 1})
    assert store.get("ns", "ab" * 32)[1] == {"n": 1}

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        store.put("ns", "cd" * 32, arrays)
    with pytest.raises(OSError, match="disk full"):
        store.put("ns", "ab" * 32, {"x": np.zeros(5)})  # over an existing entry
    monkeypatch.undo()
    assert not store.path("ns", "cd" * 32).exists()
    assert np.array_equal(store.get("ns", "ab" * 32)[0]["x"], arrays["x"])  # old one intact
    assert entries(store) == [p]  # no temporary files left behind


def test_writes_go_through_a_temporary_file_and_a_rename(store, monkeypatch):
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append((os.path.basename(src), os.path.basename(dst)))
        assert os.path.dirname(os.path.abspath(src)) == os.path.dirname(os.path.abspath(dst))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    store.put("ns", "ef" * 32, {"x": np.ones(3)})
    assert len(seen) == 1 and seen[0][1] == "ef" * 32 + ".npz" and ".part" in seen[0][0]


def test_resolve_and_default_root(tmp_path, monkeypatch):
    assert resolve(False) is None and resolve(None) is None
    monkeypatch.setenv("HWKS_LAB_CACHE", str(tmp_path / "env"))
    assert resolve("default").root == tmp_path / "env"
    assert resolve(True).root == tmp_path / "env"
    assert resolve(tmp_path / "x").root == tmp_path / "x"
    monkeypatch.delenv("HWKS_LAB_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_module.default_root() == tmp_path / "xdg" / "hwks_lab"


def test_no_cache_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("HWKS_LAB_CACHE", str(tmp_path / "c"))
    compute_spectrum(icosphere(2), 8, cache=False)
    assert not (tmp_path / "c").exists()


def test_stale_partial_files_are_cleaned_but_fresh_ones_stay(tmp_path):
    import os
    import time

    from hwks_lab.cache import ArrayCache

    store = ArrayCache(tmp_path)
    p = store.put("spectra", "ab" * 32, {"x": np.arange(3)})
    stale = p.parent / ".deadbeef.abc.part.npz"
    fresh = p.parent / ".cafe.def.part.npz"
    stale.write_bytes(b"half")
    fresh.write_bytes(b"half")
    old = time.time() - 7200
    os.utime(stale, (old, old))
    assert store.clean_partials(3600) == 1
    assert not stale.exists() and fresh.exists() and p.exists()


# ---------------------------------------------------------------------------------------
# an entry found under a key that is not its own is never used
# ---------------------------------------------------------------------------------------
def _swap_in(store, namespace, own_key, other_key):
    """Put the (valid) entry of ``other_key`` where ``own_key``'s entry lives."""
    src, dst = store.path(namespace, other_key), store.path(namespace, own_key)
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(src.read_bytes())


def test_a_spectrum_entry_of_another_mesh_under_this_key_is_not_used(store):
    a, b = icosphere(2), torus(30, 15)
    compute_spectrum(a, 8, cache=store)
    truth = compute_spectrum(b, 8, cache=False)
    (entry_a,) = entries(store)
    compute_spectrum(b, 8, cache=store)
    (entry_b,) = [p for p in entries(store) if p != entry_a]
    key_a, key_b = entry_a.stem, entry_b.stem
    _swap_in(store, "spectra", key_b, key_a)
    with pytest.warns(RuntimeWarning, match="not this key's entry"):
        again = compute_spectrum(b, 8, cache=store)
    assert again.info["from_cache"] is False
    assert np.allclose(again.eigenvalues, truth.eigenvalues)
    assert compute_spectrum(b, 8, cache=store).info["from_cache"] is True


def test_an_entry_whose_stored_inputs_differ_is_not_used(store):
    """Every stored input is checked, not only the key: a mesh hash that does not match."""
    key = make_key("x")
    store.put("spectra", key, {"a": np.arange(3)}, {"mesh_hash": "other", "k": 8})
    with pytest.warns(RuntimeWarning, match="mesh_hash"):
        assert store.get("spectra", key, expect={"mesh_hash": "mine", "k": 8}) is None
    store.put("spectra", key, {"a": np.arange(3)}, {"mesh_hash": "mine", "k": 9})
    with pytest.warns(RuntimeWarning, match="'k'|k 9"):
        assert store.get("spectra", key, expect={"mesh_hash": "mine", "k": 8}) is None
    store.put("spectra", key, {"a": np.arange(3)}, {"mesh_hash": "mine", "k": 8})
    assert store.get("spectra", key, expect={"mesh_hash": "mine", "k": 8}) is not None


def test_an_entry_without_its_key_is_not_used(store):
    import io

    key = make_key("legacy")
    arrays = {"a": np.arange(3)}
    buf = io.BytesIO()  # what an entry without a stored key looks like
    np.savez(buf, __meta__=np.asarray("{}"),
             __checksum__=np.asarray(cache_module._checksum(arrays)), **arrays)
    p = store.path("spectra", key)
    p.parent.mkdir(parents=True)
    p.write_bytes(buf.getvalue())
    with pytest.warns(RuntimeWarning, match="no key"):
        assert store.get("spectra", key) is None
    assert not p.exists()


def test_point_map_and_pair_entries_of_other_meshes_are_not_used(store):
    from hwks_lab.measure import point_map
    from hwks_lab.studies.engine import PAIR_NAMESPACE, cached_pair

    a, b, c = icosphere(2), icosphere(2, radius=1.5), torus(30, 15)
    ka, kb = (make_key(m.content_hash()) for m in (a, b))
    point_map(a, None, b, None, "nearest", cache=store)
    point_map(a, None, c, None, "nearest", cache=store)
    maps = sorted(store.root.glob("pointmaps/*/*.npz"))
    assert len(maps) == 2
    _swap_in(store, "pointmaps", maps[0].stem, maps[1].stem)
    with pytest.warns(RuntimeWarning, match="not this key's entry"):
        point_map(a, None, b, None, "nearest", cache=store)
        point_map(a, None, c, None, "nearest", cache=store)
    # a pair result stored for files (a, b), read back for files (a, c) under a's key
    key = make_key("pair")
    store.put(PAIR_NAMESPACE, key, {"distances": np.array([0.1, 0.1, 0.1])},
              {"file_lo": min(ka, kb), "file_hi": max(ka, kb)})
    assert cached_pair(store, key, ka, kb) is not None
    with pytest.warns(RuntimeWarning, match="another input"):
        assert cached_pair(store, key, ka, make_key(c.content_hash())) is None
