"""The working grid of a CT extraction: the voxel size the anatomy, the morphology and the
iso-surfaces are computed at, and the resampling of the scan onto it.

A clinical head CT (512 x 512 x 200-400 voxels at 0.4-0.7 mm) holds about 100 times the
voxels of a 2-3 mm scan, and every step of :func:`hwks_lab.mesh.ct.extract.extract` (distance
transforms, connected components, slice fills, marching cubes and the clean-up of millions
of triangles) grows with them, while the meshes are decimated to about 10,000 vertices (a
spacing of 3-4 mm on a skull) in the end. So an axis finer than :data:`WORK_VOXEL_MM` is
resampled (linearly, after the Gaussian smoothing, which is widened to the new voxel size
so that nothing aliases) to that size; a coarser axis is kept as the scan has it. The rule
(:func:`working_spacing`) is a pure function of the scan's voxel size and shape.
"""

from __future__ import annotations

import numpy as np

#: default working voxel size (mm): axes finer than this are resampled to it (1.5: headsq
#: upsampled to 512 x 512 x 300 then gives a skull and face area within 2 % of the scan's
#: own 3.2 x 3.2 x 1.5 mm grid in 7 s for 256 x 256 x 150; at 1 mm the cranial-cavity rule
#: put the skull base 6 mm lower and the skull lost 22 % of its area to the spine)
WORK_VOXEL_MM = 1.5
#: at most this many working voxels: a larger field of view gets a coarser working voxel
#: (so that one volume's memory stays bounded: about 40 bytes per working voxel at the peak)
MAX_WORK_VOXELS = 20_000_000


def working_spacing(spacing, shape, work_voxel: float | None = WORK_VOXEL_MM,
                    max_voxels: int = MAX_WORK_VOXELS) -> tuple[tuple, tuple]:
    """``(shape, spacing)`` of the working grid of a scan of voxel size ``spacing`` (mm) and
    ``shape``: each axis finer than ``t`` is resampled to about ``t`` mm, the others are
    kept; ``t`` is ``work_voxel``, raised (by a factor, all axes alike) where the grid would
    hold more than ``max_voxels``. ``work_voxel`` 0 or None: the scan's own grid.

    The resampled axes keep the first and last voxel centres where they are: ``m`` samples
    over the extent ``(n - 1) * s`` give a spacing ``(n - 1) * s / (m - 1)``."""
    sp = np.asarray(spacing, dtype=float)
    n = np.asarray(shape, dtype=int)
    if not work_voxel:
        return tuple(int(x) for x in n), tuple(float(s) for s in sp)
    t = float(work_voxel)
    while True:
        target = np.maximum(sp, t)
        m = np.where(sp < t, np.maximum(2, np.round((n - 1) * sp / target).astype(int) + 1), n)
        if int(np.prod(m)) <= max_voxels:
            break
        t *= 1.1
    out_sp = np.where(m == n, sp, (n - 1) * sp / np.maximum(m - 1, 1))
    return tuple(int(x) for x in m), tuple(float(s) for s in out_sp)


def to_working_grid(data: np.ndarray, spacing, smooth: float, work_voxel=WORK_VOXEL_MM,
                    max_voxels: int = MAX_WORK_VOXELS) -> tuple[np.ndarray, tuple, dict]:
    """``data`` smoothed (Gaussian of ``smooth`` working voxels) and resampled (linear) to
    the grid of :func:`working_spacing`: ``(field float32, spacing, report)``. On the scan's
    own grid this is the smoothing alone."""
    from scipy.ndimage import gaussian_filter, zoom

    shape, sp = working_spacing(spacing, data.shape, work_voxel, max_voxels)
    field = np.asarray(data, dtype=np.float32)
    sigma = [smooth * w / s for w, s in zip(sp, spacing)]   # working voxels, in scan voxels
    if smooth > 0:
        field = gaussian_filter(field, sigma)
    if tuple(shape) != tuple(data.shape):
        field = zoom(field, [m / n for m, n in zip(shape, data.shape)],   # output shape m
                     order=1, grid_mode=False)
    report = {"work_voxel_mm": None if not work_voxel else float(work_voxel),
              "shape": list(shape), "spacing_mm": [round(s, 4) for s in sp],
              "resampled": tuple(shape) != tuple(data.shape)}
    return field, sp, report
