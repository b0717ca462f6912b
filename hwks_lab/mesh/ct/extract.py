"""One CT volume to a skull and a face mesh: options, thresholds (HU for DICOM), the steps.

Steps of :func:`extract`:

1. smooth the volume lightly (Gaussian, ``smooth`` working voxels) against noise, and
   resample it to the working grid (:mod:`.grid`: axes finer than ``work_voxel`` mm, 1 mm
   by default, are resampled to it; every later step works on that grid);
2. the head: the outer envelope of the skin (:func:`anatomy.outside_air`: air connected to
   the volume's border through openings wider than ``2 * seal_mm`` is outside, everything
   else inside, with the airway, mouth and sinuses that slices enclose filled first);
3. the frame (:func:`anatomy.head_frame`): up from the cranial cavity, front from the air
   inside the head and the nose tip;
4. the skull (:func:`anatomy.skull_parts`): cranium and mandible, cervical spine and loose
   bone removed; ``skull="outer"`` fills the cranial cavity and sinuses so that only the
   outer table remains, ``"full"`` keeps the inner table too;
5. surfaces by marching cubes of :func:`surface.sealed_field` (the scan's values on the
   tissue, the masks only where something is sealed), in the output frame, cleaned up and
   decimated to ``vertices``.

Output frame (one convention for every subject): millimetres, origin at the centre of the
head (the filled envelope's centroid), +z up (superior), +y toward the back (the face looks
to -y), +x = y x z, the patient LPS axes of DICOM. The frame is a rotation of the volume's
voxel frame, never a mirror: left and right are as the volume holds them.

Why ``skull="outer"`` is the default: the face lies on the outer table, and a similarity of
spectral descriptors compares intrinsic geometry; with the inner table (and the diploe and
foramina that join the two at CT resolution) the surface has twice the area and many
handles that have nothing to do with the face, and they dominate the low spectrum.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_fill_holes, gaussian_filter

from ... import _json as strict_json
from ..._atomic import write_text
from ...outdir import prepare_out, run_record
from ..io import write_ply
from . import anatomy, surface
from .grid import WORK_VOXEL_MM, to_working_grid
from ...outdir import releasing
from .volume import FRONTS, Volume, VolumeError, read_volume, settle_spacing

#: default (bone, skin) thresholds: Hounsfield units (DICOM), and the stored values of the
#: VTK headsq scan for other formats (whose scale the file does not say)
DEFAULT_ISO = {"HU": (300.0, -300.0), "": (1150.0, 500.0)}
SKULLS = ("outer", "full")
#: for ``skull="outer"``, gaps of the bone narrower than twice this (mm) are sealed: thin
#: bone broken by partial volume, foramina, the sinuses' openings
SKULL_SEAL_MM = 5.0


@dataclass(frozen=True)
class CtOptions:
    """How a CT volume becomes meshes (validated on creation; ``None`` thresholds: the
    defaults of :data:`DEFAULT_ISO` for the volume's units)."""

    bone_iso: float | None = None
    skin_iso: float | None = None
    vertices: int | None = 10000
    faces: int | None = None
    face_crop: str | None = None
    front: str = "auto"
    skull: str = "outer"
    seal_mm: float = 4.0
    smooth: float = 0.5
    #: voxel size (mm) to use instead of the file's (required where the file has none)
    voxel_size: tuple | None = None
    #: working voxel size (mm, :mod:`.grid`): finer axes are resampled to it; 0: the scan's grid
    work_voxel: float = WORK_VOXEL_MM

    def __post_init__(self):
        if self.face_crop not in (None, "none", "front"):
            raise ValueError(f"face_crop must be 'front' or None, got {self.face_crop!r}")
        if self.front not in FRONTS:
            raise ValueError(f"front must be one of {', '.join(FRONTS)}, got {self.front!r}")
        if self.skull not in SKULLS:
            raise ValueError(f"skull must be one of {', '.join(SKULLS)}, got {self.skull!r}")
        if self.bone_iso is not None and self.skin_iso is not None \
                and not self.skin_iso < self.bone_iso:
            raise ValueError(f"the skin threshold ({self.skin_iso:g}) must lie below the bone "
                             f"threshold ({self.bone_iso:g})")
        if self.vertices is not None and self.vertices < 100:
            raise ValueError(f"vertices must be at least 100, got {self.vertices}")
        if self.faces is not None and self.faces < 100:
            raise ValueError(f"faces must be at least 100, got {self.faces}")
        if not (np.isfinite(self.seal_mm) and self.seal_mm >= 0):
            raise ValueError(f"seal_mm must be a number >= 0, got {self.seal_mm}")
        if not (np.isfinite(self.smooth) and 0 <= self.smooth <= 3):
            raise ValueError(f"smooth must be in [0, 3] voxels, got {self.smooth}")
        if self.work_voxel is None or not (np.isfinite(self.work_voxel) and self.work_voxel >= 0):
            raise ValueError(f"work_voxel must be a voxel size in mm >= 0 (0: the scan's own "
                             f"grid), got {self.work_voxel}")
        if self.voxel_size is not None:
            size = tuple(float(x) for x in np.ravel(self.voxel_size))
            if len(size) != 3 or not all(np.isfinite(x) and x > 0 for x in size):
                raise ValueError(f"voxel_size must be 3 positive numbers (mm), got {self.voxel_size}")
            object.__setattr__(self, "voxel_size", size)

    def thresholds(self, units: str) -> tuple[float, float]:
        bone, skin = DEFAULT_ISO["HU" if units == "HU" else ""]
        bone = bone if self.bone_iso is None else float(self.bone_iso)
        skin = skin if self.skin_iso is None else float(self.skin_iso)
        if not skin < bone:
            raise ValueError(f"the skin threshold ({skin:g}) must lie below the bone "
                             f"threshold ({bone:g})")
        return bone, skin


def suggest_thresholds(data: np.ndarray) -> dict:
    """Thresholds read off the volume's histogram: skin halfway between the air and the soft
    tissue peaks, bone where the soft-tissue peak has fallen to 1/20 of its height above it."""
    vals = np.asarray(data[:: 2, :: 2, :: 2] if min(data.shape) > 20 else data, dtype=np.float64)
    lo, hi = np.percentile(vals, [0.1, 99.9])
    hist, edges = np.histogram(vals, bins=256, range=(lo, hi))
    mid = 0.5 * (edges[1:] + edges[:-1])
    from skimage.filters import threshold_otsu   # here: scikit-image takes 1 s to import

    skin_split = threshold_otsu(vals.clip(lo, hi))
    air = int(np.argmax(np.where(mid < skin_split, hist, -1)))
    tissue = int(np.argmax(np.where(mid >= skin_split, hist, -1)))
    skin = 0.5 * (mid[air] + mid[tissue])
    fall = np.flatnonzero((mid > mid[tissue]) & (hist < hist[tissue] / 20))
    bone = float(mid[fall[0]]) if len(fall) else float(np.percentile(vals, 99))
    return {"skin_iso": round(float(skin), 1), "bone_iso": round(bone, 1),
            "air_peak": round(float(mid[air]), 1), "soft_tissue_peak": round(float(mid[tissue]), 1)}


def check_thresholds(data: np.ndarray, bone: float, skin: float) -> dict:
    """Whether ``bone`` and ``skin`` look right for the volume; if not, why, with a
    suggestion from :func:`suggest_thresholds`."""
    sug = suggest_thresholds(data)
    problems = []
    if not sug["air_peak"] < skin < sug["soft_tissue_peak"]:
        problems.append(f"skin threshold {skin:g} is not between the air ({sug['air_peak']:g}) "
                        f"and soft-tissue ({sug['soft_tissue_peak']:g}) peaks")
    if not bone > sug["soft_tissue_peak"]:
        problems.append(f"bone threshold {bone:g} is not above the soft-tissue peak "
                        f"({sug['soft_tissue_peak']:g})")
    tissue = float((data > skin).mean())
    bone_part = float((data > bone).sum()) / max(float((data > skin).sum()), 1.0)
    if not 0.005 <= bone_part <= 0.5:
        problems.append(f"{bone_part:.1%} of the tissue lies above the bone threshold {bone:g}")
    return {"ok": not problems, "problems": problems, "suggested": sug,
            "tissue_fraction": round(tissue, 4), "bone_fraction_of_tissue": round(bone_part, 4)}


def extract(vol: Volume, opts: CtOptions) -> tuple[dict, dict]:
    """Skull and face of one volume: ``({"skull": Mesh, "face": Mesh}, report)``."""
    bone_iso, skin_iso = opts.thresholds(vol.units)
    if vol.spacing is None:  # a Volume made by hand or by a reader: never a 1 mm guess
        settle_spacing(vol, opts.voxel_size)
    clock = _Clock()
    report = _volume_report(vol, opts, bone_iso, skin_iso)
    clock("checks")
    data, sp, report["working_grid"] = to_working_grid(vol.data, report["spacing_mm"],
                                                       opts.smooth, opts.work_voxel)
    clock("working_grid")
    tissue, bone = data > skin_iso, data > bone_iso
    outside, seal = anatomy.outside_air(anatomy.fill_slices(tissue), sp, opts.seal_mm)
    inside = ~outside
    clock("envelope")
    report["envelope"] = {"seal_mm": seal, "filled_voxels": int((inside & ~tissue).sum())}
    try:
        frame = anatomy.head_frame(inside, inside & ~tissue, bone, sp, opts.front)
    except ValueError as exc:
        raise VolumeError(vol.source, str(exc)) from None
    rot = anatomy.rotation(frame)
    clock("frame")
    report["frame"] = {"centre_mm": frame["centre"].round(2).tolist(),
                       "up": frame["up"].round(4).tolist(), "front": frame["front"].round(4).tolist(),
                       "nose_tip_mm": ((frame["nose"] - frame["centre"]) @ rot.T).round(2).tolist(),
                       "head_depth_mm": round(frame["depth"], 2),
                       "convention": "mm, origin at the head's centre, +z up, +y back (face "
                                     "toward -y), +x = y x z"}
    keep, report["skull_parts"] = anatomy.skull_parts(bone, sp, frame)
    clock("skull_parts")
    filled = _outer_skull(keep, sp, frame, report["skull_parts"]) if opts.skull == "outer" else None
    clock("outer_skull")
    size = {"vertices": None if opts.faces else opts.vertices, "faces": opts.faces}
    common = {"frame": frame, "rotation": rot, "source": vol.source, **size}
    meshes = {}
    v, f = surface.iso_surface(surface.sealed_field(data, bone_iso, filled, bone & ~keep),
                               bone_iso, sp, vol.source, "skull")
    clock("skull_marching_cubes")
    meshes["skull"], report["skull"] = surface.finish(v, f, name="skull", components="all",
                                                      **common)
    clock("skull_finish")
    crop = None
    if opts.face_crop == "front":
        y_cut = report["frame"]["nose_tip_mm"][1] + anatomy.FACE_DEPTH * frame["depth"]
        report["face_crop"] = {"plane_y_mm": round(y_cut, 2), "depth_fraction": anatomy.FACE_DEPTH}

        def crop(vo):
            return vo[:, 1] <= y_cut
    v, f = surface.iso_surface(surface.sealed_field(data, skin_iso, inside), skin_iso, sp,
                               vol.source, "face")
    clock("face_marching_cubes")
    meshes["face"], report["face"] = surface.finish(v, f, name="face", keep=crop, **common)
    clock("face_finish")
    report["skull"]["iso"], report["face"]["iso"] = bone_iso, skin_iso
    report["stage_seconds"] = clock.seconds
    return meshes, report


def _volume_report(vol: Volume, opts: CtOptions, bone_iso: float, skin_iso: float) -> dict:
    """The report's head: the volume, its units and spacing, the options, the thresholds and
    their check; a threshold outside the volume's values is refused."""
    report = {"volume": vol.source, "kind": vol.kind, "units": vol.units or "stored values",
              "shape": list(vol.shape), "spacing_mm": [float(s) for s in vol.spacing],
              "spacing_from": vol.meta.get("spacing_from", "file"),
              "value_range": [float(np.min(vol.data)), float(np.max(vol.data))],
              "options": asdict(opts), "thresholds": {"bone": bone_iso, "skin": skin_iso},
              "threshold_check": check_thresholds(vol.data, bone_iso, skin_iso)}
    for iso, name in ((bone_iso, "bone"), (skin_iso, "skin")):
        if not report["value_range"][0] < iso < report["value_range"][1]:
            raise VolumeError(vol.source, f"{name} threshold {iso:g} lies outside the volume's "
                                          f"values {report['value_range']}: nothing to extract")
    return report


class _Clock:
    """Seconds per stage: each call names the stage that ends there."""

    def __init__(self):
        self.seconds, self._t = {}, time.perf_counter()

    def __call__(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] = round(now - self._t, 3)
        self._t = now


def _outer_skull(keep: np.ndarray, sp, frame: dict, parts: dict) -> np.ndarray:
    """The skull's inside for ``skull="outer"``: the cranial cavity (slices above the skull
    base, not the mouth inside the mandible) and what no ball of :data:`SKULL_SEAL_MM` from
    the border reaches through the bone's gaps."""
    cav = anatomy.cavity(keep, sp)
    base = parts["skull_base"]
    if base is not None:
        k = np.arange(keep.shape[2])
        cav &= ((k >= base["slice"]) if frame["up"][2] > 0 else (k <= base["slice"]))[None, None, :]
    outside, _ = anatomy.outside_air(binary_fill_holes(keep | cav), sp, SKULL_SEAL_MM)
    return ~outside


def read_for(volume, read_kwargs, voxel_size=None) -> Volume:
    """The Volume of a path or a Volume; ``voxel_size`` (or ``read_kwargs["spacing"]``)
    replaces the file's, and a volume with neither is refused (:func:`settle_spacing`)."""
    spacing = read_kwargs.pop("spacing", None)
    spacing = voxel_size if spacing is None else spacing
    if isinstance(volume, Volume):
        return settle_spacing(volume, spacing)
    return read_volume(volume, spacing=spacing, **read_kwargs)


@releasing
def ct_to_meshes(volume, out, *, options: CtOptions | None = None, force: bool = False,
                 **kwargs) -> dict:
    """Write ``skull.ply``, ``face.ply`` and ``ct_report.json`` from a CT volume into the
    folder ``out``; returns the report. ``volume`` is a path or a :class:`Volume`.

    Options are a :class:`CtOptions` or its fields as keywords; the other keywords
    (``shape``, ``dtype``, ``spacing``, ``byte_order``) go to :func:`read_volume`. ``out``
    is checked before any work (:func:`hwks_lab.outdir.prepare_out`): a folder holding files
    that no earlier ``ct`` run wrote is refused, and ``force`` never replaces them.
    """

    fields = set(CtOptions.__dataclass_fields__)
    opts = options or CtOptions(**{k: v for k, v in kwargs.items() if k in fields})
    read_kwargs = {k: v for k, v in kwargs.items() if k not in fields}

    files = ["skull.ply", "face.ply", "ct_report.json"]
    out = prepare_out(out, "ct", "ct_report.json", r"skull\.ply|face\.ply|ct_report\.json",
                      force=force, legacy=("files", files))
    vol = read_for(volume, read_kwargs, opts.voxel_size)
    meshes, report = extract(vol, opts)
    for name, mesh in meshes.items():
        write_ply(out / f"{name}.ply", mesh.vertices, mesh.faces)
    report.update(run_record("ct", files))
    write_text(out / "ct_report.json", strict_json.dumps(report, indent=1) + "\n")
    return report
