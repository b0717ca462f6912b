"""Where a study's tasks run: serial, threads, a local cluster or a running Dask scheduler.

The public interface: :func:`open_scheduler` gives a :class:`Runner` whose ``run`` computes a
dict of named ``dask.delayed`` objects and returns their values by name, calling a progress
callback once per finished task; :func:`progress_bar` is the tqdm bar of a set of tasks;
:func:`one_blas_thread` is the BLAS limit every pair computation runs under.

Schedulers: ``"serial"`` (in this process, in order), ``"threads"`` (Dask's threaded
scheduler), ``"processes"`` (a ``dask.distributed.LocalCluster`` of single-threaded worker
processes), an address ``"tcp://HOST:PORT"`` of a running Dask scheduler (its workers must
see the same cache folder), or a ``distributed.Client``.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import tempfile
import warnings
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from .._threads import blas_threads, cores
from ..errors import HwksError

SCHEDULERS = ("serial", "threads", "processes")


@contextlib.contextmanager
def one_blas_thread():
    """One BLAS thread for the block.

    A dot product's rounding depends on how BLAS splits it over threads: one thread for
    every pair computation makes a task's result the same in every process.
    """
    with blas_threads(1):
        yield


def worker_count(scheduler, workers: int | None = None) -> int:
    """W, the workers a study's solves share the cores with: ``workers`` when given, else
    every core (whatever the scheduler, so that the thread count of a solve, and with it
    every bit of a result, is the same on every scheduler)."""
    check_workers(workers)
    return cores() if workers is None else int(workers)


def check_workers(workers) -> None:
    """``workers`` must be None (every core) or a positive integer."""
    if workers is not None and (isinstance(workers, bool)
                                or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise HwksError(f"--workers must be a positive number of workers, got {workers!r} "
                        "(leave it out to use every core)")


def check_scheduler(scheduler, option: str = "--scheduler") -> None:
    """Refuse, before any work, a scheduler that is not known or an address nothing answers at.

    An address is tried with a plain TCP connection (5 s), so that a study whose results the
    cache already holds does not report success with a scheduler that could not have run it.
    """
    if isinstance(scheduler, Runner) or scheduler in (None, "sync", *SCHEDULERS):
        return
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - distributed is a dependency
        Client = None
    if Client is not None and isinstance(scheduler, Client):
        return
    if not isinstance(scheduler, str) or "://" not in scheduler:
        raise HwksError(f"{option}: unknown scheduler {scheduler!r}: use serial, threads, "
                        "processes or the address of a Dask scheduler (tcp://HOST:PORT)")
    parts = urlsplit(scheduler)
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host, port = None, None
    if parts.scheme not in ("tcp", "tls") or not host or port is None:
        raise HwksError(f"{option}: {scheduler!r} is not a Dask scheduler address "
                        "(tcp://HOST:PORT or tls://HOST:PORT)")
    try:
        socket.create_connection((host, port), timeout=5).close()
    except OSError as exc:
        raise HwksError(f"{option}: cannot reach the Dask scheduler at {scheduler} "
                        f"({exc.strerror or exc})") from None


class Runner:
    """Runs a dict of named ``dask.delayed`` objects and returns their results by name."""

    def __init__(self, kind: str, client=None, workers: int | None = None, owns=False):
        self.kind = kind
        self.client = client
        self.workers = workers
        self._owns = owns

    def describe(self) -> str:
        if self.client is None:
            return self.kind if self.kind == "serial" else f"{self.kind} ({self.workers or 'all'} cores)"
        n = len(self.client.scheduler_info().get("workers", {}))
        return f"{self.kind} ({n} workers at {self.client.scheduler.address})"

    def run(self, delayeds: dict, progress=None) -> dict:
        """Compute every value of ``delayeds``; ``progress`` is called once per finished one."""
        if not delayeds:
            return {}
        names = list(delayeds)
        if self.client is not None:
            return self._run_distributed(names, delayeds, progress)
        import dask  # heavy: loaded when tasks run
        from dask.callbacks import Callback

        wanted = {d.key: name for name, d in delayeds.items()}

        class _Tick(Callback):
            def _posttask(self, key, result, dsk, state, id):  # noqa: A002 - dask's name
                if progress is not None and key in wanted:
                    progress(wanted[key], result)

        sched = "sync" if self.kind == "serial" else "threads"
        kwargs = {} if self.workers is None or sched == "sync" else {"num_workers": self.workers}
        # the BLAS limit is process-wide: set it once here, so that one thread leaving its
        # task cannot lift it while another thread's task is still computing
        with one_blas_thread(), _Tick():
            values = dask.compute(*[delayeds[n] for n in names], scheduler=sched, **kwargs)
        return dict(zip(names, values))

    def _run_distributed(self, names, delayeds, progress):
        from distributed import as_completed

        futures = self.client.compute([delayeds[n] for n in names])
        by_key = {f.key: n for f, n in zip(futures, names)}
        out = {}
        try:
            for fut in as_completed(futures):
                value = fut.result()  # re-raises a task's own exception
                out[by_key[fut.key]] = value
                if progress is not None:
                    progress(by_key[fut.key], value)
                fut.release()
        except BaseException:
            self.client.cancel(futures)
            raise
        return out

    def close(self):
        if self._owns and self.client is not None:
            cluster = self.client.cluster
            self.client.close()
            if cluster is not None:
                cluster.close()


SCRATCH_PREFIX = "hwks-lab-dask-"


def remove_dead_scratch(folder=None) -> list[str]:
    """Remove the Dask scratch folders (``hwks-lab-dask-<pid>-*``) of processes that are no
    longer alive (a run killed -9 cannot remove its own); returns the names removed."""
    removed = []
    for p in Path(folder or tempfile.gettempdir()).glob(f"{SCRATCH_PREFIX}*"):
        m = re.fullmatch(rf"{SCRATCH_PREFIX}(\d+)-\w+", p.name)
        if not m or not p.is_dir() or _alive(int(m.group(1))):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p.name)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, but another user's
        return True
    return True


@contextlib.contextmanager
def open_scheduler(scheduler="serial", workers: int | None = None):
    """A :class:`Runner` for ``"serial"``, ``"threads"``, ``"processes"``, an address or a Client.

    ``workers``: threads or worker processes (default: every core of this machine).
    """
    check_workers(workers)
    check_scheduler(scheduler)
    if isinstance(scheduler, Runner):
        yield scheduler
        return
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - distributed is a dependency
        Client = None
    if Client is not None and isinstance(scheduler, Client):
        yield Runner("cluster", client=scheduler)
        return
    if scheduler in (None, "serial", "sync"):
        yield Runner("serial")
        return
    if scheduler == "threads":
        yield Runner("threads", workers=workers)
        return
    if scheduler == "processes":
        import dask  # heavy (dask and distributed): loaded when a cluster starts
        from distributed import LocalCluster

        n = workers or os.cpu_count() or 1
        # worker scratch (dask-scratch-space) in a folder of this run, removed at the end;
        # its name holds the pid, so that the folder of a run killed -9 goes at a next start
        remove_dead_scratch()
        scratch = tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-")
        try:
            with warnings.catch_warnings(), dask.config.set({"temporary-directory": scratch}):
                warnings.simplefilter("ignore")  # distributed's start-up chatter
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None,
                                       local_directory=scratch)
                client = Client(cluster)
            runner = Runner("processes", client=client, workers=n, owns=True)
            try:
                yield runner
            finally:
                runner.close()
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        return
    if isinstance(scheduler, str) and "://" in scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise HwksError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        runner = Runner("cluster", client=client, owns=False)
        try:
            yield runner
        finally:
            client.close()
        return
    raise HwksError(f"unknown scheduler {scheduler!r}: use serial, threads, processes or the "
                    "address of a Dask scheduler (tcp://HOST:PORT)")


def progress_bar(total: int, desc: str, progress):
    """A tqdm bar (or None); ``progress`` may be True/False or a tqdm-like object."""
    if progress is False or progress is None or total == 0:
        return None
    if progress is True:
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit="task", leave=True)
    return progress
