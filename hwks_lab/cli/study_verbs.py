"""``hwks-lab study``: the main job, a cohort compared all against all."""

from __future__ import annotations

from . import (add_map_options, add_mesh_options, add_run_options, add_spectrum_options,
               add_stats_options, map_options_from_args, mesh_options_from_args, print_json,
               run_options_from_args, spectrum_options_from_args, stats_options_from_args)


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
    p.add_argument("--weighted", action="store_true", help="area-weighted z-scores")
    p.add_argument("--top", type=int, default=5, help="rows per ranking table in index.html")
    p.add_argument("--force", action="store_true",
                   help="write into an --out folder that holds other files (left alone)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_map_options(p)
    add_stats_options(p)
    add_run_options(p)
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
    res = run_study(args.manifest, args.out, args.descriptor, presets,
                    mesh=mesh_options_from_args(args), spectrum=spectrum_options_from_args(args),
                    maps=map_options_from_args(args), stats=stats_options_from_args(args),
                    run=run_options_from_args(args), weighted=args.weighted, top=args.top,
                    force=args.force)
    if args.json:
        print_json({"out": str(res.out), "files": res.files, "cache": res.cache,
                    "seconds": res.seconds, "relationship": res.relationship})
    else:
        print(res.summary())
    return 0
