"""BLAS threads: the thread policy of solves, and limiting them cheaply.

The policy (:func:`solve_threads`): an explicit setting (``--threads``, the ``threads``
argument, ``HWKS_LAB_THREADS``) wins; otherwise a solve gets its share of the cores,
``max(1, cores // W)`` for W workers (1 for a single solve), but never more threads than
there are idle cores when it starts (:func:`choose_threads`, :func:`idle_cores`).

Why idle cores: OpenBLAS (pthreads) splits each matrix product evenly between its threads
and the calling thread then spins until every part is done. When another process holds
a core, the part given to a descheduled thread waits a scheduler time slice while the
caller spins; the block eigensolver makes thousands of small products, so two threads on
a 2-core machine beside two busy processes took 6x the CPU time and 6x the wall time of
one thread (20k vertices, k = 100: 12.4 s CPU / 39 s wall against 2.0 / 6.4 s; shorter
OpenBLAS spin timeouts, ``OPENBLAS_THREAD_TIMEOUT=4``, made it 3x worse again: 36 / 122 s,
as waking a sleeping thread costs the same time slice). The spinning cannot be turned off
from Python, so the policy avoids the case: a thread per idle core, at most the share.

``threadpoolctl.threadpool_limits`` scans the loaded shared libraries at every call (about
4 ms here): fine around an eigensolve, far too slow around each of thousands of small pair
computations. :func:`blas_threads` keeps one controller per process and does nothing when
the limit asked for is already in force (nested calls).
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time

#: the environment variable that sets the BLAS threads of every solve
THREADS_ENV = "HWKS_LAB_THREADS"

_state = threading.local()
_controller = None
_lock = threading.Lock()


def _get_controller():
    global _controller
    if _controller is None:
        with _lock:
            if _controller is None:
                from threadpoolctl import ThreadpoolController

                _controller = ThreadpoolController()
    return _controller


@contextlib.contextmanager
def blas_threads(limit: int | None = 1):
    """Run the block with at most ``limit`` BLAS threads (None: leave them as they are)."""
    if limit is None or getattr(_state, "limit", None) == limit:
        yield
        return
    previous = getattr(_state, "limit", None)
    _state.limit = limit
    try:
        with _get_controller().limit(limits=limit, user_api="blas"):
            yield
    finally:
        _state.limit = previous


def cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS reports one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def idle_cores(seconds: float = 0.1) -> float | None:
    """Idle cores among those this process may run on, measured over ``seconds``.

    Read from the per-CPU lines of ``/proc/stat`` (idle and iowait ticks, 100 per second)
    for the CPUs of this process's affinity; where that is not available, the cores less
    the 1-minute load average; None where neither is.
    """
    try:
        cpus = {f"cpu{c}" for c in os.sched_getaffinity(0)}
        first = _cpu_ticks(cpus)
        time.sleep(seconds)
        second = _cpu_ticks(cpus)
        busy = total = 0
        for cpu, (b1, t1) in second.items():
            b0, t0 = first.get(cpu, (b1, t1))
            busy, total = busy + b1 - b0, total + t1 - t0
        if total > 0:
            return len(cpus) * (1.0 - busy / total)
    except (AttributeError, OSError, ValueError):
        pass
    try:
        return max(0.0, cores() - os.getloadavg()[0])
    except (AttributeError, OSError):  # pragma: no cover - no load average
        return None


def _cpu_ticks(cpus: set[str]) -> dict[str, tuple[int, int]]:
    """``{cpu: (busy ticks, all ticks)}`` from ``/proc/stat`` for the CPUs named."""
    out = {}
    with open("/proc/stat") as fh:
        for line in fh:
            name, *fields = line.split()
            if name in cpus:
                ticks = [int(x) for x in fields[:8]]  # user nice system idle iowait irq softirq steal
                out[name] = (sum(ticks) - ticks[3] - ticks[4], sum(ticks))
    if not out:
        raise ValueError("no per-CPU lines in /proc/stat")
    return out


def choose_threads(n_cores: int, idle: float | None, workers: int = 1) -> int:
    """BLAS threads of one solve from what the process can see: its ``n_cores`` (affinity),
    the ``idle`` cores measured when it starts (None: not known) and ``workers`` solves
    running side by side in this job.

    The share ``max(1, n_cores // workers)``, but no more threads than idle cores (rounded:
    a core counts when it is at least half idle): a BLAS thread that shares its core with
    another busy process costs far more than it gives (module docstring).
    """
    share = max(1, int(n_cores) // max(1, int(workers)))
    if idle is None or share == 1:
        return share
    return max(1, min(share, math.floor(float(idle) + 0.5)))


def check_threads(value, source: str = "threads") -> int:
    """``value`` as a positive thread count, or a clear error naming ``source``."""
    from .errors import HwksError

    try:
        n = int(value)
        ok = n >= 1 and not isinstance(value, bool) and float(value) == n
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise HwksError(f"{source} must be a positive integer (BLAS threads), got {value!r}")
    return n


def solve_threads(threads="auto", workers: int = 1, measure: bool = True) -> int | None:
    """BLAS threads of one solve: ``threads`` when given (None: leave them as they are),
    else ``HWKS_LAB_THREADS`` when set, else :func:`choose_threads` of the cores and the
    idle cores measured now (about 0.1 s, and only where the share is above one thread;
    ``measure=False``: the share, unmeasured, for solves that run on one thread anyway)."""
    if threads is None:
        return None
    if threads != "auto":
        return check_threads(threads)
    env = os.environ.get(THREADS_ENV, "").strip()
    if env:
        return check_threads(env, THREADS_ENV)
    n_cores = cores()
    if n_cores // max(1, int(workers)) <= 1 or not measure:
        return choose_threads(n_cores, None, workers)
    return choose_threads(n_cores, idle_cores(), workers)
