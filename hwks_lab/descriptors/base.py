"""The descriptor plugin contract.

A descriptor plugin is a :class:`~hwks_lab.plugins.Plugin` subclass with explicit keyword
parameters and a ``compute(spectrum) -> (n, d) float64 array`` method. ``scalar`` plugins
return one column (HWKS, WKS at one energy, HKS at one time): the paper compares scalar
fields; multi-column ones are compared column-stacked (SPEC section 3).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..plugins import Plugin


class Descriptor(Plugin):
    """Base class of descriptor plugins."""

    #: True when ``compute`` returns a single column
    scalar: ClassVar[bool] = False
    #: parameters a sweep may vary (name -> what it means), for ``hwks-lab tune``
    tunable: ClassVar[dict] = {}
    #: named parameter sets, e.g. {"face": {"H": 80, "L": 30}, "skull": {...}}
    presets: ClassVar[dict] = {}
    #: False where values depend on eigenvector signs (GPS); the conformance suite then
    #: compares up to a sign per column
    sign_invariant: ClassVar[bool] = True

    def __init__(self):
        # a descriptor without parameters needs no constructor of its own (object's takes
        # *args, **kwargs, which the explicit-parameter contract refuses)
        pass

    def compute(self, spectrum) -> np.ndarray:  # pragma: no cover - abstract
        """Per-vertex values, shape (n, d), float64, finite."""
        raise NotImplementedError

    def dim(self, spectrum) -> int | None:
        """The documented number of columns ``d`` on ``spectrum`` (None: not documented)."""
        return 1 if getattr(self, "scalar", False) else None

    def columns(self, d: int) -> list[str]:
        """Column labels for tables (``hwks``; ``wks_1`` ... ``wks_d``)."""
        return [self.name] if d == 1 else [f"{self.name}_{j + 1}" for j in range(d)]

    @classmethod
    def from_preset(cls, preset: str | None = None, **params) -> "Descriptor":
        """Build with a named preset's parameters, overridden by ``params``."""
        base = {}
        if preset is not None:
            if preset not in cls.presets:
                from ..errors import PluginError

                raise PluginError(f"descriptor {cls.name!r} has no preset {preset!r}; "
                                  f"presets: {sorted(cls.presets) or 'none'}")
            base = dict(cls.presets[preset])
        return cls(**{**base, **params})
