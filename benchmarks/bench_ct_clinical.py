"""``hwks-lab ct`` at clinical size: the headsq scan resampled to 512 x 512 x 300 voxels.

Usage (the real data folder in ``HWKS_LAB_REAL_DATA``)::

    nice python benchmarks/bench_ct_clinical.py OUT_FOLDER [--shape 512 512 300]

Prints the resampled shape and voxel size, the extraction's seconds and the process's peak
resident memory (``ru_maxrss``), and the machine load before and after.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import zoom

from hwks_lab.mesh.ct import Volume, ct_to_meshes, read_volume


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--shape", type=int, nargs=3, default=(512, 512, 300))
    args = ap.parse_args()
    src = read_volume(Path(os.environ["HWKS_LAB_REAL_DATA"]) / "ct" / "headsq" / "quarter.nhdr")
    shape = tuple(args.shape)
    spacing = tuple(sp * s / n for sp, s, n in zip(src.spacing, src.shape, shape))
    print(f"load {os.getloadavg()[0]:.2f}", flush=True)
    t0 = time.perf_counter()
    data = zoom(src.data.astype(np.float32), [n / s for n, s in zip(shape, src.shape)],
                order=1).astype(np.int16)
    print(f"resampled {data.shape}, voxel {tuple(round(s, 3) for s in spacing)} mm, "
          f"{time.perf_counter() - t0:.1f} s", flush=True)
    t0 = time.perf_counter()
    rep = ct_to_meshes(Volume(data, spacing, "headsq-resampled"), args.out, vertices=10000)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"| {'x'.join(map(str, shape))} | {time.perf_counter() - t0:.1f} s | {peak:.0f} MB | "
          f"skull {rep['skull']['area']:.0f} mm^2, face {rep['face']['area']:.0f} mm^2 | "
          f"load {os.getloadavg()[0]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
