"""Synthetic head CT phantoms (HU) with analytic geometry, and small helpers for CT tests."""

from __future__ import annotations

import numpy as np

VOXEL = 2.0                      # mm, isotropic
HEAD = (50.0, 62.0, 70.0)        # soft-tissue ellipsoid semi-axes (x, y, z), mm
SHELL = (40.0, 50.0, 46.0)       # outer surface of the bone shell, centred at SHELL_Z
SHELL_Z = 14.0
SHELL_T = 5.0                    # shell thickness (mm)
VERTEBRA = ((0.0, 15.0), 8.0, (-58.0, -40.0))   # (x, y) of the axis, radius, z range
CAVITY = ((0.0, -28.0, -40.0), (10.0, 8.0, 8.0))  # an air 'sinus' in front, below the shell
CHANNEL_R = 2.5                  # an air channel from the cavity forward through the skin
AIR, SOFT, BONE = -1000.0, 40.0, 1200.0
SKIN_ISO, BONE_ISO = 0.5 * (AIR + SOFT), 0.5 * (SOFT + BONE)   # halfway: no blur bias


def grid(scale: float = 1.0, margin: float = 12.0, voxel: float = VOXEL):
    """Voxel centres (mm, centred on the head) of a grid holding the head scaled by ``scale``."""
    half = [scale * h + margin for h in HEAD]
    axes = [np.arange(-h, h + 1e-9, voxel) for h in half]
    return np.meshgrid(*axes, indexing="ij")


def phantom(scale: float = 1.0, noise: float = 20.0, blur: float = 0.7, seed: int = 0,
            voxel: float = VOXEL) -> np.ndarray:
    """The head phantom in HU, indexed [x, y, z] (face toward -y, top toward +z), with
    partial-volume blur (Gaussian, ``blur`` voxels) and noise (``noise`` HU), sampled at
    ``voxel`` mm."""
    from scipy.ndimage import gaussian_filter

    x, y, z = (c / scale for c in grid(scale, voxel=voxel))
    vol = np.full(x.shape, AIR)
    vol[(x / HEAD[0]) ** 2 + (y / HEAD[1]) ** 2 + (z / HEAD[2]) ** 2 < 1] = SOFT
    outer = (x / SHELL[0]) ** 2 + (y / SHELL[1]) ** 2 + ((z - SHELL_Z) / SHELL[2]) ** 2 < 1
    inner = (x / (SHELL[0] - SHELL_T)) ** 2 + (y / (SHELL[1] - SHELL_T)) ** 2 \
        + ((z - SHELL_Z) / (SHELL[2] - SHELL_T)) ** 2 < 1
    vol[outer & ~inner] = BONE
    (vx, vy), vr, (z0, z1) = VERTEBRA
    vol[((x - vx) ** 2 + (y - vy) ** 2 < vr ** 2) & (z > z0) & (z < z1)] = BONE
    (cx, cy, cz), (ax, ay, az) = CAVITY
    vol[((x - cx) / ax) ** 2 + ((y - cy) / ay) ** 2 + ((z - cz) / az) ** 2 < 1] = AIR
    vol[((x - cx) ** 2 + (z - cz) ** 2 < (CHANNEL_R / scale) ** 2) & (y < cy)] = AIR
    vol = gaussian_filter(vol, blur) if blur else vol
    return vol + np.random.default_rng(seed).normal(0.0, noise, vol.shape) if noise else vol


def ellipsoid_area(a: float, b: float, c: float) -> float:
    """Exact surface area of an ellipsoid (Legendre's formula with elliptic integrals)."""
    from scipy.special import ellipeinc, ellipkinc

    a, b, c = sorted((a, b, c), reverse=True)
    phi = np.arccos(c / a)
    m = a * a * (b * b - c * c) / (b * b * (a * a - c * c))
    s = np.sin(phi)
    return float(2 * np.pi * c * c + 2 * np.pi * a * b / s
                 * (ellipeinc(phi, m) * s * s + ellipkinc(phi, m) * np.cos(phi) ** 2))


def enclosed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """|signed volume| of a closed triangle mesh (divergence theorem)."""
    v = vertices[faces]
    return float(abs(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()) / 6.0)


def ellipsoid_distance(v: np.ndarray, axes, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Approximate signed distance (mm, + outside) of points to an ellipsoid."""
    d = (v - np.asarray(centre)) / np.asarray(axes)
    rho = np.linalg.norm(d, axis=1)
    return (rho - 1.0) * np.linalg.norm(v - np.asarray(centre), axis=1) / np.maximum(rho, 1e-12)


def hidden_vertices(vertices: np.ndarray, faces: np.ndarray, n_dirs: int = 96) -> np.ndarray:
    """Vertices seen from outside along none of ``n_dirs`` rays (open3d ray casting): a
    vertex inside the envelope (an airway wall, an inner table) has every ray blocked."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                        o3d.core.Tensor(faces.astype(np.uint32)))
    i = np.arange(n_dirs) + 0.5
    t, p = np.arccos(1 - 2 * i / n_dirs), np.pi * (1 + 5 ** 0.5) * i
    dirs = np.stack([np.cos(p) * np.sin(t), np.sin(p) * np.sin(t), np.cos(t)], 1).astype(np.float32)
    edge = float(np.median(np.linalg.norm(vertices[faces[:, 0]] - vertices[faces[:, 1]], axis=1)))
    seen = np.zeros(len(vertices), dtype=bool)
    for d in dirs:
        origins = (vertices + 0.25 * edge * d).astype(np.float32)
        rays = o3d.core.Tensor(np.hstack([origins, np.broadcast_to(d, origins.shape)]))
        seen |= np.isinf(scene.cast_rays(rays)["t_hit"].numpy())
    return np.flatnonzero(~seen)


def write_dicom_series(folder, vol, spacing, intercept=-1024, slope=1, series=None,
                       prefix="IM", number=1):
    """Write ``vol`` (values in HU) as a DICOM CT series (pydicom), slices out of order."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid

    folder.mkdir(parents=True, exist_ok=True)
    series = series or generate_uid()
    order = np.random.default_rng(0).permutation(vol.shape[2])   # files out of slice order
    for n, k in enumerate(order):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.SeriesInstanceUID = series
        ds.Modality = "CT"
        ds.SeriesNumber = number
        ds.Rows, ds.Columns = vol.shape[1], vol.shape[0]
        ds.PixelSpacing = [spacing[1], spacing[0]]
        ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
        ds.ImagePositionPatient = [0.0, 0.0, float(k * spacing[2])]
        ds.InstanceNumber = int(n + 1)
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated = ds.BitsStored = 16
        ds.HighBit = 15
        ds.PixelRepresentation = 1
        ds.RescaleSlope = slope
        ds.RescaleIntercept = intercept
        stored = np.round((vol[:, :, k].T - intercept) / slope).astype(np.int16)
        ds.PixelData = stored.tobytes()
        ds.save_as(folder / f"{prefix}{n:04d}", enforce_file_format=True)
    (folder / "README.txt").write_text("not a DICOM file: skipped")
