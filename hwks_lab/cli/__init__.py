"""The ``hwks-lab`` command line: thin verbs that parse, call the API and print.

Each verb lives in a module of this package that defines ``register(subparsers)``; heavy
imports happen inside the verb's function, so ``hwks-lab --help`` stays fast. Errors go to
stderr as one readable line with a non-zero exit code (2 for bad input, 1 for anything
else); ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
import warnings

VERB_MODULES = [
    "hwks_lab.cli.mesh_verbs",        # info, spectrum
]


def _optional_verb_modules():
    # modules added by later stages register themselves here; a missing one is skipped
    extra = [
        "hwks_lab.cli.descriptor_verbs",   # describe, gallery
        "hwks_lab.cli.correspondence_verbs",  # correspond
        "hwks_lab.cli.similarity_verbs",   # similarity, morph
        "hwks_lab.cli.sample_verbs",       # samples, ct
        "hwks_lab.cli.study_verbs",        # study
        "hwks_lab.cli.tune_verbs",         # tune
        "hwks_lab.cli.predict_verbs",      # predict (issue 25)
    ]
    out = []
    for name in extra:
        if importlib.util.find_spec(name) is not None:
            out.append(name)
    return out


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(
        prog="hwks-lab",
        description="Skull and face similarity with spectral shape descriptors (HWKS).",
    )
    parser.add_argument("--version", action="version", version=f"hwks-lab {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    for name in VERB_MODULES + _optional_verb_modules():
        importlib.import_module(name).register(sub)
    return parser


def add_mesh_options(p: argparse.ArgumentParser) -> None:
    """The mesh option group (:class:`hwks_lab.mesh.MeshOptions`) of every verb that reads
    meshes."""
    from ..mesh.options import COMPONENTS, MeshOptions

    d = MeshOptions()
    g = p.add_argument_group("mesh options")
    g.add_argument("--no-cleanup", action="store_true", help="use the mesh exactly as read")
    g.add_argument("--components", choices=list(COMPONENTS), default=d.components,
                   help="keep the largest connected component (default) or all of them")
    g.add_argument("--normalize-area", action="store_true",
                   help="scale to unit total area (results then do not depend on units)")


def add_spectrum_options(p: argparse.ArgumentParser, k_default="default",
                         k_help: str | None = None) -> None:
    """The spectrum option group (:class:`hwks_lab.spectral.SpectrumOptions`), the cache
    and the BLAS threads, for every verb that solves. ``k_default=None``: the verb chooses
    k itself (``k_help`` says how)."""
    from ..spectral.options import (DEFAULT_K, LAPLACIAN_KINDS, MASS_KINDS, SOLVER_NAMES,
                                    SpectrumOptions)

    d = SpectrumOptions()
    k_default = DEFAULT_K if k_default == "default" else k_default
    g = p.add_argument_group("spectrum options")
    g.add_argument("-k", type=int, default=k_default,
                   help=k_help or f"eigenpairs per mesh (default {k_default})")
    g.add_argument("--laplacian", choices=list(LAPLACIAN_KINDS), default=d.laplacian)
    g.add_argument("--mass", choices=list(MASS_KINDS), default=d.mass)
    g.add_argument("--solver", choices=list(SOLVER_NAMES), default=d.solver)
    g.add_argument("--threads", type=int, default=None,
                   help="BLAS threads of each solve (default $HWKS_LAB_THREADS, else every "
                        "core; a study's W workers get cores / W each)")
    g.add_argument("--cache", default="default",
                   help="cache folder ('default': $HWKS_LAB_CACHE or ~/.cache/hwks_lab)")
    g.add_argument("--no-cache", action="store_true", help="do not read or write the cache")


def mesh_options_from_args(args):
    """The :class:`~hwks_lab.mesh.MeshOptions` of parsed arguments."""
    from ..mesh.options import MeshOptions

    return MeshOptions(cleanup=not args.no_cleanup, components=args.components,
                       normalize_area=args.normalize_area)


def spectrum_options_from_args(args, k=None):
    """The :class:`~hwks_lab.spectral.SpectrumOptions` of parsed arguments (``k`` when the
    verb chose it)."""
    from ..spectral.options import SpectrumOptions

    return SpectrumOptions(k=args.k if k is None else k, laplacian=args.laplacian,
                           mass=args.mass, solver=args.solver)


def cache_from_args(args):
    """The cache argument of the API: False with ``--no-cache``, else ``--cache``."""
    return False if args.no_cache else args.cache


def threads_from_args(args):
    """``--threads`` checked, or ``"auto"`` (the thread policy) when not given."""
    from .._threads import check_threads

    return "auto" if args.threads is None else check_threads(args.threads, "--threads")


def mesh_from_args(path, args):
    return mesh_options_from_args(args).load(path)


def spectrum_from_args(mesh, args, k=None):
    return spectrum_options_from_args(args, k).compute(mesh, cache_from_args(args),
                                                       threads=threads_from_args(args))


def parse_params(items) -> dict:
    """``["H=60", "grid=pyfm", "energies=[0.1,0.2]"]`` -> ``{"H": 60, "grid": "pyfm", ...}``."""
    import ast

    out = {}
    for item in items or []:
        name, sep, raw = item.partition("=")
        name = name.strip()
        if not sep or not name.isidentifier():
            raise ValueError(f"--param must look like NAME=VALUE, got {item!r}")
        raw = raw.strip()
        if raw.lower() in ("none", "null"):
            value = None
        elif raw.lower() in ("true", "false"):
            value = raw.lower() == "true"
        else:
            try:
                value = ast.literal_eval(raw)
            except (ValueError, SyntaxError):
                value = raw
        out[name] = value
    return out


def print_json(obj) -> None:
    from .. import _json as strict_json

    strict_json.dump(obj, sys.stdout)
    sys.stdout.write("\n")


def _showwarning(message, category, filename, lineno, file=None, line=None):
    sys.stderr.write(f"hwks-lab: warning: {message}\n")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.showwarning = _showwarning
    from ..errors import HwksError

    try:
        rc = args.func(args)
        return int(rc or 0)
    except KeyboardInterrupt:
        sys.stderr.write("hwks-lab: interrupted\n")
        return 130
    except (HwksError, FileNotFoundError, IsADirectoryError, PermissionError, ValueError) as exc:
        if args.debug:
            raise
        sys.stderr.write(f"hwks-lab: error: {_one_line(exc)}\n")
        return 2
    except Exception as exc:  # noqa: BLE001 - the CLI must never dump a traceback by default
        if args.debug:
            raise
        sys.stderr.write(f"hwks-lab: error: {type(exc).__name__}: {_one_line(exc)} "
                         "(run with --debug for the traceback)\n")
        return 1


def _one_line(exc) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
