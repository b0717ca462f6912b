"""The descriptor plugin contract.

A descriptor plugin is a :class:`~hwks_lab.plugins.Plugin` subclass with explicit keyword
parameters and a ``compute(spectrum) -> (n, d) float64 array`` method. ``scalar`` plugins
return one column (HWKS, WKS at one energy, HKS at one time): the paper compares scalar
fields; multi-column ones are compared column-stacked (SPEC section 3).
"""

from __future__ import annotations

import itertools
from typing import ClassVar

import numpy as np

from ..errors import PluginError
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

    #: the fewest eigenpairs (the zero one included) any setting needs: two non-zero ones set
    #: the scales of an energy grid or of heat times (``-k 1`` is refused before any work)
    min_k = 3

    def required_k(self) -> int | None:
        """The eigenpairs (the zero one included) this setting needs (at least
        :attr:`min_k`); checked against ``k`` before any work
        (``hwks_lab._checks.check_required_k``, as a correspondence's ``required_k``)."""
        return self.min_k

    def dim(self, spectrum) -> int | None:
        """The documented number of columns ``d`` on ``spectrum`` (None: not documented)."""
        return 1 if getattr(self, "scalar", False) else None

    def columns(self, d: int) -> list[str]:
        """Column labels for tables (``hwks``; ``wks_1`` ... ``wks_d``)."""
        return [self.name] if d == 1 else [f"{self.name}_{j + 1}" for j in range(d)]

    def spectral_filters(self, spectrum, at=None) -> dict | None:
        """``{label: weights}``: the filter ``w(lambda)`` of this descriptor's filtered sum
        ``sum_k w(lambda_k) phi_k(x)^2``, at the eigenvalues ``at`` (default: the non-zero
        eigenvalues of ``spectrum``). None (the default) when the plugin has no closed form;
        the widgets then probe its response to each eigenpair."""
        return None

    @classmethod
    def default_grid(cls) -> list[dict]:
        """The settings a sweep (``hwks-lab tune``) visits by default: each ``tunable``
        parameter over ``tune_values[name]`` when the class declares them."""
        values = getattr(cls, "tune_values", {})
        names = [n for n in cls.tunable if n in values]
        if not names:
            raise ValueError(f"descriptor {cls.name!r} declares no tunable parameter values "
                             "(class attribute tune_values); pass grid= explicitly")
        return [dict(zip(names, combo)) for combo in itertools.product(*(values[n] for n in names))]

    def sweep(self, grid) -> list:
        """``[(params, plugin)]``: this descriptor at every setting of ``grid``.

        A plugin may override it to share work between settings (HWKS tabulates log WKS
        once per spectrum); the plugins returned must compute what
        ``self.set_params(**params)`` computes.
        """
        return [(dict(params), self.set_params(**params)) for params in grid]

    @classmethod
    def from_preset(cls, preset: str | None = None, **params) -> "Descriptor":
        """Build with a named preset's parameters, overridden by ``params``."""
        base = {}
        if preset is not None:
            if preset not in cls.presets:
                raise PluginError(f"descriptor {cls.name!r} has no preset {preset!r}; "
                                  f"presets: {sorted(cls.presets) or 'none'}")
            base = dict(cls.presets[preset])
        return cls(**{**base, **params})


def eigenvalues_at(spectrum, at=None) -> np.ndarray:
    """The non-zero eigenvalues of ``spectrum``, or ``at`` (where filters are evaluated)."""
    if at is not None:
        return np.asarray(at, dtype=np.float64)
    evals = np.asarray(spectrum.eigenvalues, dtype=np.float64)  # no (n, K) copy
    return evals[evals > spectrum.zero_tol]


def pick(values, n: int = 6) -> list[int]:
    """At most ``n`` evenly spread indices into ``values`` (the curves a plot shows)."""
    values = np.asarray(values).reshape(-1)
    if values.size <= n:
        return list(range(values.size))
    return sorted(set(np.linspace(0, values.size - 1, n).round().astype(int).tolist()))


def band_pass(energies: dict, sigma: float, lam) -> dict:
    """``{label: exp(-(e - log lambda)^2 / (2 sigma^2))}``: the wave kernel's filters."""
    log_ev = np.log(lam)
    return {label: np.exp(-(float(e) - log_ev) ** 2 / (2 * sigma ** 2))
            for label, e in energies.items()}
