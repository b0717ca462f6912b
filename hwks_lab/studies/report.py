"""A study's report: ranking tables, trend plots, heatmaps and the ``index.html`` that shows them.

- per reference subject, the most similar subjects by face similarity with the skull
  similarity beside them (paper Fig. 16-17): ``rankings.csv`` (every reference, every other
  row) and the top rows in ``index.html``;
- trend plots of skull and face similarity of a reference against the others, sorted by face
  similarity (Fig. 18-19), one per group (the group's first row), and a scatter of all
  between-subject pairs;
- seaborn heatmaps of both matrices and of their difference, skull minus face (Fig. 20-21).

Figures are drawn on ``matplotlib.figure.Figure`` objects (no pyplot, no display needed) and
written atomically; ``index.html`` links them relatively, so the folder can be moved or
served as it is.
"""

from __future__ import annotations

import html
import io
import re

import numpy as np

from .._atomic import write_bytes, write_text
from ..geometry import front_direction
from ..mesh import load_mesh
from ..render import CMAP, render_grid
from ..stats.mantel import pair_index
from .covariation_report import html_section

FIGURES = "figures"
#: the rows an ``on_error="skip"`` study left out (written by :mod:`.outputs`)
SKIPPED = "skipped.csv"


def show_stat(value, spec: str = ".3f") -> str:
    """A statistic as text: ``"undefined"`` where it is None or NaN (never ``nan``)."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "undefined"
    return format(value, spec)


def interval_text(rel: dict, spec: str = ".3f") -> str:
    """``[low, high]`` of a relationship's bootstrap, or ``undefined``."""
    if rel.get("bootstrap_low") is None or not np.isfinite(rel["bootstrap_low"]):
        return "undefined"
    return f"[{rel['bootstrap_low']:{spec}}, {rel['bootstrap_high']:{spec}}]"


def undefined_lines(rel: dict, prefix: str = "") -> list[str]:
    """One line per undefined statistic of a relationship, saying why."""
    return [f"{prefix}{what} undefined: {why}" for what, why in (rel.get("undefined") or {}).items()]


def rankings(matrices: dict, manifest):
    """Long table: for every reference row, every other row ranked by similarity.

    Ranked by face similarity when the study has faces (as the paper's Fig. 16-17), else by
    the one modality it has; rows of the reference's own subject come first and are marked.
    """
    import pandas as pd  # heavy: loaded when the report is written

    by = "face" if "face" in matrices else next(iter(matrices))
    labels = list(manifest.labels)
    S = {m: M.to_numpy() for m, M in matrices.items()}
    groups = list(manifest.groups)
    out = []
    for i, ref in enumerate(labels):
        others = [j for j in range(len(labels)) if j != i]
        others.sort(key=lambda j: (-S[by][i, j], labels[j]))
        for rank, j in enumerate(others, start=1):
            row = {"reference": ref, "rank": rank, "subject": labels[j], "group": groups[j],
                   "same_subject": manifest.subjects[j] == manifest.subjects[i]}
            for m in ("face", "skull"):
                if m in S:
                    row[f"{m}_similarity"] = S[m][i, j]
            out.append(row)
    return pd.DataFrame(out)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "row"


def _save(fig, path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_bytes(path, buf.getvalue())


def heatmap(S, title: str, path, center=None, cmap=CMAP, vmin=None, vmax=None) -> None:
    """A seaborn heatmap of a labelled square matrix (annotated when small)."""
    import seaborn as sns  # heavy (with matplotlib): loaded when a figure is drawn
    from matplotlib.figure import Figure  # heavy: loaded when a figure is drawn

    n = len(S)
    size = min(14.0, 2.5 + 0.45 * n)
    fig = Figure(figsize=(size + 1.5, size))
    ax = fig.subplots()
    sns.heatmap(S, ax=ax, cmap=cmap, center=center, vmin=vmin, vmax=vmax, square=True,
                annot=n <= 12, fmt=".2f", annot_kws={"size": 7},
                xticklabels=n <= 60, yticklabels=n <= 60, cbar_kws={"shrink": 0.7})
    ax.set_title(title)
    ax.set_xlabel("")
    ax.set_ylabel("")
    _save(fig, path)


def trend_plot(matrices: dict, i: int, labels, path) -> None:
    """Skull and face similarity of row ``i`` against the others, by falling face similarity."""
    from matplotlib.figure import Figure  # heavy: loaded when a figure is drawn

    by = "face" if "face" in matrices else next(iter(matrices))
    others = [j for j in range(len(labels)) if j != i]
    others.sort(key=lambda j: -matrices[by].to_numpy()[i, j])
    fig = Figure(figsize=(max(5.0, 0.45 * len(others) + 2), 3.6))
    ax = fig.subplots()
    x = np.arange(len(others))
    style = {"face": ("o-", "tab:orange"), "skull": ("s-", "tab:blue")}
    for m in ("skull", "face"):
        if m in matrices:
            marker, color = style[m]
            ax.plot(x, matrices[m].to_numpy()[i, others], marker, color=color, label=f"{m} similarity")
    ax.set_xticks(x)
    ax.set_xticklabels([labels[j] for j in others], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("similarity D_cosine")
    ax.set_title(f"{labels[i]} against the others")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _save(fig, path)


def scatter_plot(matrices: dict, subjects, relationship: dict, path) -> None:
    """Skull against face similarity over all between-subject pairs, with a fitted line."""
    from matplotlib.figure import Figure  # heavy: loaded when a figure is drawn

    iu, ju = pair_index(subjects)
    x = matrices["skull"].to_numpy()[iu, ju]
    y = matrices["face"].to_numpy()[iu, ju]
    fig = Figure(figsize=(4.8, 4.2))
    ax = fig.subplots()
    ax.scatter(x, y, s=12, alpha=0.6)
    if len(x) >= 2 and np.ptp(x) > 0:
        slope, icpt = np.polyfit(x, y, 1)
        xs = np.linspace(x.min(), x.max(), 2)
        ax.plot(xs, slope * xs + icpt, color="k", lw=1)
    ax.set_xlabel("skull similarity")
    ax.set_ylabel("face similarity")
    ax.set_title(f"Mantel r = {show_stat(relationship['mantel_r'])}, "
                 f"p = {show_stat(relationship['mantel_p'], '.3g')}",
                 fontsize=10)
    ax.grid(alpha=0.3)
    _save(fig, path)


#: subjects drawn in ``figures/cohort.png``
COHORT_SUBJECTS = 4


def cohort_figure(manifest, path, subjects: int = COHORT_SUBJECTS) -> str:
    """The first ``subjects`` subjects' meshes (each subject's first row, every modality of
    the manifest), seen from the front of the subject's face
    (:func:`hwks_lab.geometry.front_direction`; the frame's front without a face) with +y
    up, shaded and coloured by the distance from the mesh's
    centroid: what the study read. Returns the figure's caption."""
    rows, seen = [], set()
    for i, s in enumerate(manifest.subjects):
        if s not in seen and len(rows) < subjects:
            seen.add(s)
            rows.append(i)
    panels = []
    for i in rows:
        meshes = {m: load_mesh(manifest.meshes[m][i]) for m in manifest.modalities}
        first = meshes.get("face", next(iter(meshes.values())))   # the face's front for all
        toward = front_direction(first.vertices, first.faces)
        for m, mesh in meshes.items():
            v = np.asarray(mesh.vertices)
            panels.append((mesh, np.linalg.norm(v - v.mean(axis=0), axis=1),
                           f"{manifest.labels[i]}: {m}", {"toward": toward}))
    fig = render_grid(panels, ncols=2 * len(manifest.modalities) if len(rows) > 1 else None,
                      panel_size=(2.6, 2.8), cmap=CMAP, colorbar=False)
    _save(fig, path)
    n = len(set(manifest.subjects))
    which = f"the first {len(rows)}" if n > len(rows) else f"all {n}"
    return (f"The cohort as the study read it: {which} of {n} subjects "
            f"({', '.join(manifest.modalities)}; coloured by the distance from each mesh's "
            "centroid).")


def reference_rows(manifest) -> list[int]:
    """The rows the trend plots are drawn for: the first row of each group (or row 0)."""
    seen, rows = set(), []
    for i, g in enumerate(manifest.groups):
        if g not in seen:
            seen.add(g)
            rows.append(i)
    return rows or [0]


def write_report(result, top: int = 5) -> list[str]:
    """Rankings, figures and ``index.html`` into ``result.out``; returns the files written."""
    out = result.out
    manifest = result.manifest
    labels = list(manifest.labels)
    files = []
    rank = rankings(result.matrices, manifest)
    write_text(out / "rankings.csv", rank.to_csv(index=False, float_format="%.6f"))
    files.append("rankings.csv")
    figures = []  # (file, caption)
    if len(labels) >= 1 and manifest.modalities:
        name = f"{FIGURES}/cohort.png"
        figures.append((name, cohort_figure(manifest, out / name)))
    for m, S in result.matrices.items():
        name = f"{FIGURES}/heatmap_{m}.png"
        heatmap(S, f"{m} similarity", out / name)
        figures.append((name, f"{m.capitalize()} similarity matrix (cf. paper Fig. 20-21)."))
    if len(result.matrices) == 2:
        diff = result.matrices["skull"] - result.matrices["face"]
        lim = float(np.abs(diff.to_numpy()).max()) or 1.0
        name = f"{FIGURES}/heatmap_difference.png"
        heatmap(diff, "skull minus face similarity", out / name, center=0.0, cmap="RdBu_r",
                vmin=-lim, vmax=lim)
        figures.append((name, "Skull minus face similarity (cf. paper Fig. 20-21)."))
        if result.relationship and result.relationship["pairs"] >= 2:
            name = f"{FIGURES}/scatter.png"
            scatter_plot(result.matrices, manifest.subjects, result.relationship, out / name)
            figures.append((name, "Skull against face similarity, every pair of different subjects."))
    if len(labels) >= 2:
        for i in reference_rows(manifest):
            name = f"{FIGURES}/trend_{_slug(labels[i])}.png"
            trend_plot(result.matrices, i, labels, out / name)
            grp = f" (group {manifest.groups[i]})" if manifest.groups[i] else ""
            figures.append((name, f"Similarity trend of {labels[i]}{grp} against the others, by "
                                  "falling face similarity (cf. paper Fig. 18-19)."))
    files += [f for f, _ in figures]
    write_text(out / "index.html", render_html(result, rank, figures, top))
    files.append("index.html")
    return files


def _table(frame, float_format="{:.4f}") -> str:
    return frame.to_html(index=False, border=0, classes="t", float_format=float_format.format,
                         escape=True)


def render_html(result, rank, figures, top: int = 5) -> str:
    """The self-contained ``index.html`` (inline CSS, relative links to the PNGs and CSVs)."""
    import pandas as pd  # heavy: loaded when the report is written

    e = html.escape
    m = result.manifest
    parts = [f"<h1>Study of {len(m)} rows: {e(', '.join(result.matrices))}</h1>",
             f"<p>Manifest <code>{e(str(m.path.name))}</code>; descriptor "
             f"{e('; '.join(f'{k}: {v}' for k, v in result.params['descriptor'].items()))}; "
             f"correspondence {e(result.params['correspondence'])}; k = {result.params['k']}.</p>"]
    parts.append(skipped_html(getattr(result, "skipped", [])))
    parts += [f"<p><b>{e(step)} skipped</b>: {e(why)}</p>"
              for step, why in result.params.get("skipped_steps", {}).items()]
    parts.append(suspect_html(result.params))
    parts.append(map_quality_html(result.params))
    rel = result.relationship
    if rel:
        rows = [("Pearson r (between-subject pairs)", show_stat(rel['pearson'], ".4f")),
                ("Spearman rho", show_stat(rel['spearman'], ".4f")),
                ("Mantel r", show_stat(rel['mantel_r'], ".4f")),
                (f"Mantel p (one-sided, {rel['permutations']} permutations of subjects)",
                 show_stat(rel['mantel_p'], ".4g")),
                (f"bootstrap {int(100 * rel['bootstrap_level'])}% interval of r "
                 f"({rel['bootstrap_resamples']} resamples of subjects)", interval_text(rel, ".4f")),
                ("pairs / subjects", f"{rel['pairs']} / {rel['subjects']}")]
        why = undefined_lines(rel)
        for g, gr in rel.get("per_group", {}).items():
            rows.append((f"group {g}: Mantel r, p", f"{show_stat(gr['mantel_r'], '.4f')}, "
                                                    f"{show_stat(gr['mantel_p'], '.4g')}"))
            why += undefined_lines(gr, f"group {g}: ")
        parts.append("<h2>Skull against face similarity</h2>")
        parts.append(_table(pd.DataFrame(rows, columns=["statistic", "value"]), "{}"))
        parts += [f"<p><b>{e(line)}</b></p>" for line in why]
    if getattr(result, "covariation", None):
        parts.append(html_section(result.covariation))
    if getattr(result, "prediction", None):  # issue 25
        from .prediction import html_section as prediction_html

        parts.append(prediction_html(result.prediction))
    parts.append("<h2>Figures</h2>")
    for name, caption in figures:
        parts.append(f'<figure><a href="{e(name)}"><img src="{e(name)}" alt="{e(caption)}"></a>'
                     f"<figcaption>{e(caption)}</figcaption></figure>")
    parts.append(f"<h2>Most similar subjects (top {top}; cf. paper Fig. 16-17)</h2>")
    for i, (ref, block) in enumerate(rank.groupby("reference", sort=False)):
        shown = block.head(top).drop(columns=["reference"])
        parts.append(f"<details{' open' if i == 0 else ''}><summary>{e(str(ref))}</summary>"
                     f"{_table(shown)}</details>")
    links = [f"{mm}_similarity.csv" for mm in result.matrices]
    links += (["relationship.json"] if rel else []) + ["rankings.csv", "study.json"]
    links += ["covariation.json"] if getattr(result, "covariation", None) else []
    parts.append("<h2>Data</h2><ul>" + "".join(f'<li><a href="{e(f)}">{e(f)}</a></li>'
                                               for f in links) + "</ul>")
    parts.append("<h2>Cache and timing</h2>")
    cache_rows = [{"modality": mm, **{k: v for k, v in c.items() if not k.endswith("seconds")}}
                  for mm, c in result.cache.items()]
    parts.append(_table(pd.DataFrame(cache_rows), "{}"))
    parts.append(f"<p>tasks {result.seconds.get('tasks', 0):.1f} s on "
                 f"{e(result.params['scheduler'])}; statistics "
                 f"{result.seconds.get('statistics', 0):.1f} s.</p>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
             "img{max-width:100%}figure{margin:1em 0}table.t{border-collapse:collapse}"
             "table.t td,table.t th{padding:2px 8px;border-bottom:1px solid #ddd;text-align:right}"
             "details{margin:.3em 0}summary{cursor:pointer;font-weight:bold}")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>hwks-lab study</title><style>{style}</style></head><body>\n"
            + "\n".join(parts) + "\n</body></html>\n")


# ---------------------------------------------------------------------------------------
# the sections on rows left out and on template maps that look wrong
# ---------------------------------------------------------------------------------------
def skipped_html(skipped: list[dict]) -> str:
    """The report's section on the rows left out ("" when none)."""
    if not skipped:
        return ""
    e = html.escape
    rows = "".join(f"<tr><td>{s['line']}</td><td>{e(s['subject'])}</td><td>{e(s['modality'])}"
                   f"</td><td><code>{e(s['file'])}</code></td><td>{e(s['reason'])}</td></tr>"
                   for s in skipped)
    return (f"<h2>Rows left out ({len(skipped)})</h2>"
            f'<p>These rows could not be used and are not in any matrix or statistic '
            f'(<a href="{SKIPPED}">{SKIPPED}</a>).</p><table class="t"><tr><th>line</th>'
            "<th>subject</th><th>modality</th><th>file</th><th>reason</th></tr>"
            f"{rows}</table>")


def _cohort_entries(params: dict):
    """``(modality, cohort_maps entry)`` of a template study's ``params``."""
    for m, t in (params.get("template") or {}).items():
        if isinstance(t, dict) and isinstance(t.get("cohort_maps"), dict):
            yield m, t["cohort_maps"]


def suspect_lines(params: dict) -> list[str]:
    """One line per suspect template map of a study's ``params`` (none for other studies):
    the fields' check, then what the cohort step repaired and could not mend."""
    lines = [f"  {m}: template map of {s['row']} looks wrong ({s['ratio']:.1f}x the median "
             f"misfit): check it" for m, t in (params.get("template") or {}).items()
             if isinstance(t, dict) for s in t.get("suspect_maps", ())]
    for m, c in _cohort_entries(params):
        if c.get("repaired"):
            lines.append(f"  {m}: template map(s) redone by the cohort step, in the cohort's "
                         f"range now: {', '.join(c['repaired'])}")
        if c.get("still_suspect"):
            lines.append(f"  {m}: template map(s) still suspect after the cohort's repair "
                         f"(over {c['factor']:g}x the median misfit to the cohort mean, or "
                         f"mirrored): {', '.join(c['still_suspect'])}")
        if c.get("poorly_fitted"):
            lines.append(f"  {m}: template map(s) the cohort's shape model still fits worst "
                         f"after a second search (over "
                         f"{c['second_factor']:g}x the median model error): "
                         f"{', '.join(c['poorly_fitted'])}")
    return lines


def map_quality_html(params: dict) -> str:
    """The report's table of every subject map's misfit to the cohort mean, before and after
    the cohort step, and its status ('' for studies without the step)."""
    parts = []
    e = html.escape
    for m, c in _cohort_entries(params):
        if "subjects" not in c:
            parts.append(f"<p>{e(m)}: cohort step skipped ({e(c.get('skipped', ''))}).</p>")
            continue
        poor = set(c.get("poorly_fitted", ()))
        rows = "".join(
            f"<tr><td>{e(s['row'])}</td><td>{s['misfit_before']:.4f}</td>"
            f"<td>{s['misfit_after']:.4f}</td><td>{e(s['status'])}"
            f"{', poorly fitted' if s['row'] in poor else ''}</td></tr>"
            for s in sorted(c["subjects"], key=lambda s: -s["misfit_after"]))
        g = c.get("guard")
        rule = ("" if not g else f"; refined maps used: {e(g['rule'])} (median leak ratio "
                f"{g['median_leak_ratio'] or 0:.2f}, bound {g['bound']:g})")
        parts.append(
            f"<h3>{e(m)} ({e(c['mode'])}): median misfit {c['median_misfit_before']:.4f} "
            f"before, {c['median_misfit_after']:.4f} after{rule}</h3><table class=\"t\"><tr>"
            "<th>first row</th><th>misfit before</th><th>misfit after</th><th>status</th></tr>"
            f"{rows}</table>")
    if not parts:
        return ""
    return ("<h2>Template map quality</h2><p>Each subject's matched points against the cohort's "
            "mean shape after a similarity fit (RMS distance over the mean's RMS radius), worst "
            "first. <i>repaired</i>: redone from a fresh rigid start and kept because it fell "
            "into the cohort's range; <i>suspect</i>: still over the bound, distrust this "
            "subject's similarities and fields; <i>refined</i>: moved by the cohort's "
            "refinement; <i>kept</i>: refined, but the subject's own map carried smooth "
            "functions more smoothly and was kept, where the cohort's refined maps were "
            "rougher than its own ones; <i>poorly fitted</i>: the cohort's shape model fits "
            "this subject worst even after a second pose search, so distrust it "
            "(<code>study.json</code>, "
            "<code>params.template.*.cohort_maps</code>)."
            "</p>" + "".join(parts))


def suspect_html(params: dict) -> str:
    """The report's warning about suspect template maps ('' when there are none)."""
    lines = suspect_lines(params)
    if not lines:
        return ""
    items = "".join(f"<li>{html.escape(line.strip())}</li>" for line in lines)
    return ("<h2>Template maps that look wrong</h2><p>These subjects' matched vertices fit the "
            "template far worse than the cohort's (<code>study.json</code>, "
            "<code>params.template</code>): their similarities and cohort fields are likely "
            f"wrong.</p><ul>{items}</ul>")
