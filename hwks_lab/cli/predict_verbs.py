"""``hwks-lab predict``: the faces a template study's model predicts for new skulls."""

from __future__ import annotations

from . import print_json


def register(sub) -> None:
    p = sub.add_parser("predict", help="predict the face of each new skull from a template "
                                       "study's skull -> face model (prediction/model.npz)")
    p.add_argument("study", help="a template study folder (hwks-lab study --correspondence "
                                 "template) with prediction/model.npz")
    p.add_argument("skulls", nargs="+", help="skull mesh files (each writes <name>_face.ply)")
    p.add_argument("--out", required=True, help="folder for the faces and predict.json")
    p.add_argument("--force", action="store_true",
                   help="write into an --out folder that holds other files (left alone)")
    p.add_argument("--cache", default="default", help="spectrum and map cache folder")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_predict)


def cmd_predict(args) -> int:
    from ..studies.predict_face import write_predictions

    doc = write_predictions(args.study, args.skulls, args.out,
                            cache=False if args.no_cache else args.cache,
                            progress=not args.no_progress, force=args.force)
    if args.json:
        print_json(doc)
        return 0
    for e in doc["predictions"]:
        flag = "  SUSPECT MAP: check it" if e["suspect"] else ""
        print(f"{e['skull']} -> {args.out}/{e['face']} (frame: {e['frame']}, map residual "
              f"{e['map_residual']:.3g}, {e['ratio_to_study_median']:.2g}x the study's median)"
              f"{flag}")
    return 0
