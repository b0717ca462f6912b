"""Limiting BLAS threads cheaply.

``threadpoolctl.threadpool_limits`` scans the loaded shared libraries at every call (about
4 ms here): fine around an eigensolve, far too slow around each of thousands of small pair
computations. :func:`blas_threads` keeps one controller per process and does nothing when
the limit asked for is already in force (nested calls).
"""

from __future__ import annotations

import contextlib
import threading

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
