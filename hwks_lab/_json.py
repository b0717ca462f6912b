"""Strict JSON for every file and line the toolkit writes: NaN and infinities become null.

Python's ``json`` writes bare ``NaN`` and ``Infinity``, which are not JSON (other readers
refuse them). :func:`dumps` turns non-finite floats into ``null``, numpy scalars and arrays
into numbers and lists, paths and other objects into strings, and writes with
``allow_nan=False`` so that nothing non-strict can slip through.
"""

from __future__ import annotations

import json
import math


def clean(obj):
    """``obj`` with non-finite floats as None, numpy values as Python ones, tuples as lists."""
    import numpy as np

    if isinstance(obj, dict):
        return {_key(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        items = sorted(obj, key=str) if isinstance(obj, (set, frozenset)) else obj
        return [clean(v) for v in items]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, np.generic):
        return clean(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)


def _key(k):
    import numpy as np

    if isinstance(k, np.generic):
        k = k.item()
    return k if isinstance(k, (str, int, bool)) or k is None else str(k)


def dumps(obj, indent: int | None = 2, **kwargs) -> str:
    """Strict JSON text of ``obj`` (see :func:`clean`)."""
    return json.dumps(clean(obj), indent=indent, allow_nan=False, **kwargs)


def dump(obj, fh, indent: int | None = 2, **kwargs) -> None:
    """Write strict JSON of ``obj`` to an open text file."""
    fh.write(dumps(obj, indent=indent, **kwargs))
