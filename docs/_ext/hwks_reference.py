"""What the documentation must cover, read from the code: stages, modules, verbs, plugins.

One home for these lists: the page generator (``hwks_generate``) lays the site out with
them, and ``tests/test_docs.py`` checks the built site's inventory (``objects.inv``)
against :func:`expected_entries`, which walks the code again: every public module,
function and class of ``hwks_lab``, every ``hwks-lab`` verb and option, every plugin.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

#: (page, title, one-line summary, module prefixes) in pipeline order; a module belongs to
#: the first stage with a matching prefix, and modules no stage claims go to "other"
STAGES = [
    ("mesh", "Stage 1: meshes", "Reading PLY/OBJ/STL/OFF in file order, validation, clean-up, "
     "the topology report, CT volumes to surfaces, analytic test shapes.", ["hwks_lab.mesh"]),
    ("spectral", "Stage 2: the Laplace-Beltrami spectrum", "Cotangent and robust Laplacians, "
     "lumped mass, the eigensolvers and the Spectrum object.", ["hwks_lab.spectral"]),
    ("descriptors", "Stage 3: descriptors", "GPS, HKS, WKS, HWKS: pure array functions, "
     "automatic parameters, the plugin classes and their registry.", ["hwks_lab.descriptors"]),
    ("correspondence", "Stage 4: correspondence", "ZoomOut, nearest point, functional maps, "
     "ground truth and evaluation (geodesic error).", ["hwks_lab.correspondence"]),
    ("similarity", "Stage 5: similarity", "z-scores, the symmetrised cosine distance, "
     "D_cosine and the theoretical similarity of eq. 19.", ["hwks_lab.measure"]),
    ("morph", "Stage 6: morphs", "Morph sequences and their similarity curves (paper "
     "Fig. 10-15).", ["hwks_lab.morph"]),
    ("studies", "Stage 7: studies", "The cohort manifest, the statistics (pure arrays), the "
     "study engine (Dask tasks, resumable) and its outputs, parameter tuning, the sample and "
     "CT cohorts.", ["hwks_lab.manifest", "hwks_lab.stats", "hwks_lab.studies",
                     "hwks_lab.tuning", "hwks_lab.cohorts"]),
    ("widgets", "Stage 8: JupyterLab widgets", "The only modules that import ipywidgets and "
     "pythreejs.", ["hwks_lab.widgets"]),
    ("support", "Support: geometry, plugins, cache, pictures, errors", "Mesh geometry on "
     "arrays (normals, areas, which way is out, Kabsch/Procrustes, a mesh's front), the "
     "plugin registries and base class, the content-addressed cache, offscreen pictures, "
     "the exceptions.",
     ["hwks_lab.geometry", "hwks_lab.plugins", "hwks_lab.cache", "hwks_lab.render",
      "hwks_lab.errors"]),
    ("cli-modules", "The command line's modules", "The Python side of the hwks-lab verbs (the "
     "verbs themselves: the command-line reference).", ["hwks_lab.cli"]),
    ("other", "Other modules", "Modules that no stage above claims yet.", ["hwks_lab"]),
]


def _private(modname: str) -> bool:
    return any(part.startswith("_") for part in modname.split("."))


def public_modules() -> list[str]:
    """Every importable public module of hwks_lab (no ``_private`` parts), in walk order."""
    import hwks_lab

    names = []
    for info in pkgutil.walk_packages(hwks_lab.__path__, "hwks_lab."):
        if not _private(info.name):
            names.append(info.name)
    return names


def stage_of(modname: str) -> str:
    for key, _, _, prefixes in STAGES:
        if any(modname == p or modname.startswith(p + ".") for p in prefixes):
            return key
    return "other"


def public_objects(modname: str) -> list[str]:
    """Qualified names of the public functions and classes defined in module ``modname``.

    Defined there (``__module__``), not imported; names starting with ``_`` are private.
    Public methods of public classes are included.
    """
    module = importlib.import_module(modname)
    out = []
    for name, obj in vars(module).items():
        if name.startswith("_") or getattr(obj, "__module__", None) != modname:
            continue
        if inspect.isclass(obj):
            out.append(f"{modname}.{name}")
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                if inspect.isfunction(member) or isinstance(member, (classmethod, staticmethod)):
                    out.append(f"{modname}.{name}.{attr}")
        elif inspect.isfunction(obj):
            out.append(f"{modname}.{name}")
    return out


def cli_entries() -> list[tuple[str, str | None]]:
    """(program, option) for every verb (option None) and every option of every verb."""
    import argparse

    from hwks_lab.cli import build_parser

    out = []

    def walk(parser, prog):
        out.append((prog, None))
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, f"{prog} {name}")
            elif isinstance(action, argparse._HelpAction):
                continue
            elif action.option_strings:
                out.extend((prog, o) for o in action.option_strings)
            else:
                out.append((prog, action.metavar if isinstance(action.metavar, str)
                            else action.dest))

    walk(build_parser(), "hwks-lab")
    return out


def plugin_entries() -> list[tuple[str, str]]:
    """(kind, name) of every registered descriptor and correspondence plugin."""
    from hwks_lab import correspondence, descriptors

    return ([("descriptor", n) for n in descriptors.available()]
            + [("correspondence", n) for n in correspondence.available()])


def top_level_names() -> list[str]:
    """The names ``import hwks_lab`` offers (its ``__all__``)."""
    import hwks_lab

    return [n for n in hwks_lab.__all__ if not n.startswith("_")]
