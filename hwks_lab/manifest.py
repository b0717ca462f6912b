"""A study's cohort manifest: which meshes belong to which subject, read and checked.

A manifest is a CSV file with the columns ``subject`` (required), ``group`` and ``expression``
(optional), and ``skull`` and/or ``face`` (mesh paths, relative to the manifest's folder unless
absolute). A manifest with only a ``skull`` or only a ``face`` column is valid. Every row is one
row (and column) of the similarity matrices. Two more optional columns are kept as they are
(in ``extra``) for the skull -> face prediction (:mod:`hwks_lab.studies.prediction`): ``frame``
(``shared`` where the row's skull and face come from one scan, in one frame) and ``units``.
When a subject appears in several rows (several facial expressions), those rows are labelled
``subject/expression``; otherwise ``subject``.

Errors name the file and the line (the header is line 1), so that a cohort of a hundred rows
can be fixed without guessing.
"""

from __future__ import annotations

import csv
import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path

from ._atomic import write_text
from ._checks import file_problem
from .errors import HwksError

MODALITIES = ("skull", "face")
OPTIONAL = ("group", "expression")


class ManifestError(HwksError, ValueError):
    """A manifest that cannot be used as a study's cohort."""


@dataclass(frozen=True)
class Manifest:
    """The rows of a checked manifest.

    Attributes
    ----------
    path : Path
        The manifest file.
    labels : list of str
        One label per row: ``subject``, or ``subject/expression`` for subjects with several rows.
    subjects, groups, expressions : list of str
        Per row; ``group`` and ``expression`` are ``""`` where absent.
    meshes : dict
        ``modality -> list of Path`` (absolute), for the modalities the manifest has.
    extra : dict
        ``column -> list of str``: the columns the manifest does not interpret (e.g. a morph
        study's ``sequence`` and ``step``), kept as they are, one value per row.
    """

    path: Path
    labels: list
    subjects: list
    groups: list
    expressions: list
    meshes: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    lines: list = field(default_factory=list)
    _hashes: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def modalities(self) -> list[str]:
        return [m for m in MODALITIES if m in self.meshes]

    def __len__(self) -> int:
        return len(self.labels)

    def file_hashes(self, modality: str) -> list[str]:
        """sha256 of each mesh file's bytes (cheap cache keys, computed before any mesh is read);
        each file is hashed once per manifest, however often it is listed or asked for."""
        out = []
        for p in self.meshes[modality]:
            if p not in self._hashes:
                h = hashlib.sha256()
                with open(p, "rb") as fh:
                    for block in iter(lambda: fh.read(1 << 20), b""):
                        h.update(block)
                self._hashes[p] = h.hexdigest()
            out.append(self._hashes[p])
        return out

    def where(self, row: int, modality: str | None = None) -> str:
        """``"manifest.csv, line 3 (subject S01, skull mesh skulls/S01.ply)"``: a row in messages."""
        line = f", line {self.lines[row]}" if self.lines else f", row {row + 1}"
        mesh = f", {modality} mesh {self.meshes[modality][row]}" if modality else ""
        return f"{self.path}{line} (subject {self.subjects[row]}{mesh})"

    def subset(self, rows) -> "Manifest":
        """The manifest of the rows ``rows`` only (labels, lines and hashes kept)."""
        rows = list(rows)

        def pick(values):
            return [values[i] for i in rows]

        return Manifest(path=self.path, labels=pick(self.labels), subjects=pick(self.subjects),
                        groups=pick(self.groups), expressions=pick(self.expressions),
                        meshes={m: pick(v) for m, v in self.meshes.items()},
                        extra={c: pick(v) for c, v in self.extra.items()},
                        lines=pick(self.lines) if self.lines else [], _hashes=self._hashes)

    def to_frame(self):
        """The manifest as a pandas DataFrame indexed by label (absolute mesh paths)."""
        import pandas as pd  # heavy: loaded when a frame is asked for

        data = {"subject": self.subjects, "group": self.groups, "expression": self.expressions}
        data.update({m: [str(p) for p in self.meshes[m]] for m in self.modalities})
        return pd.DataFrame(data, index=pd.Index(self.labels, name="label"))


def _read_rows(path: Path):
    """``(header, [(line, row dict)])`` of a manifest CSV; refuses a header that names a
    column twice and a row with more (non-empty) cells than the header."""
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header = [h.strip() for h in next(reader, [])]
        twice = sorted({h for h in header if h and header.count(h) > 1})
        if twice:
            where = ", ".join(f"'{h}' (columns {', '.join(str(i + 1) for i, x in enumerate(header) if x == h)})"
                              for h in twice)
            raise ManifestError(f"{path}, line 1: the header names {where} more than once; "
                                "each column must appear once (which copy is meant?)")
        rows = []
        for cells in reader:
            line = reader.line_num
            cells = [c.strip() for c in cells]
            if len(cells) > len(header) and any(cells[len(header):]):
                raise ManifestError(f"{path}, line {line}: {len(cells)} cells, the header has "
                                    f"{len(header)} columns ({', '.join(header)}); the extra "
                                    f"'{','.join(c for c in cells[len(header):] if c)}' has no column")
            rows.append((line, {h: (cells[i] if i < len(cells) else "")
                                for i, h in enumerate(header)}))
    return header, rows


def _check_subjects(path, rows, meshes, modalities) -> None:
    """One subject, one group and one mesh per modality other than the face (a subject's
    several rows are its expressions: only the face may differ)."""
    first: dict = {}
    for i, (line, r) in enumerate(rows):
        s = r["subject"]
        if s not in first:
            first[s] = i
            continue
        j = first[s]
        kept = [("group", r.get("group", ""), rows[j][1].get("group", ""))]
        kept += [(m, meshes[m][i], meshes[m][j]) for m in modalities if m != "face"]
        for what, here, there in kept:
            if here != there:
                raise ManifestError(f"{path}, line {line}: subject {s} has {what} '{here}', "
                                    f"but '{there}' on line {rows[j][0]}; a subject's rows "
                                    f"(its expressions) must agree on its {what}")


def require_subjects(manifest, n: int = 2, what: str = "a study") -> None:
    """Refuse, before any work, a manifest with fewer than ``n`` distinct subjects."""
    subjects = sorted(set(manifest.subjects))
    if len(subjects) < n:
        raise ManifestError(f"{manifest.path}: {what} needs at least {n} subjects to compare; "
                            f"the manifest has {len(manifest.subjects)} row(s) of "
                            f"{len(subjects)} subject(s) ({', '.join(subjects)})")


def read_manifest(path) -> Manifest:
    """Read and check a manifest CSV file (see the module docstring for the format).

    Raises
    ------
    ManifestError
        Naming the file and line: a missing column, a column named twice in the header, a
        row with more cells than the header, an empty cell, a mesh file that does not exist,
        a duplicated row, a subject whose rows disagree on its group or skull.
    """
    path = Path(path)
    problem = file_problem(path)
    if problem == "no such file":
        raise ManifestError(f"{path}: manifest not found")
    if problem:
        raise ManifestError(f"{path}: {problem.replace('a file', 'a manifest (a CSV file)')}")
    try:
        header, rows = _read_rows(path)
    except UnicodeDecodeError as exc:
        raw = path.read_bytes()
        line = raw[:exc.start].count(b"\n") + 1
        raise ManifestError(f"{path}, line {line}: not UTF-8 text (byte 0x{raw[exc.start]:02x}); "
                            "save the manifest as UTF-8") from None
    except csv.Error as exc:
        raise ManifestError(f"{path}: not a readable CSV file ({exc})") from None
    except OSError as exc:
        raise ManifestError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if "subject" not in header:
        raise ManifestError(f"{path}: missing column 'subject' (columns: {', '.join(header) or 'none'}; "
                            f"expected subject, group, skull, face, expression)")
    modalities = [m for m in MODALITIES if m in header]
    if not modalities:
        raise ManifestError(f"{path}: needs a 'skull' or a 'face' column (or both); "
                            f"columns: {', '.join(header)}")
    rows = [(line, r) for line, r in rows if any(r.values())]  # skip blank lines
    if not rows:
        raise ManifestError(f"{path}: the manifest has no rows")
    base = path.parent
    meshes = {m: [] for m in modalities}
    for line, r in rows:
        if not r.get("subject"):
            raise ManifestError(f"{path}, line {line}: empty 'subject'")
        for m in modalities:
            if not r.get(m):
                raise ManifestError(f"{path}, line {line} (subject {r['subject']}): empty '{m}' path")
            p = Path(r[m])
            p = p if p.is_absolute() else base / p
            problem = file_problem(p)
            if problem:
                what = "not found" if problem == "no such file" else problem
                raise ManifestError(f"{path}, line {line} (subject {r['subject']}): {m} mesh "
                                    f"'{r[m]}' {what} (looked for {p})")
            meshes[m].append(p.resolve())
    _check_subjects(path, rows, meshes, modalities)
    subjects = [r["subject"] for _, r in rows]
    expressions = [r.get("expression", "") for _, r in rows]
    counts = {s: subjects.count(s) for s in subjects}
    labels = []
    seen: dict[str, int] = {}
    for (line, r), s, e in zip(rows, subjects, expressions):
        if counts[s] > 1 and not e:
            lines = ", ".join(str(ln) for ln, rr in rows if rr["subject"] == s)
            raise ManifestError(f"{path}, line {line}: subject {s} appears in {counts[s]} rows "
                                f"(lines {lines}); each needs a distinct 'expression'")
        label = f"{s}/{e}" if counts[s] > 1 else s
        if label in seen:
            what = f"subject {s} with expression {e}" if counts[s] > 1 else f"subject {s}"
            raise ManifestError(f"{path}, line {line}: duplicate row, {what} is already on line "
                                f"{seen[label]}")
        seen[label] = line
        labels.append(label)
    known = {"subject", "group", "expression", *MODALITIES}
    extra = {c: [r.get(c, "") for _, r in rows] for c in header if c and c not in known}
    return Manifest(path=path, labels=labels, subjects=subjects,
                    groups=[r.get("group", "") for _, r in rows], expressions=expressions,
                    meshes=meshes, extra=extra, lines=[line for line, _ in rows])


def write_manifest(path, rows: list[dict]) -> Path:
    """Write a manifest CSV (atomically) from dictionaries with the manifest's columns."""
    columns = [c for c in ("subject", "group", "skull", "face", "expression", "frame", "units")
               if any(c in r for r in rows)]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: r.get(c, "") for c in columns})
    return write_text(path, buf.getvalue())
