"""Anatomy in a CT volume: the outer envelope of the head, its up and front, the skull base,
and the bone that is cranium and mandible (cervical vertebrae and loose bone removed).

All masks are boolean arrays indexed ``[x, y, z]`` like the volume; lengths are in mm
(``spacing``). Head CT is taken to be axial: the third index axis (the slices) is the head's
long axis; which end is up is found from the anatomy (the cranial cavity), and the front
from the air inside the head and the nose tip.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import (binary_dilation, binary_erosion, binary_fill_holes,
                           distance_transform_edt, label)

#: a bone-enclosed region at least this large (mm^2) in a slice is the cranial cavity; the
#: spinal canal (2-4 cm^2) stays below it, the foramen magnum (about 8 cm^2) above it
CAVITY_MIN_MM2 = 600.0
#: below the skull base, a bone component is kept (mandible, teeth, maxilla) only where its
#: centroid lies at least this far (mm) in front of the foramen magnum's centre
SPINE_MARGIN_MM = 30.0
#: bone components smaller than this fraction of the skull are removed (noise, hyoid,
#: calcifications, loose fragments)
MIN_PART = 0.01
#: the frontal face (``face_crop="front"``) reaches back from the nose tip this fraction of
#: the head's depth: the plane lies just behind the ears
FACE_DEPTH = 0.6
#: at most this thick (mm) a slab below the skull base is set aside to part the spine
JUNCTION_MM = 30.0
#: bone gaps (mm) bridged when looking for the cranial cavity in a slice (grown by
#: ``round(GAP_MM / voxel)`` voxels, at least one): 4.5, so that at a 1-1.5 mm working voxel
#: the temporal squama, broken by partial volume, closes in every slice of the upsampled
#: headsq (at 2-3.5 mm a slice fell open and the skull base came out 20 mm below the vertex);
#: at headsq's own 3.2 mm it is one voxel, as it was with 2.0
GAP_MM = 4.5


def fill_slices(mask: np.ndarray, axis: int = 2) -> np.ndarray:
    """``mask`` with every region it encloses within a slice (perpendicular to ``axis``)
    filled: the airway, mouth and sinuses in the skin; the cranial cavity in the bone."""
    m = np.moveaxis(mask, axis, 0)
    out = np.stack([binary_fill_holes(s) for s in m], axis=0)
    return np.moveaxis(out, 0, axis)


def cavity(bone: np.ndarray, spacing, gap_mm: float = GAP_MM) -> np.ndarray:
    """Non-bone enclosed by bone within a slice: the cranial cavity (and sinuses, the
    spinal canal). The bone is first grown in the slice plane by ``gap_mm`` (at least one
    voxel), so that the thin temporal squama, broken by partial volume, still closes it."""
    steps = max(1, int(round(gap_mm / min(spacing[0], spacing[1]))))
    st = np.zeros((3, 3, 3), dtype=bool)
    st[:, :, 1] = True
    grown = binary_dilation(bone, st, iterations=steps)
    return fill_slices(grown) & ~grown


def _touching_border(labels: np.ndarray) -> np.ndarray:
    faces = [labels[0], labels[-1], labels[:, 0], labels[:, -1], labels[:, :, 0], labels[:, :, -1]]
    ids = np.unique(np.concatenate([f.ravel() for f in faces]))
    return ids[ids > 0]


def outside_air(solid: np.ndarray, spacing, seal_mm: float) -> tuple[np.ndarray, float]:
    """Air (``~solid``) connected to the volume's border through openings wider than
    ``2 * seal_mm``: the union of balls of radius ``seal_mm`` in the air that reach the
    border (a morphological opening), so that nostrils, parted lips and ear canals do not
    let the outside in. Returns ``(outside mask, seal used)``: where no such ball fits
    (a head that fills the field of view) the seal is halved until one does, down to 0
    (plain border-connected air)."""
    air = ~solid
    sp = tuple(float(s) for s in spacing)
    depth = distance_transform_edt(air, sampling=sp) if seal_mm > 0 else None
    seal = float(seal_mm)
    while seal > 0.25 * min(sp):
        deep = depth > seal
        lab, _ = label(deep)
        ids = _touching_border(lab)
        if len(ids):
            centres = np.isin(lab, ids)
            reach = distance_transform_edt(~centres, sampling=sp) <= seal
            return reach & air, seal
        seal *= 0.5
    lab, _ = label(air)
    return np.isin(lab, _touching_border(lab)), 0.0


def up_sign(bone: np.ndarray, head: np.ndarray, spacing) -> int:
    """+1 where the head's top lies toward increasing slice index, -1 otherwise: the
    cranial cavity (:func:`cavity`) lies above the head's centre."""
    cav = cavity(bone, spacing)
    if cav.sum() < 10 or head.sum() == 0:
        return 1
    off = np.argwhere(cav)[:, 2].mean() - np.argwhere(head)[:, 2].mean()
    return 1 if off >= 0 else -1


def head_frame(inside: np.ndarray, inner_air: np.ndarray, bone: np.ndarray, spacing,
               front: str = "auto") -> dict:
    """Centre, up, front and nose tip of the head (mm, voxel frame ``index * spacing``).

    ``inside``: the head (filled envelope); ``inner_air``: air inside it. Up is the slice
    axis with the sign of :func:`up_sign`. Front: unless given (``"+x"``... of the volume),
    the direction from the head's centre to the centroid of the air inside the head (nasal
    cavity, sinuses, mouth, airway: midline structures in front), made perpendicular to up.
    The nose tip is the envelope point farthest along the front (the middle of those within
    a voxel of it); ``depth`` is the head's extent along the front, from the nose tip back."""
    sp = np.asarray(spacing, dtype=float)
    pts = np.argwhere(inside) * sp
    centre = pts.mean(axis=0)
    up = np.array([0.0, 0.0, float(up_sign(bone, inside, spacing))])
    if front == "auto":
        if inner_air.sum() == 0:
            raise ValueError("cannot find the front (no air inside the head): give the front "
                             "direction")
        d0 = np.argwhere(inner_air).mean(axis=0) * sp - centre
    else:
        d0 = np.zeros(3)
        d0["xyz".index(front[1])] = 1.0 if front[0] == "+" else -1.0
    d0 -= (d0 @ up) * up
    if np.linalg.norm(d0) < 1e-9:
        raise ValueError(f"the front direction {front} is the head's long axis")
    d0 /= np.linalg.norm(d0)
    shell = np.argwhere(inside & ~binary_erosion(inside)) * sp
    proj = (shell - centre) @ d0
    nose = shell[proj >= proj.max() - sp.max()].mean(axis=0)   # ties: their middle
    fr = d0
    depth = float((nose - centre) @ fr - ((shell - centre) @ fr).min())
    return {"centre": centre, "up": up, "front": fr, "nose": nose, "depth": depth}


#: the coordinate frame of the output meshes (:data:`hwks_lab.geometry.FRAMES`): the DICOM
#: patient axes that :func:`rotation` turns the volume to
OUTPUT_FRAME = "lps"


def rotation(frame: dict) -> np.ndarray:
    """(3, 3) rotation (rows: the output axes in the voxel frame) to the output convention:
    +x toward the head's left... as the volume holds it (a rotation, never a mirror),
    +y toward the back (posterior), +z up (superior): the patient LPS axes of DICOM."""
    z = frame["up"] / np.linalg.norm(frame["up"])
    y = -frame["front"]
    x = np.cross(y, z)
    return np.stack([x / np.linalg.norm(x), y, z])


def skull_parts(bone: np.ndarray, spacing, frame: dict) -> tuple[np.ndarray, dict]:
    """The cranium and mandible in a bone mask, and a report of what was removed.

    Rule: the skull base is the lowest slice whose cranial cavity (the largest region of
    :func:`cavity` in the slice) still covers :data:`CAVITY_MIN_MM2`, going down from the
    slice where it is largest; the foramen magnum's centre is that region's centroid.
    The bone is split into connected components, leaving out a junction slab just below
    the base as thick as needed (none, up to :data:`JUNCTION_MM`) for the spine to come
    apart from the rest (at CT resolution the atlanto-occipital joints are fused); junction
    voxels then go with the nearest part. A component wholly below the base whose centroid
    lies less than :data:`SPINE_MARGIN_MM` in front of the foramen magnum's centre is
    cervical spine and removed; a component under :data:`MIN_PART` of the skull's bone is
    removed (hyoid, noise, loose fragments); the others are kept: the cranium (which reaches
    above the base) and the mandible (below it, in front)."""
    sp = np.asarray(spacing, dtype=float)
    vox_mm3 = float(np.prod(sp))
    nz = bone.shape[2]
    order = list(range(nz))[::-1] if frame["up"][2] > 0 else list(range(nz))   # top first
    areas, centres = _cavity_profile(bone, sp)
    rep = {"rule": f"components wholly below the skull base whose centroid lies less than "
                   f"{SPINE_MARGIN_MM:g} mm in front of the foramen magnum are cervical spine; "
                   f"parts under {MIN_PART:.0%} of the bone are removed",
           "removed": [], "skull_base": None}
    top = order.index(int(np.argmax(areas)))
    base = None
    if areas.max() >= CAVITY_MIN_MM2:
        for k in order[top:]:
            if areas[k] < CAVITY_MIN_MM2:
                break
            base = k
    total = float(bone.sum())
    below = np.zeros(nz, dtype=bool)
    if base is not None:
        below_slices = order[order.index(base) + 1:]
        below[below_slices] = True
        fm = np.array([*centres[base], base * sp[2]])
        rep["skull_base"] = {"slice": int(base), "foramen_magnum_centre_mm": fm.round(2).tolist(),
                             "cavity_area_mm2": round(float(areas[base]), 1)}
    slab = np.zeros(nz, dtype=bool)
    labels, kinds = _parts(bone, slab, below, sp, total, (fm, frame["front"]) if base is not None
                           else None)
    if base is not None:
        for j in range(1, int(JUNCTION_MM / sp[2]) + 1):
            if "spine" in kinds.values() or j > len(below_slices):
                break
            slab[:] = False
            slab[below_slices[:j]] = True
            labels, kinds = _parts(bone, slab, below, sp, total, (fm, frame["front"]))
        if "spine" not in kinds.values():
            slab[:] = False
            labels, kinds = _parts(bone, slab, below, sp, total, None)
        rep["junction_mm"] = round(float(slab.sum() * sp[2]), 2)
    if slab.any():   # junction voxels: to the nearest labelled part (within the slab's
        ks = np.flatnonzero(slab)   # slices and as many again on each side: less memory)
        z0, z1 = max(0, ks[0] - len(ks)), min(nz, ks[-1] + len(ks) + 1)
        sub = labels[:, :, z0:z1]
        _, idx = distance_transform_edt(sub == 0, sampling=sp, return_indices=True)
        near = sub[tuple(idx)]
        jx = bone[:, :, z0:z1] & slab[None, None, z0:z1]
        sub[jx] = near[jx]
    keep = np.zeros_like(bone)
    for i, kind in kinds.items():
        part = labels == i
        if kind == "keep":
            keep |= part
        elif part.sum() * vox_mm3 >= 1.0:
            reason = "cervical spine" if kind == "spine" else "small"
            rep["removed"].append({"reason": reason, "volume_mm3": round(part.sum() * vox_mm3, 1),
                                   "centroid_mm": (np.argwhere(part).mean(0) * sp).round(1).tolist()})
    rep["removed"].sort(key=lambda r: -r["volume_mm3"])
    rep["removed_volume_mm3"] = round(float((bone & ~keep).sum()) * vox_mm3, 1)
    rep["kept_volume_mm3"] = round(float(keep.sum()) * vox_mm3, 1)
    return keep, rep


def _parts(bone, slab, below, sp, total, spine):
    """Components of the bone outside the junction ``slab`` and their kinds: ``small``,
    ``keep`` (reaching above the skull base, or in front), ``spine`` (wholly below the base
    and behind the foramen magnum; ``spine = (centre, front)``, None: no base)."""
    labels, n = label(bone & ~slab[None, None, :], structure=np.ones((3, 3, 3)))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    kinds = {}
    for i in range(1, n + 1):
        if sizes[i] < MIN_PART * total:
            kinds[i] = "small"
            continue
        kinds[i] = "keep"
        if spine is not None:
            ks = np.flatnonzero(np.any(labels == i, axis=(0, 1)))
            if below[ks].all():
                c = np.argwhere(labels == i).mean(axis=0) * sp
                if (c - spine[0]) @ spine[1] < SPINE_MARGIN_MM:
                    kinds[i] = "spine"
    return labels, kinds


def _cavity_profile(bone: np.ndarray, sp: np.ndarray):
    """Per slice: area (mm^2) and in-plane centroid (mm) of the largest cavity region."""
    cav = cavity(bone, sp)
    nz = bone.shape[2]
    areas, centres = np.zeros(nz), np.zeros((nz, 2))
    for k in range(nz):
        lab, n = label(cav[:, :, k])
        if n:
            sizes = np.bincount(lab.ravel())[1:]
            i = int(np.argmax(sizes)) + 1
            areas[k] = sizes[i - 1] * sp[0] * sp[1]
            centres[k] = np.argwhere(lab == i).mean(axis=0) * sp[:2]
    return areas, centres
