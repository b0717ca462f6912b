"""The BLAS thread policy of solves: its decisions from (cores, idle cores, workers), and
the idle-core measurement it reads them from."""

import os

import pytest

from hwks_lab import _threads


@pytest.mark.parametrize("n_cores, idle, workers, expected", [
    (2, 2.0, 1, 2),     # idle 2-core machine: both cores
    (2, 1.6, 1, 2),     # a core counts when it is at least half idle
    (2, 1.0, 1, 1),     # one other busy process: one thread (never share a busy core)
    (2, 0.0, 1, 1),     # two busy processes: one thread, never zero
    (2, 2.0, 2, 1),     # two workers on two cores: one each, whatever the load
    (16, 16.0, 4, 4),   # the share caps it
    (16, 2.4, 4, 2),    # and the idle cores cap the share
    (16, 9.7, 1, 10),
    (16, None, 1, 16),  # load not known: the share
    (1, 0.0, 1, 1),
])
def test_choose_threads_decisions(n_cores, idle, workers, expected):
    assert _threads.choose_threads(n_cores, idle, workers) == expected


def test_solve_threads_follows_the_idle_cores(monkeypatch):
    monkeypatch.delenv(_threads.THREADS_ENV, raising=False)
    monkeypatch.setattr(_threads, "cores", lambda: 2)
    monkeypatch.setattr(_threads, "idle_cores", lambda: 0.9)
    assert _threads.solve_threads() == 1
    assert _threads.solve_threads(measure=False) == 2   # no measurement: the share
    assert _threads.solve_threads(2) == 2               # an explicit setting wins over the load
    monkeypatch.setattr(_threads, "idle_cores", lambda: 1.9)
    assert _threads.solve_threads() == 2
    calls = []
    monkeypatch.setattr(_threads, "idle_cores", lambda: calls.append(1) or 2.0)
    assert _threads.solve_threads(workers=2) == 1 and not calls  # share of 1: not measured


def test_idle_cores_counts_idle_and_iowait_ticks_of_the_affinity_cpus(monkeypatch):
    # two readings of /proc/stat 100 ticks apart per CPU: cpu0 60 busy / 40 idle+iowait,
    # cpu1 all idle; a third CPU outside the affinity is ignored
    readings = iter([{"cpu0": (1000, 5000), "cpu1": (200, 5000)},
                     {"cpu0": (1060, 5100), "cpu1": (200, 5100)}])
    monkeypatch.setattr(_threads, "_cpu_ticks", lambda cpus: next(readings))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    assert _threads.idle_cores(0.0) == pytest.approx(2 * (1 - 60 / 200))


def test_cpu_ticks_read_this_machine():
    if not os.path.exists("/proc/stat"):
        pytest.skip("no /proc/stat")
    cpus = {f"cpu{c}" for c in os.sched_getaffinity(0)}
    ticks = _threads._cpu_ticks(cpus)
    assert set(ticks) == cpus
    assert all(0 <= busy <= total for busy, total in ticks.values())
    idle = _threads.idle_cores(0.05)
    assert 0.0 <= idle <= len(cpus) + 1e-9
