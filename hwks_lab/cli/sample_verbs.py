"""``hwks-lab samples`` (the synthetic sample cohort), ``hwks-lab ct`` (CT volume to meshes)
and ``hwks-lab ct-cohort`` (a folder of CT volumes to a study manifest).

Usage::

    hwks-lab samples --out data_samples [--subjects 8] [--seed 0] [--relationship strong|none|FLOAT]
                     [--coupling nose|mouth|jaw|orbits|forehead] [--face-vertices V] [--skull-vertices V]
    hwks-lab ct VOLUME --out DIR [--bone-iso HU] [--skin-iso HU] [--vertices 10000] [--face-crop front]
    hwks-lab ct-cohort FOLDER --out DIR [--jobs 2] [same options as ct]
"""

from __future__ import annotations

from . import print_json


COUPLING_REGIONS = ("forehead", "jaw", "mouth", "nose", "orbits")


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
    # the names are written out so that building the parser imports nothing heavy (a test
    # checks that they agree with hwks_lab.cohorts.sample_regions.REGIONS)
    p.add_argument("--coupling", metavar="REGION",
                   help="planted coupling: only this region of the face follows the skull "
                        f"({', '.join(COUPLING_REGIONS)}); elsewhere skull and face are "
                        "independent; writes coupling.json with the region's vertices")
    p.add_argument("--face-vertices", type=int,
                   help="about this many vertices per face (default: the 2409-vertex face of the "
                        "head basis)")
    p.add_argument("--skull-vertices", type=int,
                   help="about this many vertices per skull (default: the 2473-vertex "
                        "icosphere-based skull)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty folder that the generator did not write")
    p.add_argument("--json", action="store_true", help="print cohort.json's content")
    p.set_defaults(func=cmd_samples)

    p = sub.add_parser("ct", help="skull (bone) and face (skin) surfaces from a CT volume "
                                  "(NRRD, MetaImage, raw, DICOM folder)")
    p.add_argument("volume", help=".nrrd / .nhdr / .mhd file, a raw file (with --shape), "
                                  "or a folder with a DICOM series")
    p.add_argument("--out", required=True, help="output folder: skull.ply, face.ply, ct_report.json")
    _ct_options(p)
    p.add_argument("--shape", type=int, nargs=3, metavar=("NX", "NY", "NZ"),
                   help="shape of a headerless raw volume")
    p.add_argument("--dtype", default="int16", help="value type of a raw volume (default int16)")
    p.add_argument("--byte-order", choices=["little", "big"], default="little")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_ct)

    p = sub.add_parser("ct-cohort", help="skull and face meshes for every CT volume in a folder "
                                         "(one subfolder or file per subject), a manifest "
                                         "for 'hwks-lab study', a report and a picture page")
    p.add_argument("folder", help="folder with one volume (file or subfolder) per subject")
    p.add_argument("--out", required=True, help="output folder: manifest.csv, ct_report.json, "
                                                "ct_report.html, subjects/NAME/{skull,face}.ply")
    _ct_options(p)
    p.add_argument("--jobs", type=int, default=None,
                   help="volumes processed at once (default: one per core, at most one per "
                        "1.5 GB of available memory, the peak budgeted for a 512 x 512 x 300 "
                        "scan)")
    p.set_defaults(func=cmd_ct_cohort)


#: the defaults of hwks_lab.mesh.ct.extract.DEFAULT_ISO, written out so that building the
#: parser imports nothing heavy (a test checks that they agree)
_ISO_HELP = {"HU": (300.0, -300.0), "": (1150.0, 500.0)}
#: hwks_lab.mesh.ct.grid.WORK_VOXEL_MM, likewise
_WORK_VOXEL_HELP = 1.5


def _ct_options(p) -> None:
    (bone_hu, skin_hu), (bone, skin) = _ISO_HELP["HU"], _ISO_HELP[""]
    p.add_argument("--bone-iso", type=float, help=f"bone threshold (default {bone_hu:g} HU for "
                   f"DICOM, {bone:g} for other formats: the scale of headsq)")
    p.add_argument("--skin-iso", type=float, help=f"skin threshold (default {skin_hu:g} HU for "
                   f"DICOM, {skin:g} for other formats)")
    p.add_argument("--vertices", type=int, default=10000,
                   help="decimate each surface to about this many vertices (default 10000)")
    p.add_argument("--faces", type=int, help="decimate to about this many faces instead")
    p.add_argument("--skull", choices=["outer", "full"], default="outer",
                   help="outer table only (default: the surface the face lies on) or both tables")
    p.add_argument("--face-crop", choices=["front", "none"], default="none",
                   help="keep only the face: the skin in front of a plane behind the ears")
    p.add_argument("--front", default="auto", choices=["auto", "+x", "-x", "+y", "-y", "+z", "-z"],
                   help="the face's direction in the volume (default: found from the air "
                        "inside the head and the nose tip)")
    p.add_argument("--voxel-size", "--spacing", dest="voxel_size", type=float, nargs=3,
                   metavar=("SX", "SY", "SZ"),
                   help="voxel size in mm, instead of the file's; required where the file has "
                        "none (a raw file, an NRRD without usable spacings): never assumed")
    p.add_argument("--work-voxel", type=float, default=_WORK_VOXEL_HELP, metavar="MM",
                   help=f"working voxel size: axes of the scan finer than this are smoothed "
                        f"and resampled to it before the anatomy and the surfaces (default "
                        f"{_WORK_VOXEL_HELP:g} mm: a 512 x 512 x 300 scan in about 20 s and "
                        f"under 1 GB); 0: the scan's own grid")
    p.add_argument("--seal-mm", type=float, default=4.0,
                   help="openings of the skin narrower than twice this (nostrils, parted "
                        "lips) are closed (default 4 mm)")


def ct_options(args):
    """The :class:`CtOptions` of the ``ct`` and ``ct-cohort`` verbs' arguments."""
    from ..mesh.ct import CtOptions

    return CtOptions(bone_iso=args.bone_iso, skin_iso=args.skin_iso,
                     vertices=None if args.faces else args.vertices, faces=args.faces,
                     face_crop=None if args.face_crop == "none" else args.face_crop,
                     front=args.front, skull=args.skull, seal_mm=args.seal_mm,
                     voxel_size=args.voxel_size, work_voxel=args.work_voxel)


def cmd_samples(args) -> int:
    from ..cohorts.samples import write_samples

    meta = write_samples(args.out, subjects=args.subjects, seed=args.seed,
                         relationship=args.relationship,
                         expression_subjects=args.expression_subjects, coupling=args.coupling,
                         face_vertices=args.face_vertices, skull_vertices=args.skull_vertices,
                         force=args.force, progress=not args.json)
    if args.json:
        print_json(meta)
        return 0
    st, ft = meta["skull_topology"], meta["face_topology"]
    n_rows = sum(1 for f in meta["files"] if f.startswith("faces/"))
    print(f"{args.out}: {meta['subjects']} subjects, {n_rows} manifest rows, relationship "
          f"{meta['relationship']} (rho {meta['rho']}), seed {meta['seed']}")
    print(f"  skulls: {st['vertices']} vertices, {st['boundary_loops']} boundary loops; "
          f"faces: {ft['vertices']} vertices, {ft['boundary_loops']} boundary loops")
    if "coupling" in meta:
        print(f"  planted coupling: {meta['coupling']} ({args.out}/coupling.json)")
    print(f"  manifest: {args.out}/manifest.csv")
    return 0


def cmd_ct(args) -> int:
    from ..mesh.ct import ct_to_meshes

    opts = ct_options(args)
    rep = ct_to_meshes(args.volume, args.out, options=opts, shape=args.shape, dtype=args.dtype,
                       byte_order=args.byte_order)
    if args.json:
        print_json(rep)
        return 0
    print(f"{args.volume}: {rep['kind']} volume {rep['shape']}, spacing {rep['spacing_mm']} mm "
          f"({'from --voxel-size' if rep['spacing_from'] == 'option' else 'from the file'}), "
          f"values {rep['value_range']} ({rep['units']})")
    for name in ("skull", "face"):
        r = rep[name]
        print(f"  {name}.ply: iso {r['iso']:g}, {r['vertices']} vertices, {r['faces']} faces, "
              f"{r['components']} components, {r['boundary_loops']} boundary loops, area "
              f"{r['area']:.6g} mm^2")
    parts = rep["skull_parts"]
    print(f"  skull: {opts.skull}; removed {parts['removed_volume_mm3'] / 1000:.4g} cm^3 of bone "
          f"({len(parts['removed'])} parts: "
          f"{', '.join(sorted({r['reason'] for r in parts['removed']})) or 'none'})")
    if "face_crop" in rep:
        print(f"  face cropped at y = {rep['face_crop']['plane_y_mm']} mm (the nose tip at "
              f"{rep['frame']['nose_tip_mm']})")
    check = rep["threshold_check"]
    if not check["ok"]:
        print(f"  thresholds look wrong: {'; '.join(check['problems'])}; suggested: --bone-iso "
              f"{check['suggested']['bone_iso']:g} --skin-iso {check['suggested']['skin_iso']:g}")
    print(f"  report: {args.out}/ct_report.json")
    return 0


def cmd_ct_cohort(args) -> int:
    from ..cohorts.ct import ct_cohort

    summary = ct_cohort(args.folder, args.out, options=ct_options(args), jobs=args.jobs)
    print(f"{args.folder}: {summary['volumes']} volumes, {summary['done']} extracted "
          f"({summary['reused']} reused), {summary['failed']} failed")
    print(f"  manifest: {summary['manifest']}")
    print(f"  report: {summary['report']} and {summary['html']}")
    return 0 if summary["done"] and not summary["failed"] else 1  # a failed volume is not success
