"""Derive the sample cohort's compact head basis from the ICT FaceKit morphable model.

The package ships ``hwks_lab/cohorts/data/ict_head_basis.npz`` (written by this script) so
that ``hwks-lab samples`` needs nothing from outside. Redo the derivation with::

    python -m hwks_lab.cohorts.samples_derive PATH/TO/ict_head_model.npz

where the input is the compact form of the ICT FaceKit model (``vertices`` (11248, 3) in cm,
``faces``, ``identity_deltas`` (50, 11248, 3), ``expression_deltas`` (8, 11248, 3) with
``expression_names``, ``landmarks`` (68 vertex indices), ``face_vertex_count``: the first
vertices are the face, the rest head and neck). What it does:

1. cm -> mm; the face region (triangles among the first ``face_vertex_count`` vertices) and
   the rest of the head (every other triangle) are decimated *separately* by open3d's
   quadric decimation with boundaries kept (the face keeps its outline, eyes and mouth);
2. every decimated vertex is projected onto the full-resolution mean surface, and the mean,
   the first :data:`N_IDENTITY` identity modes and every expression blendshape are
   interpolated there with the same barycentric weights (a linear basis on the new mesh);
3. the 68 landmarks become the nearest decimated face vertices;
4. modes are stored as float16 (an error of about 0.01 mm at most); the cohort computes
   with them deterministically and rounds its coordinates to 1e-4 mm.

ICT FaceKit: MIT licence, "Copyright (c) 2020 USC Institute for Creative Technologies"
(the licence text is ``hwks_lab/cohorts/data/LICENSE-ICT-FaceKit.txt``).
"""

from __future__ import annotations

import argparse
import io
import os
from pathlib import Path

import numpy as np

from .._atomic import write_bytes
from .samples_remesh import barycentric_operator, decimate

N_IDENTITY = 12
FACE_VERTICES = 3000        # the default cohort's face resolution
BACK_VERTICES = 900         # the rest of the head (points for the skull's vault)
ATTRIBUTION = "Copyright (c) 2020 USC Institute for Creative Technologies"
BASIS = Path(__file__).with_name("data") / "ict_head_basis.npz"


def _region(v, f, keep_vertex):
    """Triangles of ``f`` whose vertices all satisfy ``keep_vertex``, reindexed."""
    ff = f[keep_vertex[f].all(axis=1)]
    used = np.unique(ff)
    new = np.full(len(v), -1, dtype=np.int64)
    new[used] = np.arange(len(used))
    return used, new[ff]


def _project(part_v, part_f, identity, expressions, target):
    dv, df = decimate(part_v, part_f, target)
    W = barycentric_operator(part_v, part_f, dv)
    mean = W @ part_v
    ident = np.stack([W @ d for d in identity])
    expr = np.stack([W @ d for d in expressions])
    return mean, df, ident, expr


def derive(model_path, out=BASIS, *, n_identity: int = N_IDENTITY,
           face_vertices: int = FACE_VERTICES, back_vertices: int = BACK_VERTICES) -> dict:
    """Write the compact basis to ``out``; returns a summary (vertex counts, size)."""
    z = np.load(model_path)
    v = z["vertices"].astype(np.float64) * 10.0                      # cm -> mm
    f = z["faces"].astype(np.int64)
    ident = z["identity_deltas"][:n_identity].astype(np.float64) * 10.0
    expr = z["expression_deltas"].astype(np.float64) * 10.0
    nf = int(z["face_vertex_count"])
    in_face = np.arange(len(v)) < nf
    parts = {}
    for name, keep, target in (("face", in_face, face_vertices),
                               ("back", ~in_face, back_vertices)):
        if name == "back":  # every triangle with a head/neck vertex
            tri = f[~in_face[f].all(axis=1)]
            used = np.unique(tri)
            new = np.full(len(v), -1, dtype=np.int64)
            new[used] = np.arange(len(used))
            pf = new[tri]
        else:
            used, pf = _region(v, f, keep)
        parts[name] = _project(v[used], pf, ident[:, used], expr[:, used], target)
    face_mean = parts["face"][0]
    lm_pos = v[z["landmarks"]]
    landmarks = np.argmin(((lm_pos[:, None, :] - face_mean[None]) ** 2).sum(-1), axis=1)
    arrays = {"attribution": np.array(ATTRIBUTION),
              "source": np.array("ICT FaceKit morphable model (USC ICT Vision and Graphics Lab), "
                                 "MIT licence; mean head, first identity modes and expression "
                                 "blendshapes, decimated"),
              "expression_names": np.asarray(z["expression_names"]),
              "face_landmarks": landmarks.astype(np.int32)}
    for name, (mean, df, idm, exm) in parts.items():
        arrays[f"{name}_mean"] = mean.astype(np.float32)
        arrays[f"{name}_faces"] = df.astype(np.int32)
        arrays[f"{name}_identity"] = idm.astype(np.float16)
        arrays[f"{name}_expression"] = exm.astype(np.float16)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_bytes(Path(out), buf.getvalue())
    return {"out": str(out), "bytes": len(buf.getvalue()),
            "face_vertices": len(parts["face"][0]), "back_vertices": len(parts["back"][0]),
            "identity_modes": n_identity}


def _default_model() -> Path:
    root = Path(os.environ.get("HWKS_LAB_REAL_DATA", "../shared/data"))
    return root / "faces" / "ict-model" / "ict_head_model.npz"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", nargs="?", default=str(_default_model()),
                   help="the ICT FaceKit model as ict_head_model.npz")
    p.add_argument("--out", default=str(BASIS), help="basis file to write")
    p.add_argument("--identity-modes", type=int, default=N_IDENTITY)
    a = p.parse_args(argv)
    if not Path(a.model).is_file():
        p.error(f"{a.model}: no such file (give the path of ict_head_model.npz)")
    print(derive(a.model, a.out, n_identity=a.identity_modes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
