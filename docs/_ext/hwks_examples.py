"""Run the verbs that write files on the sample cohort, and describe what they wrote.

At build time each command of :data:`EXAMPLES` runs through ``hwks_lab.cli.main`` on the
embedded samples (``data_samples/``) into ``docs/_build/.examples/`` (rerun whenever the
hwks_lab sources or the command change). For each verb a page fragment
``generated/outputs/<verb>.rst`` lists every file the run wrote, with what the file holds as
read back from disk: CSV columns and rows, array shapes and dtypes, JSON keys, PLY elements,
picture sizes. The study's figures are copied for the getting-started page.

:func:`undocumented` says which written files, CSV columns and JSON keys the hand-written
``outputs.rst`` does not mention: the build warns about each (an error under ``-W``), so a
verb cannot start writing something the contract page does not describe.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import re
import shutil
import struct
import warnings
from pathlib import Path

#: verb -> (argv after ``hwks-lab``, with {S} the samples folder and {O} the output folder).
#: Small k and the samples' ground-truth correspondence keep the build quick on 2 cores.
EXAMPLES = {
    "study": ["study", "{S}/manifest.csv", "--out", "{O}", "-k", "60", "--scheduler", "serial",
              "--correspondence", "identity", "--permutations", "199", "--resamples", "199",
              "--no-progress"],
    "study-template": ["study", "{S}/manifest.csv", "--out", "{O}", "-k", "100", "--scheduler",
                       "serial", "--correspondence", "template", "--permutations", "199",
                       "--resamples", "199", "--no-progress"],
    "tune": ["tune", "{S}/manifest.csv", "--modality", "face", "--out", "{O}", "-k", "60",
             "--correspondence", "identity",
             "--grid", '[{"H": 80, "L": 30}, {"H": 60, "L": 10}, {"H": 70, "L": 20}, '
                       '{"H": 90, "L": 40}]'],
    "morph": ["morph", "--skull", "{S}/skulls/S01.ply", "{S}/skulls/S02.ply",
              "--face", "{S}/faces/S01.ply", "{S}/faces/S02.ply", "-k", "60", "--out", "{O}"],
    "correspond": ["correspond", "{S}/faces/S01.ply", "{S}/faces/S02.ply",
                   "--out", "{O}/map.npz", "--transfer", "{O}/transfer.ply"],
    "correspond-npy": ["correspond", "{S}/faces/S01.ply", "{S}/faces/S02.ply",
                       "--out", "{O}/map.npy"],
    "describe": ["describe", "{S}/faces/S01.ply", "--preset", "face", "-k", "60",
                 "--out", "{O}/hwks.csv"],
    "describe-npy": ["describe", "{S}/faces/S01.ply", "--descriptor", "wks", "-k", "60",
                     "--out", "{O}/wks.npy"],
    "describe-ply": ["describe", "{S}/faces/S01.ply", "--preset", "face", "-k", "60",
                     "--out", "{O}/hwks.ply"],
}

MARKER = ".complete"


def _source_hash(root: Path) -> str:
    """Hash of what the runs depend on: the hwks_lab sources and the sample cohort."""
    h = hashlib.sha256()
    files = sorted((root / "hwks_lab").rglob("*.py")) + sorted(
        p for p in (root / "data_samples").rglob("*") if p.is_file())
    for p in files:
        h.update(p.relative_to(root).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def run_examples(root: Path, work: Path) -> dict[str, dict]:
    """Run every example (reusing a complete earlier run of the same sources and command).

    Returns ``{example: {"argv": [...], "out": Path, "stdout": str}}``.
    """
    from hwks_lab.cli import main

    samples = root / "data_samples"
    code = _source_hash(root)
    results = {}
    for key, template in EXAMPLES.items():
        tag = hashlib.sha256((code + json.dumps(template)).encode()).hexdigest()[:12]
        out = work / f"{key}-{tag}"
        shown = [a.replace("{S}", "data_samples").replace("{O}", "OUT") for a in template]
        if not (out / MARKER).exists():
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir(parents=True)
            argv = [a.replace("{S}", str(samples)).replace("{O}", str(out / "OUT"))
                    for a in template]
            buf = io.StringIO()
            shown_warning = warnings.showwarning  # main() installs its own; put it back
            try:
                with contextlib.redirect_stdout(buf):
                    rc = main(argv)
            finally:
                warnings.showwarning = shown_warning
            if rc:
                raise RuntimeError(f"hwks-lab {' '.join(shown)} failed (exit {rc})")
            text = buf.getvalue().replace(str(out / "OUT"), "OUT").replace(str(samples),
                                                                           "data_samples")
            (out / "stdout.txt").write_text(text)
            (out / MARKER).write_text("")
        for old in work.glob(f"{key}-*"):
            if old != out and re.fullmatch(rf"{re.escape(key)}-[0-9a-f]{{12}}", old.name):
                shutil.rmtree(old, ignore_errors=True)
        results[key] = {"argv": shown, "out": out / "OUT",
                        "stdout": (out / "stdout.txt").read_text()}
    return results


# -- reading the files back --------------------------------------------------------------
def describe_file(path: Path) -> dict:
    """What a written file holds, read back from disk: {"kind", "summary", "names"}.

    ``names`` are the CSV columns or JSON keys (what the contract page must mention).
    """
    suffix = path.suffix.lower()
    if suffix == ".csv":
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        cols = rows[0] if rows else []
        return {"kind": "CSV", "names": cols,
                "summary": f"{len(rows) - 1} rows; columns {', '.join(c or '(index)' for c in cols)}"}
    if suffix == ".json":
        data = json.loads(path.read_text())
        keys = list(data) if isinstance(data, dict) else []
        return {"kind": "JSON", "names": keys, "summary": "keys " + ", ".join(keys)}
    if suffix in (".npy", ".npz"):
        import numpy as np

        loaded = np.load(path, allow_pickle=False)
        if suffix == ".npy":
            return {"kind": "NumPy", "names": [],
                    "summary": f"array {loaded.shape} {loaded.dtype}"}
        with loaded:
            parts = [f"{k} {loaded[k].shape} {loaded[k].dtype}" for k in loaded.files]
            return {"kind": "NumPy", "names": list(loaded.files), "summary": "; ".join(parts)}
    if suffix == ".png":
        w, h = struct.unpack(">II", path.read_bytes()[16:24])
        return {"kind": "PNG", "names": [], "summary": f"{w} x {h} pixels"}
    if suffix == ".ply":
        head = path.read_bytes()[:4096].split(b"end_header")[0].decode("ascii", "replace")
        elements, props = [], {}
        for line in head.splitlines():
            words = line.split()
            if words[:1] == ["element"]:
                elements.append((words[1], int(words[2])))
                props[words[1]] = []
            elif words[:1] == ["property"] and elements:
                props[elements[-1][0]].append(words[-1])
        return {"kind": "PLY", "names": [], "summary": "; ".join(
            f"{count} {name} ({', '.join(props[name])})" for name, count in elements)}
    return {"kind": suffix.lstrip(".").upper() or "file", "names": [],
            "summary": f"{path.stat().st_size // 1024 + 1} kB"}


def written_files(out: Path) -> list[Path]:
    if out.is_file():
        return [out]
    return sorted(p for p in out.rglob("*") if p.is_file())


def _labels(root: Path) -> set[str]:
    from hwks_lab.manifest import read_manifest

    m = read_manifest(root / "data_samples" / "manifest.csv")
    return set(m.labels) | set(m.subjects) | {l.replace("/", "_") for l in m.labels}


def generic_name(rel: str, labels: set[str]) -> str:
    """``figures/trend_S01_neutral.png`` -> ``figures/trend_LABEL.png`` (sample labels out)."""
    for label in sorted(labels, key=len, reverse=True):
        rel = rel.replace(label, "LABEL")
    return rel


def fragment(key: str, res: dict, labels: set[str]) -> str:
    """The reStructuredText listing of one example run."""
    out = res["out"]
    lines = [f"Written by ``hwks-lab {' '.join(res['argv'])}`` on the sample cohort when "
             "this site was built (``OUT`` is the output):", "",
             ".. list-table::", "   :header-rows: 1", "   :widths: 30 10 60", "",
             "   * - file", "     - kind", "     - content, read back from the file"]
    for p in written_files(out.parent if key.startswith(("correspond", "describe")) else out):
        if p.name in (MARKER, "stdout.txt"):
            continue
        rel = p.relative_to(out.parent if key.startswith(("correspond", "describe")) else out)
        info = describe_file(p)
        summary = info["summary"].replace("*", "\\*").replace("`", "\\`").replace("|", "\\|")
        lines += [f"   * - ``{generic_name(rel.as_posix(), labels)}``", f"     - {info['kind']}",
                  f"     - {summary}"]
    return "\n".join(lines) + "\n"


def _named(name: str, text: str) -> bool:
    """``name`` ends an inline literal of ``text`` (````name````, ````--out name````)."""
    return re.search(r"``[^`]*(?<![\w.-])" + re.escape(name) + r"``", text) is not None


def undocumented(results: dict, contract_text: str, labels: set[str]) -> list[str]:
    """Files, CSV columns and JSON keys the runs wrote that ``contract_text`` never names."""
    missing = []
    for key, res in results.items():
        base = res["out"].parent if key.startswith(("correspond", "describe")) else res["out"]
        for p in written_files(base):
            if p.name in (MARKER, "stdout.txt"):
                continue
            rel = generic_name(p.relative_to(base).as_posix(), labels)
            if not (_named(rel, contract_text) or _named(Path(rel).name, contract_text)):
                missing.append(f"hwks-lab {key.split('-')[0]} writes {rel}")
                continue
            for name in describe_file(p)["names"]:
                if name and name not in labels and not _named(name, contract_text):
                    missing.append(f"{rel}: {name}")
    return missing
