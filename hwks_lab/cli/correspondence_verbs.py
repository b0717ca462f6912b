"""``hwks-lab correspond``: vertex-to-vertex maps between two meshes."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import _json as strict_json
from .. import correspondence as corr
from .._atomic import atomic_path
from ..mesh import write_ply
from ..outdir import check_out_file
from . import (add_mesh_options, add_spectrum_options, mesh_from_args, parse_params, print_json,
               spectrum_from_args)


def register(sub) -> None:
    p = sub.add_parser("correspond", help="point-to-point maps between two meshes (both ways)")
    p.add_argument("mesh_a", nargs="?", help="mesh A (PLY, OBJ, STL or OFF)")
    p.add_argument("mesh_b", nargs="?", help="mesh B")
    p.add_argument("--method", default="zoomout",
                   help="correspondence plugin (default zoomout; see --list)")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the method, e.g. -p k_final=60 -p init=descriptors")
    p.add_argument("--out", help="MAP.npy: for each vertex of A (file order) its vertex of B "
                                 "(file order), -1 where clean-up removed it; MAP.npz: both "
                                 "directions, the functional maps and the info")
    p.add_argument("--via", metavar="T", help="compose the map through the template mesh T "
                                              "(A -> T -> B: one map per mesh to T)")
    p.add_argument("--refine", type=int, default=None, metavar="STEPS",
                   help="with --via: ZoomOut steps on the composed map (default: the library's "
                        "DEFAULT_REFINE, see benchmarks/README.md)")
    p.add_argument("--pair-maps", default=None, metavar="composed|zoomout|smoother",
                   help="with --via: composed (default: the composed map, then --refine "
                        "steps), zoomout (a ZoomOut run from the composed map) or smoother "
                        "(both, and the smoother of the two)")
    p.add_argument("--transfer", metavar="OUT.ply",
                   help="write B coloured by the transferred coordinates of A")
    p.add_argument("--force", action="store_true",
                   help="replace existing --out / --transfer files (never an input mesh)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--list", action="store_true", help="list the installed methods and exit")
    add_spectrum_options(p, k_default=None,
                         k_help="eigenpairs (default: what the method needs, k_final for zoomout)")
    add_mesh_options(p)
    p.set_defaults(func=cmd_correspond)


def file_order_map(mesh_a, mesh_b, p2p_ab):
    """(n_file_a,) int64: for each file vertex of A, the file vertex of B it maps to, or -1."""
    out = np.full(mesh_a.n_file_vertices, -1, dtype=np.int64)
    keep = mesh_a.file_to_mesh >= 0
    out[keep] = mesh_b.mesh_to_file[np.asarray(p2p_ab)[mesh_a.file_to_mesh[keep]]]
    return out


def transfer_colours(mesh_a, mesh_b, p2p_ba):
    """(n_b, 3) uint8: B's vertices coloured by the (bounding-box normalised) position of
    their match on A, so that a correct map shows A's colour gradient on B."""
    v = mesh_a.vertices
    rgb = (v - v.min(axis=0)) / np.maximum(np.ptp(v, axis=0), 1e-300)
    return np.round(255 * rgb[np.asarray(p2p_ba)]).astype(np.uint8)


def _check_via(args) -> tuple[int, str]:
    """The ``--via`` / ``--refine`` / ``--pair-maps`` options, checked before any work: the
    refine steps and the pair maps mode."""
    for name, value in (("--refine", args.refine), ("--pair-maps", args.pair_maps)):
        if value is not None and not args.via:
            raise ValueError(f"{name} acts on a map composed through a template: give --via T")
    if not args.via:
        return 0, "composed"
    if not Path(args.via).is_file():
        raise FileNotFoundError(f"--via: template mesh {args.via} not found")
    # here: the template module loads the spectral stack, which --help does not need
    from ..correspondence.template import (DEFAULT_REFINE, PAIR_MAPS, check_pair_maps,
                                           check_refine)

    mode = PAIR_MAPS[0] if args.pair_maps is None else check_pair_maps(
        args.pair_maps, "--pair-maps", args.refine)
    if args.refine is None:
        return DEFAULT_REFINE, mode
    return check_refine(args.refine, "--refine"), mode


def _match_via(plugin, mesh_a, mesh_b, spectra, refine, pair_maps, args):
    """A <-> B composed through the template ``args.via`` (one map per mesh to it)."""
    from ..correspondence import template as tp   # here: see _check_via

    mesh_t = mesh_from_args(args.via, args)
    spec_a, spec_b = spectra if spectra else (None, None)
    spec_t = spectrum_from_args(mesh_t, args) if spectra else None
    cache = False if args.no_cache else args.cache
    map_a = tp.map_to_template(mesh_a, spec_a, mesh_t, spec_t, plugin, cache=cache)
    map_b = tp.map_to_template(mesh_b, spec_b, mesh_t, spec_t, plugin, cache=cache)
    pm = tp.composed_map(map_a, map_b, mesh_a, spec_a, mesh_b, spec_b, refine=refine,
                         pair_maps=pair_maps, zoomout=plugin)
    pm.info.update(via=str(args.via), template_vertices=mesh_t.n_vertices,
                   params=plugin.get_params(),
                   maps_to_template=[{k: v for k, v in m.info.items() if k != "params"}
                                     for m in (map_a, map_b)])
    return pm


def cmd_correspond(args) -> int:
    if args.list:
        return _list_methods(args)
    if not (args.mesh_a and args.mesh_b):
        raise ValueError("correspond needs two meshes, A and B")
    refine, pair_maps = _check_via(args)
    inputs = [args.mesh_a, args.mesh_b, args.via]
    check_out_file(args.out, suffixes=(".npy", ".npz") if args.out else None, force=args.force,
                   inputs=inputs)
    check_out_file(args.transfer, "--transfer", suffixes=(".ply",) if args.transfer else None,
                   force=args.force, inputs=inputs)
    t0 = time.perf_counter()
    plugin = corr.get(args.method, **parse_params(args.param))
    mesh_a = mesh_from_args(args.mesh_a, args)
    mesh_b = mesh_from_args(args.mesh_b, args)
    spectra = None
    if plugin.needs_spectra or refine or pair_maps != "composed":
        if not args.k:
            args.k = plugin.required_k() if hasattr(plugin, "required_k") else 100
        spectra = (spectrum_from_args(mesh_a, args), spectrum_from_args(mesh_b, args))
    if args.via:
        pm = _match_via(plugin, mesh_a, mesh_b, spectra, refine, pair_maps, args)
    else:
        pm = plugin.match(mesh_a, spectra[0] if spectra else None, mesh_b,
                          spectra[1] if spectra else None)
    seconds = time.perf_counter() - t0
    _write_maps(args, mesh_a, mesh_b, pm, seconds)
    _report(args, plugin, mesh_a, mesh_b, pm, seconds)
    return 0


def _list_methods(args) -> int:
    rows = [{"name": n, "summary": c.summary, "params": c().get_params()}
            for n, c in corr.classes().items()]
    if args.json:
        print_json(rows)
    else:
        for r in rows:
            print(f"{r['name']:12s} {r['summary']}\n{'':12s} {r['params']}")
    return 0


def _write_maps(args, mesh_a, mesh_b, pm, seconds) -> None:
    """``--out`` (the file-order maps, .npy or .npz with the info) and ``--transfer``."""
    if args.out:
        map_ab = file_order_map(mesh_a, mesh_b, pm.p2p_ab)
        if args.out.endswith(".npy"):
            with atomic_path(args.out, suffix=".npy") as tmp:
                with open(tmp, "wb") as fh:
                    np.save(fh, map_ab)
        else:
            arrays = {"p2p_ab": map_ab, "p2p_ba": file_order_map(mesh_b, mesh_a, pm.p2p_ba)}
            if pm.fmap_ab is not None:
                arrays.update(fmap_ab=pm.fmap_ab, fmap_ba=pm.fmap_ba)
            info = strict_json.dumps({**pm.info, "seconds": seconds}, indent=None)
            with atomic_path(args.out, suffix=".npz") as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(fh, info=np.array(info), **arrays)
    if args.transfer:
        write_ply(args.transfer, mesh_b.vertices, mesh_b.faces,
                  colors=transfer_colours(mesh_a, mesh_b, pm.p2p_ba))


def _report(args, plugin, mesh_a, mesh_b, pm, seconds) -> None:
    """What ``correspond`` prints: one JSON object (``--json``) or a few lines."""
    out = {"method": plugin.name + (" via template" if args.via else ""), "seconds": seconds,
           "match_seconds": pm.info.get("seconds"),
           "params": pm.info.get("params", plugin.get_params()),
           "mesh_a": str(args.mesh_a), "mesh_b": str(args.mesh_b),
           "vertices_a": mesh_a.n_vertices, "vertices_b": mesh_b.n_vertices,
           "k": getattr(args, "k", None) if plugin.needs_spectra else None,
           "info": {k: v for k, v in pm.info.items() if k not in ("params", "method")}}
    if args.out:
        out["out"] = args.out
    if args.transfer:
        out["transfer"] = args.transfer
    if args.json:
        print_json(out)
        return
    print(f"{out['method']}: {mesh_a.name} ({mesh_a.n_vertices} vertices) <-> {mesh_b.name} "
          f"({mesh_b.n_vertices}) in {seconds:.2f} s")
    for key in ("via", "refine", "pair_maps", "kept", "init", "alignment",
                "orientation_score", "flip_detected"):
        if key in pm.info:
            print(f"  {key}: {pm.info[key]}")
    for path in (args.out, args.transfer):
        if path:
            print(f"  wrote {path}")
