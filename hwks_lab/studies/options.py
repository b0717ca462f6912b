"""How a study runs: the one home of the run options (scheduler, workers, cache, resume...).

:class:`RunOptions` is where and how the tasks of a study (or of ``tune`` and
:func:`~hwks_lab.studies.engine.prepare_modality`) run; the other option groups of a study
are :class:`~hwks_lab.mesh.MeshOptions`, :class:`~hwks_lab.spectral.SpectrumOptions`,
:class:`~hwks_lab.correspondence.options.MapOptions` and
:class:`~hwks_lab.stats.options.StatsOptions`. :func:`options_from_keywords` sorts flat
keywords (``k=``, ``correspondence=``, ``permutations=``, ``scheduler=``...) into them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from .._checks import check_choice
from .._threads import check_threads
from ..correspondence.options import MapOptions
from ..errors import HwksError
from ..mesh.options import MeshOptions
from ..spectral.options import SpectrumOptions
from ..stats.options import StatsOptions
from .blocks import check_block
from .scheduling import check_scheduler, check_workers

#: where a study's tasks run by default: a local Dask cluster
SCHEDULER = "processes"
#: what a row whose mesh fails does: stop the study (default) or be left out
ON_ERROR = ("stop", "skip")


@dataclass(frozen=True)
class RunOptions:
    """Where and how a study's tasks run; none of it changes a result.

    Parameters
    ----------
    scheduler : "serial", "threads", "processes" (default), "tcp://HOST:PORT" or a Client
    workers : int, optional
        Worker processes or threads (default: every core).
    cache : "default", path or ArrayCache
        The shared cache (spectra, point maps, pair results); workers of a remote cluster
        must see the same folder.
    resume : bool
        Read what the cache already holds (default). False recomputes everything (and still
        stores it).
    block : int, optional
        Rows (and columns) of each tile of pairs, one task per tile (default: the rule of
        :func:`hwks_lab.studies.blocks.block_size`).
    progress : bool or tqdm-like
        One progress bar over all tasks.
    on_error : {"stop", "skip"}
        A row whose mesh cannot be read, cleaned, solved or described: stop with an error
        naming its manifest line (default), or leave it out (:mod:`.guards`).
    threads : "auto" or int
        BLAS threads of each solve ("auto", the default: ``HWKS_LAB_THREADS``, else
        ``max(1, cores // workers)``).
    """

    scheduler: object = SCHEDULER
    workers: int | None = None
    cache: object = "default"
    resume: bool = True
    block: int | None = None
    progress: object = True
    on_error: str = ON_ERROR[0]
    threads: object = "auto"

    def __post_init__(self):
        if self.threads is None:
            object.__setattr__(self, "threads", "auto")
        if self.threads != "auto":
            object.__setattr__(self, "threads", check_threads(self.threads, "--threads"))
        check_choice(self.on_error, "--on-error", ON_ERROR)
        if self.resume is not True and self.resume is not False:
            raise HwksError(f"resume must be True or False, got {self.resume!r}")
        check_block(self.block)
        check_workers(self.workers)
        check_scheduler(self.scheduler)


#: the run options of ``tune`` and ``prepare_modality``: their tasks in this process, in order
SERIAL = RunOptions(scheduler="serial")

#: the option groups of a study, by the keyword of :func:`~hwks_lab.studies.runner.run_study`
GROUPS = {"mesh": MeshOptions, "spectrum": SpectrumOptions, "maps": MapOptions,
          "stats": StatsOptions, "run": RunOptions}


def options_from_keywords(keep=(), **flat) -> dict:
    """``{"mesh": MeshOptions, "spectrum": ..., "maps": ..., "stats": ..., "run": ...}`` from
    flat keywords, each the name of a field of one group (``k``, ``laplacian``,
    ``correspondence``, ``refine``, ``permutations``, ``scheduler``, ``cache``...); a group no
    keyword names is left out (the callee's default). The names in ``keep`` (a function's own
    parameters, e.g. ``descriptor``, ``weighted``) are given back as they are; any other
    keyword no group has is refused.

    Examples
    --------
    >>> sorted(options_from_keywords(k=50, permutations=99))
    ['spectrum', 'stats']
    >>> options_from_keywords(keep=("weighted",), weighted=True, seed=1)["weighted"]
    True
    """
    out = {n: flat.pop(n) for n in keep if n in flat}
    for group, cls in GROUPS.items():
        names = {f.name for f in fields(cls)} & set(flat)
        if names:
            out[group] = cls(**{n: flat.pop(n) for n in names})
    if flat:
        raise HwksError(f"unknown study option(s) {', '.join(sorted(flat))}: each must be a "
                        "field of one of " + ", ".join(c.__name__ for c in GROUPS.values()))
    return out
