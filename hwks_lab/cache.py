"""A content-addressed on-disk cache of arrays (spectra, point maps, pair results).

Entries live in ``ROOT/NAMESPACE/KEY[:2]/KEY.npz``. Each is written atomically (a temporary
file in the same folder, then ``os.replace``), so several processes or Dask workers can
write at once and a reader never sees half a file. Each entry stores a sha256 of its own
arrays: a corrupted entry is detected, reported with a warning, removed and recomputed.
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

from ._atomic import atomic_path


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


class ArrayCache:
    """``get``/``put`` dictionaries of arrays (plus a JSON ``meta``) under a content key."""

    def __init__(self, root=None):
        self.root = Path(root) if root is not None else default_root()
        self.hits = 0
        self.misses = 0

    def path(self, namespace: str, key: str) -> Path:
        return self.root / namespace / key[:2] / f"{key}.npz"

    def get(self, namespace: str, key: str):
        """``(arrays, meta)`` or ``None`` when absent or corrupted (then it is removed)."""
        p = self.path(namespace, key)
        if not p.exists():
            self.misses += 1
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["__meta__"]))
                arrays = {k: z[k] for k in z.files if k not in ("__meta__", "__checksum__")}
                stored = str(z["__checksum__"])
            if _checksum(arrays) != stored:
                raise ValueError("checksum mismatch")
        except Exception as exc:
            warnings.warn(f"cache entry {p} is corrupted ({type(exc).__name__}: {exc}); "
                          "it is removed and will be recomputed", RuntimeWarning, stacklevel=2)
            try:
                p.unlink()
            except OSError:
                pass
            self.misses += 1
            return None
        for a in arrays.values():
            a.setflags(write=False)
        self.hits += 1
        return arrays, meta

    def put(self, namespace: str, key: str, arrays: dict, meta: dict | None = None) -> Path:
        p = self.path(namespace, key)
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        buf = io.BytesIO()
        np.savez(buf, __meta__=np.asarray(json.dumps(meta or {}, default=str)),
                 __checksum__=np.asarray(_checksum(arrays)), **arrays)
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
    if cache is True or cache == "default":
        return ArrayCache()
    return ArrayCache(cache)
