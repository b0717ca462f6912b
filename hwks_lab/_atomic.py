"""Atomic file writes: a result appears whole or not at all, and never half-overwritten."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


_PROTECTED: set = set()


def protect(paths) -> None:
    """Files no write of this process may replace (a user's files beside a verb's outputs)."""
    _PROTECTED.update(os.path.realpath(p) for p in paths)


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    The temporary file lives in the same directory so that ``os.replace`` is atomic (also
    when several processes write the same cache entry at once: the last rename wins and
    every reader sees a complete file). A path given to :func:`protect` is refused.
    """
    path = Path(path)
    if _PROTECTED and os.path.realpath(path) in _PROTECTED:
        from .errors import HwksError

        raise HwksError(f"{path}: refusing to replace a file that the toolkit did not write")
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = suffix if suffix is not None else "".join(path.suffixes) or ".tmp"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".part" + suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        # mkstemp creates 0600 files: give the result the mode a plain open() would
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_bytes(path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)
