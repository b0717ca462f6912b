"""``hwks-lab samples`` (the synthetic sample cohort) and ``hwks-lab ct`` (CT volume to meshes).

Usage::

    hwks-lab samples --out data_samples [--subjects 8] [--seed 0] [--relationship strong|none|FLOAT]
    hwks-lab ct VOLUME --out DIR [--bone-iso 1150] [--skin-iso 500] [--faces 20000] [--face-crop front]
"""

from __future__ import annotations

from . import print_json


def register(sub) -> None:
    p = sub.add_parser("samples", help="write a synthetic skull/face cohort with a known "
                                       "skull-face relationship (manifest.csv, PLY meshes)")
    p.add_argument("--out", required=True, help="output folder (e.g. data_samples)")
    p.add_argument("--subjects", type=int, default=8, help="number of subjects (default 8)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--relationship", default="strong",
                   help="skull-face relationship: strong (rho 0.9), none (independent) or a "
                        "number in [0, 1] (default strong)")
    p.add_argument("--expression-subjects", type=int, default=2,
                   help="subjects that also get smile and jaw_open faces (default 2)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty folder that the generator did not write")
    p.add_argument("--json", action="store_true", help="print cohort.json's content")
    p.set_defaults(func=cmd_samples)

    p = sub.add_parser("ct", help="skull (bone) and face (skin) surfaces from a CT volume "
                                  "(NRRD, MetaImage, raw, DICOM folder)")
    p.add_argument("volume", help=".nrrd / .nhdr / .mhd file, a raw file (with --shape), "
                                  "or a folder with a DICOM series")
    p.add_argument("--out", required=True, help="output folder: skull.ply, face.ply, ct_report.json")
    p.add_argument("--bone-iso", type=float, default=1150.0,
                   help="bone threshold (default 1150, for the scale of headsq; in Hounsfield "
                        "units, as DICOM series give them, try 300)")
    p.add_argument("--skin-iso", type=float, default=500.0,
                   help="skin threshold (default 500; in Hounsfield units try -300)")
    p.add_argument("--faces", type=int, default=20000,
                   help="decimate each surface to about this many faces (default 20000; 0: keep all)")
    p.add_argument("--face-crop", choices=["front", "none"], default="none",
                   help="keep only the front part of the skin (the face)")
    p.add_argument("--front", default="auto", choices=["auto", "+x", "-x", "+y", "-y", "+z", "-z"],
                   help="the face's direction for --face-crop (default: found from the air "
                        "inside the head)")
    p.add_argument("--shape", type=int, nargs=3, metavar=("NX", "NY", "NZ"),
                   help="shape of a headerless raw volume")
    p.add_argument("--dtype", default="int16", help="value type of a raw volume (default int16)")
    p.add_argument("--byte-order", choices=["little", "big"], default="little")
    p.add_argument("--spacing", type=float, nargs=3, metavar=("SX", "SY", "SZ"),
                   help="voxel spacing in mm (overrides the file's)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_ct)


def cmd_samples(args) -> int:
    from ..studies.samples import write_samples

    meta = write_samples(args.out, subjects=args.subjects, seed=args.seed,
                         relationship=args.relationship,
                         expression_subjects=args.expression_subjects, force=args.force)
    if args.json:
        print_json(meta)
        return 0
    st, ft = meta["skull_topology"], meta["face_topology"]
    n_rows = sum(1 for f in meta["files"] if f.startswith("faces/"))
    print(f"{args.out}: {meta['subjects']} subjects, {n_rows} manifest rows, relationship "
          f"{meta['relationship']} (rho {meta['rho']}), seed {meta['seed']}")
    print(f"  skulls: {st['vertices']} vertices, {st['boundary_loops']} boundary loops; "
          f"faces: {ft['vertices']} vertices, {ft['boundary_loops']} boundary loops")
    print(f"  manifest: {args.out}/manifest.csv")
    return 0


def cmd_ct(args) -> int:
    from ..mesh.ct import ct_to_meshes

    rep = ct_to_meshes(args.volume, args.out, bone_iso=args.bone_iso, skin_iso=args.skin_iso,
                       faces=args.faces or None,
                       face_crop=None if args.face_crop == "none" else args.face_crop,
                       front=args.front, shape=args.shape, dtype=args.dtype,
                       byte_order=args.byte_order, spacing=args.spacing)
    if args.json:
        print_json(rep)
        return 0
    print(f"{args.volume}: {rep['kind']} volume {rep['shape']}, spacing {rep['spacing_mm']} mm, "
          f"values {rep['value_range']}")
    for name in ("skull", "face"):
        r = rep[name]
        print(f"  {name}.ply: iso {r['iso']:g}, {r['vertices']} vertices, {r['faces']} faces, "
              f"{r['boundary_loops']} boundary loops, area {r['area']:.6g} mm^2 "
              f"(marching cubes: {r['marching_cubes']['faces']} faces)")
    if "front" in rep:
        print(f"  face cropped to the front ({rep['front']['direction']})")
    print(f"  report: {args.out}/ct_report.json")
    return 0
