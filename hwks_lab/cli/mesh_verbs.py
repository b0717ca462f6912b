"""``hwks-lab info`` and ``hwks-lab spectrum``."""

from __future__ import annotations

import time

import numpy as np

from .._atomic import atomic_path
from ..mesh import info
from ..mesh.options import COMPONENTS, MeshOptions
from ..outdir import check_out_file
from . import add_mesh_options, add_spectrum_options, mesh_from_args, print_json, spectrum_from_args


def register(sub) -> None:
    p = sub.add_parser("info", help="topology report of a mesh file, before and after clean-up")
    p.add_argument("mesh", help="PLY, OBJ, STL or OFF file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--components", choices=list(COMPONENTS), default=MeshOptions().components)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("spectrum", help="k smallest Laplace-Beltrami eigenpairs of a mesh")
    p.add_argument("mesh")
    add_spectrum_options(p)
    add_mesh_options(p)
    p.add_argument("--out", help="write eigenvalues, eigenvectors and mass to FILE.npz")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out file (never the input mesh)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_spectrum)


def cmd_info(args) -> int:
    rep = info(args.mesh, components=args.components)
    cleanup = rep.get("cleanup", {})
    rep["cleanup_actions"] = cleanup.get("actions", [])
    if args.json:
        print_json(rep)
        return 0
    after = rep.get("after_cleanup", {})
    rows = ["vertices", "faces", "components", "boundary_loops", "non_manifold_edges",
            "unreferenced_vertices", "euler_characteristic", "area"]
    print(f"{rep['file']}")
    print(f"  {'':24s} {'as read':>14s} {'after clean-up':>16s}")
    for r in rows:
        a, b = rep[r], after.get(r, "")
        fmt = (lambda x: f"{x:.6g}") if r == "area" else str
        print(f"  {r:24s} {fmt(a):>14s} {fmt(b) if b != '' else '':>16s}")
    print(f"  bbox min {['%.4g' % x for x in rep['bbox_min']]}  max {['%.4g' % x for x in rep['bbox_max']]}")
    if rep.get("welded_stl_vertices"):
        print(f"  STL soup welded: {rep['welded_stl_vertices']} duplicate corners merged")
    if cleanup.get("actions"):
        print("  clean-up:")
        for a in cleanup["actions"]:
            extra = {k: v for k, v in a.items() if k not in ("action", "count")}
            print(f"    {a['action']}: {a['count']}" + (f" {extra}" if extra else ""))
    else:
        print("  clean-up: nothing to change")
    return 0


def cmd_spectrum(args) -> int:
    check_out_file(args.out, suffixes=(".npz",) if args.out else None, force=args.force,
                   inputs=[args.mesh])

    mesh = mesh_from_args(args.mesh, args)
    t0 = time.perf_counter()
    spec = spectrum_from_args(mesh, args)
    seconds = time.perf_counter() - t0  # this call: a cache hit costs a file read
    if args.out:
        with atomic_path(args.out, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, eigenvalues=spec.eigenvalues, eigenvectors=spec.eigenvectors,
                         mass=spec.mass, mesh_to_file=mesh.mesh_to_file,
                         file_to_mesh=mesh.file_to_mesh)
    info = spec.info
    out = {
        "mesh": str(args.mesh), "vertices": mesh.n_vertices, "k": spec.k,
        "eigenvalues": spec.eigenvalues.tolist(), "seconds": seconds,
        "compute_seconds": info.get("seconds"),
        "from_cache": info.get("from_cache", False), "solver": info.get("solver"),
        "max_residual": info.get("max_residual"), "threads": info.get("threads"),
        "zero_eigenvalues": spec.n_zero,
        "laplacian": info.get("laplacian"), "mass_type": info.get("mass_type"), "scale": mesh.scale,
        "cleanup_actions": mesh.report.actions if mesh.report is not None else [],
    }
    if args.json:
        print_json(out)
    else:
        ev = spec.eigenvalues
        src = "read from cache" if out["from_cache"] else f"{info.get('solver')} solver"
        print(f"{args.mesh}: {mesh.n_vertices} vertices, k={spec.k}, {out['seconds']:.2f} s ({src})")
        print(f"  clean-up: {mesh.report if mesh.report is not None else 'off'}")
        print(f"  zero eigenvalues: {spec.n_zero}; max relative residual {out['max_residual']:.2e}")
        print("  first eigenvalues: " + " ".join(f"{x:.6g}" for x in ev[:10]))
        print(f"  largest: {ev[-1]:.6g}")
        if args.out:
            print(f"  written: {args.out}")
    return 0
