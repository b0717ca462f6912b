"""``hwks-lab tune``: choose descriptor parameters from data (cross-validated by subject)."""

from __future__ import annotations

from . import (add_mesh_options, add_spectrum_options, cache_from_args, mesh_options_from_args,
               print_json, spectrum_options_from_args, threads_from_args)


def register(sub) -> None:
    p = sub.add_parser("tune", help="sweep a descriptor's parameters and choose them by "
                                    "leave-subjects-out cross-validation")
    p.add_argument("manifest", help="CSV with subject, skull and/or face, expression columns")
    p.add_argument("--descriptor", default="hwks")
    p.add_argument("--modality", choices=["skull", "face"], default="face")
    p.add_argument("--criterion", default="top1",
                   choices=["top1", "mean_rank", "separation_auc", "separation_d", "morph_tau"])
    p.add_argument("--grid", help='JSON list of settings, e.g. \'[{"H": 80, "L": 30}, {"H": 60, "L": 10}]\'')
    p.add_argument("--folds", type=int, help="number of subject folds (default: one per subject up to 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--correspondence", default="zoomout")
    p.add_argument("--scheduler", default="serial")
    p.add_argument("--out", required=True)
    p.add_argument("--force", action="store_true",
                   help="write into an --out folder that holds other files (left alone)")
    p.add_argument("--json", action="store_true")
    add_spectrum_options(p)
    add_mesh_options(p)
    p.set_defaults(func=cmd_tune)


def cmd_tune(args) -> int:
    import json

    from ..outdir import prepare_out
    from ..tuning import TUNE_NAMES, tune, write_tune

    prepare_out(args.out, "tune", "choice.json", TUNE_NAMES, force=args.force)
    from ..errors import HwksError

    try:
        grid = None if args.grid is None else json.loads(args.grid)
    except ValueError as exc:
        raise HwksError(f"--grid {args.grid!r} is not JSON ({exc}); give a list of settings, "
                        'e.g. \'[{"H": 80, "L": 30}]\'') from None
    from ..correspondence.options import MapOptions
    from ..studies.options import RunOptions

    run = RunOptions(scheduler=args.scheduler, cache=cache_from_args(args),
                     threads=threads_from_args(args))
    res = tune(args.manifest, args.descriptor, args.modality, grid=grid, criterion=args.criterion,
               folds=args.folds, seed=args.seed, mesh=mesh_options_from_args(args),
               spectrum=spectrum_options_from_args(args),
               maps=MapOptions(args.correspondence), run=run)
    files = write_tune(res, args.out, force=args.force)
    c = res.choice
    if args.json:
        print_json({**{k: v for k, v in c.items() if k != "fold_details"}, "files": files})
        return 0
    print(f"{c['descriptor']} on {c['rows']} {c['modality']} rows of {c['subjects']} subjects, "
          f"{c['settings']} settings, criterion {c['criterion']}")
    print(f"  chosen (all subjects): {c['chosen']}  in-sample {c['chosen_in_sample_score']:.4f}")
    unscored = c["folds"] - c["scored_folds"]
    note = (f"; {unscored} fold(s) hold out only subjects with a single row and are not "
            "scored" if unscored else "")
    print(f"  cross-validated score of the choice ({c['folds']} subject folds{note}): "
          + (f"{c['cross_validated_score']:.4f}" if c["scored_folds"] else
             "undefined (no held-out fold could be scored)"))
    if "paper_defaults" in c:
        print(f"  paper defaults {c['paper_defaults']}: in-sample "
              f"{c['paper_defaults_in_sample_score']:.4f}, held-out "
              f"{c['paper_defaults_cross_validated_score']:.4f}")
    s = c["seconds"]
    print(f"  seconds: prepare (spectra + maps, once) {s['prepare']:.1f}, sweep {s['sweep']:.1f} "
          f"({s['per_setting']:.3f} per setting)")
    print("  written: " + ", ".join(files.values()))
    return 0
