"""Whole template studies against ground truth: the cohort step (issue 28) against pairwise ZoomOut.

    python benchmarks/bench_cohort_maps.py [--samples 24] [--coupling jaw] [--seed 0] [--ict 20] [--k 100]
        [--methods pairwise none repair consistent repair+zoomout ...] [--repeat 1]
        [--json FILE]

Cohorts that share one topology per modality, so the truth of every map is known: a sample
cohort (``hwks-lab samples --subjects N --coupling C``, skulls and faces) and the first N ICT
faces of the real data folder (``../shared/data`` or ``$HWKS_LAB_REAL_DATA``; faces only).
Every mesh is written again renumbered (a seeded permutation per file, no motion), so that
no code can see the shared numbering.

Studies, each in a fresh process with an empty cache, serial, ``k`` eigenpairs, HWKS, the
paper's distance over each pair's maps:

- ``truth``: ``--correspondence identity`` on the meshes as generated (the true maps);
- ``pairwise``: pairwise ZoomOut on the renumbered meshes (the paper's method);
- ``none``, ``repair``, ``consistent``: template studies (auto template) with
  ``--cohort-maps`` none (each subject's own map), repair (the default) and consistent;
  ``MODE+PAIRS``: the same with ``--pair-maps PAIRS``, e.g. ``none+zoomout`` or
  ``repair+face=zoomout`` (each pair map a ZoomOut run from the composed map).

Per method and modality: Spearman rho and mean abs(dD) of its matrix against the truth's
over the off-diagonal pairs of distinct files (``D = 1 / S - 1``); for template studies the
subject maps' error against the truth (mean over the template's vertices of the distance on
the subject between the matched and the true vertex; mesh units, mm for the samples) and how
many exceed 5 mm; what the cohort step repaired and left suspect; wall and CPU seconds of
the whole study, and CPU relative to ``none`` (today's template study).

``--repeat R`` runs the methods in turn R times (none, consistent, none, consistent, ...),
so that a shared machine whose speed drifts slows each method alike: the table gives the
median wall and CPU seconds, and the median of the R paired ratios to ``none``. The studies
are deterministic; a repeat whose matrices differ from the first run's is an error.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from bench_template_distance import _cpu, _same_file  # noqa: E402  (their one home)

METHODS = ("pairwise", "none", "repair", "consistent")


def _method(text: str) -> str:
    """A ``--methods`` entry, checked before any study runs."""
    from hwks_lab.correspondence.options import MapOptions

    if text in METHODS or text == "truth":
        return text
    mode, _, pairs = text.partition("+")
    try:
        MapOptions(correspondence="template", cohort=mode, pair_maps=pairs or None)
    except Exception as exc:
        raise argparse.ArgumentTypeError(f"{text}: {exc}") from None
    return text


def make_cohort(root: Path, cohort: str, n: int, coupling: str | None, seed: int = 0) -> None:
    """``root/original/manifest.csv`` (as generated) and ``root/renumbered/manifest.csv``,
    with ``root/truth.json``: per renumbered file, the new number of each original vertex."""
    from hwks_lab.correspondence.groundtruth import rigid_permuted
    from hwks_lab.manifest import read_manifest, write_manifest
    from hwks_lab.mesh import load_mesh
    from hwks_lab.mesh.io import write_mesh

    orig = root / "original"
    if cohort == "samples":
        from hwks_lab.cohorts.samples import write_samples

        kw = {"coupling": coupling} if coupling else {}
        write_samples(orig, subjects=n, seed=seed, **kw)
        manifest = read_manifest(orig / "manifest.csv")
    else:
        data = Path(os.environ.get("HWKS_LAB_REAL_DATA", HERE.parent.parent / "shared" / "data"))
        files = sorted((data / "faces" / "ict").glob("ict_id*_*.ply"))[:n]
        if len(files) < n:
            raise SystemExit(f"{data}/faces/ict: {len(files)} ICT faces, asked for {n}")
        orig.mkdir(parents=True)
        rows = [{"subject": f.stem.split("_")[1], "face": str(f),
                 "expression": f.stem.split("_")[2]} for f in files]
        manifest = read_manifest(write_manifest(orig / "manifest.csv", rows))
    new = root / "renumbered"
    truth, rows, done = {}, [], {}
    for i in range(len(manifest)):
        row = {"subject": manifest.subjects[i]}
        if manifest.expressions and manifest.expressions[i]:
            row["expression"] = manifest.expressions[i]
        for m in manifest.modalities:
            src = Path(manifest.meshes[m][i])
            if src not in done:
                mesh = load_mesh(src)
                moved, new_of_old = rigid_permuted(mesh, np.arange(mesh.n_vertices),
                                                   seed=1000 + len(done))
                dst = new / m / src.name
                dst.parent.mkdir(parents=True, exist_ok=True)
                write_mesh(dst, moved.vertices, moved.faces)
                truth[str(dst)] = new_of_old.tolist()
                done[src] = dst
            row[m] = str(done[src])
        for col in ("frame", "units"):
            if col in (manifest.extra or {}):
                row[col] = manifest.extra[col][i]
        rows.append(row)
    write_manifest(new / "manifest.csv", rows)
    (root / "truth.json").write_text(json.dumps(truth))


def run_one(root: Path, method: str, k: int) -> dict:
    """One study in this process (called in a fresh process by :func:`measure`)."""
    from hwks_lab.studies.options import options_from_keywords
    from hwks_lab.studies.runner import run_study

    folder = "original" if method == "truth" else "renumbered"
    kw = {"truth": {"correspondence": "identity"}, "pairwise": {"correspondence": "zoomout"}}
    mode, _, pairs = method.partition("+")
    kw = kw.get(method, {"correspondence": "template", "cohort": mode,
                         **({"pair_maps": pairs} if pairs else {})})
    with tempfile.TemporaryDirectory() as tmp:
        t0, cpu0 = time.perf_counter(), _cpu()
        res = run_study(root / folder / "manifest.csv", None, **options_from_keywords(
            k=k, scheduler="serial", progress=False, permutations=99, resamples=99,
            cache=Path(tmp) / "cache", **kw))
        wall, cpu = time.perf_counter() - t0, _cpu() - cpu0
    out = {"method": method, "wall": wall, "cpu": cpu,
           "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "labels": list(res.manifest.labels),
           "matrices": {m: S.to_numpy().tolist() for m, S in res.matrices.items()},
           "same_file": {m: _same_file(res.manifest, m) for m in res.matrices}}
    if res.templates:
        out["map_errors"] = {m: map_errors(res, m, root) for m in res.templates}
        out["cohort"] = {m: {key: res.params["template"][m].get("cohort_maps", {}).get(key)
                             for key in ("repaired", "still_suspect", "suspect_before",
                                         "kept", "poorly_fitted", "seconds")}
                         for m in res.templates}
        out["flagged_rows"] = {m: _flagged_rows(res, m) for m in res.templates}
    return out


def _flagged_rows(res, m: str) -> list[bool]:
    """Per row: whether the cohort step flagged its file's map (still suspect or poorly
    fitted; ``study.json`` names a file by its first row)."""
    c = res.params["template"][m].get("cohort_maps", {})
    bad = set(c.get("still_suspect") or ()) | set(c.get("poorly_fitted") or ())
    files = {str(x["file"]) for x in c.get("subjects", ()) if x["row"] in bad}
    return [str(p) in files for p in res.manifest.meshes[m]]


def map_errors(res, m: str, root: Path) -> list[float]:
    """Per row: the mean distance, over the template's vertices, between the subject vertex
    the study matched and the true one (rigid motions keep distances, so the aligned
    positions give it with the row's motion)."""
    from hwks_lab.mesh import load_mesh

    truth = json.loads((root / "truth.json").read_text())
    t_file = res.params["template"][m]["file"]
    old_of_t = np.argsort(np.asarray(truth[t_file]))     # template vertex -> original vertex
    errs = []
    for i, path in enumerate(res.manifest.meshes[m]):
        v = load_mesh(path).vertices
        true_ts = np.asarray(truth[str(path)])[old_of_t]
        motion = res.templates[m]["motions"][i]
        true_pos = v[true_ts] @ motion[:3, :3].T + motion[:3, 3]
        errs.append(float(np.linalg.norm(res.templates[m]["positions"][i] - true_pos,
                                         axis=1).mean()))
    return errs


def measure(root: Path, method: str, k: int) -> dict:
    cmd = [sys.executable, __file__, "--one", str(root), method, "--k", str(k)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"{method} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def agreement(a: dict, truth: dict, m: str) -> tuple[float, float]:
    """Spearman rho and mean abs(dD) over the off-diagonal pairs of distinct files."""
    from scipy.stats import spearmanr

    order = [truth["labels"].index(x) for x in a["labels"]]
    Sa = np.asarray(a["matrices"][m])
    St = np.asarray(truth["matrices"][m])[np.ix_(order, order)]
    keep = ~np.asarray(a["same_file"][m]) & np.triu(np.ones(Sa.shape, bool), 1)
    Da, Dt = 1 / Sa[keep] - 1, 1 / St[keep] - 1
    return float(spearmanr(Da, Dt).statistic), float(np.mean(np.abs(Da - Dt)))


def table(cohort: str, runs: dict) -> list[str]:
    lines = [f"\n{cohort}\n", "| method | modality | rho vs truth | mean abs(dD) vs truth | "
             "map error mean | max | over 5 | over 5 flagged | repaired | still suspect | "
             "poorly fitted | own kept | wall (s) | CPU (s) | CPU / none |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    base = runs.get("none", {}).get("cpus")
    for method, r in runs.items():
        if method == "truth":
            continue
        for m in r["matrices"]:
            rho, dd = agreement(r, runs["truth"], m)
            e = np.asarray(r.get("map_errors", {}).get(m, []))
            c = r.get("cohort", {}).get(m) or {}
            cell = (lambda x: "-" if x is None else ", ".join(x) or "none")  # noqa: E731
            flagged = r.get("flagged_rows", {}).get(m, [False] * len(e))
            lines.append(
                f"| {method} | {m} | {rho:.4f} | {dd:.4f} | "
                + (f"{e.mean():.3f} | {e.max():.3f} | {(e > 5).sum()} | "
                   f"{sum(f for f, err in zip(flagged, e) if err > 5)} | " if len(e) else
                   "- | - | - | - | ")
                + f"{cell(c.get('repaired'))} | {cell(c.get('still_suspect'))} | "
                + f"{cell(c.get('poorly_fitted'))} | "
                + ("-" if c.get("kept") is None else str(len(c["kept"]))) + " | "
                f"{np.median(r['walls']):.1f} | {np.median(r['cpus']):.1f} | "
                + (f"{np.median(np.divide(r['cpus'], base)):.2f} |" if base else "- |"))
    return lines


def measure_repeated(root: Path, methods, k: int, repeat: int, cohort: str, save) -> dict:
    """Every method's first run, with ``walls`` and ``cpus`` of all ``repeat`` rounds."""
    runs = {"truth": measure(root, "truth", k)}
    for rep in range(repeat):
        for method in methods:
            r = measure(root, method, k)
            if rep == 0:
                runs[method] = {**r, "walls": [], "cpus": []}
            elif r["matrices"] != runs[method]["matrices"]:
                raise RuntimeError(f"{cohort} {method}: repeat {rep + 1} gave other matrices")
            runs[method]["walls"].append(r["wall"])
            runs[method]["cpus"].append(r["cpu"])
            print(f"  {cohort} {method} ({rep + 1}/{repeat}): {r['wall']:.1f} s wall, "
                  f"{r['cpu']:.1f} s CPU, load {open('/proc/loadavg').read().split()[0]}",
                  flush=True)
            save(runs)
    runs["truth"].update(walls=[runs["truth"]["wall"]], cpus=[runs["truth"]["cpu"]])
    return runs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--samples", type=int, default=24, help="sample cohort subjects (0: none)")
    p.add_argument("--coupling", default="jaw", help="samples --coupling (default jaw)")
    p.add_argument("--seed", type=int, default=0, help="samples --seed (default 0)")
    p.add_argument("--ict", type=int, default=20, help="ICT faces (0: none)")
    p.add_argument("--k", type=int, default=100, help="eigenpairs (default 100)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), type=_method,
                   help="pairwise, none, repair, consistent, or MODE+PAIRS (--cohort-maps "
                        "MODE with --pair-maps PAIRS, e.g. repair+face=zoomout)")
    p.add_argument("--repeat", type=int, default=1,
                   help="rounds of the methods in turn (default 1; the table gives medians)")
    p.add_argument("--json", help="also write every run to this file")
    p.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat {args.repeat}: give at least 1 round")
    if args.one:
        print(json.dumps(run_one(Path(args.one[0]), args.one[1], args.k)))
        return 0
    print(f"# {time.strftime('%Y-%m-%d %H:%M')}, load average at the start: "
          f"{open('/proc/loadavg').read().strip()}", flush=True)
    out, lines = {}, []
    with tempfile.TemporaryDirectory() as tmp:
        for cohort, n in (("samples", args.samples), ("ict", args.ict)):
            if not n:
                continue
            root = Path(tmp) / cohort
            make_cohort(root, cohort, n, args.coupling if cohort == "samples" else None,
                        args.seed)
            def save(runs, cohort=cohort):
                if args.json:
                    Path(args.json).write_text(json.dumps({**out, cohort: runs}))

            runs = measure_repeated(root, args.methods, args.k, args.repeat, cohort, save)
            out[cohort] = runs
            name = (f"samples --subjects {n} --coupling {args.coupling} --seed {args.seed}"
                    if cohort == "samples"
                    else f"{n} ICT faces")
            lines += table(f"{name}, k = {args.k}", runs)
            print("\n".join(table(name, runs)), flush=True)
    print(f"\n# load average at the end: {open('/proc/loadavg').read().strip()}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
