"""``hwks-lab similarity`` and ``hwks-lab morph``."""

from __future__ import annotations

from pathlib import Path

from tqdm.auto import tqdm

from .. import _json as strict_json
from .. import correspondence, descriptors
from .._atomic import write_text
from .._checks import check_int, check_required_k
from ..mesh import write_ply
from ..outdir import prepare_out, run_record
from . import (add_mesh_options, add_spectrum_options, cache_from_args, mesh_options_from_args,
               parse_params, print_json, spectrum_options_from_args, threads_from_args)


def register(sub) -> None:
    p = sub.add_parser("similarity", help="D_cosine similarity of two meshes (paper steps A-E)")
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--descriptor", default="hwks", help="any registered descriptor (default hwks)")
    p.add_argument("--preset", help="descriptor preset, e.g. face or skull")
    p.add_argument("--modality", choices=["skull", "face"],
                   help="use the descriptor's preset of that name when it has one, as a study does")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="descriptor parameter")
    p.add_argument("--correspondence", default="zoomout",
                   help="any registered correspondence, or identity (default zoomout)")
    p.add_argument("--corr-param", action="append", metavar="NAME=VALUE",
                   help="correspondence parameter")
    p.add_argument("--weighted", action="store_true", help="area-weighted z-score")
    p.add_argument("--json", action="store_true")
    add_spectrum_options(p)
    add_mesh_options(p)
    p.set_defaults(func=cmd_similarity)

    p = sub.add_parser("morph", help="morph sequence S1 -> S2 and its similarity curves (Fig. 12-15)")
    p.add_argument("s1", nargs="?")
    p.add_argument("s2", nargs="?")
    p.add_argument("--skull", nargs=2, metavar=("S1", "S2"), help="a skull pair")
    p.add_argument("--face", nargs=2, metavar=("S1", "S2"), help="a face pair")
    p.add_argument("--steps", type=int, default=4)
    p.add_argument("--methods", default="hks,wks,hwks", help="comma-separated descriptors")
    p.add_argument("--modality", choices=["skull", "face"], default="face",
                   help="modality of the positional pair (sets the HWKS preset)")
    p.add_argument("--correspondence", default="zoomout",
                   help="to pull S2 onto S1's connectivity when they do not share a topology")
    p.add_argument("--align", choices=["rigid", "similarity", "none"], default="rigid",
                   help="move S2 onto S1 before blending when it is pulled through a "
                        "correspondence (default rigid)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--force", action="store_true",
                   help="write into an --out folder that holds other files (left alone)")
    p.add_argument("--json", action="store_true")
    add_spectrum_options(p)
    add_mesh_options(p)
    p.set_defaults(func=cmd_morph)


def _check_morph_options(args, modalities, k) -> list[str]:
    """``--steps``, ``--methods`` and ``--correspondence`` checked before any work; returns
    the method names."""
    check_int(args.steps, "--steps", hint="morphs between S1 and S2")
    methods = descriptors.parse_names(args.methods)
    check_required_k([descriptors.for_modality(n, m) for n in methods for m in modalities], k)
    correspondence.get(args.correspondence)
    return methods


MORPH_RUN = "morph.json"
MORPH_NAMES = r"((skull|face)/)?M\d+\.ply|similarity\.(csv|png)|monotonicity\.csv|morph\.json"


def cmd_similarity(args) -> int:
    from ..measure import similarity   # here: the spectral stack, which --help does not need

    res = similarity(args.a, args.b, args.descriptor, args.correspondence, preset=args.preset,
                     modality=args.modality, descriptor_params=parse_params(args.param),
                     correspondence_params=parse_params(args.corr_param),
                     weighted=args.weighted, cache=cache_from_args(args),
                     mesh_options=mesh_options_from_args(args),
                     spectrum_options=spectrum_options_from_args(args),
                     threads=threads_from_args(args))
    out = res.to_dict()
    out["seconds_total"] = sum(res.seconds.values())
    if args.json:
        print_json(out)
    else:
        print(f"{args.a}  vs  {args.b}")
        print(f"  similarity D_cosine = {res.similarity:.6f}   (cosine distance d = {res.distance:.6f};"
              f" directions {res.distance_pq:.6f} / {res.distance_qp:.6f})")
        print(f"  {res.points} corresponding points, k = {res.k}")
        print(f"  descriptor {res.descriptor}")
        print(f"  correspondence {res.correspondence}")
        print("  seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in res.seconds.items()))
    return 0


def _morph_pairs(args) -> list[tuple[str, str, str]]:
    """``(modality, S1, S2)`` of each pair asked for (positional, ``--skull``, ``--face``)."""
    pairs = []
    if args.s1 or args.s2:
        if not (args.s1 and args.s2):
            raise ValueError("morph needs two meshes S1 S2 (or --skull S1 S2 / --face S1 S2)")
        pairs.append((args.modality, args.s1, args.s2))
    if args.skull:
        pairs.append(("skull", *args.skull))
    if args.face:
        pairs.append(("face", *args.face))
    if not pairs:
        raise ValueError("morph needs two meshes S1 S2, or --skull S1 S2 and/or --face S1 S2")
    if len({m for m, _, _ in pairs}) < len(pairs):
        raise ValueError("give each modality once")
    return pairs


def cmd_morph(args) -> int:
    # here: morph and pandas load the spectral stack and the tables, which --help does not need
    import pandas as pd

    from .. import morph

    pairs = _morph_pairs(args)
    cache = cache_from_args(args)
    mesh_options = mesh_options_from_args(args)
    spectrum_options = spectrum_options_from_args(args)
    methods = _check_morph_options(args, [m for m, _, _ in pairs], spectrum_options.k)
    out = prepare_out(args.out, "morph", MORPH_RUN, MORPH_NAMES, force=args.force)
    # every mesh read before the first file is written: a bad one leaves no folder behind
    loaded = [(m, s1, s2, mesh_options.load(s1), mesh_options.load(s2)) for m, s1, s2 in pairs]
    record = [MORPH_RUN, "similarity.csv", "similarity.png", "monotonicity.csv"]
    write_text(out / MORPH_RUN, strict_json.dumps(run_record("morph", record, True)) + "\n")
    tables, summary = [], []
    for modality, s1, s2, mesh1, mesh2 in tqdm(loaded, desc="morphs", disable=len(pairs) < 2):
        seq = morph.morph_sequence(mesh1, mesh2, steps=args.steps,
                                   correspondence=args.correspondence, cache=cache,
                                   align=args.align)
        folder = out if len(pairs) == 1 else out / modality
        for i, m in enumerate(seq.morphs, 1):
            write_ply(folder / f"M{i}.ply", m.vertices, m.faces)
            record.append((folder / f"M{i}.ply").relative_to(out).as_posix())
        curves = morph.morph_curves(seq, methods, modality=modality, cache=cache,
                                    spectrum_options=spectrum_options)
        tables.append(curves)
        summary.append({"modality": modality, "s1": s1, "s2": s2, "mode": seq.mode,
                        "folder": str(folder), "alignment": seq.info.get("alignment")})
    table = pd.concat(tables, ignore_index=True)

    write_text(out / "similarity.csv", table.to_csv(index=False))
    morph.plot_curves(table, out / "similarity.png",
                      title=" / ".join(f"{s['modality']}: {Path(s['s1']).stem} -> {Path(s['s2']).stem}"
                                       for s in summary))
    mono = morph.monotonicity(table)
    write_text(out / "monotonicity.csv", mono.to_csv(index=False))
    write_text(out / MORPH_RUN, strict_json.dumps({**run_record("morph", record), "pairs": summary,
                                                   "steps": args.steps}) + "\n")
    _print_morph(args, out, summary, table, mono)
    return 0


def _print_morph(args, out, summary, table, mono) -> None:
    if args.json:
        print_json({"pairs": summary, "steps": args.steps, "out": str(out),
                    "monotonicity": mono.to_dict(orient="records"),
                    "similarity": table.to_dict(orient="records")})
        return
    for s in summary:
        print(f"{s['modality']}: {s['s1']} -> {s['s2']} ({s['mode']}), morphs in {s['folder']}")
    wide = table.pivot_table(index=["modality", "method"], columns="step", values="similarity",
                             sort=False)
    print(wide.round(4).to_string())
    print(mono.to_string(index=False))
    print(f"written: {out / 'similarity.csv'}, {out / 'similarity.png'}")
