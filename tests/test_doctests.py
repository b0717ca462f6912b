"""The ``Examples`` sections of the package's docstrings run as tests.

Every module of ``hwks_lab`` is imported and its doctests are run with ``doctest``; a module
whose optional dependency is missing (widgets without ipywidgets, say) is skipped with the
reason, never failed and never silently passed.
"""

from __future__ import annotations

import doctest
import importlib
from pathlib import Path

import numpy as np
import pytest

import hwks_lab


def _modules() -> list[str]:
    """Modules whose source holds an example (found without importing anything)."""
    root = Path(hwks_lab.__file__).parent
    names = []
    for path in sorted(root.rglob("*.py")):
        if path.name == "__main__.py" or ">>>" not in path.read_text(encoding="utf-8"):
            continue
        parts = path.relative_to(root.parent).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


MODULES = _modules()


def _examples(module) -> list[doctest.DocTest]:
    finder = doctest.DocTestFinder(exclude_empty=True)
    return [t for t in finder.find(module, module.__name__, globs={"np": np, **vars(module)})
            if t.examples]


def test_the_modules_with_examples_are_found():
    """The search reaches the subpackages (a broken search would pass every test below)."""
    assert {"hwks_lab.descriptors.hks", "hwks_lab.descriptors.wks", "hwks_lab.descriptors.gps",
            "hwks_lab.descriptors.grids", "hwks_lab.descriptors.hwks", "hwks_lab.descriptors",
            "hwks_lab.stats.mantel"} <= set(MODULES)
    assert all(_examples(importlib.import_module(m)) for m in ("hwks_lab.descriptors.hks",
                                                              "hwks_lab.stats.mantel"))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    try:
        module = importlib.import_module(name)
    except ImportError as exc:  # an optional dependency that is not installed
        pytest.skip(f"{name} needs {exc.name or exc}: not installed")
    tests = _examples(module)
    if not tests:
        pytest.skip(f"{name} has no Examples")
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name} (see above)"
