"""``hwks-lab ct`` at clinical size: the headsq scan resampled to 512 x 512 x 300 voxels.

Usage (the real data folder in ``HWKS_LAB_REAL_DATA``)::

    nice python benchmarks/bench_ct_clinical.py OUT_FOLDER [--shape 512 512 300] [--work-voxel MM]

Prints the resampled shape and voxel size, the extraction's seconds per stage (the report's
``stage_seconds``) and in all, the process's peak resident memory (``ru_maxrss``: the
benchmark's own 512 x 512 x 300 float32 resampling included), the areas and vertex counts,
and the machine load; then the same for headsq on its own grid (the baseline).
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
from hwks_lab.mesh.ct.grid import WORK_VOXEL_MM


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--shape", type=int, nargs=3, default=(512, 512, 300))
    ap.add_argument("--work-voxel", type=float, default=WORK_VOXEL_MM,
                    help="working voxel size (mm; 0: the resampled scan's own grid)")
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
    del src
    rep = ct_to_meshes(Volume(data, spacing, "headsq-resampled"), Path(args.out) / "clinical",
                       vertices=10000, work_voxel=args.work_voxel)
    _row(rep, time.perf_counter() - t0)
    t0 = time.perf_counter()
    rep = ct_to_meshes(Path(os.environ["HWKS_LAB_REAL_DATA"]) / "ct" / "headsq" / "quarter.nhdr",
                       Path(args.out) / "headsq", vertices=10000)
    _row(rep, time.perf_counter() - t0)


def _row(rep: dict, seconds: float) -> None:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    st = rep["stage_seconds"]
    print(f"| {'x'.join(map(str, rep['shape']))} | {' x '.join(f'{s:.3g}' for s in rep['spacing_mm'])}"
          f" | {'x'.join(map(str, rep['working_grid']['shape']))} | "
          + " | ".join(f"{st[k]:.1f}" for k in st) + f" | {seconds:.1f} | {peak:.0f} MB | "
          f"{rep['skull']['area']:.0f} ({rep['skull']['vertices']}) | "
          f"{rep['face']['area']:.0f} ({rep['face']['vertices']}) | {os.getloadavg()[0]:.2f} |")
    print("stages: " + ", ".join(st), flush=True)


if __name__ == "__main__":
    main()
