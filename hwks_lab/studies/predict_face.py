"""A new skull's face from a template study's model: ``hwks-lab predict`` and :func:`predict_face`.

The skull is read, its spectrum solved and mapped onto the study's skull template
(``DIR/template_skull.ply``) with the study's own options (``study.json`` ``params``: the mesh
and spectrum options, the template correspondence), its matched vertices rigidly aligned
onto the template as the study aligned its subjects, and the map flagged as suspect by the
study's rule (:func:`hwks_lab.correspondence.template.suspect_maps`: a residual more than
:data:`~hwks_lab.correspondence.template.SUSPECT_FACTOR` times the study's median,
``params.template.skull.map_residual_median``). The model fitted on the whole cohort
(``DIR/prediction/model.npz``, :mod:`hwks_lab.studies.prediction`) gives the face on the face
template's vertices. In the skull's frame (``frame: "skull"``) the face is moved back with
the skull, into the new skull's own coordinates (it sits on that skull); in the aligned face
space (``frame: "face"``) it stays in the face template's frame.

Outputs of :func:`write_predictions` (each file atomic; ``predict.json`` last)::

    DIR/<name>_face.ply      the predicted face (the face template's triangles)
    DIR/<name>_face_sd.npy   (v,) per-vertex uncertainty: the RMS cross-validated error
    DIR/predict.json         per skull: skull, face file, frame, map residual, suspect
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from .._atomic import write_bytes, write_text
from .._json import dumps
from ..errors import HwksError
from ..mesh.options import MeshOptions
from ..spectral.options import SpectrumOptions
from .prediction import MODEL
from .tasks import StudyOptions


def _study(study_dir: Path) -> tuple[dict, dict]:
    marker, model = study_dir / "study.json", study_dir / MODEL
    if not marker.is_file():
        raise HwksError(f"{study_dir}: not a study folder (no study.json)")
    if not model.is_file():
        raise HwksError(f"{study_dir}: the study has no face model ({MODEL}); it needs a "
                        "template study of skulls and faces with at least 6 subjects "
                        "(hwks-lab study --correspondence template)")
    params = json.loads(marker.read_text()).get("params", {})
    with np.load(model) as z:
        arrays = {k: z[k] for k in z.files}
    return params, arrays


def _options(params: dict):
    """The study's mesh and spectrum option groups, from ``study.json``'s ``mesh_options``."""
    mo = params.get("mesh_options") or {}
    mesh = MeshOptions(**{n: mo[n] for n in ("cleanup", "components", "normalize_area")
                          if mo.get(n) is not None})
    spectrum = SpectrumOptions(**{n: mo[n] for n in ("k", "laplacian", "mass")
                                  if mo.get(n) is not None})
    return StudyOptions(mesh, spectrum, threads=1)


def _correspondence(params: dict):
    from .tasks import resolve_correspondence
    from .template_maps import TEMPLATE_CORRESPONDENCE

    corr = resolve_correspondence(TEMPLATE_CORRESPONDENCE)
    said = ((params.get("template") or {}).get("skull") or {}).get("correspondence")
    if said is not None and said != repr(corr):
        raise HwksError(f"the study mapped its skulls with {said}, which predict cannot "
                        f"rebuild (it maps with {corr!r})")
    return corr


class FacePredictor:
    """A study's skull template, its options and its face model, read once for many skulls."""

    def __init__(self, study_dir, cache="default"):
        self.dir = Path(study_dir)
        self.params, self.model = _study(self.dir)
        self.options = _options(self.params)
        self.correspondence = _correspondence(self.params)
        self.cache = cache
        self.template = self.options.mesh.load(str(self.dir / "template_skull.ply"))
        if 3 * self.template.n_vertices != len(self.model["x_mean"]):
            raise HwksError(f"{self.dir}: template_skull.ply has {self.template.n_vertices} "
                            f"vertices, the model {len(self.model['x_mean']) // 3}")
        self.template_spectrum = self.options.spectrum.compute(self.template, cache, threads=1)
        self.median = float(((self.params.get("template") or {}).get("skull") or {})
                            .get("map_residual_median") or 0.0)
        self.frame = str(self.model["frame"])

    def __call__(self, skull) -> dict:
        """``face`` (v, 3), ``face_sd`` (v,), ``frame``, ``map_residual``, ``ratio``, ``suspect``
        (and ``motion``, the skull's (4, 4) rigid motion onto the template)."""
        from ..correspondence.template import (SUSPECT_FACTOR, aligned_positions,
                                               map_residual, map_to_template, template_motion)

        mesh = self.options.mesh.load(skull)
        spectrum = self.options.spectrum.compute(mesh, self.cache, threads=1)
        tmap = map_to_template(mesh, spectrum, self.template, self.template_spectrum,
                               self.correspondence, self.cache)
        positions = aligned_positions(mesh, self.template, tmap)
        motion = template_motion(mesh, self.template, tmap)
        m = self.model
        face = (m["y_mean"] + ((positions.ravel() - m["x_mean"]) @ m["A"]) @ m["B"].T)
        face = face.reshape(-1, 3)
        if self.frame == "skull":  # back with the skull into its own coordinates
            inv = np.linalg.inv(motion)
            face = face @ inv[:3, :3].T + inv[:3, 3]
        residual = map_residual(positions, self.template)
        ratio = residual / self.median if self.median > 0 else float("nan")
        return {"face": face, "face_sd": m["face_sd"], "frame": self.frame,
                "units": str(m["units"]), "map_residual": float(residual),
                "ratio": float(ratio), "suspect": bool(ratio > SUSPECT_FACTOR), "motion": motion}


def predict_face(study_dir, skull, cache="default") -> dict:
    """The face a template study's model predicts for ``skull`` (a path or a Mesh).

    Returns a dict: ``face`` (v, 3) on the face template's vertices (its triangles:
    ``DIR/template_face.ply``), ``face_sd`` (v,), ``frame`` ("skull": in the skull's own
    coordinates; "face": in the aligned face space), ``units``, ``map_residual``, ``ratio``
    (to the study's median map residual) and ``suspect`` (the study's rule).
    """
    return FacePredictor(study_dir, cache)(skull)


def _name(skull) -> str:
    return Path(str(skull)).stem if not hasattr(skull, "vertices") else (skull.name or "skull")


NAMES = r"[^/]+_face\.ply|[^/]+_face_sd\.npy|predict\.json"


def write_predictions(study_dir, skulls, out, cache="default", progress=True,
                      force: bool = False) -> dict:
    """Predict every skull's face and write the module's outputs into ``out`` (a folder
    that holds only an earlier ``hwks-lab predict`` run's files, or ``force`` to write
    beside others; nothing it did not write is replaced)."""
    from tqdm.auto import tqdm

    from ..mesh import load_mesh
    from ..mesh.io import write_ply
    from ..outdir import owned_files, prepare_out, run_record

    names = [_name(s) for s in skulls]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise HwksError(f"skulls: two files would write {twice[0]}_face.ply; rename one")
    predictor = FacePredictor(study_dir, cache)
    out = prepare_out(out, "predict", "predict.json", NAMES, force=force)
    earlier = (owned_files(out, "predict", "predict.json") or (set(), False))[0]
    faces = load_mesh(Path(study_dir) / "template_face.ply", cleanup=False).faces
    out.mkdir(parents=True, exist_ok=True)  # first a pending record: a killed run can rerun
    write_text(out / "predict.json", dumps(run_record("predict", ["predict.json"], pending=True)))
    entries = []
    for skull, name in tqdm(list(zip(skulls, names)), desc="predict", disable=not progress):
        r = predictor(skull)
        write_ply(out / f"{name}_face.ply", r["face"], faces)
        buf = io.BytesIO()
        np.save(buf, r["face_sd"])
        write_bytes(out / f"{name}_face_sd.npy", buf.getvalue())
        entries.append({"skull": str(skull), "face": f"{name}_face.ply",
                        "face_sd": f"{name}_face_sd.npy", "frame": r["frame"],
                        "units": r["units"], "map_residual": r["map_residual"],
                        "ratio_to_study_median": r["ratio"], "suspect": r["suspect"]})
    files = [f for e in entries for f in (e["face"], e["face_sd"])] + ["predict.json"]
    files += [f for f in earlier if (out / f).is_file()]  # an earlier run's faces stay ours
    doc = {**run_record("predict", files), "study": str(study_dir), "predictions": entries}
    write_text(out / "predict.json", dumps(doc, indent=1) + "\n")
    return doc
