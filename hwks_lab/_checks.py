"""Checks of option values, shared by the API and the CLI: one clear error naming the option."""

from __future__ import annotations

from .errors import HwksError


class OptionError(HwksError, ValueError):
    """An option value that cannot be used (named in the message with the value)."""


def check_int(value, option: str, minimum: int | None = 1, maximum: int | None = None,
              hint: str = "") -> int:
    """``value`` as an int in ``[minimum, maximum]``, or an error naming ``option`` and value.

    Booleans, floats (even ``2.0``) and text are refused: an option that counts something
    takes a whole number, and a silent conversion would hide a typing mistake.
    """
    import numpy as np

    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if ok:
        value = int(value)
        ok = (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
    if not ok:
        if minimum is not None and maximum is not None:
            want = f"an integer from {minimum} to {maximum}"
        elif minimum is not None:
            want = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        else:
            want = "an integer" if maximum is None else f"an integer <= {maximum}"
        raise OptionError(f"{option} must be {want}, got {value!r}" + (f" ({hint})" if hint else ""))
    return value


def check_choice(value, option: str, choices) -> str:
    """``value`` when it is one of ``choices``, else an error naming the option and the value."""
    if value not in tuple(choices):
        raise OptionError(f"{option} must be one of {', '.join(map(str, choices))}, got {value!r}")
    return value


def check_required_k(plugins, k: int, option: str = "-k") -> None:
    """Refuse, before any work, a plugin setting (descriptor or correspondence) whose
    ``required_k()`` is more eigenpairs than ``k``: it is not silently cut to fit."""
    for plugin in plugins:
        need = getattr(plugin, "required_k", lambda: None)()
        if need is not None and need > k:
            raise OptionError(f"{plugin!r} needs {need} eigenpairs, {option} is {k}: use "
                            f"{option} {need} or more, or a smaller setting")


def file_problem(path, folder_ok: bool = False) -> str | None:
    """Why ``path`` cannot be read as an input file, or None: no such file, a broken link, a
    link loop, a folder (unless ``folder_ok``), or not a regular file (a FIFO, a device, a
    socket: reading one may block forever, so it is refused before it is opened)."""
    import errno
    import os
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "a symbolic link loop (the link points back at itself)"
        if os.path.islink(path):
            return f"a broken symbolic link (to {os.readlink(path)}, which does not exist)"
        if exc.errno == errno.ENOENT:
            return "no such file"
        return f"cannot be read ({exc.strerror or exc})"
    if stat.S_ISDIR(mode):
        return None if folder_ok else "is a folder, not a file"
    if not stat.S_ISREG(mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a device" if
                stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode)
                else "not a regular file")
        return f"is {kind}, not a regular file: it is not read"
    return None
