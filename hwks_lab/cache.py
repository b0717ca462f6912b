"""A content-addressed on-disk cache of arrays (spectra, point maps, pair results).

Entries live in ``ROOT/NAMESPACE/KEY[:2]/KEY.npz``. Each is written atomically (a temporary
file in the same folder, then ``os.replace``), so several processes or Dask workers can
write at once and a reader never sees half a file. Each entry stores a sha256 of its own
arrays: a corrupted entry is detected, reported with a warning, removed and recomputed. Each
entry also stores its own key and the inputs it was computed from (``expect``: mesh hashes,
parameters), checked on every read: an entry found under a key that is not its own (copied,
renamed, or written by an older version that did not store its key) is never used; it is
reported with a warning and recomputed.
Arrays come back read-only (as in trimesh's cache).

The default root is ``$HWKS_LAB_CACHE``, else ``$XDG_CACHE_HOME/hwks_lab``, else
``~/.cache/hwks_lab``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import warnings
from pathlib import Path

import numpy as np

from . import _json as strict_json
from ._atomic import atomic_path
from .errors import CacheError


def default_root() -> Path:
    env = os.environ.get("HWKS_LAB_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return Path(xdg) / "hwks_lab" if xdg else Path.home() / ".cache" / "hwks_lab"


def make_key(*parts) -> str:
    """sha256 over strings, bytes, arrays and JSON-able objects."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode())
            h.update(np.asarray(p.shape).tobytes())
            h.update(memoryview(np.ascontiguousarray(p)).cast("B"))  # no copy
        elif isinstance(p, bytes):
            h.update(p)
        elif isinstance(p, str):
            h.update(p.encode())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\x00")
    return h.hexdigest()


def _checksum(arrays: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(np.asarray(a.shape).tobytes())
        h.update(memoryview(a).cast("B"))  # hash the buffer in place, no copy
    return h.hexdigest()


_RESERVED = {"__meta__", "__checksum__", "__key__"}


def _norm(value):
    """A meta value as it reads back from the entry's JSON (tuples become lists...)."""
    return json.loads(strict_json.dumps(value, indent=None))


class ArrayCache:
    """``get``/``put`` dictionaries of arrays (plus a JSON ``meta``) under a content key."""

    def __init__(self, root=None):
        self.root = Path(root) if root is not None else default_root()
        self.hits = 0
        self.misses = 0

    def path(self, namespace: str, key: str) -> Path:
        return self.root / namespace / key[:2] / f"{key}.npz"

    def get(self, namespace: str, key: str, expect: dict | None = None):
        """``(arrays, meta)`` or ``None`` when absent, corrupted or not this key's entry.

        ``expect``: meta items the entry must hold (the inputs it was computed from, e.g.
        ``{"mesh_hash": ...}``), checked with the entry's own stored key. An entry that fails
        a check is reported with a warning, removed and recomputed.
        """
        p = self.path(namespace, key)
        self._check_layout(p)
        if not p.exists():
            self.misses += 1
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["__meta__"]))
                arrays = {k: z[k] for k in z.files if k not in _RESERVED}
                stored = str(z["__checksum__"])
                own_key = str(z["__key__"]) if "__key__" in z.files else None
            if _checksum(arrays) != stored:
                raise ValueError("checksum mismatch")
        except Exception as exc:
            return self._drop(p, f"is corrupted ({type(exc).__name__}: {exc})")
        if own_key != key:
            return self._drop(p, "is not this key's entry (it stores "
                                 f"{'no key' if own_key is None else 'the key ' + own_key[:12]})")
        for name, want in (expect or {}).items():
            if _norm(meta.get(name)) != _norm(want):
                return self._drop(p, f"was computed from another input ({name} "
                                     f"{meta.get(name)!r}, expected {want!r})")
        for a in arrays.values():
            a.setflags(write=False)
        self.hits += 1
        return arrays, meta

    def _check_layout(self, p: Path) -> None:
        """Refuse, naming it, a folder where an entry's file should be, or a file where one of
        its folders should be (something other than the cache put it there: it is not removed)."""
        if p.is_dir():
            raise CacheError(f"cache entry {p} is a folder, not a cache file: remove it, or give "
                             "another --cache")
        for parent in p.parents:
            if parent == self.root.parent:
                break
            if parent.exists() and not parent.is_dir():
                raise CacheError(f"cache folder {parent} is a file, where the cache needs a "
                                 "folder: remove it, or give another --cache")

    def _drop(self, p: Path, why: str):
        warnings.warn(f"cache entry {p} {why}; it is not used: removed and recomputed",
                      RuntimeWarning, stacklevel=3)
        try:
            p.unlink()
        except OSError:
            pass
        self.misses += 1
        return None

    def put(self, namespace: str, key: str, arrays: dict, meta: dict | None = None) -> Path:
        """Store ``arrays`` and ``meta`` (give it every input :meth:`get` will ``expect``)."""
        p = self.path(namespace, key)
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        bad = _RESERVED & set(arrays)
        if bad:
            raise ValueError(f"array names {sorted(bad)} are reserved by the cache")
        self._check_layout(p)
        buf = io.BytesIO()
        np.savez(buf, __meta__=np.asarray(strict_json.dumps(meta or {}, indent=None)),
                 __checksum__=np.asarray(_checksum(arrays)), __key__=np.asarray(key), **arrays)
        with atomic_path(p, suffix=".npz") as tmp:
            tmp.write_bytes(buf.getvalue())
        return p

    def clean_partials(self, max_age_s: float = 3600.0) -> int:
        """Remove temporary ``.part`` files older than ``max_age_s`` (left by a killed writer).

        Younger ones may belong to a writer that is still running (another worker), so they
        stay. Returns how many were removed.
        """
        import time

        if not self.root.is_dir():
            return 0
        now = time.time()
        removed = 0
        for p in self.root.glob("*/*/.*.part*"):
            try:
                if now - p.stat().st_mtime > max_age_s:
                    p.unlink()
                    removed += 1
            except OSError:
                pass
        return removed

    def __contains__(self, item) -> bool:
        namespace, key = item
        return self.path(namespace, key).exists()


def resolve(cache) -> ArrayCache | None:
    """``cache`` argument -> ArrayCache or None: True/"default" (default root), a path, an
    ArrayCache, or False/None (no caching)."""
    if cache is None or cache is False:
        return None
    if isinstance(cache, ArrayCache):
        return cache
    store = ArrayCache() if cache is True or cache == "default" else ArrayCache(cache)
    if store.root.exists() and not store.root.is_dir():
        from .errors import HwksError

        raise HwksError(f"--cache {store.root}: exists and is not a folder")
    return store
