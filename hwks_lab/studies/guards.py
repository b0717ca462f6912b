"""A study's safeguards: rows that fail left out, or named when they stop the study.

(The options are checked before any work by the option objects themselves,
:mod:`hwks_lab.studies.options` and its peers.) With ``on_error="skip"``, :func:`screen_rows`
reads and solves every mesh a study needs, before the study's own tasks, and gives back the
rows whose mesh cannot be read or cleaned or whose spectrum or descriptor fails, each with its
manifest line and the reason; the study goes on without them and lists them in
``skipped.csv`` (:data:`hwks_lab.studies.outputs.SKIPPED_COLUMNS`) and in its report. With ``on_error="stop"`` (the
default) the first such failure stops the study with an error naming the manifest line, the
subject and the file (:func:`located_mesh_task`). A failure between two meshes that passed
(a pair's map or distance) stops the study under either setting: the similarity matrices and
the statistics on them cannot leave one pair out.
"""

from __future__ import annotations

import warnings

from ..errors import HwksError
from .scheduling import open_scheduler
from .tasks import mesh_task


class RowError(HwksError):
    """A manifest row whose mesh cannot be used (read, cleaned, solved or described)."""


def warn_shared_files(manifest) -> None:
    """Warn when two different subjects list the same mesh (the same bytes): their
    similarity is then exactly 1, which is rarely what a cohort means."""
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
    import dask  # heavy: loaded when a study plans its tasks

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
