"""Errors raised by hwks_lab: each names the input and what is wrong with it."""

from __future__ import annotations


class HwksError(Exception):
    """Base class of every error hwks_lab raises on purpose."""


class MeshError(HwksError, ValueError):
    """A mesh file or array that cannot be used (missing, unreadable, degenerate...)."""

    def __init__(self, source, problem: str):
        self.source = str(source) if source is not None else "<array>"
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")


class SpectrumError(HwksError, RuntimeError):
    """The Laplace-Beltrami operator or its eigensolve failed."""


class PluginError(HwksError, KeyError):
    """An unknown or broken descriptor / correspondence plugin."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain
        return str(self.args[0]) if self.args else ""


class CacheError(HwksError, OSError):
    """A cache entry that cannot be read or written."""
