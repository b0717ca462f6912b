"""Output folders of the verbs (study, tune, morph...): checked before any work, never a
user's file overwritten.

Every verb that writes a folder keeps, in the JSON of its run (``study.json``,
``choice.json``, ``morph.json``), the list of files it wrote (``files``) and who wrote them
(``written_by``). :func:`prepare_out` runs before any computation and

- refuses an ``--out`` that is a file, or a folder (or the nearest existing parent of one to
  be made) where no file can be created, naming the folder;
- refuses a non-empty folder holding files that no earlier run of the same verb wrote
  (``foreign`` files), unless ``force``;
- with ``force``, still refuses when a foreign file has the name of a file the verb writes
  (it would be replaced), naming those files; other foreign files are left alone, and
  ``hwks_lab._atomic.atomic_path`` refuses to replace any of them (a second guard).

A run killed while writing leaves its JSON marked ``pending``: files with the verb's output
names then count as its own, so that the next run can write them again.

One writer per folder: :func:`prepare_out` (and :func:`lock_folder`) takes an exclusive lock
on ``out/.hwks-lab.lock`` (an ``flock``, which the system drops when its process ends, however
it ends) and holds it until :func:`release` or the process's end. A second run into the same
folder, from another process, is refused at once, naming the lock file and the process that
holds it; the lock file of a dead process is taken over. Within one process the lock is
re-entrant (a notebook may run a study into the same folder again); functions decorated with
:func:`releasing` give up, when they return or raise, the locks they took.
"""

from __future__ import annotations

import atexit
import functools
import json
import os
import re
import tempfile
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no flock; folders are not locked there
    fcntl = None

from ._atomic import protect
from .errors import HwksError


def run_record(verb: str, files, pending: bool = False) -> dict:
    """The keys every run JSON holds: who wrote the folder and which files."""
    return {"written_by": f"hwks-lab {verb}", "files": sorted(set(files)), "pending": pending}


def owned_files(out: Path, verb: str, run_file: str, legacy: tuple | None = None):
    """``(files, pending)`` an earlier run of ``verb`` recorded in ``out/run_file``, or None.

    ``legacy``: a ``(key, value)`` pair that marks the run JSON of versions written before
    ``written_by`` existed.
    """
    p = out / run_file
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict):
        return None
    old_style = legacy is not None and data.get(legacy[0]) == legacy[1]
    if data.get("written_by", data.get(verb)) != f"hwks-lab {verb}" and not old_style:
        return None
    files = data.get("files", [])
    if not isinstance(files, list):
        return None
    return {str(f) for f in files} | {run_file}, bool(data.get("pending", False))


def prepare_out(out, verb: str, run_file: str, names: str, force: bool = False,
                option: str = "--out", legacy: tuple | None = None) -> Path:
    """Check ``out`` before any work (see the module docstring); returns it as a Path.

    ``names`` is a regular expression of the paths (relative, ``/``-separated) the verb
    writes; ``option`` names the option in messages; ``legacy``: see :func:`owned_files`.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise HwksError(f"{option} {out}: exists and is not a folder")
    check_writable(out, option)
    taken = lock_folder(out, verb, option)
    try:
        return _check_files(out, verb, run_file, names, force, option, legacy)
    except BaseException:
        if taken:  # refused: the folder is not ours to hold
            release(out)
        raise


def _check_files(out: Path, verb, run_file, names, force, option, legacy) -> Path:
    present = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()} - {LOCK}
    earlier = owned_files(out, verb, run_file, legacy)
    ours = set()
    if earlier is not None:
        ours, pending = earlier
        if pending:  # killed while writing: its outputs are not all listed yet
            ours |= {p for p in present if re.fullmatch(names, p)}
    foreign = sorted(present - ours)
    if not foreign:
        return out
    shown = _show(foreign)
    if not force:
        raise HwksError(f"{option} {out}: the folder holds files that no earlier hwks-lab {verb} "
                        f"run wrote ({shown}); choose another folder, or pass --force to write "
                        "beside them (they are left alone)")
    clash = [f for f in foreign if re.fullmatch(names, f)]
    if clash:
        raise HwksError(f"{option} {out}: {_show(clash)} would be replaced, and no earlier "
                        f"hwks-lab {verb} run wrote them; --force only replaces files the "
                        "toolkit wrote: move them or choose another folder")
    protect(out / f for f in foreign)
    return out


def remove_stale(out: Path, earlier, now, names: str) -> list[str]:
    """Remove the files an earlier run of the verb wrote (``earlier``, from
    :func:`owned_files`) that this run did not (``now``): a figure of an earlier run is not
    left beside this run's as if it were one of them. Only paths that match ``names`` (the
    verb's output names) inside ``out``; returns those removed."""
    keep = {Path(f).as_posix() for f in now}
    gone = []
    for rel in sorted(set(earlier or ()) - keep):
        p = out / rel
        if ".." in Path(rel).parts or not re.fullmatch(names, rel) or not p.is_file():
            continue
        p.unlink()
        gone.append(rel)
    return gone


LOCK = ".hwks-lab.lock"
_HELD: dict = {}   # absolute folder -> open file descriptor of its lock


def lock_folder(out, verb: str, option: str = "--out") -> bool:
    """Take the folder ``out`` (made if missing) for this process, or refuse at once when
    another live process writes it (see the module docstring). True where this call took it."""
    out = Path(out)
    key = os.path.abspath(out)
    if key in _HELD or fcntl is None:
        return False
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            raise HwksError(f"{option} {out}: the folder is being written by {holder} (lock "
                            f"{path}); wait for it to finish or choose another folder") from None
        try:  # the holder may have removed the file between our open and our lock: retry
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"hwks-lab {verb}, pid {os.getpid()}\n".encode(), 0)
    _HELD[key] = (fd, created)
    return True


def release(out) -> None:
    """Give up the lock of ``out`` taken by this process (nothing when it holds none)."""
    fd, created = _HELD.pop(os.path.abspath(out), (None, False))
    if fd is None:
        return
    try:
        os.unlink(Path(out) / LOCK)  # while still locked: no one else holds this file
        if created:
            Path(out).rmdir()  # a folder made for a run that wrote nothing (refused): gone
    except OSError:
        pass
    os.close(fd)


def releasing(fn):
    """Decorate a function that writes output folders: the locks it takes are given up when it
    returns or raises (a failed run in a notebook does not keep its folder taken)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        before = set(_HELD)
        try:
            return fn(*args, **kwargs)
        finally:
            for key in set(_HELD) - before:
                release(key)
    return wrapper


@atexit.register
def release_all() -> None:
    """Give up every folder lock this process holds."""
    for key in list(_HELD):
        release(key)


def check_out_file(path, option: str = "--out", suffixes=None, *, force: bool = False,
                   inputs=()) -> Path | None:
    """Check, before any work, a file a verb will write: not a folder, its folder writable,
    not an existing file (unless ``force``), never one of the verb's ``inputs`` (not even with
    ``force``: the same file under another name or through a link counts too).

    ``suffixes``: the endings allowed (e.g. ``(".npy", ".npz")``). None passes through.
    The inputs are also protected (``hwks_lab._atomic.protect``): a second guard.
    """
    if path is None:
        return None
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise HwksError(f"{option} {path}: the file must end in {', '.join(suffixes)}")
    if path.is_dir():
        raise HwksError(f"{option} {path}: is a folder, not a file")
    for given in inputs:
        if given is not None and _same_file(path, Path(given)):
            raise HwksError(f"{option} {path}: is an input of this command ({given}); it is "
                            "never replaced, not even with --force: choose another file")
    protect(p for p in inputs if p is not None)
    if (path.exists() or path.is_symlink()) and not force:
        raise HwksError(f"{option} {path}: the file exists; choose another name, or pass "
                        "--force to replace it")
    check_writable(path.parent, option, shown=path)
    return path


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_writable(out: Path, option: str, shown: Path | None = None) -> None:
    """Refuse a folder (or the nearest existing parent of one to be made) where no file can
    be created: create and remove a file there."""
    where = out
    while not where.exists():
        if where.parent == where:
            break
        where = where.parent
    if not where.is_dir():
        raise HwksError(f"{option} {shown or out}: {where} is not a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".hwks-lab-probe.", dir=where)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise HwksError(f"{option} {shown or out}: cannot write in {where} "
                        f"({exc.strerror or exc})") from None


def _show(files) -> str:
    return ", ".join(files[:5]) + (f" and {len(files) - 5} more" if len(files) > 5 else "")
