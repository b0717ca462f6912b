"""Reading CT volumes: NRRD / NHDR series, MetaImage, headerless raw, DICOM series (in HU).

Arrays are indexed ``[x, y, z]`` (z: slices) and come with the voxel spacing in mm. DICOM
slices are rescaled with their ``RescaleSlope`` and ``RescaleIntercept``, so that DICOM values
are Hounsfield units (``Volume.units == "HU"``); other formats keep their stored values
(``units == ""``).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..._checks import file_problem
from ...errors import HwksError

NRRD_TYPES = {
    "signed char": "i1", "int8": "i1", "int8_t": "i1", "uchar": "u1", "unsigned char": "u1",
    "uint8": "u1", "uint8_t": "u1", "short": "i2", "short int": "i2", "signed short": "i2",
    "signed short int": "i2", "int16": "i2", "int16_t": "i2", "ushort": "u2",
    "unsigned short": "u2", "unsigned short int": "u2", "uint16": "u2", "uint16_t": "u2",
    "int": "i4", "signed int": "i4", "int32": "i4", "int32_t": "i4", "uint": "u4",
    "unsigned int": "u4", "uint32": "u4", "uint32_t": "u4", "float": "f4", "double": "f8",
}
META_TYPES = {"MET_CHAR": "i1", "MET_UCHAR": "u1", "MET_SHORT": "i2", "MET_USHORT": "u2",
              "MET_INT": "i4", "MET_UINT": "u4", "MET_FLOAT": "f4", "MET_DOUBLE": "f8"}
FRONTS = ("auto", "+x", "-x", "+y", "-y", "+z", "-z")


class VolumeError(HwksError, ValueError):
    """A CT volume that cannot be read or used."""

    def __init__(self, source, problem: str):
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{source}: {problem}")

    def __reduce__(self):   # picklable, so that a worker process can send it back
        return (type(self), (self.source, self.problem))


@dataclass
class Volume:
    """A scalar volume indexed ``[x, y, z]`` with its voxel spacing (mm).

    ``spacing`` is None while a reader has found no usable spacing in the file (``meta``'s
    ``spacing_problem`` says why); :func:`read_volume` never returns such a volume.
    """

    data: np.ndarray
    spacing: tuple | None
    source: str = ""
    kind: str = ""
    meta: dict = field(default_factory=dict)
    units: str = ""          #: "HU" where the values are Hounsfield units (DICOM)

    @property
    def shape(self) -> tuple:
        return tuple(int(s) for s in self.data.shape)


def make_readable(*paths) -> None:
    """Give files written through temporary files (mode 0600) the usual mode (0666 - umask)."""
    mask = _umask()
    for p in paths:
        os.chmod(p, 0o666 & ~mask)


def _umask() -> int:
    try:  # Linux: read it without changing it (os.umask() sets it, for every thread)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# ---------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------
def read_volume(path, *, shape=None, dtype=None, spacing=None, byte_order: str = "little") -> Volume:
    """Read a CT volume: NRRD / NHDR, MetaImage, headerless raw (``shape`` and ``dtype``
    given), or a folder with a DICOM series.

    ``spacing`` (mm, 3 positive numbers) overrides the file's; ``meta["spacing_from"]`` says
    which was used. A unit is never invented: a file without a usable voxel size (NRRD
    ``spacings`` zero, negative, NaN or absent; a raw file; DICOM without ``PixelSpacing``)
    is refused unless ``spacing`` is given.
    """
    path = Path(path)
    problem = file_problem(path, folder_ok=True)
    if problem:
        raise VolumeError(path, "no such file or folder" if problem == "no such file" else problem)
    if path.is_dir():
        vol = _read_dicom_series(path)
    else:
        if path.stat().st_size == 0:
            raise VolumeError(path, "the file is empty")
        ext = path.suffix.lower()
        if ext in (".nrrd", ".nhdr"):
            vol = _read_nrrd(path)
        elif ext == ".mhd":
            vol = _read_mhd(path)
        elif shape is not None:
            vol = _read_headerless(path, shape, dtype or "int16", byte_order)
        elif ext == ".dcm" or _is_dicom(path):
            raise VolumeError(path, "a single DICOM file: give the folder that holds the series")
        else:
            raise VolumeError(path, "not a volume: expected .nrrd, .nhdr, .mhd, a DICOM series "
                                    "folder, or a raw file with its shape and type")
    settle_spacing(vol, spacing, path)
    if vol.data.ndim != 3 or min(vol.data.shape) < 2:
        raise VolumeError(path, f"not a 3D volume (shape {vol.data.shape}); need at least 2 "
                                "voxels along each of 3 axes")
    return vol


def settle_spacing(vol: Volume, spacing=None, source=None) -> Volume:
    """Give ``vol`` the voxel size ``spacing`` (mm) when given, else keep the file's; refuse a
    volume with neither: a unit is never invented. ``meta["spacing_from"]``: option or file."""
    source = source if source is not None else vol.source
    if spacing is not None:
        vol.spacing = _check_spacing(source, spacing)
        vol.meta["spacing_from"] = "option"
    elif vol.spacing is None:
        raise VolumeError(source, f"{vol.meta.get('spacing_problem', 'no voxel spacing')}: the "
                                  "voxel size is unknown and is not assumed to be 1 mm; give it "
                                  "(mm) with --voxel-size SX SY SZ (spacing= in Python)")
    else:
        vol.meta.setdefault("spacing_from", "file")
    return vol


def _check_spacing(path, spacing) -> tuple:
    s = tuple(float(x) for x in np.ravel(spacing))
    if len(s) != 3 or not all(np.isfinite(s)) or min(s) <= 0:
        raise VolumeError(path, f"voxel spacing must be 3 positive numbers, got {spacing}")
    return s


def _np_dtype(code: str, endian: str):
    return np.dtype(("<" if endian == "little" else ">") + code if code not in ("i1", "u1") else code)


def _read_nrrd(path: Path) -> Volume:
    import nrrd   # here: only NRRD volumes need pynrrd

    try:
        header = nrrd.read_header(str(path))
    except Exception as exc:  # noqa: BLE001 - pynrrd raises several kinds
        raise VolumeError(path, f"not a readable NRRD header ({exc})") from None
    sizes = [int(s) for s in header.get("sizes", [])]
    if len(sizes) != 3:
        raise VolumeError(path, f"expected a 3D NRRD volume, the header says sizes {sizes}")
    if int(header.get("dimension", 3)) != len(sizes):
        raise VolumeError(path, f"the header says dimension {header.get('dimension')} but gives "
                                f"{len(sizes)} sizes ({' '.join(map(str, sizes))}): which is right?")
    spacing, problem = _nrrd_spacing(header)
    datafile = header.get("data file") or header.get("datafile")
    series = _nrrd_series(path, datafile) if datafile else None
    if series is None:
        try:
            data, header = nrrd.read(str(path), index_order="F")
        except Exception as exc:  # noqa: BLE001
            raise VolumeError(path, f"cannot read the NRRD data ({exc})") from None
    else:
        if header.get("encoding", "raw") != "raw":
            raise VolumeError(path, "a multi-file NRRD series must use raw encoding")
        code = NRRD_TYPES.get(str(header.get("type", "")).lower())
        if code is None:
            raise VolumeError(path, f"unsupported NRRD type {header.get('type')!r}")
        dt = _np_dtype(code, header.get("endian", "little"))
        chunks = []
        per_file = int(np.prod(sizes)) // max(len(series), 1)
        for f in series:
            if not f.exists():
                raise VolumeError(path, f"data file {f.name} of the series is missing")
            chunks.append(_read_skipping(path, f, dt, header, per_file))
        flat = np.concatenate(chunks)
        if flat.size != np.prod(sizes):
            raise VolumeError(path, f"the data files hold {flat.size} values, the header "
                                    f"announces {sizes} = {int(np.prod(sizes))}")
        data = flat.reshape(sizes, order="F")
    meta = {"space": header.get("space"), "type": header.get("type")}
    if problem:
        meta["spacing_problem"] = problem
    return Volume(np.asarray(data), spacing, str(path), "nrrd", meta)


def _read_skipping(path, f: Path, dt, header, count: int) -> np.ndarray:
    """One raw data file of a series after its ``line skip`` lines and ``byte skip`` bytes
    (``byte skip: -1``: the data are the file's last ``count`` values), as NRRD defines them."""
    lines, skip = int(header.get("line skip", 0)), int(header.get("byte skip", 0))
    raw = f.read_bytes()
    offset = 0
    for _ in range(lines):
        nl = raw.find(b"\n", offset)
        if nl < 0:
            raise VolumeError(path, f"data file {f.name}: fewer than the {lines} lines to skip")
        offset = nl + 1
    if skip == -1:
        offset = len(raw) - count * dt.itemsize
    elif skip < -1:
        raise VolumeError(path, f"byte skip {skip}: must be -1 or a count of bytes")
    else:
        offset += skip
    if offset < 0 or offset > len(raw):
        raise VolumeError(path, f"data file {f.name}: {len(raw)} bytes, too few for the skip "
                                f"and {count} values")
    usable = (len(raw) - offset) // dt.itemsize * dt.itemsize
    return np.frombuffer(raw[offset:offset + usable], dtype=dt)


def _nrrd_spacing(header) -> tuple:
    """``(spacing, None)``, or ``(None, problem)`` where the header gives no usable one."""
    if "spacings" in header:
        s = [float(x) for x in np.ravel(header["spacings"])]
        what = f"the header's spacings {' '.join(f'{x:g}' for x in s)}"
    elif header.get("space directions") is not None:
        dirs = np.asarray(header["space directions"], dtype=float)
        s = [float(np.linalg.norm(r)) if np.isfinite(r).all() else float("nan") for r in dirs]
        what = "the header's space directions (lengths " + " ".join(f"{x:g}" for x in s) + ")"
    else:
        return None, "the header has neither spacings nor space directions"
    if len(s) != 3 or not all(np.isfinite(x) and x > 0 for x in s):
        return None, f"{what} are not 3 positive numbers"
    return tuple(s), None


def _nrrd_series(path: Path, datafile: str):
    """Files of a multi-file NRRD ('name.%d first last step' or LIST); None for one file."""
    datafile = str(datafile).strip()
    if datafile.upper().startswith("LIST"):
        names = []
        with open(path, "rb") as fh:
            lines = fh.read().decode("latin-1").splitlines()
        for i, ln in enumerate(lines):
            if ln.lower().replace(" ", "").startswith(("datafile:list", "data_file:list")):
                names = [x.strip() for x in lines[i + 1:] if x.strip()]
                break
        return [path.parent / n for n in names]
    m = re.match(r"^(\S*%\d*d\S*)\s+(-?\d+)\s+(-?\d+)\s+(-?\d+)(\s+\d+)?$", datafile)
    if not m:
        return None
    fmt, first, last, step = m.group(1), int(m.group(2)), int(m.group(3)), int(m.group(4))
    if step == 0:
        raise VolumeError(path, "data file series with step 0")
    return [path.parent / (fmt % i) for i in range(first, last + (1 if step > 0 else -1), step)]


def _read_mhd(path: Path) -> Volume:
    fields = {}
    for ln in path.read_text(errors="replace").splitlines():
        if "=" in ln:
            k, v = ln.split("=", 1)
            fields[k.strip()] = v.strip()
    try:
        sizes = [int(x) for x in fields["DimSize"].split()]
        code = META_TYPES[fields["ElementType"]]
        datafile = fields["ElementDataFile"]
    except KeyError as exc:
        raise VolumeError(path, f"not a MetaImage header (missing or unknown {exc})") from None
    if fields.get("CompressedData", "False").lower() == "true":
        raise VolumeError(path, "compressed MetaImage data is not supported")
    given = fields.get("ElementSpacing", fields.get("ElementSize"))
    try:
        spacing = [float(x) for x in given.split()][:3] if given else []
    except ValueError:
        spacing = []
    ok = len(spacing) == 3 and all(np.isfinite(x) and x > 0 for x in spacing)
    problem = None if ok else (f"ElementSpacing {given!r} is not 3 positive numbers" if given
                               else "the header has no ElementSpacing")
    msb = fields.get("BinaryDataByteOrderMSB", fields.get("ElementByteOrderMSB", "False")).lower() == "true"
    raw = path.parent / datafile
    if not raw.exists():
        raise VolumeError(path, f"its data file {datafile} is missing")
    flat = np.fromfile(raw, dtype=_np_dtype(code, "big" if msb else "little"))
    if flat.size != np.prod(sizes):
        raise VolumeError(path, f"{datafile} holds {flat.size} values, the header announces "
                                f"{sizes}")
    data = flat.reshape(sizes, order="F")
    return Volume(data, tuple(spacing) if ok else None, str(path), "metaimage",
                  {"spacing_problem": problem} if problem else {})


def _read_headerless(path: Path, shape, dtype, byte_order) -> Volume:
    shape = tuple(int(s) for s in shape)
    dt = np.dtype(dtype).newbyteorder("<" if byte_order == "little" else ">")
    n = int(np.prod(shape))
    size = path.stat().st_size
    if size < n * dt.itemsize:
        raise VolumeError(path, f"{size} bytes, too few for shape {shape} of {np.dtype(dtype).name} "
                                f"({n * dt.itemsize} bytes)")
    # skip a leading header, if any: the data are the file's last bytes
    flat = np.fromfile(path, dtype=dt, offset=size - n * dt.itemsize)
    return Volume(flat.reshape(shape, order="F"), None, str(path), "raw",
                  {"spacing_problem": "a raw file has no header"})


def _is_dicom(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(132)
    except OSError:
        return False
    return len(head) == 132 and head[128:132] == b"DICM"


def dicom_series(folder) -> dict:
    """The DICOM image files under ``folder`` (recursively), grouped by ``SeriesInstanceUID``:
    ``{uid: [paths]}`` (files that are not DICOM images are skipped)."""
    import pydicom   # here: only DICOM series need pydicom (0.3 s to import)

    groups: dict = {}
    for f in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        try:
            ds = pydicom.dcmread(str(f), stop_before_pixels=True, force=False)
        except Exception:  # noqa: BLE001 - not a DICOM file: skip it
            continue
        if "PixelData" in ds or getattr(ds, "Rows", None):
            groups.setdefault(str(getattr(ds, "SeriesInstanceUID", "")), []).append(f)
    return groups


def _read_dicom_series(folder: Path) -> Volume:
    groups = dicom_series(folder)
    if not groups:
        raise VolumeError(folder, "a folder without DICOM image files (not a volume)")
    if len(groups) > 1:
        series = sorted(groups)
        raise VolumeError(folder, f"{len(series)} DICOM series in one folder "
                                  f"({', '.join(series[:3])}{', ...' if len(series) > 3 else ''}): "
                                  "give a folder that holds one series")
    return read_dicom_files(next(iter(groups.values())), folder)


def read_dicom_files(files, source) -> Volume:
    """One DICOM series from its files (any order), rescaled to Hounsfield units."""
    import pydicom   # here: only DICOM series need pydicom (0.3 s to import)

    slices = [pydicom.dcmread(str(f)) for f in files]
    slices = [s for s in slices if "PixelData" in s]
    if not slices:
        raise VolumeError(source, "no DICOM image files (not a volume)")
    folder = source
    if len(slices) < 2:
        raise VolumeError(folder, "a single DICOM slice is not a volume")
    shapes = {(int(s.Rows), int(s.Columns)) for s in slices}
    if len(shapes) > 1:
        raise VolumeError(folder, f"slices of different sizes {sorted(shapes)}: not one series")
    orient = np.asarray(getattr(slices[0], "ImageOrientationPatient", [1, 0, 0, 0, 1, 0]), float)
    normal = np.cross(orient[:3], orient[3:])
    if all(hasattr(s, "ImagePositionPatient") for s in slices):
        pos = np.array([float(np.dot(normal, np.asarray(s.ImagePositionPatient, float))) for s in slices])
    else:
        pos = np.array([float(getattr(s, "InstanceNumber", i)) for i, s in enumerate(slices)])
    order = np.argsort(pos, kind="stable")
    slices = [slices[i] for i in order]
    pos = pos[order]
    gaps = np.diff(pos)
    if np.any(np.abs(gaps) < 1e-6):
        raise VolumeError(folder, "several slices at the same position: more than one series?")
    dz = float(np.median(gaps)) if all(hasattr(s, "ImagePositionPatient") for s in slices) \
        else float(getattr(slices[0], "SliceThickness", 0) or 0)
    ps = [float(x) for x in getattr(slices[0], "PixelSpacing", [0, 0])]
    spacing = (ps[1], ps[0], abs(dz))
    ok = all(np.isfinite(x) and x > 0 for x in spacing)
    planes = []
    for s in slices:
        a = s.pixel_array.astype(np.float32)
        slope = float(getattr(s, "RescaleSlope", 1) or 1)
        icpt = float(getattr(s, "RescaleIntercept", 0) or 0)
        planes.append(a * slope + icpt)
    data = np.stack(planes, axis=-1).transpose(1, 0, 2)   # (rows=y, cols=x, z) -> (x, y, z)
    # PixelSpacing is (row spacing = along y, column spacing = along x)
    meta = {"slices": len(slices), "modality": str(getattr(slices[0], "Modality", "")),
            "series_uid": str(getattr(slices[0], "SeriesInstanceUID", ""))}
    if not ok:
        meta["spacing_problem"] = (f"the series' PixelSpacing and slice positions give the voxel "
                                   f"size {' '.join(f'{x:g}' for x in spacing)}, not 3 positive numbers")
    return Volume(data, spacing if ok else None, str(folder), "dicom", meta, units="HU")


