"""BLAS threads: the thread policy of solves, and limiting them cheaply.

The policy (:func:`solve_threads`): a single solve (``hwks-lab spectrum``, ``similarity``)
uses every core; a study with W workers gives each ``max(1, cores // W)``; an explicit
setting (``--threads``, the ``threads`` argument, ``HWKS_LAB_THREADS``) wins.

``threadpoolctl.threadpool_limits`` scans the loaded shared libraries at every call (about
4 ms here): fine around an eigensolve, far too slow around each of thousands of small pair
computations. :func:`blas_threads` keeps one controller per process and does nothing when
the limit asked for is already in force (nested calls).
"""

from __future__ import annotations

import contextlib
import os
import threading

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


def solve_threads(threads="auto", workers: int = 1) -> int | None:
    """BLAS threads of one solve: ``threads`` when given (None: leave them as they are),
    else ``HWKS_LAB_THREADS`` when set, else ``max(1, cores() // workers)``."""
    if threads is None:
        return None
    if threads != "auto":
        return check_threads(threads)
    env = os.environ.get(THREADS_ENV, "").strip()
    if env:
        return check_threads(env, THREADS_ENV)
    return max(1, cores() // max(1, int(workers)))
