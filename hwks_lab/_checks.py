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
