"""``hwks-lab study``: the main job, a cohort compared all against all."""

from __future__ import annotations

from . import (add_mesh_options, add_spectrum_options, mesh_options_from_args, print_json,
               spectrum_options_from_args)


def register(sub) -> None:
    p = sub.add_parser("study", help="skull and face similarity of a cohort, all against all, "
                                     "with heatmaps, rankings and a Mantel test")
    p.add_argument("manifest", help="CSV with columns subject, group, skull, face, expression")
    p.add_argument("--out", required=True, help="folder for the matrices, figures and index.html")
    p.add_argument("--descriptor", default="hwks",
                   help="registered descriptor, or several separated by commas (e.g. "
                        "hwks,hks,wks,gps: every spectrum and map is computed once, each "
                        "descriptor's results go to OUT/<descriptor>/; default hwks)")
    p.add_argument("--skull-preset", default=None,
                   help="descriptor preset for skulls (default: 'skull' when the descriptor "
                        "has it)")
    p.add_argument("--face-preset", default=None,
                   help="descriptor preset for faces (default: 'face' when the descriptor has it)")
    p.add_argument("--correspondence", default="zoomout",
                   help="zoomout (default), nearest, any registered one, identity "
                        "(meshes that share a topology), or template (one map per subject "
                        "to a template, pair maps composed through it)")
    p.add_argument("--template", default=None, metavar="auto|mean|PATH",
                   help="template studies: the shape-DNA medoid (auto, default), the "
                        "cohort mean on it (mean), or a mesh file; per modality: "
                        "skull=PATH,face=auto")
    p.add_argument("--refine", type=int, default=None, metavar="STEPS",
                   help="template studies: ZoomOut steps on each composed pair map "
                        "(default 1)")
    p.add_argument("--frame", choices=["skull", "face"], default=None,
                   help="template studies: predict faces in the skull's frame (skull and face "
                        "from one scan) or in the aligned face space (default: the manifest's "
                        "frame column, 'shared' on every row meaning the skull's)")
    p.add_argument("--distance", choices=["maps", "template"], default="maps",
                   help="maps (default): the paper's symmetric cosine distance over each "
                        "pair's two-way map; template (template studies): the fields pulled "
                        "back onto the template, compared by one matrix product, no pair maps")
    p.add_argument("--block", type=int, default=None, metavar="ROWS",
                   help="rows (and columns) of each tile of pairs, one task per tile "
                        "(default: about four tiles per worker, at most 8 rows); results "
                        "do not depend on it")
    p.add_argument("--scheduler", default="processes",
                   help="serial, threads, processes (default: a local Dask cluster) or the "
                        "address of a Dask scheduler, tcp://HOST:PORT")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes or threads (default: every core)")
    p.add_argument("--resume", dest="resume", action="store_true", default=True,
                   help="reuse what the cache holds from an earlier or interrupted run (default)")
    p.add_argument("--no-resume", dest="resume", action="store_false",
                   help="recompute everything (results are still cached)")
    p.add_argument("--permutations", type=int, default=999, help="Mantel permutations (999)")
    p.add_argument("--resamples", type=int, default=999, help="bootstrap resamples (999)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--weighted", action="store_true", help="area-weighted z-scores")
    p.add_argument("--top", type=int, default=5, help="rows per ranking table in index.html")
    p.add_argument("--force", action="store_true",
                   help="write into an --out folder that holds other files (left alone)")
    p.add_argument("--on-error", choices=["stop", "skip"], default="stop",
                   help="a row whose mesh cannot be read, cleaned or solved: stop, naming its "
                        "manifest line (default), or skip it, listing it in OUT/skipped.csv "
                        "and the report; a failure between two good meshes (a pair's map) "
                        "stops the study either way: the matrices cannot have holes")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_spectrum_options(p)
    add_mesh_options(p)
    p.set_defaults(func=cmd_study)


def cmd_study(args) -> int:
    from ..errors import HwksError
    from ..studies.runner import run_study

    if args.no_cache:
        raise HwksError("a study needs its cache (pairs are stored there as they finish, so "
                        "that an interrupted study resumes): drop --no-cache")
    presets = {m: p for m, p in (("skull", args.skull_preset), ("face", args.face_preset)) if p}
    res = run_study(args.manifest, args.out, descriptor=args.descriptor, presets=presets,
                    correspondence=args.correspondence, scheduler=args.scheduler,
                    resume=args.resume, permutations=args.permutations, seed=args.seed,
                    progress=not args.no_progress, cache=args.cache, workers=args.workers,
                    weighted=args.weighted, force=args.force, resamples=args.resamples,
                    top=args.top, mesh_options=mesh_options_from_args(args),
                    spectrum_options=spectrum_options_from_args(args), threads=args.threads,
                    on_error=args.on_error, template=args.template, refine=args.refine,
                    block=args.block, distance=args.distance,
                    frame=args.frame)
    if args.json:
        print_json({"out": str(res.out), "files": res.files, "cache": res.cache,
                    "seconds": res.seconds, "relationship": res.relationship})
    else:
        print(res.summary())
    return 0
