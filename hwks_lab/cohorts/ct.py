"""A folder of CT scans to a study: skull and face for every volume, in parallel and
resumable, a manifest for ``hwks-lab study``, a JSON report and an HTML page of pictures.

Layout of the output folder ``DIR``::

    DIR/manifest.csv                    subject, skull, face, frame (shared), units
                                        (paths relative to DIR)
    DIR/ct_report.json                  options, and per volume its source, status, report
    DIR/ct_report.html                  one row per volume with a picture of its surfaces
    DIR/subjects/NAME/{skull,face}.ply, ct_report.json, surfaces.png

A volume is one entry of the folder: a ``.nrrd`` / ``.nhdr`` / ``.mhd`` file (the subject is
its name without the suffix), or a subfolder holding one such file or one DICOM series (the
subject is the subfolder's name; a subfolder with several series gives one subject per
series, ``NAME-s<series number>``). A volume whose ``subjects/NAME/ct_report.json`` was
written with the same options and the same input files is not extracted again.
"""

from __future__ import annotations

import hashlib
import html
import json
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .. import _json as strict_json
from .._atomic import atomic_path, write_text
from ..geometry import view_frame
from ..manifest import write_manifest
from ..mesh import load_mesh
from ..mesh.ct.anatomy import OUTPUT_FRAME
from ..mesh.ct.extract import CtOptions, ct_to_meshes
from ..mesh.ct.volume import VolumeError, dicom_series, read_dicom_files
from ..outdir import LOCK, lock_folder, releasing
from ..render import CMAP, render_grid

VOLUME_SUFFIXES = (".nrrd", ".nhdr", ".mhd")
MARKER = "ct_report.json"
#: what ct-cohort writes in ``subjects/NAME`` (the report last)
SUBJECT_FILES = ("skull.ply", "face.ply", "surfaces.png", MARKER)
#: peak resident memory (bytes) one worker is budgeted for one volume: 0.83 GB was measured
#: for a 512 x 512 x 300 scan (benchmarks/bench_ct_clinical.py, the benchmark's own
#: resampling included), with room for a 400-slice scan
VOLUME_PEAK_BYTES = int(1.5 * 2 ** 30)


def choose_jobs(n_volumes: int, cores: int | None = None,
                available_bytes: int | None = None) -> int:
    """Volumes to extract at once: at most one per core, one per :data:`VOLUME_PEAK_BYTES`
    of available memory (``MemAvailable`` of ``/proc/meminfo``; cores alone where it cannot
    be read) and one per volume; at least 1. ``None``: this machine's."""
    import os

    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if available_bytes is None:
        available_bytes = available_memory()
    by_memory = available_bytes // VOLUME_PEAK_BYTES if available_bytes is not None else cores
    return int(max(1, min(cores or 1, by_memory, n_volumes)))


def available_memory() -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` in bytes, or None where it cannot be read."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def find_volumes(folder) -> list[dict]:
    """The volumes of ``folder``: ``[{"subject", "path", "files"}]`` (``files``: the DICOM
    files of a series, else None), sorted by subject."""
    folder = Path(folder)
    if not folder.is_dir():
        raise VolumeError(folder, "no such folder" if not folder.exists() else "not a folder")
    found = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):
            continue
        if entry.is_file() and entry.suffix.lower() in VOLUME_SUFFIXES:
            found.append({"subject": entry.stem, "path": entry, "files": None})
        elif entry.is_dir():
            heads = sorted(p for p in entry.iterdir() if p.suffix.lower() in VOLUME_SUFFIXES)
            if heads:
                for h in heads:
                    name = entry.name if len(heads) == 1 else f"{entry.name}-{h.stem}"
                    found.append({"subject": name, "path": h, "files": None})
                continue
            series = dicom_series(entry)
            for n, (uid, files) in enumerate(sorted(series.items())):
                name = entry.name if len(series) == 1 else f"{entry.name}-s{_series_number(files[0], n)}"
                found.append({"subject": name, "path": entry, "files": files, "series_uid": uid})
    names = [v["subject"] for v in found]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise VolumeError(folder, f"several volumes named {', '.join(dup)}: rename them")
    return sorted(found, key=lambda v: v["subject"])


def _series_number(path, default: int) -> str:
    import pydicom   # here: only DICOM series need pydicom (0.3 s to import)

    ds = pydicom.dcmread(str(path), stop_before_pixels=True)
    return str(getattr(ds, "SeriesNumber", default + 1))


def _key(vol: dict, opts: CtOptions) -> str:
    """What a subject's result depends on: the options and the input files (name, size, time)."""
    p = Path(vol["path"])
    files = vol["files"] or ([p] + sorted(q for q in p.parent.iterdir() if q.is_file()
                                         and q.name.startswith(p.stem + ".") and q != p))
    h = hashlib.sha256(json.dumps(asdict(opts), sort_keys=True).encode())
    for f in files:
        st = Path(f).stat()
        h.update(f"{Path(f).name}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:20]


def _done(sub_dir: Path, key: str) -> dict | None:
    try:
        rep = json.loads((sub_dir / MARKER).read_text())
    except (OSError, ValueError):
        return None
    ok = rep.get("cohort_key") == key and all((sub_dir / f).exists() for f in
                                               ("skull.ply", "face.ply", "surfaces.png"))
    return rep if ok else None


def _extract_one(vol: dict, sub_dir: str, opts: CtOptions, key: str) -> dict:
    """Worker: one volume to its folder (the report, written last, marks it done)."""
    sub_dir = Path(sub_dir)
    clear_subject(sub_dir)  # an earlier run's result, with other options: redone whole
    source = read_dicom_files(vol["files"], vol["path"]) if vol["files"] else vol["path"]
    rep = ct_to_meshes(source, sub_dir, options=opts)
    surfaces_picture(sub_dir, sub_dir / "surfaces.png", title=vol["subject"])
    rep["cohort_key"] = key
    rep["files"] = sorted(set(rep.get("files", [])) | set(SUBJECT_FILES))
    write_text(sub_dir / MARKER, strict_json.dumps(rep, indent=1) + "\n")
    return rep


def clear_subject(sub_dir: Path) -> None:
    """Remove a subject's outputs where ct-cohort wrote them (its report holds a
    ``cohort_key``): a result of other options or of a volume that now fails is not left
    beside the new report. Files of other names are left alone."""
    try:
        rep = json.loads((sub_dir / MARKER).read_text())
    except (OSError, ValueError):
        return
    if not isinstance(rep, dict) or "cohort_key" not in rep:
        return
    for name in SUBJECT_FILES:
        (sub_dir / name).unlink(missing_ok=True)


def surfaces_picture(folder, png, title: str = "") -> Path:
    """A small picture of a subject's skull and face, from the front and from the left side
    (:func:`hwks_lab.geometry.view_frame` in the CT meshes' patient frame, ``"lps"``)."""
    panels = []
    for name in ("skull", "face"):
        m = load_mesh(Path(folder) / f"{name}.ply", components="all")
        toward, up = view_frame(m.vertices, m.faces, OUTPUT_FRAME)
        for view, d in (("front", toward), ("left", np.cross(up, toward))):
            panels.append((m, m.vertices @ up, f"{name} ({view})", {"toward": d, "up": up}))
    fig = render_grid(panels, ncols=4, panel_size=(2.2, 2.2), suptitle=title or None,
                      colorbar=False, cmap=CMAP)
    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=70)
    return Path(png)


@releasing
def ct_cohort(folder, out, *, options: CtOptions | None = None, jobs: int | None = None,
              progress: bool = True) -> dict:
    """Extract every volume of ``folder`` into ``out`` (see the module's docstring for the
    layout); a volume that fails is reported on one line and the others go on. ``jobs``:
    volumes at once; None: by cores and available memory (:func:`choose_jobs`).

    Returns a summary: ``volumes``, ``done``, ``reused``, ``failed``, and the paths of
    ``manifest``, ``report`` and ``html``.
    """

    opts = options or CtOptions()
    if jobs is not None and (not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 1):
        raise ValueError(f"jobs must be a whole number >= 1 (or None: by cores and memory), "
                         f"got {jobs!r}")
    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(p.name != LOCK for p in out.iterdir())
                                              and not (out / MARKER).exists())):
        raise VolumeError(out, "exists and is not a ct-cohort output folder: give a new or "
                               "empty folder (nothing there is overwritten)")
    lock_folder(out, "ct-cohort")
    volumes = find_volumes(folder)
    if not volumes:
        raise VolumeError(folder, "no CT volumes found (.nrrd, .nhdr, .mhd files, or "
                                  "subfolders with one of them or a DICOM series)")
    out.mkdir(parents=True, exist_ok=True)
    results, todo = {}, []
    for vol in volumes:
        key = _key(vol, opts)
        rep = _done(out / "subjects" / vol["subject"], key)
        if rep is not None:
            results[vol["subject"]] = {"status": "reused", "report": rep}
        else:
            todo.append((vol, key))
    jobs = choose_jobs(len(todo)) if jobs is None else jobs
    bar = tqdm(total=len(todo), desc="CT volumes", unit="volume", disable=not progress)
    # spawned, not forked: a forked child of a process that has run open3d or BLAS threads
    # may crash
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) \
        if jobs > 1 and len(todo) > 1 else None
    try:
        if pool is None:
            runs = ((vol, _call(_extract_one, vol, str(out / "subjects" / vol["subject"]), opts, key))
                    for vol, key in todo)
        else:
            futs = {pool.submit(_call, _extract_one, vol, str(out / "subjects" / vol["subject"]),
                                opts, key): vol for vol, key in todo}
            runs = ((futs[f], _result(f)) for f in as_completed(futs))
        for vol, (rep, err) in runs:
            if err is None:
                results[vol["subject"]] = {"status": "done", "report": rep}
            else:
                results[vol["subject"]] = {"status": "failed", "error": err}
                clear_subject(out / "subjects" / vol["subject"])
                bar.write(f"{vol['subject']}: failed: {err}", file=sys.stderr)
            bar.update(1)
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown()
    return _write_outputs(out, folder, volumes, results, opts, write_text, write_manifest)


def _call(fn, *args):
    try:
        return fn(*args), None
    except Exception as exc:  # noqa: BLE001 - one volume's failure must not stop the others
        return None, _message(exc)


def _result(fut):
    """A worker's ``(report, error)``; the error of a worker that died (memory, a crash)."""
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001
        return None, _message(exc)


def _message(exc: Exception) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return text if isinstance(exc, (VolumeError, ValueError)) else f"{type(exc).__name__}: {text}"


def _write_outputs(out, folder, volumes, results, opts, write_text, write_manifest) -> dict:
    rows, entries = [], []
    for vol in volumes:
        name = vol["subject"]
        r = results[name]
        entry = {"subject": name, "source": str(vol["path"]), "status": r["status"]}
        if "error" in r:
            entry["error"] = r["error"]
        else:
            rep = r["report"]
            rows.append({"subject": name, "skull": f"subjects/{name}/skull.ply",
                         "face": f"subjects/{name}/face.ply",
                         "frame": "shared", "units": "mm"})  # one scan: one frame (voxel spacing in mm)
            entry.update({
                "units": rep["units"], "thresholds": rep["thresholds"],
                "threshold_check": rep["threshold_check"],
                "skull": {k: rep["skull"][k] for k in ("vertices", "components", "area")},
                "face": {k: rep["face"][k] for k in ("vertices", "components", "area")},
                "skull_base": rep["skull_parts"]["skull_base"],
                "removed_bone_mm3": rep["skull_parts"]["removed_volume_mm3"],
                "removed": [f"{p['reason']} {p['volume_mm3'] / 1000:.3g} cm^3"
                            for p in rep["skull_parts"]["removed"]]})
        entries.append(entry)
    if rows:
        write_manifest(out / "manifest.csv", rows)
    else:  # an earlier run's manifest would list meshes this run did not make
        (out / "manifest.csv").unlink(missing_ok=True)
    report = {"folder": str(folder), "options": asdict(opts), "subjects": entries}
    write_text(out / MARKER, strict_json.dumps(report, indent=1) + "\n")
    write_text(out / "ct_report.html", _html(report))
    counts = {s: sum(e["status"] == s for e in entries) for s in ("done", "reused", "failed")}
    return {"volumes": len(volumes), "done": counts["done"] + counts["reused"],
            "reused": counts["reused"], "failed": counts["failed"],
            "manifest": str(out / "manifest.csv") if rows else None,
            "report": str(out / MARKER), "html": str(out / "ct_report.html")}


def _html(report: dict) -> str:
    e = html.escape
    lines = ["<!doctype html><meta charset='utf-8'><title>CT cohort</title>",
             "<style>body{font-family:sans-serif}td{vertical-align:top;padding:4px 8px}"
             ".failed{color:#b00}</style>",
             f"<h1>CT cohort: {e(report['folder'])}</h1>",
             f"<p>{len(report['subjects'])} volumes; options: {e(json.dumps(report['options']))}</p>",
             "<table><tr><th>subject</th><th>surfaces</th><th>extraction</th></tr>"]
    for s in report["subjects"]:
        name = e(s["subject"])
        if s["status"] == "failed":
            lines.append(f"<tr><td>{name}</td><td></td><td class='failed'>failed: "
                         f"{e(s['error'])}</td></tr>")
            continue
        check = s["threshold_check"]
        warn = "" if check["ok"] else (f"<br><b>thresholds look wrong</b>: "
                                       f"{e('; '.join(check['problems']))} (suggested bone "
                                       f"{check['suggested']['bone_iso']}, skin "
                                       f"{check['suggested']['skin_iso']})")
        lines.append(
            f"<tr><td>{name}<br><small>{e(s['source'])}</small></td>"
            f"<td><img src='subjects/{name}/surfaces.png' height='160'></td>"
            f"<td>thresholds bone {s['thresholds']['bone']:g}, skin {s['thresholds']['skin']:g} "
            f"({e(s['units'])})<br>skull {s['skull']['vertices']} vertices, "
            f"{s['skull']['components']} components; face {s['face']['vertices']} vertices, "
            f"{s['face']['components']} component(s)<br>bone removed: "
            f"{e(', '.join(s['removed']) or 'none')}{warn}</td></tr>")
    lines.append("</table>")
    return "\n".join(lines) + "\n"
