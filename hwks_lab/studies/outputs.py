"""What a study writes: one descriptor's files, and the comparison of several descriptors.

With one descriptor the folder holds ``skull_similarity.csv``, ``face_similarity.csv``,
``relationship.json`` (both modalities), ``rankings.csv``, ``figures/`` and ``index.html``.
With several, ``DIR/<descriptor>/`` holds exactly that for each descriptor, and ``DIR``
holds ``descriptors.csv`` (one row per descriptor: ``descriptor``, ``mantel_r``,
``mantel_p``, ``face_top1``, ``skull_top1``, ``seconds``) and an ``index.html`` that
compares them side by side (the table and one row of heatmaps per descriptor).
"""

from __future__ import annotations

import html
from dataclasses import replace

from .. import _json as strict_json
from .._atomic import write_text

DESCRIPTOR_TABLE = "descriptors.csv"


def write_single(result, top: int = 5) -> list[str]:
    """Matrices, relationship, rankings, figures and index.html of one descriptor into
    ``result.out``; returns the files written, relative to it."""
    from .report import write_report

    out = result.out
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for m, S in result.matrices.items():
        write_text(out / f"{m}_similarity.csv", S.to_csv(float_format="%.17g"))
        files.append(f"{m}_similarity.csv")
    if result.relationship is not None:
        write_text(out / "relationship.json", strict_json.dumps(result.relationship) + "\n")
        files.append("relationship.json")
    files += write_report(result, top=top)
    return files


def descriptor_table(result):
    """The ``descriptors.csv`` table (pandas DataFrame), one row per descriptor."""
    import pandas as pd

    rows = []
    for name, r in result.descriptors.items():
        rel = r["relationship"] or {}
        row = {"descriptor": name, "mantel_r": rel.get("mantel_r"), "mantel_p": rel.get("mantel_p")}
        for m in ("face", "skull"):
            row[f"{m}_top1"] = r["top1"].get(m)
        row["seconds"] = r["seconds"]
        row["params"] = "; ".join(f"{m}: {p}" for m, p in result.params["descriptors"][name].items())
        rows.append(row)
    return pd.DataFrame(rows)


def write_several(result, top: int = 5) -> list[str]:
    """Every descriptor into ``out/<descriptor>/``, then ``descriptors.csv`` and the
    comparing ``index.html`` into ``out``; returns the files written, relative to ``out``."""
    out = result.out
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for name, r in result.descriptors.items():
        params = {**result.params, "descriptor": result.params["descriptors"][name]}
        sub = replace(result, matrices=r["matrices"], relationship=r["relationship"],
                      cache=r["cache"], out=out / name, params=params, descriptors={})
        files += [f"{name}/{f}" for f in write_single(sub, top)]
    table = descriptor_table(result)
    write_text(out / DESCRIPTOR_TABLE, table.to_csv(index=False, float_format="%.17g"))
    files.append(DESCRIPTOR_TABLE)
    write_text(out / "index.html", render_comparison(result, table, files))
    files.append("index.html")
    return files


def render_comparison(result, table, files) -> str:
    """``index.html`` of a study of several descriptors: the table, then one row of
    heatmaps per descriptor, each linking to that descriptor's own report."""
    from .guards import skipped_html

    e = html.escape
    m = result.manifest
    shown = table.drop(columns=["params"])
    parts = [f"<h1>Study of {len(m)} rows: {e(', '.join(result.matrices))}, "
             f"{len(result.descriptors)} descriptors</h1>",
             f"<p>Manifest <code>{e(str(m.path.name))}</code>; correspondence "
             f"{e(result.params['correspondence'])}; k = {result.params['k']}. Each spectrum "
             "and each point map was computed once and every descriptor compared over it.</p>",
             skipped_html(result.skipped),
             "<h2>Descriptors side by side</h2>",
             "<p>Mantel test of skull against face similarity; top-1: identity retrieval "
             "across expressions (is the most similar other row the same subject); seconds: "
             "descriptor fields, field distances and statistics.</p>",
             shown.to_html(index=False, border=0, classes="t", na_rep="",
                           float_format="{:.4g}".format),
             "<h2>Similarity matrices</h2>"]
    for name in result.descriptors:
        imgs = [f for f in files if f.startswith(f"{name}/figures/heatmap_")]
        cells = "".join(f'<a href="{e(f)}"><img src="{e(f)}" alt="{e(f)}"></a>' for f in imgs)
        parts.append(f'<h3><a href="{e(name)}/index.html">{e(name)}</a></h3>'
                     f'<div class="row">{cells}</div>')
    parts.append("<h2>Data</h2><ul>" + "".join(
        f'<li><a href="{e(f)}">{e(f)}</a></li>' for f in files
        if f.endswith((".csv", ".json")) or f.endswith("/index.html")) + "</ul>")
    style = ("body{font-family:sans-serif;max-width:1300px;margin:2em auto;padding:0 1em}"
             ".row{display:flex;gap:8px}.row img{width:100%}.row a{flex:1}"
             "table.t{border-collapse:collapse}"
             "table.t td,table.t th{padding:2px 8px;border-bottom:1px solid #ddd;text-align:right}")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>hwks-lab study: descriptors</title><style>{style}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")
