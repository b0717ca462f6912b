"""Time the strict mesh readers against open3d's on one synthetic mesh in every format.

The toolkit reads PLY, OBJ, OFF and STL itself, checking every count, type and length (so
that a damaged file is refused, never read as another mesh). This prints, per format, the
median read time of ``hwks_lab.mesh.read_raw`` and of open3d's ``read_triangle_mesh`` on
the same file (open3d does not read OFF; its OBJ reader reorders vertices), and whether
both give the same arrays.

    python benchmarks/bench_readers.py [--vertices 100000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hwks_lab.mesh import read_raw, write_obj, write_off, write_ply
from hwks_lab.mesh.io import weld
from hwks_lab.mesh.shapes import bumpy_torus_with


def ascii_ply(path, v, f):
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {len(f)}\n"
            "property list uchar int vertex_indices\nend_header\n")
    body = ("%.9g %.9g %.9g\n" * len(v)) % tuple(v.ravel()) + ("3 %d %d %d\n" * len(f)) % tuple(f.ravel())
    Path(path).write_text(head + body)


def binary_stl(path, v, f):
    tri = np.zeros(len(f), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    tri["v"] = v[f]
    Path(path).write_bytes(b"bench".ljust(80) + np.uint32(len(f)).tobytes() + tri.tobytes())


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    mesh = bumpy_torus_with(args.vertices)
    v = mesh.vertices.astype(np.float32).astype(np.float64)
    f = mesh.faces
    print(f"{len(v)} vertices, {len(f)} faces; load average {os.getloadavg()[0]:.2f}")
    print(f"{'format':12s} {'MB':>6s} {'hwks_lab s':>11s} {'open3d s':>9s} {'ratio':>6s}  same arrays")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        files = {"ply binary": write_ply(d / "b.ply", v, f), "ply ascii": d / "a.ply",
                 "obj": write_obj(d / "m.obj", v, f), "off": write_off(d / "m.off", v, f),
                 "stl binary": d / "m.stl"}
        ascii_ply(files["ply ascii"], v, f)
        binary_stl(files["stl binary"], v, f)
        for name, p in files.items():
            ours, (v1, f1, _) = timed(lambda: read_raw(p), args.repeat)
            if name == "off":
                print(f"{name:12s} {p.stat().st_size / 1e6:6.1f} {ours:11.3f} {'-':>9s} {'-':>6s}  -")
                continue

            def o3d_read():
                m = o3d.io.read_triangle_mesh(str(p), enable_post_processing=False,
                                              print_progress=False)
                vv, ff = np.asarray(m.vertices), np.asarray(m.triangles)
                return weld(vv, ff) if name.startswith("stl") else (vv, ff)

            theirs, (v2, f2) = timed(o3d_read, args.repeat)
            same = v1.shape == v2.shape and np.array_equal(v1, v2) and np.array_equal(f1, f2)
            print(f"{name:12s} {p.stat().st_size / 1e6:6.1f} {ours:11.3f} {theirs:9.3f} "
                  f"{ours / theirs:6.2f}  {same}")


if __name__ == "__main__":
    main()
