"""``hwks-lab describe`` (per-vertex descriptor values) and ``hwks-lab gallery`` (pictures)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import _json as strict_json
from .. import descriptors
from .._atomic import atomic_path, write_text
from .._checks import check_int, check_required_k
from ..geometry import FRAMES
from ..mesh import write_ply
from ..outdir import check_out_file, prepare_out, run_record
from ..render import CMAP, VIEWS, colour_range, check_cmap, render_grid
from . import (add_mesh_options, add_spectrum_options, mesh_from_args, parse_params, print_json,
               spectrum_from_args)

OUT_FORMATS = (".npy", ".csv", ".ply")


def register(sub) -> None:
    p = sub.add_parser("describe", help="per-vertex descriptor values (GPS, HKS, WKS, HWKS...)")
    p.add_argument("mesh", help="PLY, OBJ, STL or OFF file")
    p.add_argument("--descriptor", default="hwks", help="registered descriptor name (default hwks)")
    p.add_argument("--preset", help="named parameter set, e.g. skull or face for hwks")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="descriptor parameter (repeatable), e.g. --param H=60 --param grid=pyfm")
    p.add_argument("--out", help="FILE.npy (n_file, d) array in file order, NaN rows for "
                                 "vertices removed by clean-up; FILE.csv a table with a vertex "
                                 "column; FILE.ply the cleaned mesh coloured by --column")
    p.add_argument("--column", type=int, default=1,
                   help="1-based column shown in a .ply (default 1)")
    p.add_argument("--cmap", default=CMAP, help=f"colormap of a .ply (default {CMAP})")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out file (never the input mesh)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_spectrum_options(p)
    add_mesh_options(p)
    p.set_defaults(func=cmd_describe)

    p = sub.add_parser("gallery", help="PNG pictures of GPS, HKS, WKS and HWKS on a skull and a "
                                       "face, side by side (paper Fig. 5, 6, 9)")
    p.add_argument("skull", help="skull mesh file")
    p.add_argument("face", help="face mesh file")
    p.add_argument("--out", required=True, help="folder for the PNG files")
    p.add_argument("--force", action="store_true",
                   help="write into an --out folder that holds other files (left alone)")
    p.add_argument("--view", default="auto",
                   help="auto (default: each mesh from its front, +y up, the rule of every "
                        "picture), lps (the same for CT meshes: +z up, -y front), or a fixed "
                        "view: front, back, left, right, top, bottom or ELEV,AZIM in degrees "
                        "(z up)")
    p.add_argument("--skull-view", help="view of the skull (default: --view)")
    p.add_argument("--face-view", help="view of the face (default: --view)")
    p.add_argument("--cmap", default=CMAP, help=f"colormap (default {CMAP}: perceptually "
                                                "uniform; the paper used jet)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_spectrum_options(p)
    add_mesh_options(p)
    p.set_defaults(func=cmd_gallery)


GALLERY_RUN = "gallery.json"
GALLERY_NAMES = r"[A-Za-z0-9_]+\.png|gallery\.json"


def cmd_describe(args) -> int:
    out_path = check_out_file(args.out, suffixes=OUT_FORMATS, force=args.force, inputs=[args.mesh])
    check_cmap(args.cmap)
    check_int(args.column, "--column", hint="1-based")
    desc = descriptors.get(args.descriptor, preset=args.preset, **parse_params(args.param))
    check_required_k([desc], args.k)
    mesh = mesh_from_args(args.mesh, args)
    spec = spectrum_from_args(mesh, args)
    t0 = time.perf_counter()
    values = descriptors.compute(spec, desc)  # (n, d)
    seconds = time.perf_counter() - t0
    n, d = values.shape
    if out_path is not None:
        write_values(out_path, mesh, values, desc.columns(d), column=args.column, cmap=args.cmap)
    finite = values[np.isfinite(values)]
    report = {
        "mesh": str(args.mesh), "descriptor": desc.name, "params": desc.get_params(),
        "repr": repr(desc), "vertices": n, "file_vertices": mesh.n_file_vertices,
        "columns": d, "k": spec.k, "zero_eigenvalues": spec.n_zero,
        "min": float(finite.min()) if finite.size else None,
        "max": float(finite.max()) if finite.size else None,
        "mean": float(finite.mean()) if finite.size else None,
        "seconds": seconds, "spectrum_seconds": spec.info.get("seconds"),
        "spectrum_from_cache": spec.info.get("from_cache", False),
        "out": str(out_path) if out_path else None,
    }
    if hasattr(desc, "resolve"):
        report["resolved"] = desc.resolve(spec)
    if args.json:
        print_json(report)
        return 0
    print(f"{args.mesh}: {n} vertices ({mesh.n_file_vertices} in the file), k={spec.k}")
    print(f"  {desc!r}")
    stats = " ".join(f"{k} {report[k]:.6g}" for k in ("min", "max", "mean")
                     if report[k] is not None) or "no finite values"
    print(f"  values: ({n}, {d}) {stats} ({seconds:.3f} s)")
    if out_path is not None:
        print(f"  written: {out_path}")
    return 0


def write_values(path: Path, mesh, values, columns, *, column: int = 1, cmap: str = CMAP):
    """Write (n, d) per-vertex ``values`` of ``mesh`` as .npy, .csv or a coloured .ply."""
    suffix = path.suffix.lower()
    if suffix == ".ply":
        from matplotlib import colormaps   # here: matplotlib is heavy, for .ply colours only

        d = values.shape[1]
        if not 1 <= column <= d:
            raise ValueError(f"--column {column}: the descriptor has {d} column(s)")
        v = values[:, column - 1]
        lo, hi = colour_range(v, None)
        colors = colormaps[cmap]((v - lo) / (hi - lo))[:, :3]
        write_ply(path, mesh.vertices, mesh.faces, colors=(colors * 255).round().astype(np.uint8),
                  values=v, value_name=columns[column - 1])
        return
    in_file_order = mesh.to_file_order(values)  # (n_file, d), NaN rows for removed vertices
    with atomic_path(path, suffix=suffix) as tmp:
        if suffix == ".npy":
            with open(tmp, "wb") as fh:
                np.save(fh, in_file_order.astype(np.float64))
        else:
            table = np.column_stack([np.arange(len(in_file_order)), in_file_order])
            np.savetxt(tmp, table, delimiter=",", header=",".join(["vertex", *columns]),
                       comments="", fmt=["%d"] + ["%.17g"] * len(columns))


def _view(text: str):
    if "," in text:
        try:
            elev, azim = (float(x) for x in text.split(","))
        except ValueError:
            raise ValueError(f"--view {text!r}: expected ELEV,AZIM in degrees") from None
        return elev, azim
    if text != "auto" and text not in VIEWS and text not in FRAMES:
        raise ValueError(f"--view {text!r}: expected auto, {', '.join(FRAMES)}, "
                         f"{', '.join(VIEWS)} or ELEV,AZIM")
    return text


#: what the gallery draws: (file stem, descriptor, parameters, column indices, label)
GALLERY = [
    ("gps", "gps", {"n_eigen": 3}, [0, 1, 2], "GPS, eigenvector {j}"),
    ("hks", "hks", {"times": 100}, [0, 33, 66, 99], "HKS, time {j} of 100"),
    ("wks", "wks", {"energies": 100}, [0, 24, 49, 74, 99], "WKS, energy {j} of 100"),
]


def cmd_gallery(args) -> int:
    check_cmap(args.cmap)
    views = {"skull": _view(args.skull_view or args.view),
             "face": _view(args.face_view or args.view)}
    out_dir = prepare_out(args.out, "gallery", GALLERY_RUN, GALLERY_NAMES, force=args.force)

    def record(pending):
        names = [GALLERY_RUN] + [Path(p).name for p in written]
        write_text(out_dir / GALLERY_RUN, strict_json.dumps(run_record("gallery", names, pending)))

    written = []
    record(True)
    shapes = {}
    for kind, path, preset in (("skull", args.skull, "skull"), ("face", args.face, "face")):
        mesh = mesh_from_args(path, args)
        shapes[kind] = (mesh, spectrum_from_args(mesh, args), preset)
    def save(fig, stem):
        p = out_dir / f"{stem}.png"
        with atomic_path(p, suffix=".png") as tmp:
            fig.savefig(tmp)
        written.append(str(p))

    comparison = {kind: [] for kind in shapes}
    for stem, name, params, cols, label in GALLERY:
        panels = []
        for kind, (mesh, spec, _) in shapes.items():
            values = descriptors.compute(spec, name, **params)
            cols_here = [c for c in cols if c < values.shape[1]]
            for j in cols_here:
                panels.append((mesh, values[:, j], f"{kind}: {label.format(j=j + 1)}", views[kind]))
            mid = cols_here[len(cols_here) // 2]
            comparison[kind].append((mesh, values[:, mid], f"{kind}: {label.format(j=mid + 1)}",
                                     views[kind]))
        save(render_grid(panels, ncols=len(panels) // 2, cmap=args.cmap), stem)
    panels = []
    for kind, (mesh, spec, preset) in shapes.items():
        desc = descriptors.get("hwks", preset=preset)
        # HWKS spans decades (values near 1e28 on a face in cm, 1e37 on a skull): log10
        values = np.log10(descriptors.compute(spec, desc)[:, 0])
        panels.append((mesh, values, f"{kind}: log10 HWKS, H={desc.H} L={desc.L}",
                       views[kind]))
        comparison[kind].append(panels[-1])
    save(render_grid(panels, ncols=2, cmap=args.cmap), "hwks")
    rows = comparison["skull"] + comparison["face"]
    save(render_grid(rows, ncols=len(comparison["skull"]), cmap=args.cmap), "comparison")
    record(False)
    if args.json:
        print_json({"out": str(out_dir), "files": written,
                    "vertices": {k: v[0].n_vertices for k, v in shapes.items()},
                    "k": args.k})
    else:
        for p in written:
            print(f"written: {p}")
    return 0
