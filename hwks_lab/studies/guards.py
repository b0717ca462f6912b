"""A study's safeguards: every option checked before any work, and rows that fail left out.

:func:`check_study_args` refuses a bad option value (naming the option and the value) before
the manifest is read or anything is written. With ``on_error="skip"``, :func:`screen_rows`
reads and solves every mesh a study needs, before the study's own tasks, and gives back the
rows whose mesh cannot be read or cleaned or whose spectrum or descriptor fails, each with its
manifest line and the reason; the study goes on without them and lists them in
``skipped.csv`` (:data:`SKIPPED_COLUMNS`) and in its report. With ``on_error="stop"`` (the
default) the first such failure stops the study with an error naming the manifest line, the
subject and the file (:func:`located_mesh_task`). A failure between two meshes that passed
(a pair's map or distance) stops the study under either setting: the similarity matrices and
the statistics on them cannot leave one pair out.
"""

from __future__ import annotations

from .._checks import check_choice, check_int
from ..errors import HwksError

ON_ERROR = ("stop", "skip")
SKIPPED = "skipped.csv"
SKIPPED_COLUMNS = ("line", "subject", "modality", "file", "reason")


class RowError(HwksError):
    """A manifest row whose mesh cannot be used (read, cleaned, solved or described)."""


#: the most permutations or bootstrap resamples a study runs: a p-value resolution of 1e-5,
#: far below any threshold a study reports against; more only makes the run longer
MAX_DRAWS = 100_000


def check_study_args(*, scheduler, workers, permutations, resamples, seed, top, on_error,
                     resume, threads=None) -> None:
    """Refuse a bad study option before any work: one error naming the option and value."""
    from .._threads import check_threads
    from .scheduling import check_scheduler, check_workers

    if threads is not None:
        check_threads(threads, "--threads")
    check_choice(on_error, "--on-error", ON_ERROR)
    check_int(permutations, "--permutations", maximum=MAX_DRAWS, hint="Mantel permutations")
    check_int(resamples, "--resamples", maximum=MAX_DRAWS, hint="bootstrap resamples")
    check_int(seed, "--seed", minimum=0)
    check_int(top, "--top", hint="rows per ranking table")
    if resume is not True and resume is not False:
        raise HwksError(f"resume must be True or False, got {resume!r}")
    check_workers(workers)
    check_scheduler(scheduler)


def check_plugins_k(specs: dict, correspondence, k: int) -> None:
    """Every descriptor of ``{name: {modality: plugin}}`` and the correspondence must fit
    in ``k`` eigenpairs."""
    from .._checks import check_required_k

    check_required_k([p for per in specs.values() for p in per.values()] + [correspondence], k)


def warn_shared_files(manifest) -> None:
    """Warn when two different subjects list the same mesh (the same bytes): their
    similarity is then exactly 1, which is rarely what a cohort means."""
    import warnings

    for m in manifest.modalities:
        first = {}
        for i, h in enumerate(manifest.file_hashes(m)):
            j = first.setdefault(h, i)
            if manifest.subjects[j] != manifest.subjects[i]:
                warnings.warn(f"{manifest.where(i, m)} has the same {m} mesh (same bytes) as "
                              f"subject {manifest.subjects[j]}: their {m} similarity is exactly 1",
                              stacklevel=2)


def located_mesh_task(where: str, *args):
    """:func:`~hwks_lab.studies.tasks.mesh_task`, its failure named by the manifest row."""
    from .tasks import mesh_task

    try:
        return mesh_task(*args)
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - any failure of a row's mesh is that row's
        raise RowError(f"{where}: {_reason(exc)} (--on-error skip leaves such rows out)") from None


def _reason(exc) -> str:
    text = " ".join(str(exc).split())
    return text if isinstance(exc, (HwksError, ValueError, OSError)) and text else \
        f"{type(exc).__name__}: {text}"


def _screen_one(path, file_hash, options, cache, descriptors):
    from .tasks import mesh_task

    try:
        mesh_task(path, file_hash, options, cache, descriptors, None)
        return None
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - reported in skipped.csv
        return _reason(exc)


def screen_rows(manifest, plans: dict, options, cache, scheduler, workers) -> list[dict]:
    """The rows whose meshes fail, as ``skipped.csv`` records (line, subject, modality, file,
    reason); each mesh a plan needs is read, solved (into the cache) and described once."""
    import dask

    from .scheduling import open_scheduler

    tasks = {}
    for m, plan in plans.items():
        needed = {key[2] for key in plan.delayeds if key[1] == "mesh"}
        paths = dict(zip(manifest.file_hashes(m), manifest.meshes[m]))
        for h in needed:
            tasks[(m, h)] = dask.delayed(_screen_one, pure=False)(
                str(paths[h]), h, options, cache, plan.descriptors,
                dask_key_name=f"screen-{m}-{h[:16]}")
    if not tasks:
        return []
    with open_scheduler(scheduler, workers) as runner:
        reasons = {key: r for key, r in runner.run(tasks).items() if r is not None}
    hashes = {m: manifest.file_hashes(m) for m in manifest.modalities}
    skipped = []
    for i in range(len(manifest)):
        for m in manifest.modalities:
            r = reasons.get((m, hashes[m][i]))
            if r is not None:
                skipped.append({"line": manifest.lines[i] if manifest.lines else i + 1,
                                "subject": manifest.subjects[i], "modality": m,
                                "file": str(manifest.meshes[m][i]), "reason": r, "row": i})
                break
    return skipped


def write_skipped(out, skipped: list[dict]) -> str:
    """``out/skipped.csv`` (header only when nothing was left out); returns its name."""
    import csv
    import io

    from .._atomic import write_text

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SKIPPED_COLUMNS, extrasaction="ignore",
                       lineterminator="\n")
    w.writeheader()
    w.writerows(skipped)
    write_text(out / SKIPPED, buf.getvalue())
    return SKIPPED


def skipped_html(skipped: list[dict]) -> str:
    """The report's section on the rows left out ("" when none)."""
    import html

    if not skipped:
        return ""
    e = html.escape
    rows = "".join(f"<tr><td>{s['line']}</td><td>{e(s['subject'])}</td><td>{e(s['modality'])}"
                   f"</td><td><code>{e(s['file'])}</code></td><td>{e(s['reason'])}</td></tr>"
                   for s in skipped)
    return (f"<h2>Rows left out ({len(skipped)}, --on-error skip)</h2>"
            f'<p>These rows could not be used and are not in any matrix or statistic '
            f'(<a href="{SKIPPED}">{SKIPPED}</a>).</p><table class="t"><tr><th>line</th>'
            "<th>subject</th><th>modality</th><th>file</th><th>reason</th></tr>"
            f"{rows}</table>")
