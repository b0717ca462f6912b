"""The ``hwks-lab`` command line: thin verbs that parse, call the API and print.

Each verb lives in a module of this package that defines ``register(subparsers)``; heavy
imports (the studies, the spectral solvers, pandas, plotting) happen inside the verb's
function, so ``hwks-lab --help`` stays fast. Errors go to stderr as one readable line with
a non-zero exit code (2 for bad input, 1 for anything else); ``--debug`` shows the
traceback instead.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
import sys
import warnings

from .. import __version__
from .. import _json as strict_json
from .._threads import check_threads
from ..errors import HwksError
from ..mesh.options import COMPONENTS, MeshOptions
from ..spectral.options import (DEFAULT_K, LAPLACIAN_KINDS, MASS_KINDS, SOLVER_NAMES,
                                SpectrumOptions)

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
                        "idle core; a study's W workers get cores / W each, at most the idle ones)")
    g.add_argument("--cache", default="default",
                   help="cache folder ('default': $HWKS_LAB_CACHE or ~/.cache/hwks_lab)")
    g.add_argument("--no-cache", action="store_true", help="do not read or write the cache")


def mesh_options_from_args(args):
    """The :class:`~hwks_lab.mesh.MeshOptions` of parsed arguments."""
    return MeshOptions(cleanup=not args.no_cleanup, components=args.components,
                       normalize_area=args.normalize_area)


def spectrum_options_from_args(args, k=None):
    """The :class:`~hwks_lab.spectral.SpectrumOptions` of parsed arguments (``k`` when the
    verb chose it)."""
    return SpectrumOptions(k=args.k if k is None else k, laplacian=args.laplacian,
                           mass=args.mass, solver=args.solver)


def add_map_options(p: argparse.ArgumentParser) -> None:
    """The map option group (:class:`hwks_lab.correspondence.options.MapOptions`) of a study."""
    from ..correspondence.options import COHORT_MAPS, CORRESPONDENCE, DISTANCES, TEMPLATE
    from ..correspondence.template import DEFAULT_REFINE, PAIR_MAPS

    g = p.add_argument_group("map options")
    g.add_argument("--correspondence", default=CORRESPONDENCE,
                   help=f"{CORRESPONDENCE} (default), nearest, any registered one, identity "
                        f"(meshes that share a topology), or {TEMPLATE} (one map per subject "
                        "to a template, pair maps composed through it)")
    g.add_argument("--template", default=None, metavar="auto|mean|PATH",
                   help="template studies: the shape-DNA medoid (auto, default), the "
                        "cohort mean on it (mean), or a mesh file; per modality: "
                        "skull=PATH,face=auto")
    g.add_argument("--refine", type=int, default=None, metavar="STEPS",
                   help="template studies: ZoomOut steps on each composed pair map "
                        f"(default {DEFAULT_REFINE})")
    g.add_argument("--pair-maps", default=None, metavar="|".join(PAIR_MAPS),
                   help="template studies: composed (default: each pair map composed through "
                        "the template, then --refine steps), zoomout (a ZoomOut run from the "
                        "composed map, about 13x the composed map's time), or smoother (both, "
                        "and the one that carries smooth functions more smoothly); per "
                        "modality: skull=composed,face=smoother")
    g.add_argument("--cohort-maps", dest="cohort", default=None, metavar="|".join(COHORT_MAPS),
                   help="template studies: repair (default: each subject map checked against "
                        "the cohort mean, a wrong one redone and kept only inside the cohort's "
                        "range), consistent (first refine every map with the cohort's shape "
                        "model: better skull maps, worse face maps on the sample cohorts), or "
                        "none; per modality: skull=consistent,face=repair")
    g.add_argument("--leave-out-suspect", action="store_true",
                   help="template studies: leave the rows whose map is still suspect after "
                        "the repair out of the whole study (listed as rows left out)")
    g.add_argument("--leave-out-poorly-fitted", action="store_true",
                   help="template studies with --cohort-maps consistent: leave the rows whose "
                        "map the cohort's shape model still fits worst after its second search "
                        "out of the whole study too (the list can hold right maps of unusual "
                        "subjects)")
    g.add_argument("--distance", choices=list(DISTANCES), default=DISTANCES[0],
                   help="maps (default): the paper's symmetric cosine distance over each "
                        "pair's two-way map; template (template studies): the fields pulled "
                        "back onto the template, compared by one matrix product, no pair maps")


def map_options_from_args(args):
    """The :class:`~hwks_lab.correspondence.options.MapOptions` of parsed arguments."""
    from ..correspondence.options import MapOptions

    return MapOptions(args.correspondence, args.template, args.refine, args.distance,
                      args.cohort, args.leave_out_suspect, args.leave_out_poorly_fitted,
                      args.pair_maps)


def add_stats_options(p: argparse.ArgumentParser) -> None:
    """The statistics option group (:class:`hwks_lab.stats.options.StatsOptions`)."""
    from ..stats.options import FRAMES, PERMUTATIONS, RESAMPLES, SEED

    g = p.add_argument_group("statistics options")
    g.add_argument("--permutations", type=int, default=PERMUTATIONS,
                   help=f"Mantel permutations ({PERMUTATIONS})")
    g.add_argument("--resamples", type=int, default=RESAMPLES,
                   help=f"bootstrap resamples ({RESAMPLES})")
    g.add_argument("--seed", type=int, default=SEED,
                   help=f"seed of the permutations and the bootstrap ({SEED})")
    g.add_argument("--frame", choices=FRAMES, default=None,
                   help="template studies: predict faces in the skull's frame (skull and face "
                        "from one scan) or in the aligned face space (default: the manifest's "
                        "frame column, 'shared' on every row meaning the skull's)")


def stats_options_from_args(args):
    """The :class:`~hwks_lab.stats.options.StatsOptions` of parsed arguments."""
    from ..stats.options import StatsOptions

    return StatsOptions(args.permutations, args.resamples, args.seed, args.frame)


def add_run_options(p: argparse.ArgumentParser) -> None:
    """The run option group (:class:`hwks_lab.studies.options.RunOptions`) of a study; its
    cache and threads are the spectrum group's (:func:`add_spectrum_options`)."""
    from ..studies.options import ON_ERROR, SCHEDULER

    g = p.add_argument_group("run options")
    g.add_argument("--scheduler", default=SCHEDULER,
                   help="serial, threads, processes (default: a local Dask cluster) or the "
                        "address of a Dask scheduler, tcp://HOST:PORT")
    g.add_argument("--workers", type=int, default=None,
                   help="worker processes or threads (default: every core)")
    g.add_argument("--resume", dest="resume", action="store_true", default=True,
                   help="reuse what the cache holds from an earlier or interrupted run (default)")
    g.add_argument("--no-resume", dest="resume", action="store_false",
                   help="recompute everything (results are still cached)")
    g.add_argument("--block", type=int, default=None, metavar="ROWS",
                   help="rows (and columns) of each tile of pairs, one task per tile "
                        "(default: about four tiles per worker, at most 8 rows, and past "
                        "that wider tiles); results do not depend on it")
    g.add_argument("--on-error", choices=list(ON_ERROR), default=ON_ERROR[0],
                   help="a row whose mesh cannot be read, cleaned or solved: stop, naming its "
                        "manifest line (default), or skip it, listing it in OUT/skipped.csv "
                        "and the report; a failure between two good meshes (a pair's map) "
                        "stops the study either way: the matrices cannot have holes")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_options_from_args(args):
    """The :class:`~hwks_lab.studies.options.RunOptions` of parsed arguments."""
    from ..studies.options import RunOptions

    return RunOptions(scheduler=args.scheduler, workers=args.workers, cache=cache_from_args(args),
                      resume=args.resume, block=args.block, progress=not args.no_progress,
                      on_error=args.on_error, threads=threads_from_args(args))


def cache_from_args(args):
    """The cache argument of the API: False with ``--no-cache``, else ``--cache``."""
    return False if args.no_cache else args.cache


def threads_from_args(args):
    """``--threads`` checked, or ``"auto"`` (the thread policy) when not given."""
    return "auto" if args.threads is None else check_threads(args.threads, "--threads")


def mesh_from_args(path, args):
    return mesh_options_from_args(args).load(path)


def spectrum_from_args(mesh, args, k=None):
    return spectrum_options_from_args(args, k).compute(mesh, cache_from_args(args),
                                                       threads=threads_from_args(args))


def parse_params(items) -> dict:
    """``["H=60", "grid=pyfm", "energies=[0.1,0.2]"]`` -> ``{"H": 60, "grid": "pyfm", ...}``."""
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
    strict_json.dump(obj, sys.stdout)
    sys.stdout.write("\n")


def _showwarning(message, category, filename, lineno, file=None, line=None):
    sys.stderr.write(f"hwks-lab: warning: {message}\n")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    args = parser.parse_args(argv)
    warnings.showwarning = _showwarning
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
    finally:  # one verb, one run: its output folders are free again
        from ..outdir import release_all

        release_all()


def _one_line(exc) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
