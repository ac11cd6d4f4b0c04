"""The one process-pool policy of wb_ocp (cycle moves, sweep chains), and the progress bar of long runs.

* Processes, not threads: CasADi's solvers and Python's GIL make threads no faster here.
* The ``spawn`` start method, always: a forked child inherits the parent's OpenBLAS and CasADi
  threads and locks in whatever state they were (a hang seen with Dask workers), and ``spawn`` is
  what macOS and Windows use anyway. A spawned worker imports wb_ocp afresh (about 1 s with CasADi),
  so work goes to a pool only when it pays: more than one job and more than one worker, and with
  ``workers="auto"`` (:func:`auto_workers`) only on idle cores and when the jobs save more than the start-up.
* Work travels as plain data (plant specs, solution dicts): every worker builds its own solvers
  (the cache of :mod:`wb_ocp.ocp.cache` is per process).
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import Any

START_METHOD = "spawn"


#: Wall time to start a pool of 2 spawned workers that import wb_ocp (measured 1.5-3 s on the 2 shared
#: cores of benchmarks/results/cycle_speed.md; "pool_startup" there).
POOL_STARTUP_S = 2.5
#: A pool is used by ``workers="auto"`` only if it should save this many times its start-up.
POOL_PAYBACK = 2.0


def worth_a_pool(jobs: int, workers: int) -> bool:
    """Whether ``jobs`` independent jobs should go to a pool of ``workers`` processes."""
    return jobs > 1 and workers > 1


def idle_cores() -> int:
    """Cores this process may use minus the 1-minute load average (rounded), at least 1: on a machine
    others are using, a second worker only waits for a core."""
    import os

    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    return max(1, n - int(round(load)))


def auto_workers(jobs: int, job_s: float, cores: int | None = None) -> int:
    """Workers for ``jobs`` independent jobs of about ``job_s`` seconds each: as many as there are idle
    cores (:func:`idle_cores`, or ``cores``) and jobs, but 1 unless the pool saves at least
    :data:`POOL_PAYBACK` times :data:`POOL_STARTUP_S` of wall time."""
    w = min(jobs, idle_cores() if cores is None else cores)
    if w <= 1:
        return 1
    saved = jobs * job_s - (-(-jobs // w)) * job_s  # the serial time minus the longest worker's share
    return w if saved >= POOL_PAYBACK * POOL_STARTUP_S else 1


def process_pool(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes under the policy above."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(START_METHOD))


def progress_bar(total: int | None, desc: str, disable: bool = False) -> Any:
    """The tqdm bar of a long run (cycle moves, sweep values, the demo's designs) on stderr, gone when done."""
    import sys

    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=disable, file=sys.stderr, leave=False)
