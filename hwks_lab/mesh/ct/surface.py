"""From a scalar field on the voxel grid to a clean mesh in mm: marching cubes, the output
frame (rotation about the head's centre), crop, clean-up and decimation to a vertex count."""

from __future__ import annotations

import time
import warnings

import numpy as np

from .. import from_arrays
from ..topology import topology_summary
from .volume import VolumeError


def sealed_field(data: np.ndarray, iso: float, inside: np.ndarray | None = None,
                 removed: np.ndarray | None = None) -> np.ndarray:
    """``data`` changed so that its ``iso``-surface bounds ``inside`` and leaves ``removed`` out.

    Voxels of ``inside`` below ``iso`` (filled cavities) are mirrored above it
    (``2 iso - value``), voxels of ``removed`` are set to the volume's minimum. Elsewhere the
    values are the scan's, so the surface keeps marching cubes' sub-voxel position on the
    real skin or bone; only where a cavity is sealed off (a nostril, a gap) does it follow
    the mask, halfway between the last outside and the first sealed voxel. This is the
    smoothing a binary mask would need, without moving the surface off the tissue.
    """
    f = np.array(data, dtype=np.float32, copy=True)
    if removed is not None:
        f[removed] = min(float(f.min()), iso - 1.0)
    if inside is not None:
        m = inside & (f < iso)
        f[m] = 2.0 * iso - f[m]
    return f


def iso_surface(field: np.ndarray, iso: float, spacing, source, name: str):
    """Marching cubes at ``iso`` with the voxel spacing: ``(vertices (n,3) mm, faces (m,3))``
    in the voxel frame (``index * spacing``)."""
    from skimage.measure import marching_cubes   # here: scikit-image takes 1 s to import

    lo, hi = float(field.min()), float(field.max())
    if not lo < iso < hi:
        raise VolumeError(source, f"{name} threshold {iso:g} lies outside the volume's values "
                                  f"[{lo:g}, {hi:g}]: nothing to extract")
    v, f, _, _ = marching_cubes(field, level=float(iso), spacing=tuple(float(s) for s in spacing),
                                allow_degenerate=False)
    return v, f


def finish(v, f, *, frame: dict, rotation: np.ndarray, source, name: str,
           vertices: int | None = None, faces: int | None = None, keep=None,
           components: str = "largest"):
    """Rotate ``v`` (voxel frame, mm) into the output frame about the head's centre, keep the
    faces whose vertices all pass ``keep(vertices_out)`` (a boolean per vertex), clean up,
    and decimate to about ``vertices`` vertices (or ``faces`` faces). Returns
    ``(Mesh, report)``."""
    t0 = time.perf_counter()
    rep = {"marching_cubes": {"vertices": int(len(v)), "faces": int(len(f))}}
    v = (np.asarray(v, dtype=np.float64) - frame["centre"]) @ rotation.T
    if keep is not None:
        ok = keep(v)
        f = f[ok[f].all(axis=1)]
        rep["cropped"] = {"faces": int(len(f))}
        if len(f) == 0:
            raise VolumeError(source, f"no {name} surface left after the crop")
    mesh = _mesh(v, f, name, source, components)
    rep["cleanup"] = mesh.report.as_dict()["actions"]
    target = None
    if vertices:
        target = int(vertices)
    if (target and mesh.n_vertices > target) or (faces and mesh.n_faces > faces):
        mesh = _decimate(mesh, target, faces, name, source, components)
        rep["decimation_cleanup"] = mesh.report.as_dict()["actions"]
    topo = topology_summary(mesh.vertices, mesh.faces)
    rep.update({k: topo[k] for k in ("vertices", "faces", "components", "boundary_loops",
                                     "non_manifold_edges", "area", "bbox_min", "bbox_max")})
    rep["requested_vertices"] = int(vertices) if vertices else None
    if faces:
        rep["requested_faces"] = int(faces)
    rep["seconds"] = round(time.perf_counter() - t0, 3)
    return mesh, rep


def _mesh(v, f, name, source, components):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return from_arrays(v, f, name=name, source=source, components=components)


def _decimate(mesh, vertices, faces, name, source, components):
    """Quadric decimation (open3d) to about ``vertices`` vertices: a first pass at twice as
    many triangles (a closed surface's count), then one correction by the ratio found."""
    import open3d as o3d   # here: open3d takes 0.7 s to import, for decimation only

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    om = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(mesh.vertices)),
                                   o3d.utility.Vector3iVector(mesh.faces.astype(np.int32)))
    tri = int(faces) if faces else 2 * int(vertices)
    out = None
    for _ in range(1 if faces else 3):
        dec = om.simplify_quadric_decimation(target_number_of_triangles=max(4, tri))
        out = _mesh(np.asarray(dec.vertices), np.asarray(dec.triangles), name, source, components)
        if faces or abs(out.n_vertices - vertices) <= 0.01 * vertices:
            break
        tri = int(round(tri * vertices / max(out.n_vertices, 1)))
    return out
