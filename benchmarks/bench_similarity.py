"""One similarity of two 20k-vertex meshes, from cold and from a warm cache (issue 5).

    python benchmarks/bench_similarity.py [--vertices 20000] [--k 300] [--repeats 3]

Two bumpy tori of about ``--vertices`` vertices (different bumps, the second one rotated by
90 degrees so that the correspondence has to find the frame) are compared with
``hwks_lab.similarity(P, Q, "hwks", "zoomout")``: cold = an empty cache (two spectra at k,
ZoomOut, descriptors), warm spectra = the spectra cached but not the map, warm = everything
cached. Each configuration runs in a fresh subprocess; the table gives wall seconds and the
split that ``SimilarityResult.seconds`` reports.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

CHILD = r"""
import json, sys, time, numpy as np
t0 = time.perf_counter()
import hwks_lab
from hwks_lab.mesh.shapes import bumpy_torus_with
n, k = int(sys.argv[1]), int(sys.argv[2])
a = bumpy_torus_with(n, seed=1)
b = bumpy_torus_with(n, seed=2)
c, s = np.cos(np.pi / 2), np.sin(np.pi / 2)
b = b.with_vertices(b.vertices @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T, name="rotated")
t1 = time.perf_counter()
r = hwks_lab.similarity(a, b, "hwks", "zoomout", preset="face", k=k)
t2 = time.perf_counter()
print(json.dumps({"wall": t2 - t1, "import_and_build": t1 - t0, "similarity": r.similarity,
                  "vertices": [a.n_vertices, b.n_vertices], **{f"s_{k}": v for k, v in r.seconds.items()}}))
"""


def run(n, k, cache_dir):
    env = dict(os.environ, HWKS_LAB_CACHE=cache_dir)
    out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(k)], capture_output=True,
                         text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, default=20000)
    ap.add_argument("--k", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    rows = []
    for rep in range(args.repeats):
        with tempfile.TemporaryDirectory() as cache:
            cold = run(args.vertices, args.k, cache)
            # drop the maps: the spectra stay cached
            import shutil

            shutil.rmtree(os.path.join(cache, "pointmaps"), ignore_errors=True)
            warm_spec = run(args.vertices, args.k, cache)
            warm = run(args.vertices, args.k, cache)
        for name, r in (("cold", cold), ("warm spectra", warm_spec), ("warm", warm)):
            rows.append((rep, name, r))
    print(f"vertices {rows[0][2]['vertices']}, k = {args.k}, descriptor HWKS (face), ZoomOut; "
          f"seconds of hwks_lab.similarity(); {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print(f"{'run':>3} {'cache':>13} {'wall s':>8} {'spectra':>8} {'map':>8} {'descr':>7} {'sim':>6}  D_cosine")
    for rep, name, r in rows:
        print(f"{rep:>3} {name:>13} {r['wall']:8.2f} {r['s_spectra']:8.2f} {r['s_correspondence']:8.2f} "
              f"{r['s_descriptors']:7.3f} {r['s_similarity']:6.3f}  {r['similarity']:.6f}")


if __name__ == "__main__":
    main()
